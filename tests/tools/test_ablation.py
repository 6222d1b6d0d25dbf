"""`lef ablate`: a plan trains its variants, scores them on the same sequences and writes the tables."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from lef_model.data import fixed_history
from lef_runtime.errors import InputError
from lef_tools.ablation import (
    _claimed,
    _fmt,
    _latency,
    format_tables,
    load_plan,
    model_config,
    rewrite_tables,
    run_plan,
    train_config,
    write_latency,
)
from model_fixtures import SMALL_GRID, frame_inputs, random_points, small_config

GRID_KEYS = ("x_min", "x_max", "y_min", "y_max", "max_pillars", "max_points_per_pillar", "history_size",
             "max_boxes")
SMALL_MODEL = {"grid": {k: getattr(SMALL_GRID, k) for k in GRID_KEYS}, "d_model": 16, "heads": 2,
               "pfn_dim": 16, "set_size": 16, "coarse_capacity": [128, 64, 32], "time_dim": 8}
TINY_TRAIN = {"steps": 2, "accumulate": 1, "warmup": 1, "frames_per_sequence": 6, "samples_per_sequence": 3,
              "history_window": 3, "crop": 3.2, "crop_pillars": 128, "crop_history": 32,
              "crop_coarse": [64, 32, 16], "threads": 1, "checkpoint_every": 1}
COLUMNS = ["overall", "large", "medium", "small", "speed", "history", "tokens", "large@lenient",
           "history@lenient"]


def _plan(tmp_path, **changes):
    plan = {"model": SMALL_MODEL, "train": TINY_TRAIN,
            "eval": {"seeds": [0], "frames": 3, "frame_lengths": [2, 3], "stride": 1,
                     "lenient_iou": [0.5, 0.25, 0.25]},
            "runs": [{"name": "single", "fusion": "none"},
                     {"name": "stacking", "fusion": "early_to_early"},
                     {"name": "lef", "fusion": "late_to_early", "seeds": [0, 1]},
                     {"name": "lef_fixed", "fusion": "late_to_early", "train": {"frame_drop": False},
                      "model": {"calibration": False, "window_fusion": False}}],
            "tables": [{"title": "everything", "paper": "-", "columns": COLUMNS,
                        "runs": ["single", "stacking", "lef", "lef_fixed"]}]}
    plan.update(changes)
    path = tmp_path / "plan.json"
    path.write_text(json.dumps(plan))
    return path


def test_a_plan_trains_every_run_and_writes_markdown_and_json_tables(tmp_path):
    """Every run and training seed gets a checkpoint, scores at full length and per history length, and
    a row in the Markdown table; a second call resumes (no retraining) and gives the same tables."""
    out = tmp_path / "out"
    results = run_plan(_plan(tmp_path), out)
    assert set(results["runs"]) == {"single", "stacking", "lef", "lef_fixed"}
    assert set(results["runs"]["lef"]["seeds"]) == {"0", "1"}
    for name in ("single", "stacking", "lef", "lef_fixed"):
        for scores in results["runs"][name]["seeds"].values():
            assert set(scores["by_history"]) == {"2", "3"}
            assert set(scores["full"]["columns"]) == {"overall", "large", "medium", "small"}
            assert scores["full"]["lenient"]["iou_thresholds"] == {"vehicle": 0.5, "pedestrian": 0.25,
                                                                   "cyclist": 0.25}
            assert scores["full"]["iou_thresholds"]["vehicle"] == 0.7
            assert scores["steps_trained_this_call"] == TINY_TRAIN["steps"]
    assert (out / "runs" / "lef-seed1" / "last.pt").is_file()
    markdown = (out / "RESULTS.md").read_text()
    rows = [line for line in markdown.splitlines() if line.startswith("| ")]
    assert [r.split(" | ")[0][2:] for r in rows[1:5]] == ["single", "stacking", "lef", "lef_fixed"]
    assert "L2 3D at 3 frames" in rows[0] and "history tokens / step" in rows[0]
    assert "| large L1 3D at 2 frames | large L1 3D at 3 frames |" in rows[0]
    lenient_header = next(r for r in rows if "lenient" in r)  # the lenient columns: a table of their own
    assert "large L1 3D lenient" in lenient_header and "L2 3D lenient at 2 frames" in lenient_header
    assert "IoU thresholds (vehicle, pedestrian, cyclist) (0.5, 0.25, 0.25)" in markdown
    assert json.loads((out / "results.json").read_text())["runs"].keys() == results["runs"].keys()
    retitled = _plan(tmp_path, tables=[{"title": "renamed", "paper": "Table X: a claim",
                                        "columns": ["overall"], "runs": ["lef", "single"]}])
    rewrite_tables(retitled, out)  # edited tables only: no training, no scoring
    rewritten = (out / "RESULTS.md").read_text()
    assert "## renamed" in rewritten and "Table X: a claim" in rewritten and "## everything" not in rewritten
    with pytest.raises(InputError, match="'train'"):
        rewrite_tables(_plan(tmp_path, train={**TINY_TRAIN, "steps": 3}), out)
    trained = []
    again = run_plan(_plan(tmp_path), out, on_step=lambda step, last, losses: trained.append(step))
    assert trained == [] and again["runs"] == results["runs"]  # the stored scores, nothing trained again
    assert (out / "RESULTS.md").read_text().splitlines()[:5] == markdown.splitlines()[:5]


def test_a_second_call_keeps_the_scored_runs_without_their_folders_and_resumes_the_one_under_way(tmp_path):
    """The plan's state is results.json and the folder of the run under way: a scored run's folder may be
    deleted, an unscored run's checkpoint resumes at its step, and the learning curve's part-way scores
    (eval "curve_steps") are made once, at their step, and kept."""
    import shutil

    runs = [{"name": "single", "fusion": "none"}, {"name": "lef", "fusion": "late_to_early"}]
    train = {**TINY_TRAIN, "steps": 3}
    evaluation = {"seeds": [0], "frames": 3, "curve_steps": [1]}
    tables = [{"title": "t", "paper": "-", "columns": ["overall"], "runs": ["single", "lef"]}]
    plan = _plan(tmp_path, runs=runs, train=train, eval=evaluation, tables=tables)
    out = tmp_path / "out"
    first = run_plan(plan, out)
    for r in first["runs"].values():
        assert set(r["seeds"]["0"]["curve"]) == {"1"} and r["seeds"]["0"]["steps_trained_this_call"] == 3
    stored = json.loads((out / "results.json").read_text())
    del stored["runs"]["lef"]  # as if the call had stopped during lef: single scored, lef's folder at step 2
    (out / "results.json").write_text(json.dumps(stored))
    shutil.rmtree(out / "runs" / "single-seed0")
    lef_folder = out / "runs" / "lef-seed0"
    checkpoint = torch.load(lef_folder / "last.pt", weights_only=True)
    checkpoint["step"] = 2
    torch.save(checkpoint, lef_folder / "last.pt")
    trained = []
    again = run_plan(plan, out, on_step=lambda step, last, losses: trained.append(step))
    assert trained == [3]  # lef's last step only; single neither trained nor scored again
    assert again["runs"]["single"] == first["runs"]["single"]
    assert again["runs"]["lef"]["seeds"]["0"]["curve"] == first["runs"]["lef"]["seeds"]["0"]["curve"]
    rows = [line for line in (out / "RESULTS.md").read_text().split("## Learning curve")[1].splitlines()
            if line.startswith("| ")]
    assert "overall L1 3D at step 1 | overall L1 3D at step 3 |" in rows[0]
    curve = again["runs"]["lef"]["seeds"]["0"]["curve"]["1"]["columns"]["overall"]["LEVEL_1"]["3d"]
    assert rows[2].startswith(f"| lef | {_fmt([curve])} | ")


def test_calls_side_by_side_share_the_runs_and_keep_each_others_scores(tmp_path):
    """Two calls on one folder: a run another call holds (its folder's lock) is passed over, and a score
    the other call stores while this one trains is kept when this one stores its own."""
    import shutil

    runs = [{"name": "single", "fusion": "none"}, {"name": "lef", "fusion": "late_to_early"}]
    tables = [{"title": "t", "paper": "-", "columns": ["overall"], "runs": ["single", "lef"]}]
    plan = _plan(tmp_path, runs=runs, eval={"seeds": [0], "frames": 3}, tables=tables)
    out = tmp_path / "out"
    inner: list[dict] = []

    def during_single(step, last, losses):  # the other call, run while this one trains single
        if not inner:
            inner.append(run_plan(plan, out))

    with _claimed(out / "runs" / "single-seed0") as mine:  # as if another call were training single
        assert mine
        first = run_plan(plan, out)
    assert first["runs"]["single"]["seeds"] == {} and set(first["runs"]["lef"]["seeds"]) == {"0"}
    (out / "results.json").unlink()  # again from nothing, the other call starting while single trains
    shutil.rmtree(out / "runs")
    first = run_plan(plan, out, on_step=during_single)
    assert inner[0]["runs"]["single"]["seeds"] == {}  # held by the first call: passed over
    assert inner[0]["runs"]["lef"]["seeds"]["0"]["steps_trained_this_call"] == TINY_TRAIN["steps"]
    assert first["runs"]["single"]["seeds"]["0"]["steps_trained_this_call"] == TINY_TRAIN["steps"]
    stored = json.loads((out / "results.json").read_text())["runs"]
    assert stored == first["runs"] and stored["lef"] == inner[0]["runs"]["lef"]  # lef kept, not trained twice
    assert "| single |" in (out / "RESULTS.md").read_text() and "| lef |" in (out / "RESULTS.md").read_text()


def test_latency_times_every_run_in_one_pass_and_fills_the_tables_column(tmp_path):
    """lef ablate --latency: every run's step timed on the same frames, in units of the first run's; the
    tables' latency column shows them, "-" without them, and a plan whose runs changed does not take
    them (nor is a latency column scored at lenient thresholds)."""
    tables = [{"title": "fusion", "paper": "-", "columns": ["overall", "latency"],
               "runs": ["single", "stacking", "lef"]}]
    plan = _plan(tmp_path, tables=tables)
    out = tmp_path / "out"
    latency = write_latency(plan, out, frames=2)
    runs = latency["runs"]
    assert set(runs) == {"single", "stacking", "lef", "lef_fixed"} and latency["frames"] == 2
    assert runs["single"]["ratio"] == 1.0
    assert all(0 < r["p50_ms"] <= r["p90_ms"] for r in runs.values())
    assert json.loads((out / "latency.json").read_text())["latency"] == latency
    results = {"plan": load_plan(plan), "runs": {}}
    row = next(line for line in format_tables(results, latency).splitlines() if line.startswith("| stacking"))
    timed = runs["stacking"]
    assert row == f"| stacking | - | - | - | - | {timed['p50_ms']:.0f} ({timed['ratio']:.2f}) |"
    assert "| stacking | - | - | - | - | - |" in format_tables(results)
    assert not (out / "RESULTS.md").exists()  # no results.json yet: nothing to tabulate
    (out / "results.json").write_text(json.dumps(results))
    rewrite_tables(plan, out)
    assert "latency ms (×)" in (out / "RESULTS.md").read_text()
    assert f"({runs['lef']['ratio']:.2f}) |" in (out / "RESULTS.md").read_text()
    original = results["plan"]
    changed = load_plan(_plan(tmp_path, tables=tables, runs=[{"name": "single", "fusion": "none"},
                                                            {"name": "stacking", "fusion": "none"},
                                                            {"name": "lef", "fusion": "late_to_early"}]))
    assert _latency(changed, out) is None and _latency(original, out) == latency
    with pytest.raises(InputError, match="latency@lenient"):
        load_plan(_plan(tmp_path, tables=[{"title": "t", "runs": ["lef"], "columns": ["latency@lenient"]}]))


def test_plans_with_unknown_runs_columns_or_training_seeds_are_refused(tmp_path):
    bad_run = [{"title": "t", "runs": ["nope"], "columns": ["overall"]}]
    with pytest.raises(InputError, match="nope"):
        load_plan(_plan(tmp_path, tables=bad_run))
    bad_column = [{"title": "t", "runs": ["lef"], "columns": ["colour"]}]
    with pytest.raises(InputError, match="colour"):
        load_plan(_plan(tmp_path, tables=bad_column))
    no_thresholds = {"seeds": [0], "frames": 3}  # a lenient column needs the plan's "lenient_iou"
    with pytest.raises(InputError, match="overall@lenient"):
        load_plan(_plan(tmp_path, eval=no_thresholds,
                        tables=[{"title": "t", "runs": ["lef"], "columns": ["overall@lenient"]}]))
    with pytest.raises(InputError, match="validation seeds"):
        load_plan(_plan(tmp_path, eval={"seeds": [1_000_000], "frames": 3, "lenient_iou": [0.5] * 3}))
    with pytest.raises(InputError, match="frame_lengths"):  # the old name counted earlier frames only
        load_plan(_plan(tmp_path, eval={"seeds": [0], "frames": 3, "histories": [1, 2],
                                        "lenient_iou": [0.5] * 3}))


def test_fixed_history_takes_the_adjacent_frames():
    assert fixed_history(10, 3) == [7, 8, 9, 10] and fixed_history(1, 3) == [0, 1]


def test_without_calibration_the_history_ignores_the_ego_motion():
    """calibration=False: the history stays at its own cells whatever prev_from_cur says."""
    from lef_model import LEF

    outs = {}
    for calibration in (True, False):
        torch.manual_seed(0)
        model = LEF(small_config(calibration=calibration)).eval()
        torch.nn.init.constant_(model.heads.seg[-1].bias, 5.0)  # every token joins the history
        pts = random_points(np.random.default_rng(0), 2000)
        with torch.no_grad():
            first = model(frame_inputs(model.cfg, pts))
        state = {"history_features": first["next_history_features"].numpy(),
                 "history_coords": first["next_history_coords"].numpy(),
                 "history_valid": first["next_history_valid"].numpy()}
        moved = np.eye(4, dtype=np.float32)
        moved[0, 3] = 2.0
        with torch.no_grad():
            a = model(frame_inputs(model.cfg, pts, state, np.eye(4), 0.1))["boxes"]
            b = model(frame_inputs(model.cfg, pts, state, moved, 0.1))["boxes"]
        outs[calibration] = (a - b).abs().max().item()
    assert outs[True] > 1e-4 and outs[False] == 0.0


def test_the_real_time_plan_starts_every_variant_from_the_shipped_single_frame_weights():
    """experiments/ablations_rt.json: the shipped architecture for every run, the same start and budget,
    the LEF variants' fusion on the history's sets as shipped, and each variant builds from those weights."""
    from pathlib import Path

    from lef_model.model import LEF
    from lef_model.train import initialise_from

    root = Path(__file__).resolve().parents[2]
    plan = load_plan(root / "experiments" / "ablations_rt.json")
    for run in plan["runs"]:
        cfg = train_config(plan, run, 0)
        assert cfg.model.stage_blocks == (0, 1, 1, 1) and cfg.model.diffusion_sparse
        assert cfg.init == "model_src/lef_model/weights/lef_single.pt" and cfg.steps == plan["train"]["steps"]
        assert cfg.model.fusion_history_sets == (cfg.model.fusion == "late_to_early")
        fresh = initialise_from(LEF(cfg.model), root / cfg.init)
        assert all(name.startswith("fusion.") for name in fresh), run["name"]
    assert {len(r.get("seeds", [0])) for r in plan["runs"] if r["name"] in plan["tables"][0]["runs"]} == {2}
    assert plan["eval"]["shipped_capacities"] is True  # scored as the models ship, not as they trained
    stacking = train_config(plan, next(r for r in plan["runs"] if r["fusion"] == "early_to_early"), 0)
    single = train_config(plan, plan["runs"][0], 0)  # stacking keeps 16 points a pillar for each sweep
    assert stacking.model.grid.max_points_per_pillar == 3 * single.model.grid.max_points_per_pillar
    assert stacking.crop_pillars > single.crop_pillars and plan["eval"]["frame_lengths"][0] == 3
    configs = {run["name"]: model_config(plan, run) for run in plan["runs"]}  # each variant what it claims
    assert configs["lef_cross"].attention == "cross" and configs["lef_mix"].attention == "mix"
    assert not configs["lef_no_calibration"].calibration and configs["lef"].calibration
    assert not configs["lef_no_window_attention"].window_fusion and configs["lef"].window_fusion
    all_tokens = configs["lef_all_tokens"]
    assert all_tokens.foreground_threshold < 0 < configs["lef"].foreground_threshold
    assert all_tokens.grid.history_size > configs["lef"].grid.history_size
    runs = {run["name"]: run for run in plan["runs"]}
    assert not train_config(plan, runs["lef_no_framedrop"], 0).frame_drop
    assert train_config(plan, runs["lef"], 0).frame_drop
