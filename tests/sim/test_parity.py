"""The parity measures: boxes matched across two runs, position and size apart from the heading."""

from __future__ import annotations

import numpy as np
from lef_runtime import contract as c
from lef_sim.parity import box_differences, history_differences


def _outputs(boxes: list[list[float]], scores: list[float], full: bool = False) -> dict[str, np.ndarray]:
    """Graph outputs holding these boxes; unless full, one more slot is left empty (top-M not reached)."""
    n, m = len(boxes), len(boxes) + (not full)
    out = {c.BOXES: np.zeros((m, 7), np.float32), c.SCORES: np.zeros(m, np.float32),
           c.LABELS: np.zeros(m, np.int32), c.BOX_VALID: np.arange(m) < n}
    out[c.BOXES][:n], out[c.SCORES][:n] = np.array(boxes, np.float32).reshape(n, 7), scores
    return out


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


def test_a_local_maximum_tie_and_a_full_top_m_cut_are_not_counted():
    """Two neighbours with equal scores may both be peaks on one side and one on the other; when all M
    slots are full, the extra peak pushes the lowest box out of that side."""
    want = _outputs([[10, 5, 1, 4, 2, 1.5, 0.0], [30, 0, 1, 4, 2, 1.5, 0.0]], [0.3, 0.07])
    got = _outputs([[10, 5, 1, 4, 2, 1.5, 0.0], [10.33, 5, 1, 4, 2, 1.5, 0.0]], [0.3, 0.3], full=True)
    assert box_differences(got, want)["unmatched_box_score"] == 0
    assert box_differences(got, _outputs(want[c.BOXES][:2], want[c.SCORES][:2], full=True)
                           )["unmatched_box_score"] == 0
    got[c.SCORES][1] = 0.2  # no longer a tie: a box of 0.2 on one side only
    assert box_differences(got, want)["unmatched_box_score"] == np.float32(0.2)
    got[c.SCORES][1], got[c.BOXES][1, 0] = 0.3, 12.0  # a tie, but 2 m apart: not neighbours
    assert box_differences(got, want)["unmatched_box_score"] == np.float32(0.3)


def _history(cells: list[tuple[int, int]], features: list[float], pad: int = 2) -> dict[str, np.ndarray]:
    """A next-history state of these cells (one feature value each, width 3), then `pad` invalid rows
    holding junk that must not count."""
    n = len(cells)
    return {c.NEXT_HISTORY_COORDS: np.array([*cells, *[(7, 7)] * pad], np.int32).reshape(n + pad, 2),
            c.NEXT_HISTORY_FEATURES: np.repeat(np.array([*features, *[99.0] * pad], np.float32)[:, None], 3,
                                               axis=1),
            c.NEXT_HISTORY_VALID: np.arange(n + pad) < n}


def test_history_tokens_are_matched_by_cell_not_by_row():
    """The same cells in another order differ by nothing; a changed feature counts on its own cell; a cell
    kept by one side only is counted, not compared; padding rows never count."""
    want = _history([(1, 2), (3, 4), (5, 6)], [0.1, 0.2, 0.3])
    assert history_differences(_history([(5, 6), (1, 2), (3, 4)], [0.3, 0.1, 0.2]), want) == {
        "history_features": 0.0, "history_cells_differing": 0.0}
    got = _history([(3, 4), (1, 2), (8, 9)], [0.2, 0.6, 0.4], pad=0)
    diff = history_differences(got, want)
    assert abs(diff["history_features"] - 0.5) < 1e-6  # cell (1, 2): 0.6 against 0.1
    assert diff["history_cells_differing"] == 2.0  # (5, 6) only in want, (8, 9) only in got
