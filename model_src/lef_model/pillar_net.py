"""Pillar feature net (PointPillars / VoxelNet), paper section III-B: nu({X})."""

from __future__ import annotations

import torch
from lef_runtime.contract import Grid
from torch import Tensor, nn


class PillarFeatureNet(nn.Module):
    """Per point: z, intensity (and any further channel, such as the time lag), offsets to the pillar's
    point mean (x, y, z) and to the pillar centre (x, y); a linear layer, the max over the pillar's valid
    points, then norm and ReLU on the pillar (normalising P pillars, not P x S points, is what keeps the
    stage cheap on a CPU). Padded points and pillars give 0. Absolute x and y enter only through these
    offsets and the pillar's cell, so the network is translation-equivariant in BEV: it trains on crops
    of the grid.

    points (P, S, F), num_points (P,), coords (P, 2) -> (P, out_dim)
    """

    def __init__(self, grid: Grid, out_dim: int) -> None:
        super().__init__()
        self.grid = grid
        in_dim = len(grid.point_features) - 2 + 5
        self.linear = nn.Linear(in_dim, out_dim)
        self.norm = nn.Sequential(nn.LayerNorm(out_dim), nn.ReLU())

    def forward(self, points: Tensor, num_points: Tensor, coords: Tensor) -> Tensor:
        """The linear layer of the documented features, computed in an equal, cheaper form.

        With q the points relative to the pillar centre, every feature is linear in q and the pillar's
        mean of q, so linear(features) = q @ A + (b - mean(q) @ B): one small matrix product per point
        and a constant per pillar that is added after the max (max(a + c) = max(a) + c). The points are
        handled feature-major, (F, P, S): the padding mask then broadcasts along the leading axis and the
        max runs along the last, which onnxruntime does several times faster than the (P, S, F) layout.
        """
        g = self.grid
        p, s, f = points.shape
        point_valid = torch.arange(s, device=points.device)[None, :] < num_points[:, None]  # (P, S)
        centre = torch.stack([g.x_min + (coords[:, 1].to(points.dtype) + 0.5) * g.voxel_size,
                              g.y_min + (coords[:, 0].to(points.dtype) + 0.5) * g.voxel_size])  # (2, P)
        centre = torch.cat([centre, centre.new_zeros(f - 2, p)])  # (F, P): x, y only
        q = torch.where(point_valid, points.permute(2, 0, 1) - centre[:, :, None], 0.0)  # (F, P, S), no NaN
        count = num_points.clamp(min=1).to(q.dtype)  # (P,)
        mean = q[:3].sum(dim=2) / count  # (3, P) mean offset from the centre
        w, b = self.linear.weight, self.linear.bias  # (C, F + 3): z, i, extras, x-mx, y-my, z-mz, x-cx, y-cy
        per_point = torch.cat([(w[:, f - 2] + w[:, f + 1])[:, None], (w[:, f - 1] + w[:, f + 2])[:, None],
                               (w[:, 0] + w[:, f])[:, None], w[:, 1:2] / g.intensity_scale, w[:, 2:f - 2],
                               torch.full_like(w[:, :1], 1e4)], dim=1)  # (C, F + 1)
        # q's rows x, y, z, i, extras, then valid - 1: the product puts -1e4 on padding, so it loses
        # the max, with no separate pass over the (C, P, S) products.
        q = torch.cat([q, point_valid[None].to(q.dtype) - 1.0]).reshape(f + 1, p * s)
        x = (per_point @ q).reshape(w.shape[0], p, s).amax(dim=2) - w[:, f - 2:f + 1] @ mean  # (C, P)
        return self.norm(x.T + b) * (num_points[:, None] > 0).to(x.dtype)
