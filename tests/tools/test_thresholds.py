"""`lef thresholds`: precision and recall of boxes near objects of their class, per threshold, and the
threshold of the best F1 written into the model."""

from __future__ import annotations

import json
from types import SimpleNamespace

import numpy as np
import onnx
import pytest
from lef_runtime.backend import OnnxBackend
from lef_tools.cli import main
from lef_tools.thresholds import CANDIDATES, class_curves


def _box(x: float, y: float) -> list[float]:
    return [x, y, 1.0, 4.0, 2.0, 1.5, 0.0]


def test_precision_and_recall_count_boxes_near_objects_of_their_class():
    """Two labelled vehicles (one without points: not counted); boxes at 0.9 on the first, 0.5 on nothing
    and 0.3 on the second vehicle's place 1 m off; one pedestrian box on the vehicle counts for no one."""
    truth = {"boxes": np.array([_box(0, 0), _box(20, 0), _box(40, 0)]), "labels": np.array([0, 0, 0]),
             "num_points": np.array([30, 0, 12])}
    found = {"boxes": np.array([_box(0.5, 0), _box(10, 10), _box(41, 0), _box(0, 0.2)]),
             "labels": np.array([0, 0, 0, 1]), "scores": np.array([0.9, 0.5, 0.3, 0.8])}
    curves = class_curves([SimpleNamespace(ground_truth=[truth], predictions=[found])],
                          ("vehicle", "pedestrian", "cyclist"))
    vehicle = curves["vehicle"]
    assert vehicle["objects"] == 2 and vehicle["boxes"] == 3
    at = {t: k for k, t in enumerate(CANDIDATES.tolist())}
    assert vehicle["precision"][at[0.2]] == pytest.approx(2 / 3, abs=1e-4)  # rounded to 4 digits
    assert vehicle["recall"][at[0.2]] == 1.0
    assert vehicle["precision"][at[0.4]] == pytest.approx(1 / 2) and vehicle["recall"][at[0.4]] == 0.5
    assert vehicle["precision"][at[0.6]] == 1.0 and vehicle["recall"][at[0.6]] == 0.5
    pedestrian = curves["pedestrian"]
    assert pedestrian["objects"] == 0 and pedestrian["precision"][at[0.5]] == 0.0  # a box, no pedestrian
    assert pedestrian["f1"][at[0.5]] == 0.0


def test_lef_thresholds_writes_what_it_chose_into_the_model(small_onnx, tmp_path, capsys):
    model = tmp_path / "m.onnx"
    model.write_bytes(small_onnx.read_bytes())
    out = tmp_path / "t.json"
    assert main(["thresholds", "--model", str(model), "--seeds", "3", "--frames", "2", "--write",
                 "-o", str(out)]) == 0
    report = json.loads(out.read_text())
    assert report["settings"]["world"] == "clutter"
    chosen = [report["thresholds"][n] for n in ("vehicle", "pedestrian", "cyclist")]
    assert all(float(CANDIDATES[0]) <= t <= float(CANDIDATES[-1]) for t in chosen)
    onnx.checker.check_model(onnx.load(str(model)), full_check=True)
    assert list(OnnxBackend(model).metadata.class_score_thresholds) == pytest.approx(chosen)
    assert "wrote the thresholds" in capsys.readouterr().out
