"""The `lef` commands demo, detect, inspect and eval, run in-process on a real small LEF ONNX model and
real recordings written into tmp_path (one subprocess test of the installed entry point)."""

from __future__ import annotations

import json
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
from lef_runtime.contract import CONTRACT_VERSION
from lef_runtime.detector import Detector
from lef_runtime.errors import InputError
from lef_runtime.geometry import yaw_pose
from lef_runtime.io.mcap_out import McapWriter
from lef_runtime.io.readers import encode_pointcloud2
from lef_sim.evaluation import parse_seeds
from lef_tools.cli import main
from lef_tools.detect import parse_extrinsic
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory
from mcap_ros2.writer import Writer as Ros2Writer

SEP = "\n" + "=" * 80 + "\n"
ROS2_POINTCLOUD2 = SEP.join([
    "std_msgs/Header header\nuint32 height\nuint32 width\nsensor_msgs/PointField[] fields\n"
    "bool is_bigendian\nuint32 point_step\nuint32 row_step\nuint8[] data\nbool is_dense\n",
    "MSG: std_msgs/Header\nbuiltin_interfaces/Time stamp\nstring frame_id\n",
    "MSG: builtin_interfaces/Time\nint32 sec\nuint32 nanosec\n",
    "MSG: sensor_msgs/PointField\nuint8 INT8=1\nuint8 UINT8=2\nuint8 INT16=3\nuint8 UINT16=4\n"
    "uint8 INT32=5\nuint8 UINT32=6\nuint8 FLOAT32=7\nuint8 FLOAT64=8\n"
    "string name\nuint32 offset\nuint8 datatype\nuint32 count\n"])
DEMO_KEYS = {"seed", "model", "threads", "frames", "latency_ms", "detections_per_frame", "resets",
             "history_tokens_per_frame", "pillars_per_frame", "ap", "outputs"}


def cloud(seed: int, n: int = 300) -> np.ndarray:
    """(n, 4) float32 points inside the small model's 12.8 m grid, ground near z = 0."""
    rng = np.random.default_rng(seed)
    xy = rng.uniform(-6.0, 6.0, (n, 2))
    z = rng.uniform(0.0, 2.0, (n, 1))
    return np.concatenate([xy, z, rng.uniform(0, 1, (n, 1))], axis=1).astype(np.float32)


def write_foxglove_drive(path: Path, frames: int, nan_frame: int | None = None) -> None:
    """A Foxglove MCAP (PointCloud + FrameTransform) of a vehicle driving at 5 m/s, one frame all NaN."""
    with McapWriter(path) as writer:
        for k in range(frames):
            points = cloud(k)
            if k == nan_frame:
                points[:, :3] = np.nan
            writer.write_points(points, 0.1 * k)
            writer.write_pose(yaw_pose(0.5 * k, 0.0, 0.01 * k), 0.1 * k)


def write_ros2_clouds(path: Path, frames: int) -> None:
    """A ROS2 MCAP of clouds only (no poses), one message per chunk so a cut keeps the clouds before it."""
    with open(path, "wb") as f:
        writer = Ros2Writer(f, chunk_size=1)
        schema = writer.register_msgdef("sensor_msgs/msg/PointCloud2", ROS2_POINTCLOUD2)
        for k in range(frames):
            t = 100.0 + 0.1 * k
            writer.write_message("/points", schema, encode_pointcloud2(cloud(k), "lidar", t),
                                 log_time=int(t * 1e9))
        writer.finish()


def messages(path: Path) -> dict[str, list]:
    """Decoded messages of a Foxglove MCAP by topic."""
    found: dict[str, list] = {}
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for _, channel, _, message in reader.iter_decoded_messages():
            found.setdefault(channel.topic, []).append(message)
    return found


def records(path: Path) -> list[dict]:
    return [json.loads(line) for line in path.read_text().splitlines()]


def run_json(capsys, argv: list[str]) -> tuple[int, dict]:
    """Run `lef argv --json` in-process; the exit code and the one JSON document on stdout."""
    code = main([*argv, "--json"])
    return code, json.loads(capsys.readouterr().out)


