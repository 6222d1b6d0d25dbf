"""Pillar feature net (PointPillars / VoxelNet), paper section III-B: nu({X})."""

from __future__ import annotations

import torch
from lef_runtime.contract import Grid
from torch import Tensor, nn


class PillarFeatureNet(nn.Module):
    """Per point: z, intensity (and any further channel, such as the time lag), offsets to the pillar's
    point mean (x, y, z) and to the pillar centre (x, y); a linear layer, the max over the pillar's valid
    points, then norm and ReLU on the pillar (normalising P pillars, not P x S points, is what keeps the
    stage cheap on a CPU). Only the listed pillars are read, and of each only its valid points. Absolute x
    and y enter only through these offsets and the pillar's cell, so the network is translation-equivariant
    in BEV: it trains on crops of the grid.

    points (P, S, F) padded, pillars (n,) the rows to encode, each with at least one point, and their
    num_points (n,) and coords (n, 2) -> (n, out_dim)
    """

    def __init__(self, grid: Grid, out_dim: int) -> None:
        super().__init__()
        self.grid = grid
        in_dim = len(grid.point_features) - 2 + 5
        self.linear = nn.Linear(in_dim, out_dim)
        self.norm = nn.Sequential(nn.LayerNorm(out_dim), nn.ReLU())

    def forward(self, points: Tensor, pillars: Tensor, num_points: Tensor, coords: Tensor) -> Tensor:
        """The linear layer of the documented features, computed in an equal, cheaper form.

        With q the points relative to the pillar centre, every feature is linear in q and the pillar's
        mean of q, so linear(features) = q @ A + (b - mean(q) @ B): one small product per point and a
        constant per pillar, added after the max (max(a + c) = max(a) + c). Each padded slot reads its
        pillar's last valid point instead, by one gather of point rows: a repeated point leaves the max
        unchanged, so no padding value (NaN included) is ever read and nothing is masked point by point
        (onnxruntime's Where is slow). The products come out (C, S, n), so the max runs over the middle
        axis, the fastest layout in onnxruntime; the mean is the sum over all slots (one product with a
        row of ones) less the repeats.
        """
        g = self.grid
        cap, s, f = points.shape
        n = pillars.shape[0]
        last = num_points.clamp(min=1, max=s) - 1  # (n,) the slot every padded slot repeats
        slot = torch.minimum(torch.arange(s, device=points.device)[:, None], last[None, :])  # (S, n)
        centre = torch.stack([g.x_min + (coords[:, 1].to(points.dtype) + 0.5) * g.voxel_size,
                              g.y_min + (coords[:, 0].to(points.dtype) + 0.5) * g.voxel_size], dim=1)
        centre = torch.cat([centre, centre.new_zeros(n, f - 2)], dim=1)  # (n, F): the pillar centre's x, y
        rows = (pillars[None, :] * s + slot).reshape(-1)
        q = torch.index_select(points.reshape(cap * s, f), 0, rows).reshape(s, n, f) - centre  # (S, n, F)
        w, b = self.linear.weight, self.linear.bias  # (C, F + 3): z, i, extras, x-mx, y-my, z-mz, x-cx, y-cy
        a = torch.cat([(w[:, f - 2] + w[:, f + 1])[:, None], (w[:, f - 1] + w[:, f + 2])[:, None],
                       (w[:, 0] + w[:, f])[:, None], w[:, 1:2] / g.intensity_scale, w[:, 2:f - 2]], dim=1)
        x = (a @ q.reshape(s * n, f).T).reshape(w.shape[0], s, n).amax(dim=1)  # (C, n)
        count = (last + 1).to(points.dtype)[:, None]
        total = (q.new_ones(1, s) @ q.reshape(s, n * f)).reshape(n, f)  # (n, F) over all slots
        repeated = torch.index_select(q.reshape(s * n, f), 0, last * n + torch.arange(n, device=q.device))
        offset = (total[:, :3] - (s - count) * repeated[:, :3]) / count  # (n, 3) mean offset, valid points
        x = x - w[:, f - 2:f + 1] @ offset.T  # (C, n), less the mean offset's part
        return self.norm(x.T + b)
