"""`lef bench`: every section's figures present, positive and consistent (never its speed)."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
import torch
from lef_sim.sim import SimConfig
from lef_tools.bench import format_bench, graph_macs, matmul_macs, matmul_rate, plot_history, run_bench
from lef_tools.cli import main
from lef_tools.graph_profile import node_parts
from model_fixtures import SMALL_GRID

SMALL_SIM = SimConfig(beams=16, azimuth_steps=400)  # ~5k points a frame: the small model's grid is 12.8 m
HISTORIES = (1, 2)


@pytest.fixture(scope="module")
def checkpoint(small_model, tmp_path_factory):
    from lef_model.checkpoint import save_checkpoint

    path = tmp_path_factory.mktemp("ckpt") / "small.pt"
    save_checkpoint(path, small_model)
    return path


@pytest.fixture(scope="module")
def report(small_onnx, checkpoint, tmp_path_factory) -> dict:
    """Every section but stacking on the small model, in this process (the CLI test spawns)."""
    return run_bench(small_onnx, frames=3, warmup=1, histories=HISTORIES, sim_config=SMALL_SIM, torch=True,
                     variants=True, checkpoint=checkpoint, variants_dir=tmp_path_factory.mktemp("variants"),
                     profile=True, isolate=False)


@pytest.fixture(scope="module")
def stacking_report(small_onnx, checkpoint) -> dict:
    """The stacking comparison on the small model's architecture (its export takes a while: slow tests)."""
    return run_bench(small_onnx, frames=2, warmup=1, histories=HISTORIES, sim_config=SMALL_SIM, stacking=True,
                     checkpoint=checkpoint, isolate=True)


def test_matmul_macs_counts_broadcast_batch_and_gemm_transposes():
    """batch x M x K x N, with broadcast batch dims, 1-D operands and Gemm's transA/transB."""
    assert matmul_macs([2, 3, 4], [4, 5]) == 2 * 3 * 4 * 5
    assert matmul_macs([7, 1, 3, 4], [6, 4, 5]) == 7 * 6 * 3 * 4 * 5
    assert matmul_macs([4], [4, 5]) == 4 * 5
    assert matmul_macs([6, 4], [5, 4], trans_b=True) == 6 * 4 * 5
    assert matmul_macs([4, 6], [4, 5], trans_a=True) == 6 * 4 * 5


def test_graph_macs_sums_matmul_and_gemm_nodes_of_an_onnx_file(tmp_path):
    """A two-node graph's count on given inputs is the sum of its MatMul's and its transposed Gemm's M*K*N."""
    from onnx import TensorProto, helper, save

    nodes = [helper.make_node("MatMul", ["x", "w"], ["h"], name="matmul"),
             helper.make_node("Gemm", ["x2", "v"], ["y"], transB=1, name="gemm")]
    inputs = [helper.make_tensor_value_info("x", TensorProto.FLOAT, ["a", 3, 4]),
              helper.make_tensor_value_info("x2", TensorProto.FLOAT, ["b", 6])]  # sizes known at run time
    outputs = [helper.make_tensor_value_info(name, TensorProto.FLOAT, None) for name in ("h", "y")]
    weights = [helper.make_tensor("w", TensorProto.FLOAT, [4, 6], np.zeros(24)),
               helper.make_tensor("v", TensorProto.FLOAT, [5, 6], np.zeros(30))]
    graph = helper.make_graph(nodes, "g", inputs, outputs, initializer=weights)
    path = tmp_path / "g.onnx"
    save(helper.make_model(graph, opset_imports=[helper.make_opsetid("", 18)]), str(path))
    macs = graph_macs(path, {"x": np.ones((2, 3, 4), np.float32), "x2": np.ones((8, 6), np.float32)})
    assert macs["nodes"] == 2 and macs["unresolved"] == []
    assert macs["macs"] == 2 * 3 * 4 * 6 + 8 * 6 * 5


