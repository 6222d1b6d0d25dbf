"""Time encoding (paper eq. 1) and inverse calibration and alignment of the history (paper III-C)."""

from __future__ import annotations

import torch
from lef_runtime.contract import Grid
from torch import Tensor, nn

from .sparse import cell_ids, index_map, mask_rows, pick, sinusoid, take, take_rows, with_sentinel


class TimeEncoding(nn.Module):
    """tau(dt): sinusoidal features of the time since the history frame, dt (1,) seconds -> (dim,)."""

    def __init__(self, dim: int) -> None:
        super().__init__()
        self.dim = dim

    def forward(self, dt: Tensor) -> Tensor:
        return sinusoid(dt.reshape(()) * 10.0, self.dim, max_period=100.0)  # dt in 0.1 s frames


def inverse_calibrate(grid: Grid, pillar_coords: Tensor, pillar_valid: Tensor, history_coords: Tensor,
                      history_valid: Tensor, prev_from_cur: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """Union token set of the current pillars and the history seen from the current frame.

    Every current cell centre p is mapped into the previous frame by `prev_from_cur` and takes the
    history token of the cell it lands in (nearest cell; nothing outside the grid): no forward
    splatting, so two history tokens never compete for one cell. Returns, for T = P + h + 1 tokens
    (the P current pillars first, then the h <= K cells that only the history covers, the first K by
    cell index, then one invalid sentinel; h is data-dependent in the graph):
      coords (T, 2), valid (T,), history index (T,) in [0, K] (K = no history at this token).
    """
    h, w = grid.rows, grid.cols
    n = h * w
    p, k = pillar_coords.shape[0], history_coords.shape[0]
    dev = pillar_coords.device
    hist_map = index_map(cell_ids(history_coords, history_valid, w, n), n)  # (n + 2,) -> [0, K]
    cur_map = index_map(cell_ids(pillar_coords, pillar_valid, w, n), n)  # (n + 2,) -> [0, P]

    cell = torch.arange(n, device=dev)
    xy = torch.stack([grid.x_min + ((cell % w).to(torch.float32) + 0.5) * grid.voxel_size,
                      grid.y_min + ((cell // w).to(torch.float32) + 0.5) * grid.voxel_size], dim=1)  # (n, 2)
    prev_xy = xy @ prev_from_cur[:2, :2].T + prev_from_cur[:2, 3]  # (n, 2), z = 0 plane
    prev_col = torch.floor((prev_xy[:, 0] - grid.x_min) / grid.voxel_size).to(torch.int64)
    prev_row = torch.floor((prev_xy[:, 1] - grid.y_min) / grid.voxel_size).to(torch.int64)
    inside = (prev_row >= 0) & (prev_row < h) & (prev_col >= 0) & (prev_col < w)
    prev_cell = pick(inside, prev_row * w + prev_col, n + 1)
    hist_at_cell = torch.cat([take(hist_map, prev_cell), torch.full((2,), k, dtype=torch.int64, device=dev)])

    pillar_hist = take(hist_at_cell, cell_ids(pillar_coords, pillar_valid, w, n))  # (P,)
    history_only = (hist_at_cell[:n] < k) & (cur_map[:n] == p)  # (n,)
    extra, extra_valid = with_sentinel(torch.nonzero(history_only)[:k, 0])
    extra_hist = pick(extra_valid, take(hist_at_cell, extra), k)
    coords = torch.cat([pillar_coords, torch.stack([extra // w, extra % w], dim=1)])
    valid = torch.cat([pillar_valid, extra_valid])
    return coords, valid, torch.cat([pillar_hist, extra_hist])


class HistoryFusion(nn.Module):
    """Joins each token's current features with its calibrated history features and tau(dt), 2d -> d.

    cur (T, d), history (K, d), history index (T,) in [0, K], dt (1,) -> fused (T, d), has_history (T,)

    The join is residual, cur + MLP(cat[cur, history, tau]), with the MLP's last layer zero at the start:
    an untrained fusion stage passes the current features through, so LEF can start from the
    single-frame model's weights (`lef train --init`) and learns what the history adds.
    """

    def __init__(self, dim: int, time_dim: int) -> None:
        super().__init__()
        self.time = TimeEncoding(time_dim)
        self.reduce = nn.Sequential(nn.Linear(2 * dim + time_dim, dim), nn.LayerNorm(dim), nn.ReLU(),
                                    nn.Linear(dim, dim))
        nn.init.zeros_(self.reduce[-1].weight)
        nn.init.zeros_(self.reduce[-1].bias)

    def history_tokens(self, history: Tensor, hist_index: Tensor, dt: Tensor) -> tuple[Tensor, Tensor]:
        """Calibrated history features joined with tau(dt) at each token: (T, d + t), has_history (T,)."""
        k = history.shape[0]
        has = hist_index < k
        tau = self.time(dt).expand(hist_index.shape[0], -1)
        h = torch.cat([take_rows(history, hist_index), tau], dim=1)
        return mask_rows(h, has), has

    def forward(self, cur: Tensor, history: Tensor, hist_index: Tensor, dt: Tensor) -> tuple[Tensor, Tensor]:
        """cur + reduce(cat[cur, history at the token, tau]) with its first linear layer split by input: the
        history's and tau's part is computed on the K history rows and then gathered, so the T tokens
        need neither the concatenation nor the wider product (the same function, fewer operations)."""
        d = cur.shape[1]
        first = self.reduce[0]
        w_cur, w_hist, w_tau = first.weight[:, :d], first.weight[:, d:2 * d], first.weight[:, 2 * d:]
        hist_part = history @ w_hist.T + self.time(dt)[None] @ w_tau.T  # (K, d)
        pre = nn.functional.linear(cur, w_cur, first.bias) + take_rows(hist_part, hist_index)  # none: + 0
        return cur + self.reduce[1:](pre), hist_index < history.shape[0]
