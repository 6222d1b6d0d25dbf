"""The parity measures: boxes matched across two runs, position and size apart from the heading."""

from __future__ import annotations

import numpy as np
from lef_runtime import contract as c
from lef_tools.parity import box_differences


def _outputs(boxes: list[list[float]], scores: list[float]) -> dict[str, np.ndarray]:
    n = len(boxes)
    return {c.BOXES: np.array(boxes, np.float32).reshape(n, 7), c.SCORES: np.array(scores, np.float32),
            c.LABELS: np.zeros(n, np.int32), c.BOX_VALID: np.ones(n, bool)}


def test_the_heading_is_measured_apart_and_wrapped():
    want = _outputs([[10, 5, 1, 4, 2, 1.5, 3.14], [20, 0, 1, 1, 1, 2, 0.0]], [0.9, 0.5])
    got = _outputs([[10, 5, 1.001, 4, 2, 1.5, -3.14], [20, 0, 1, 1, 1, 2, 0.01]], [0.9, 0.5])
    diff = box_differences(got, want)
    assert diff["boxes"] == np.float32(1.001) - np.float32(1.0)  # position and size only
    assert abs(diff["headings"] - 0.01) < 1e-5  # 3.14 and -3.14 are 0.0032 apart, not 6.28
    assert diff["scores"] == 0 and diff["unmatched_box_score"] == 0


def test_a_box_on_one_side_only_reports_its_score():
    want = _outputs([[10, 5, 1, 4, 2, 1.5, 0.0], [30, 0, 1, 4, 2, 1.5, 0.0]], [0.9, 0.06])
    got = _outputs([[10, 5, 1, 4, 2, 1.5, 0.0]], [0.9])
    assert box_differences(got, want)["unmatched_box_score"] == np.float32(0.06)