def test_matmul_rate_is_positive_and_names_its_method():
    """The reference matrix product reports a positive MAC/s rate and how it was measured."""
    rate = matmul_rate(threads=1, size=128, repeats=2)
    assert rate["macs_per_s"] > 0 and rate["threads"] == 1 and "threads" in rate["method"]


def test_detector_section_has_ordered_stage_percentiles_fps_memory_and_tokens(report):
    """Every Detector stage has p50 <= p90, fps matches the timed totals, memory and pillars are positive."""
    d = report["detector"]
    assert d["frames"] == 3 and d["warmup"] == 1 and not d["isolated"]
    assert set(d["latency_ms"]) == {"voxelize", "graph", "postprocess", "total"}
    for p in d["latency_ms"].values():
        assert 0 < p["p50"] <= p["p90"]
    assert d["latency_ms"]["graph"]["p50"] < d["latency_ms"]["total"]["p90"]
    assert d["fps"] > 0 and d["peak_rss_mib"] > 10 and d["pillars_per_frame"] > 0
    assert 0 <= d["history_tokens_per_step"] <= SMALL_GRID.history_size  # the state's capacity K
    assert [row["history"] for row in d["by_history"]] == list(HISTORIES)
    assert all(row["latency_ms"]["total"]["p50"] > 0 for row in d["by_history"])


def test_history_tokens_and_pillars_per_token_are_what_the_state_carried(tmp_path):
    """On a graph that keeps every occupied pillar's cell in its state (tests/tiny_model.py), the history
    fills, so the tokens per step and the pillars per history token (how much less LEF carries than
    stacking) are measured, not absent: the random weights of small.onnx never fill the history."""
    from tiny_model import write_model

    tiny = write_model(tmp_path / "tiny.onnx", SMALL_GRID)
    d = run_bench(tiny, frames=3, warmup=1, histories=HISTORIES, sim_config=SMALL_SIM, checkpoint=None,
                  isolate=False)["detector"]
    tokens = d["history_tokens_per_step"]
    assert 0 < tokens <= SMALL_GRID.history_size
    assert d["pillars_per_history_token"] == pytest.approx(d["pillars_per_frame"] / tokens)


def test_arithmetic_rate_is_graph_macs_over_graph_p50(report):
    """Achieved MAC/s equals the counted multiply-adds over the graph p50, beside a measured matmul rate."""
    a, d = report["arithmetic"], report["detector"]
    assert a["graph"]["macs"] > 0 and a["graph"]["nodes"] > 0 and not a["graph"]["unresolved"]
    graph_s = d["latency_ms"]["graph"]["p50"] / 1e3
    assert a["achieved_macs_per_s"] == pytest.approx(a["graph"]["macs"] / graph_s)
    assert a["matmul"]["macs_per_s"] > 0 and a["matmul"]["size"] == 1024


def test_the_profile_puts_the_graph_time_under_the_model_parts_it_came_from(report, small_onnx):
    """Shares sum to one over the rows (the last gathers the rest); the parts are the model's modules
    and, for the graph's top level, lines of model.py: the exporter's metadata is read, not guessed."""
    p = report["profile"]
    assert p["runs"] >= 1 and p["kernel_ms_per_run"] > 0
    for key in ("by_part", "by_operator"):
        assert sum(r["share"] for r in p[key]) == pytest.approx(1.0)
        assert sum(r["ms"] for r in p[key]) == pytest.approx(p["kernel_ms_per_run"])
    parts = {r["part"] for r in p["by_part"]}
    assert any(part.startswith("model.backbone") for part in parts), parts
    assert any(part.startswith("model.py:") for part in node_parts(small_onnx).values())
    assert {"Gemm", "MatMul"} & {r["operator"] for r in p["by_operator"]}


