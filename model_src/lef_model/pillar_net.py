"""Pillar feature net (PointPillars / VoxelNet), paper section III-B: nu({X})."""

from __future__ import annotations

import torch
from lef_runtime.contract import Grid
from torch import Tensor, nn


class PillarFeatureNet(nn.Module):
    """Per point: z, intensity (and any further channel, such as the time lag), offsets to the pillar's
    point mean (x, y, z) and to the pillar centre (x, y); a linear layer, the max over the pillar's valid
    points, then norm and ReLU on the pillar (normalising P pillars, not P x S points, is what keeps the
    stage cheap on a CPU). Padded points and pillars give 0. Absolute x and y enter only through these offsets and the
    pillar's cell, so the network is translation-equivariant in BEV: it trains on crops of the grid.

    points (P, S, F), num_points (P,), coords (P, 2) -> (P, out_dim)
    """

    def __init__(self, grid: Grid, out_dim: int) -> None:
        super().__init__()
        self.grid = grid
        in_dim = len(grid.point_features) - 2 + 5
        self.linear = nn.Linear(in_dim, out_dim)
        self.norm = nn.Sequential(nn.LayerNorm(out_dim), nn.ReLU())

    def forward(self, points: Tensor, num_points: Tensor, coords: Tensor) -> Tensor:
        g = self.grid
        s = points.shape[1]
        point_valid = torch.arange(s, device=points.device)[None, :] < num_points[:, None]  # (P, S)
        pts = torch.where(point_valid[..., None], points, torch.zeros_like(points))  # no NaN from padding
        count = num_points.clamp(min=1).to(pts.dtype)[:, None]  # (P, 1)
        mean = pts[..., :3].sum(dim=1) / count  # (P, 3)
        centre = torch.stack([g.x_min + (coords[:, 1].to(pts.dtype) + 0.5) * g.voxel_size,
                              g.y_min + (coords[:, 0].to(pts.dtype) + 0.5) * g.voxel_size], dim=1)
        scaled = torch.cat([pts[..., 2:3], pts[..., 3:4] / g.intensity_scale, pts[..., 4:]], dim=-1)
        feats = torch.cat([scaled, pts[..., :3] - mean[:, None], pts[..., :2] - centre[:, None]], dim=-1)
        x = self.linear(feats)  # (P, S, C), finite since padding was zeroed
        x = (x + (point_valid[..., None].to(x.dtype) - 1.0) * 1e4).amax(dim=1)  # (P, C); padding never wins
        return self.norm(x) * (num_points[:, None] > 0).to(x.dtype)
