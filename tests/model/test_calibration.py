"""Inverse calibration and alignment: history follows the static world under ego motion."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from lef_model.calibration import inverse_calibrate
from lef_runtime.geometry import relative_pose, yaw_pose
from model_fixtures import SMALL_GRID

G = SMALL_GRID


def _cell_centre(rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
    return np.stack([G.x_min + (cols + 0.5) * G.voxel_size, G.y_min + (rows + 0.5) * G.voxel_size], 1)


def _cell_of(xy: np.ndarray) -> np.ndarray:
    return np.stack([np.floor((xy[:, 1] - G.y_min) / G.voxel_size),
                     np.floor((xy[:, 0] - G.x_min) / G.voxel_size)], 1).astype(np.int64)


@pytest.mark.parametrize("motion", [(1.3, -0.7, 0.0), (0.0, 0.0, np.pi / 2), (2.1, 0.9, 0.37),
                                    (-1.6, 2.2, -2.6), (0.11, 0.05, np.pi)])
def test_history_at_a_static_world_point_lands_on_that_points_current_cell(motion):
    """A history token seen at world point w is found at the current cell of w after ego motion."""
    rng = np.random.default_rng(0)
    g_prev = yaw_pose(10.0, -4.0, 0.8)
    g_cur = g_prev @ yaw_pose(*motion)
    prev_from_cur = relative_pose(g_prev, g_cur)
    cur_cells = rng.choice(G.rows * G.cols, 60, replace=False)
    q = _cell_centre(cur_cells // G.cols, cur_cells % G.cols)  # current cell centres = world points
    m = torch.from_numpy(prev_from_cur.astype(np.float32))  # in float32, as the model computes it
    p_prev = (torch.from_numpy(q.astype(np.float32)) @ m[:2, :2].T + m[:2, 3]).numpy()
    prev_cells = _cell_of(p_prev)
    inside = (prev_cells >= 0).all(1) & (prev_cells[:, 0] < G.rows) & (prev_cells[:, 1] < G.cols)
    _, first = np.unique(prev_cells[:, 0] * 1000 + prev_cells[:, 1], return_index=True)
    keep = np.zeros(len(q), bool)
    keep[first] = True
    keep &= inside
    hist = prev_cells[keep][:30]  # at most K/2, so the union's history-only capacity K never trims
    expected_cur = cur_cells[keep][:30]
    k = G.history_size
    coords = np.zeros((k, 2), np.int64)
    valid = np.zeros(k, bool)
    coords[: len(hist)], valid[: len(hist)] = hist, True
    p = G.max_pillars
    tok_coords, tok_valid, hist_index = inverse_calibrate(
        G, torch.zeros(p, 2, dtype=torch.int64), torch.zeros(p, dtype=torch.bool), torch.from_numpy(coords),
        torch.from_numpy(valid), torch.from_numpy(prev_from_cur.astype(np.float32)))
    tok_cells = (tok_coords[:, 0] * G.cols + tok_coords[:, 1]).numpy()
    found = {int(cell): int(h) for cell, h, v in zip(tok_cells, hist_index.numpy(), tok_valid.numpy(),
                                                      strict=True) if v}
    assert len(hist) > 20
    for j, cell in enumerate(expected_cur):
        assert found.get(int(cell)) == j, f"history token {j} not at current cell {cell}"


def test_history_that_moves_out_of_view_is_dropped():
    """After a large ego translation no token samples history that is now outside the grid."""
    k, p = G.history_size, G.max_pillars
    coords = torch.zeros(k, 2, dtype=torch.int64)
    coords[:10, 0] = torch.arange(10) + 15
    coords[:10, 1] = 2  # near x_min: behind the ego
    valid = torch.zeros(k, dtype=torch.bool)
    valid[:10] = True
    forward = torch.from_numpy(yaw_pose(8.0, 0.0, 0.0).astype(np.float32))  # drive 8 m forward
    _, tok_valid, hist_index = inverse_calibrate(G, torch.zeros(p, 2, dtype=torch.int64),
                                                 torch.zeros(p, dtype=torch.bool), coords, valid, forward)
    assert not ((hist_index < k) & tok_valid).any()
    still = torch.from_numpy(np.eye(4, dtype=np.float32))
    _, tok_valid, hist_index = inverse_calibrate(G, torch.zeros(p, 2, dtype=torch.int64),
                                                 torch.zeros(p, dtype=torch.bool), coords, valid, still)
    assert int(((hist_index < k) & tok_valid).sum()) == 10


def test_current_pillars_keep_their_slots_and_history_only_cells_are_added():
    """Tokens are the P pillars first; a history cell under a pillar joins it, others become new tokens."""
    k, p = G.history_size, G.max_pillars
    pillar_coords = torch.zeros(p, 2, dtype=torch.int64)
    pillar_coords[:3] = torch.tensor([[5, 5], [6, 6], [7, 7]])
    pillar_valid = torch.zeros(p, dtype=torch.bool)
    pillar_valid[:3] = True
    hist_coords = torch.zeros(k, 2, dtype=torch.int64)
    hist_coords[:2] = torch.tensor([[6, 6], [20, 21]])
    hist_valid = torch.zeros(k, dtype=torch.bool)
    hist_valid[:2] = True
    coords, valid, hist_index = inverse_calibrate(G, pillar_coords, pillar_valid, hist_coords, hist_valid,
                                                  torch.eye(4))
    assert valid[:3].all() and not valid[3:p].any()
    assert hist_index[:3].tolist() == [k, 0, k]
    extra = valid[p:]
    assert int(extra.sum()) == 1
    assert coords[p:][extra].tolist() == [[20, 21]] and hist_index[p:][extra].tolist() == [1]