def test_report_holds_figures_only_no_arrays(report):
    """No section carries the graph inputs the multiply-add count used: the JSON stays a few kB."""
    def arrays(value) -> int:
        if isinstance(value, dict):
            return sum(arrays(v) for v in value.values())
        if isinstance(value, (list, tuple)):
            return sum(arrays(v) for v in value)
        return int(isinstance(value, np.ndarray))

    assert arrays(report) == 0
    assert "graph_inputs" not in json.dumps(report, default=str)


def test_torch_section_ratio_is_torch_over_onnxruntime_graph_p50(report):
    """PyTorch eager and onnxruntime ran the same timed frames in turn; the ratio of their graph p50s is
    the reported one."""
    t = report["torch"]
    assert t["same_grid"] and t["frames"] == 3 and t["torch"] == torch.__version__
    assert t["onnxruntime_graph_p50_ms"] > 0 and t["torch_graph_p50_ms"] > 0
    ratio = t["torch_graph_p50_ms"] / t["onnxruntime_graph_p50_ms"]
    assert t["torch_over_onnxruntime"] == pytest.approx(ratio)


@pytest.mark.slow
def test_stacking_rows_account_for_every_stacked_point_and_grow_with_history(stacking_report):
    """Per history: kept + dropped points = stacked points, more sweeps stack more points, memory measured."""
    rows = stacking_report["stacking"]["by_history"]
    assert [row["history"] for row in rows] == list(HISTORIES)
    for row in rows:
        assert row["points_stacked"] == row["points_kept"] + sum(row["points_dropped"].values())
        assert row["peak_rss_mib"] > 10 and row["isolated"]
        assert set(row["latency_ms"]) == {"stack", "voxelize", "graph", "total"}
        assert row["latency_ms"]["total"]["p50"] >= row["latency_ms"]["graph"]["p50"] > 0
    assert rows[1]["points_stacked"] > rows[0]["points_stacked"]
    for row in rows:  # each stacking graph was sized to hold its stacked pillars
        assert row["pillars_dropped"] == 0 and row["max_pillars"] >= row["pillars"]


def test_variants_report_size_latency_and_the_eval_command_or_a_reason(report):
    """fp32, fp16 and int8 each have a file size, a latency and a `lef eval` command, or say why not."""
    variants = report["variants"]["variants"]
    assert set(variants) == {"fp32", "fp16", "int8"}
    assert all("loop" in variants[name] for name in ("fp32", "fp16", "int8"))
    for entry in variants.values():
        if "skipped" in entry:
            assert entry["skipped"]
            continue
        assert entry["file_mib"] > 0 and entry["loop"]["latency_ms"]["graph"]["p50"] > 0
        assert entry["eval_command"].startswith(f"lef eval --model {entry['path']}")


def test_variant_ap_lines_give_each_class_and_its_change_against_fp32():
    """With --variants-ap the table prints each variant's LEVEL_1 3D AP in points and its change
    against fp32 (none for fp32 itself); a class without an AP prints a dash."""
    from lef_tools.bench import format_variants

    def ap(vehicle, pedestrian):
        return {"vehicle": {"LEVEL_1": {"ap_3d": vehicle}}, "pedestrian": {"LEVEL_1": {"ap_3d": pedestrian}}}

    loop = {"latency_ms": {"graph": {"p50": 10.0}, "total": {"p50": 12.0}}}
    report = {"dir": "d", "variants": {"fp32": {"file_mib": 3.0, "loop": loop, "ap": ap(0.25, 0.5)},
                                       "int8": {"file_mib": 2.0, "loop": loop, "ap": ap(0.2, None)}}}
    lines = format_variants(report)
    assert "  fp32  vehicle 25.0, pedestrian 50.0" in lines
    assert "  int8  vehicle 20.0 (-5.0), pedestrian -" in lines


