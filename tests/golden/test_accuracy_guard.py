"""The shipped models still detect: the bundled graph and the single-frame model, on a fixed short stretch of
the held-out validation sequences at one thread, reach the LEVEL_1 3D AP recorded for this release, less
MARGIN.

The golden fixtures are regenerated from whatever weights are current, so they prove parity, not accuracy;
this test is what fails when a retrain ships worse weights. The record (results/guard/*.json) is written by
the commands in results/guard/README.md, with the weights it describes; the model card quotes it. One
onnxruntime thread gives the same boxes run after run, so MARGIN covers only another machine's or library
version's last bits at a score threshold."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from lef_sim.evaluation import evaluate_model

ROOT = Path(__file__).resolve().parents[2]
RECORD = ROOT / "results" / "guard"
WEIGHTS = ROOT / "model_src" / "lef_model" / "weights"
MARGIN = 0.01  # AP
CLASSES = ("vehicle", "pedestrian", "cyclist")


def level1(report: dict) -> dict[str, float]:
    return {name: report["results"]["classes"][name]["LEVEL_1"]["ap_3d"] for name in CLASSES}


def check(model, record: dict) -> None:
    settings = record["settings"]
    got = level1(evaluate_model(model, settings["seeds"], settings["frames"], settings["threads"],
                                score_threshold=min(settings["score_thresholds"].values())))
    want = level1(record)
    low = {name: (round(got[name], 4), round(want[name], 4)) for name in CLASSES
           if got[name] < want[name] - MARGIN}
    assert not low, f"LEVEL_1 3D AP (now, recorded) below the record less {MARGIN}: {low}"


def test_the_bundled_graph_reaches_its_recorded_ap():
    check(None, json.loads((RECORD / "lef.json").read_text()))


def test_the_single_frame_model_reaches_its_recorded_ap():
    pytest.importorskip("torch")
    from lef_model.backend import checkpoint_backend

    record = json.loads((RECORD / "single.json").read_text())
    check(checkpoint_backend(str(WEIGHTS / "lef_single.pt"), record["settings"]["threads"]), record)


def test_the_record_is_of_the_shipped_files_and_the_stated_sequence():
    """The records name the bundled graph and the single-frame weights, at one thread, on the same frames."""
    lef, single = (json.loads((RECORD / f"{name}.json").read_text())["settings"]
                   for name in ("lef", "single"))
    assert lef["model"].endswith("lef_runtime/models/lef.onnx") and single["model"] == "TorchBackend"
    assert lef["threads"] == single["threads"] == 1
    assert (lef["seeds"], lef["frames"]) == (single["seeds"], single["frames"])
