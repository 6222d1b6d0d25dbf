"""The turn test's measure: heading error with a box's half turn counted as the same box, and matching."""

from __future__ import annotations

import numpy as np
import pytest
from lef_runtime.geometry import transform_boxes
from lef_tools.turn_test import axis_error_deg, format_turns, match_headings, turn_test, yaw_transform


def test_axis_error_counts_a_half_turn_as_the_same_box_and_wraps():
    a = np.radians([0.0, 20.0, 179.0, -170.0, 90.0])
    b = np.radians([180.0, 0.0, 0.0, 10.0, 0.0])
    assert np.allclose(axis_error_deg(a, b), [0.0, 20.0, 1.0, 0.0, 90.0], atol=1e-9)


def test_boxes_left_on_the_axis_score_the_turn_as_their_error_and_turned_ones_score_zero():
    """Ground truth turned by 20 degrees: boxes that turned with it have no error; boxes kept on the
    grid's axis are off by 20; the best-scoring box within reach is the one that counts; one too far
    matches nothing."""
    gt = np.array([[10.0, 0.0, 0.0, 4.5, 1.9, 1.6, 0.0], [0.0, 20.0, 0.0, 4.5, 1.9, 1.6, np.pi]])
    turned = transform_boxes(yaw_transform(20.0), gt)
    on_axis = turned.copy()
    on_axis[:, 6] = 0.0
    errors, _ = match_headings(turned, turned, np.ones(2))
    assert np.allclose(errors, 0.0, atol=1e-6)
    scores = np.array([0.9, 0.9, 0.1, 0.1])
    errors, headings = match_headings(turned, np.concatenate([on_axis, turned]), scores)
    assert np.allclose(errors, 20.0, atol=1e-4) and np.allclose(headings, 0.0)
    far = turned.copy()
    far[:, 0] += 5.0
    assert np.isnan(match_headings(turned, far, np.ones(2))[0]).all()


def test_turn_test_runs_the_detector_loop_and_reports_every_turn():
    """On the small model (untrained), every turn gets a row of counts that add up, printed as a table."""
    torch = pytest.importorskip("torch")
    from lef_model import LEF
    from model_fixtures import small_config

    torch.manual_seed(0)
    rows = turn_test(LEF(small_config()).eval(), [0], 2, [0.0, 30.0])
    assert [r["turn_deg"] for r in rows] == [0.0, 30.0]
    for r in rows:
        assert r["vehicles"] >= r["matched"] >= 0
        assert (r["heading_error_deg"] is None) == (r["matched"] == 0)
    assert "turn test" in format_turns(rows)
