"""Training targets on the stride-1 token set from ground-truth boxes (torch, no gradients)."""

from __future__ import annotations

from dataclasses import dataclass

import torch
from lef_runtime.contract import Grid
from torch import Tensor


@dataclass(frozen=True)
class Targets:
    foreground: Tensor  # (T,) float: token centre inside a ground-truth box (BEV)
    heatmap: Tensor  # (T, C) Gaussian of the distance to the nearest centre of each class; 1 at the peak
    regression: Tensor  # (T, 8) dx, dy (cells), z, log l, log w, log h, sin, cos of the assigned box
    regression_weight: Tensor  # (T,) > 0 where the regression is supervised


def token_centres(grid: Grid, coords: Tensor) -> Tensor:
    """(T, 2) cell centres x, y in metres."""
    v = grid.voxel_size
    return torch.stack([grid.x_min + (coords[:, 1].to(torch.float32) + 0.5) * v,
                        grid.y_min + (coords[:, 0].to(torch.float32) + 0.5) * v], dim=1)


@torch.no_grad()
def build_targets(grid: Grid, coords: Tensor, valid: Tensor, boxes: Tensor, labels: Tensor,
                  sigma_min: float) -> Targets:
    """CenterPoint-style targets for one frame.

    boxes (G, 7) and labels (G,) in the current vehicle frame. Each box's heatmap is a Gaussian with
    sigma = max(sigma_min, min(l, w) / 4) around its centre; the valid token nearest to the centre is the
    positive (value 1), so a centre in an empty cell still has a peak. Tokens whose Gaussian value is
    >= 0.5 regress the box with the largest value there.
    """
    t = coords.shape[0]
    classes = len(grid.class_names)
    xy = token_centres(grid, coords)  # (T, 2)
    heat = torch.zeros(t, classes)
    reg = torch.zeros(t, 8)
    weight = torch.zeros(t)
    fg = torch.zeros(t)
    if boxes.shape[0] == 0:
        return Targets(fg, heat, reg, weight)
    d = xy[:, None, :] - boxes[None, :, :2]  # (T, G, 2)
    cos, sin = torch.cos(boxes[:, 6]), torch.sin(boxes[:, 6])
    local_x = d[..., 0] * cos + d[..., 1] * sin
    local_y = -d[..., 0] * sin + d[..., 1] * cos
    inside = (local_x.abs() <= boxes[:, 3] / 2) & (local_y.abs() <= boxes[:, 4] / 2) & valid[:, None]
    fg = inside.any(dim=1).to(torch.float32)

    dist2 = (d**2).sum(-1)  # (T, G)
    sigma = torch.clamp(torch.minimum(boxes[:, 3], boxes[:, 4]) / 4, min=sigma_min)
    gauss = torch.exp(-dist2 / (2 * sigma**2)) * valid[:, None]  # (T, G)
    nearest = torch.where(valid[:, None], dist2, torch.full_like(dist2, 1e9)).argmin(dim=0)  # (G,)
    near_enough = dist2[nearest, torch.arange(boxes.shape[0])] <= (boxes[:, 3:5].amax(1) / 2) ** 2
    gauss[nearest[near_enough], torch.arange(boxes.shape[0])[near_enough]] = 1.0
    one_hot = torch.nn.functional.one_hot(labels.long(), classes).to(torch.float32)  # (G, C)
    heat = (gauss[:, :, None] * one_hot[None]).amax(dim=1)  # (T, C)

    best_value, best = gauss.max(dim=1)  # (T,)
    box = boxes[best]  # (T, 7)
    v = grid.voxel_size
    reg = torch.stack([(box[:, 0] - xy[:, 0]) / v, (box[:, 1] - xy[:, 1]) / v, box[:, 2],
                       torch.log(box[:, 3]), torch.log(box[:, 4]), torch.log(box[:, 5]),
                       torch.sin(box[:, 6]), torch.cos(box[:, 6])], dim=1)
    weight = torch.where(best_value >= 0.5, best_value, torch.zeros_like(best_value))
    return Targets(fg, heat, reg, weight)
