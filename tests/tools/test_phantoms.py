"""Phantoms on labelled frames: each box binned by the nearest labelled object's class, and the totals."""

from __future__ import annotations

import numpy as np
from lef_tools.phantoms import NEAR_M, format_phantoms, frame_phantoms, near_bins, total_phantoms

NAMES = ("vehicle", "pedestrian", "cyclist")


def _boxes(*centres: tuple[float, float]) -> np.ndarray:
    return np.array([[x, y, 0.8, 1.0, 1.0, 1.7, 0.0] for x, y in centres])


def test_a_box_is_near_its_class_near_another_or_a_phantom():
    truth, truth_labels = _boxes((0.0, 0.0), (10.0, 0.0)), np.array([0, 2])
    boxes = _boxes((1.0, 0.5), (10.5, 0.0), (30.0, 5.0), (0.0, NEAR_M + 0.01))
    labels = np.array([0, 1, 1, 0])
    assert near_bins(boxes, labels, truth, truth_labels).tolist() == [0, 1, 2, 2]
    assert near_bins(boxes, labels, truth[:0], truth_labels[:0]).tolist() == [2, 2, 2, 2]
    counts = frame_phantoms(boxes, labels, truth, truth_labels, NAMES)
    assert counts["vehicle"] == {"boxes": 2, "near_own": 1, "near_other": 0, "phantoms": 1}
    assert counts["pedestrian"] == {"boxes": 2, "near_own": 0, "near_other": 1, "phantoms": 1}
    assert counts["cyclist"]["boxes"] == 0


def test_totals_sum_the_frames_and_give_shares_and_phantoms_per_frame():
    truth, truth_labels = _boxes((0.0, 0.0)), np.array([0])
    a = frame_phantoms(_boxes((0.5, 0.0), (20.0, 0.0)), np.array([0, 0]), truth, truth_labels, NAMES)
    b = frame_phantoms(_boxes((40.0, 0.0)), np.array([1]), truth, truth_labels, NAMES)
    total = total_phantoms([a, b])
    assert total["vehicle"]["boxes"] == 2 and total["vehicle"]["share_near_own"] == 0.5
    assert total["vehicle"]["phantoms_per_frame"] == 0.5 and total["pedestrian"]["phantoms"] == 1
    assert total["cyclist"]["share_near_own"] is None
    lines = format_phantoms([a, b], ["f/a", "f/b"], total)
    assert lines[-1] == "share near their class: vehicle 50 %, pedestrian 0 %, cyclist -"
    assert any(line.startswith("f/b") for line in lines)