def test_format_bench_prints_machine_and_every_section(report):
    """The printed report names the machine and versions, and has the stacking, PyTorch and variant tables."""
    text = format_bench(report)
    for needle in ("machine:", "onnxruntime", "numpy", "total (Detector.step)", "frames per second",
                   "peak resident memory", "history tokens per step", "MAC/frame", "matmul rate",
                   "PyTorch eager", "fp16", "int8", "lef eval --model", "where the graph's time goes"):
        assert needle in text, needle


@pytest.mark.slow
def test_format_and_plot_show_lef_beside_point_stacking(stacking_report, tmp_path):
    """With stacking measured, the table has a row per history and the plot is written."""
    text = format_bench(stacking_report)
    assert "LEF against point stacking" in text
    assert plot_history(stacking_report, tmp_path / "h.png").stat().st_size > 1000


def test_plot_history_writes_a_png(report, tmp_path):
    """The history plot is written as a PNG file."""
    path = plot_history(report, tmp_path / "sub" / "history.png")
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_cli_bench_json_prints_one_document_with_the_machine(small_onnx, capsys):
    """`lef bench --json` prints one JSON document with the machine, detector and arithmetic sections."""
    assert main(["bench", "--model", str(small_onnx), "--frames", "1", "--warmup", "0", "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["machine"]["threads"] == 2 and report["machine"]["onnxruntime"]
    assert report["detector"]["frames"] == 1 and report["arithmetic"]["graph"]["macs"] > 0
    assert len(report["detector"]["by_history"]) == 3
    assert report["detector"]["isolated"] and report["detector"]["peak_rss_mib"] > 10


def test_real_recording_section_times_reading_first(small_onnx, tmp_path):
    """A folder of KITTI .bin clouds is read, and reading is the first timed stage."""
    from lef_tools.bench import real_loop

    rng = np.random.default_rng(0)
    for i in range(3):
        points = np.column_stack([rng.uniform(-6, 6, (500, 2)), rng.uniform(-1.5, 0.5, 500), rng.random(500)])
        points.astype(np.float32).tofile(tmp_path / f"{i:06d}.bin")
    real = real_loop(str(small_onnx), str(tmp_path), 2, 1, 1)
    assert real["frames"] == 2 and real["format"] == "kitti-bin" and real["passes"] == 1
    assert list(real["latency_ms"])[0] == "read" and real["fps_with_read"] <= real["fps"]
    again = real_loop(str(small_onnx), str(tmp_path), 7, 1, 1)  # 8 frames from 3: read 3 times
    assert again["frames"] == 7 and again["passes"] == 3


def test_bench_runs_its_onnxruntime_parts_with_torch_blocked(small_onnx):
    """With torch unimportable, the bench module imports and its onnxruntime-only sections still run."""
    code = ("import sys; sys.modules['torch'] = None\n"
            "from lef_tools.bench import detector_loop, graph_macs, matmul_rate, standard_frames\n"
            "from lef_sim.sim import SimConfig\n"
            "frames = standard_frames(2, config=SimConfig(beams=8, azimuth_steps=200))\n"
            f"loop = detector_loop({str(small_onnx)!r}, frames, 0, 1, 1, (1,), keep_inputs=True)\n"
            f"macs = graph_macs({str(small_onnx)!r}, loop['graph_inputs'])\n"
            "assert loop['frames'] == 1 and macs['macs'] > 0 and not macs['unresolved']\n"
            "assert matmul_rate(1, size=64, repeats=1)['macs_per_s'] > 0 and sys.modules['torch'] is None\n")
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr[-2000:]


def test_int8_keeps_the_tiny_products_heads_and_joins_in_float_and_quantizes_the_rest(small_onnx, tmp_path):
    """The pillar net's per-point product (inner side: the 4 point features), the heads' layers and the
    strided joins between scales stay float32 MatMul / Gemm; the wide products become quantized ones."""
    import onnx
    from lef_export.variants import make_variants, scoped_products, small_products

    source = onnx.load(str(small_onnx))
    weights = {init.name: list(init.dims) for init in source.graph.initializer}
    # two layers in each of the five heads (seg, heatmap, box, direction, IoU), the seg head run twice
    # (diffusion seeds)
    assert len(scoped_products(source, ("model.heads",))) == 12
    joins = scoped_products(source, ("model.backbone.down", "model.backbone.up"))
    assert len(joins) >= 4  # each stride's downsampling join and its top-down fusion
    small = small_products(source) + scoped_products(source)
    per_point = [n.name for n in source.graph.node if n.name in small
                 and any(weights.get(i, [0])[-1] == 4 for i in n.input[:2])]
    assert len(per_point) == 1  # the pillar net's product is among them
    int8 = onnx.load(make_variants(small_onnx, tmp_path)["int8"]["path"])
    quantized = [n.name for n in int8.graph.node if n.op_type in ("MatMulInteger", "DynamicQuantizeMatMul")]
    floats = [n.name for n in int8.graph.node if n.op_type in ("MatMul", "Gemm")]
    assert not {f"{name}{suffix}_quant" for name in small for suffix in ("", "_MatMul")} & set(quantized)
    assert all(any(f in (name, name + "_MatMul") for f in floats) for name in small)
    assert len(quantized) >= 10


def test_against_times_both_graphs_on_the_same_recorded_inputs_in_turn(small_onnx, tmp_path):
    """`compare_graphs`: both graphs run every recorded frame in each round, and the ratio is the ratio of
    the two medians; a KITTI folder gives its own comparison, and too few frames are refused."""
    from lef_runtime.errors import InputError
    from lef_tools.bench import standard_frames
    from lef_tools.compare import compare_graphs, format_compare, recording_frames

    frames = standard_frames(3, config=SMALL_SIM)
    report = compare_graphs(small_onnx, small_onnx, frames, 1, 2, 1)
    assert report["frames"] == 2 and report["rounds"] == 2 and len(report["pillars"]) == 2
    assert report["ratio"] == pytest.approx(report["p50_ms"]["model"] / report["p50_ms"]["against"])
    assert all(p90 >= report["p50_ms"][name] for name, p90 in report["p90_ms"].items())
    assert "ratio" in format_compare(report, "t")[-1]
    rng = np.random.default_rng(0)
    for i in range(2):
        points = np.column_stack([rng.uniform(-6, 6, (500, 2)), rng.uniform(-1.5, 0.5, 500), rng.random(500)])
        points.astype(np.float32).tofile(tmp_path / f"{i:06d}.bin")
    real = recording_frames(tmp_path, 5)
    assert len(real) == 2 and real[0][0].shape[0] == 500
    assert compare_graphs(small_onnx, small_onnx, real, 0, 1, 1)["frames"] == 2
    with pytest.raises(InputError, match="warm-up"):
        compare_graphs(small_onnx, small_onnx, frames, 3, 1, 1)


def test_fitting_the_pillars_to_a_smaller_capacity_is_what_the_voxelizer_gives_at_it():
    """Cut to P rows, the inputs of a larger capacity are the voxelizer's at P (nearest pillars first);
    padded, the extra rows are empty."""
    from dataclasses import replace

    from lef_runtime.voxelize import voxelize
    from lef_tools.compare import fit_pillars

    rng = np.random.default_rng(3)
    points = np.column_stack([rng.uniform(-6, 6, (800, 2)), rng.uniform(-1, 1, 800), rng.random(800)])
    big, small = (voxelize(points.astype(np.float32), replace(SMALL_GRID, max_pillars=p)).as_inputs()
                  for p in (400, 60))
    cut = fit_pillars(big, 60)
    for name in ("points", "num_points", "pillar_coords"):
        assert np.array_equal(cut[name], small[name]), name
    padded = fit_pillars(small, 100)
    assert padded["num_points"].shape == (100,) and int(padded["num_points"][60:].sum()) == 0