def test_demo_writes_mcap_jsonl_bev_and_a_summary_with_the_documented_keys(small_onnx, tmp_path, capsys):
    """`lef demo --frames 3 --json` writes demo.mcap, detections.jsonl, bev.png and summary.json, and
    prints that summary."""
    out = tmp_path / "demo"
    code, summary = run_json(capsys, ["demo", "-o", str(out), "--frames", "3", "--model", str(small_onnx)])
    assert code == 0
    assert DEMO_KEYS <= set(summary)
    assert summary["frames"] == 3 and summary["seed"] == 7
    assert set(summary["latency_ms"]) == {"voxelize", "graph", "postprocess", "total"}
    assert all(set(p) == {"p50", "p90"} and p["p50"] > 0 for p in summary["latency_ms"].values())
    assert summary["resets"] == {"count": 1, "reasons": {"first frame": 1}}
    assert set(summary["ap"]) == {"vehicle", "pedestrian", "cyclist"}
    assert set(summary["ap"]["vehicle"]) == {"LEVEL_1", "LEVEL_2"}
    assert set(summary["ap"]["vehicle"]["LEVEL_2"]) == {"ap_3d", "aph_3d", "num_gt"}
    assert json.loads((out / "summary.json").read_text()) == summary
    assert [r["frame"] for r in records(out / "detections.jsonl")] == [0, 1, 2]
    assert (out / "bev.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    topics = messages(out / "demo.mcap")
    assert {t: len(m) for t, m in topics.items()} == {"/lidar/points": 3, "/tf": 3, "/ground_truth": 3,
                                                      "/lef/detections": 3}


def test_detect_on_an_mcap_writes_a_record_and_a_scene_update_per_frame_even_for_an_all_nan_frame(
        small_onnx, tmp_path, capsys):
    """Every frame of a Foxglove MCAP, the all-NaN one too, gets a record and a SceneUpdate of its boxes."""
    source, output, lines = tmp_path / "drive.mcap", tmp_path / "out.mcap", tmp_path / "out.jsonl"
    write_foxglove_drive(source, 4, nan_frame=2)
    code, summary = run_json(capsys, ["detect", str(source), "-o", str(output), "--jsonl", str(lines),
                                      "--score-threshold", "0.05", "--model", str(small_onnx)])
    assert code == 0 and summary["complete"] and summary["problems"] == []
    assert summary["format"] == "foxglove-mcap" and summary["frames_read"] == 4
    assert summary["reader"]["complete"] and summary["reader"]["skipped"] == {}
    written = records(lines)
    assert [r["frame"] for r in written] == [0, 1, 2, 3]
    assert written[2]["diagnostics"]["points_dropped"]["nonfinite"] == 300
    assert written[2]["detections"] == [] and len(written[1]["detections"]) > 0
    topics = messages(output)
    updates = topics["/lef/detections"]
    assert len(updates) == 4 and len(topics["/lef/points"]) == 4 and len(topics["/lef/pose"]) == 4
    for update, record in zip(updates, written, strict=True):
        entity, = update.entities
        assert entity.frame_id == "base_link"
        assert len(entity.cubes) == len(record["detections"])
        assert [t.text.split()[0] for t in entity.texts] == [d["class"] for d in record["detections"]]


def test_detect_on_a_kitti_folder_records_a_failed_frame_as_an_error_and_goes_on(small_onnx, tmp_path,
                                                                                  capsys):
    """A frame whose pose is not rigid gets an "error" record, the others detections; exit code 3 says so."""
    folder = tmp_path / "kitti"
    folder.mkdir()
    poses = []
    for k in range(3):
        cloud(k).tofile(folder / f"{k:06d}.bin")
        pose = yaw_pose(0.5 * k, 0.0, 0.0)
        if k == 1:
            pose[:3, :3] *= 2.0  # a scaled rotation: not a rigid transform
        poses.append(" ".join(f"{v:.6f}" for v in pose[:3].reshape(-1)))
    (folder / "poses.txt").write_text("\n".join(poses) + "\n")
    output, lines, pictures = tmp_path / "out.mcap", tmp_path / "out.jsonl", tmp_path / "png"
    code, summary = run_json(capsys, ["detect", str(folder), "-o", str(output), "--jsonl", str(lines),
                                      "--png-dir", str(pictures), "--sensor-height", "0",
                                      "--model", str(small_onnx), "--spin"])
    assert code == 3 and not summary["complete"]
    assert summary["format"] == "kitti-bin" and summary["extrinsic_source"] == "sensor_height"
    assert summary["frames_read"] == 3 and summary["frames_with_errors"] == 1
    written = records(lines)
    assert [r["frame"] for r in written] == [0, 1, 2]
    assert "pose" in written[1]["error"] and written[1]["detections"] == []
    assert "error" not in written[0] and "error" not in written[2]
    assert len(messages(output)["/lef/detections"]) == 3
    assert sorted(p.name for p in pictures.iterdir()) == ["000000.png", "000001.png", "000002.png"]


def test_truncated_mcap_exits_3_with_records_for_the_frames_before_the_cut(small_onnx, tmp_path, capsys):
    """A ROS2 MCAP cut in its last cloud: exit 3, the summary says where it stopped, earlier frames get
    records."""
    whole, cut = tmp_path / "whole.mcap", tmp_path / "cut.mcap"
    write_ros2_clouds(whole, 4)
    with open(whole, "rb") as f:
        summary_start = make_reader(f).get_summary().chunk_indexes[-1]
    end = summary_start.chunk_start_offset + summary_start.chunk_length
    shutil.copyfile(whole, cut)
    with open(cut, "r+b") as f:
        f.truncate(end - 100)  # inside the chunk of the fourth cloud
    lines = tmp_path / "out.jsonl"
    code = main(["detect", str(cut), "-o", str(tmp_path / "out.mcap"), "--jsonl", str(lines),
                 "--model", str(small_onnx)])
    captured = capsys.readouterr()
    assert code == 3
    assert "incomplete" in captured.err and "not read to its end" in captured.err
    assert "stopped early" in captured.out and "without pose" in captured.out
    written = records(lines)
    assert [r["frame"] for r in written] == [0, 1, 2]
    reasons = [r["diagnostics"]["reset_reason"] for r in written]
    assert reasons[0] == "first frame" and all(r.startswith("no pose") for r in reasons[1:])


def test_inspect_prints_the_capacities_and_its_json_parses(small_onnx, capsys):
    """`lef inspect` shows P/S/K/D/M, classes and tensors; --json gives the same facts as one document."""
    assert main(["inspect", "--model", str(small_onnx)]) == 0
    text = capsys.readouterr().out
    for needle in ("P 256 pillars", "S 8 points/pillar", "K 64 history tokens", "D 16 features", "M 16 boxes",
                   "40 rows x 40 cols", "vehicle, pedestrian, cyclist", "history_features", "(64, 16)",
                   "opset ai.onnx"):
        assert needle in text
    code, info = run_json(capsys, ["inspect", "--model", str(small_onnx)])
    assert code == 0
    assert info["capacities"] == {"max_pillars": 256, "max_points_per_pillar": 8, "history_size": 64,
                                  "history_dim": 16, "max_boxes": 16}
    assert info["contract_version"] == CONTRACT_VERSION
    assert info["file_size_bytes"] == small_onnx.stat().st_size
    assert {"name": "boxes", "shape": [16, 7], "dtype": "float32"} in info["outputs"]
    assert info["opsets"]["ai.onnx"] >= 17 and info["training"] == {"note": "random weights, test fixture"}


def test_inspect_refuses_a_file_that_is_not_a_lef_model(tmp_path, capsys):
    """A file that onnxruntime cannot read is a one-line error naming it, exit code 1."""
    bogus = tmp_path / "bogus.onnx"
    bogus.write_bytes(b"not an onnx file at all")
    assert main(["inspect", "--model", str(bogus)]) == 1
    err = capsys.readouterr().err.strip()
    assert err.startswith("lef inspect: error: cannot use model") and str(bogus) in err
    assert len(err.splitlines()) == 1


def test_eval_json_on_one_seed_has_per_class_results_and_the_settings(small_onnx, tmp_path, capsys):
    """`lef eval --seeds 3 --frames 3 --json -o F` prints and writes the full results with the settings."""
    out = tmp_path / "eval.json"
    code, report = run_json(capsys, ["eval", "--seeds", "3", "--frames", "3", "--model", str(small_onnx),
                                     "-o", str(out)])
    assert code == 0
    assert set(report["results"]["classes"]) == {"vehicle", "pedestrian", "cyclist"}
    assert set(report["results"]["classes"]["cyclist"]) == {"LEVEL_1", "LEVEL_2"}
    assert report["results"]["config"]["num_frames"] == 3
    assert report["settings"]["seeds"] == [3] and report["settings"]["frames"] == 3
    assert [s["seed"] for s in report["sequences"]] == [3]
    assert 0 <= report["sequences"][0]["diffusion_overflow_frames"] <= 3  # how often diffusion overflowed
    seq, capacity = report["sequences"][0], Detector(small_onnx).grid.max_pillars
    assert seq["pillars_per_frame"]["max"] <= capacity  # a frame over the capacity is reported, not hidden
    assert (seq["pillar_overflow_frames"] > 0) == (seq["pillars_per_frame"]["max"] == capacity)
    assert (seq["pillar_overflow_frames"] > 0) == (seq["pillars_dropped_per_frame"]["max"] > 0)
    assert json.loads(out.read_text()) == report


def test_eval_scores_in_the_named_world(small_onnx, capsys):
    """`lef eval --world clutter` draws the same labelled objects among the clutter: the same ground truth
    count, more points, and the settings name the world."""
    argv = ["eval", "--seeds", "3", "--frames", "1", "--model", str(small_onnx)]
    _, plain = run_json(capsys, argv)
    code, clutter = run_json(capsys, [*argv, "--world", "clutter"])
    assert code == 0
    assert plain["settings"]["world"] == "validation" and clutter["settings"]["world"] == "clutter"
    count = [{c: r["results"]["classes"][c]["LEVEL_2"]["num_gt"] for c in r["results"]["classes"]}
             for r in (plain, clutter)]
    assert count[0] == count[1]
    points = [r["sequences"][0]["points_per_frame"]["mean"] for r in (plain, clutter)]
    assert points[1] > points[0], points


def test_eval_runs_the_runtimes_nms_by_default_and_no_nms_turns_it_off(small_onnx, capsys):
    """`lef eval` runs NMS at 0.1 unless told otherwise: it drops overlapping detections that `--no-nms`
    keeps, `--nms-iou 0.9` keeps more of them, and the settings say which ran."""
    argv = ["eval", "--seeds", "3", "--frames", "2", "--model", str(small_onnx), "--score-threshold", "0.05"]
    code, nms = run_json(capsys, argv)
    _, plain = run_json(capsys, [*argv, "--no-nms"])
    _, loose = run_json(capsys, [*argv, "--nms-iou", "0.9"])
    assert code == 0
    assert nms["settings"]["nms_iou"] == 0.1 and plain["settings"]["nms_iou"] is None
    assert loose["settings"]["nms_iou"] == 0.9
    kept, looser, all_ = (r["sequences"][0]["detections_per_frame"]["mean"] for r in (nms, loose, plain))
    assert 0 < kept < all_ and kept <= looser <= all_  # the small model's boxes overlap: 13.5 against 16


@pytest.mark.parametrize("argv", [["demo", "--frames", "1"], ["eval", "--frames", "1", "--seeds", "0"],
                                  ["detect", "in.mcap", "-o", "out.mcap"], ["inspect"]])
def test_a_missing_model_file_is_a_clear_error_with_a_nonzero_exit_code(argv, tmp_path, capsys, monkeypatch):
    """Every model-running command refuses a model path that does not exist in one line naming it."""
    monkeypatch.chdir(tmp_path)
    missing = tmp_path / "no-such-model.onnx"
    assert main([*argv, "--model", str(missing)]) == 1
    err = capsys.readouterr().err.strip()
    assert err == f"lef {argv[0]}: error: cannot use model {missing}: no such file"
    assert not (tmp_path / "out.mcap").exists()


def test_extrinsic_is_read_from_xyz_roll_pitch_yaw_or_from_a_matrix_file(tmp_path):
    """"x,y,z,roll,pitch,yaw" is Rz(yaw) Ry(pitch) Rx(roll) plus translation; text and .npy files give 4x4."""
    matrix = parse_extrinsic("1,2,3,0,0,0.5")
    np.testing.assert_allclose(matrix, yaw_pose(1, 2, 0.5, z=3), atol=1e-12)
    pitched = parse_extrinsic("0,0,0,0,0.1,0")
    np.testing.assert_allclose(pitched[:3, :3] @ [1, 0, 0], [np.cos(0.1), 0, -np.sin(0.1)], atol=1e-12)
    text = tmp_path / "extrinsic.txt"
    np.savetxt(text, matrix[:3])
    np.testing.assert_allclose(parse_extrinsic(str(text)), matrix)
    npy = tmp_path / "extrinsic.npy"
    np.save(npy, matrix)
    np.testing.assert_array_equal(parse_extrinsic(str(npy)), matrix)
    for bad in ("1,2,3", "a,b,c,d,e,f", "1,2,3,4,5,nan"):
        with pytest.raises(InputError, match="extrinsic"):
            parse_extrinsic(bad)


def test_seeds_are_ranges_or_lists_of_validation_seeds_only():
    """"0-2,5" is [0, 1, 2, 5]; training seeds (>= 1,000,000), reversed ranges and junk are refused."""
    assert parse_seeds("0-4") == [0, 1, 2, 3, 4]
    assert parse_seeds("0-2,5") == [0, 1, 2, 5]
    for bad in ("1000000", "4-2", "x", "1,1", ""):
        with pytest.raises(InputError, match="seeds"):
            parse_seeds(bad)


def test_installed_lef_help_lists_every_subcommand():
    """The `lef` entry point on PATH starts and its --help names train, export, simulate, demo, detect,
    inspect and eval."""
    lef = shutil.which("lef")
    assert lef is not None
    result = subprocess.run([lef, "--help"], capture_output=True, text=True, timeout=60, check=True)
    for name in ("train", "export", "simulate", "demo", "detect", "inspect", "eval"):
        assert f"    {name} " in result.stdout


def test_lef_card_makes_the_card_from_its_sources_and_the_committed_card_is_current(tmp_path, capsys):
    """`lef card` prints and writes the card with every section; its headline figures are those of the
    evaluation files; the committed results/model_card.md is exactly what it makes from results/ now."""
    import json

    root = Path(__file__).resolve().parents[2]
    out = tmp_path / "card.md"
    assert main(["card", "--results", str(root / "results"), "-o", str(out)]) == 0
    text = out.read_text()
    assert capsys.readouterr().out.strip() == text.strip()
    for heading in ("## The files", "## Accuracy on held-out simulated sequences", "## Real frames",
                    "## Speed and memory", "## fp16 and int8", "## The accuracy guard", "## What we tried",
                    "**By class**", "**By size**"):
        assert heading in text, heading
    lef = json.loads((root / "results" / "eval_lef.json").read_text())["results"]["classes"]
    single = json.loads((root / "results" / "eval_single.json").read_text())["results"]["classes"]
    a, b = lef["cyclist"]["LEVEL_1"]["ap_3d"], single["cyclist"]["LEVEL_1"]["ap_3d"]
    assert f"| cyclist | {100 * a:.1f} | {100 * b:.1f} | {100 * (a - b):+.1f} |" in text
    assert (root / "results" / "model_card.md").read_text() == text, \
        "results/model_card.md is not what `lef card -o results/model_card.md` makes: regenerate it"
    assert len(text.splitlines()) <= 250


def test_lef_card_names_a_missing_source_and_the_command_that_writes_it(tmp_path, capsys):
    (tmp_path / "eval_lef.json").write_text("{}")
    assert main(["card", "--results", str(tmp_path)]) == 1
    err = capsys.readouterr().err
    assert "eval_single.json" in err and "lef eval --checkpoint model_src/lef_model/weights/lef_single.pt" \
        in err
