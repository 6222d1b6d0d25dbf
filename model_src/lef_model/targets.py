"""Training targets on the stride-1 token set from ground-truth boxes (torch, no gradients)."""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np
import torch
from lef_runtime.contract import Grid
from lef_runtime.iou import iou_3d
from torch import Tensor

from .heads import decode_boxes, encode_heading

INSIDE_WEIGHT = 2.0  # regression weight shared by the tokens inside one box


@dataclass(frozen=True)
class Targets:
    foreground: Tensor  # (T,) float: token centre inside a ground-truth box (BEV)
    heatmap: Tensor  # (T, C) Gaussian of the distance to the nearest centre of each class; 1 at the peak
    regression: Tensor  # (T, 8 or 9) dx, dy (cells), z, log l, log w, log h, heading (`encode_heading`)
    regression_weight: Tensor  # (T,) > 0 where the regression is supervised
    boxes: Tensor  # (G, 7) the ground truth
    assigned: Tensor  # (T,) int64: the box each token regresses (meaningful where regression_weight > 0)

    def to(self, device: torch.device | str) -> Targets:
        """The same targets on `device` (they are built on the CPU)."""
        return Targets(*(getattr(self, f.name).to(device) for f in fields(self)))


def token_centres(grid: Grid, coords: Tensor) -> Tensor:
    """(T, 2) cell centres x, y in metres."""
    v = grid.voxel_size
    return torch.stack([grid.x_min + (coords[:, 1].to(torch.float32) + 0.5) * v,
                        grid.y_min + (coords[:, 0].to(torch.float32) + 0.5) * v], dim=1)


@torch.no_grad()
def build_targets(grid: Grid, coords: Tensor, valid: Tensor, boxes: Tensor, labels: Tensor,
                  sigma_min: float, length_sigma_divisor: float = 0.0, heading: str = "axis") -> Targets:
    """CenterPoint-style targets for one frame.

    boxes (G, 7) and labels (G,) in the current vehicle frame. Each box's heatmap is a Gaussian with
    sigma = max(sigma_min, min(l, w) / 4) around its centre; with `length_sigma_divisor` n > 0 it is
    stretched along the box's length to max(sigma, l / n), which changes only boxes longer than about
    n / 4 of their width (n = 12: buses and trucks, not cars), so that a long body whose centre is hard to
    place along it is not trained as background a metre from the peak. The valid token nearest to a
    centre inside the grid is the positive (value 1), so a centre in an empty cell still has a peak; a box
    whose centre lies outside the grid (a training crop cutting a long vehicle) has no peak, but its
    tokens are foreground and regress it.

    Regression: tokens whose Gaussian value is >= 0.5 regress the box with the largest value there,
    weighted by that value. Every token inside a box also regresses it (the box with the largest Gaussian
    value among those containing it), so a peak that lands on a car's visible side, far from the centre,
    has learnt where the centre is; these tokens share a weight of `INSIDE_WEIGHT` per box (at most 1
    each), so large boxes do not outweigh small ones. The heading is encoded as the model's `heading`
    config says (ModelConfig.heading: "axis" or "sincos").
    """
    t = coords.shape[0]
    classes = len(grid.class_names)
    xy = token_centres(grid, coords)  # (T, 2)
    heat = torch.zeros(t, classes)
    axis = heading == "axis"
    reg = torch.zeros(t, 9 if axis else 8)
    weight = torch.zeros(t)
    fg = torch.zeros(t)
    if boxes.shape[0] == 0:
        return Targets(fg, heat, reg, weight, boxes, torch.zeros(t, dtype=torch.int64))
    d = xy[:, None, :] - boxes[None, :, :2]  # (T, G, 2)
    cos, sin = torch.cos(boxes[:, 6]), torch.sin(boxes[:, 6])
    local_x = d[..., 0] * cos + d[..., 1] * sin
    local_y = -d[..., 0] * sin + d[..., 1] * cos
    inside = (local_x.abs() <= boxes[:, 3] / 2) & (local_y.abs() <= boxes[:, 4] / 2) & valid[:, None]
    fg = inside.any(dim=1).to(torch.float32)

    dist2 = (d**2).sum(-1)  # (T, G)
    sigma = torch.clamp(torch.minimum(boxes[:, 3], boxes[:, 4]) / 4, min=sigma_min)
    sigma_l = torch.maximum(sigma, boxes[:, 3] / length_sigma_divisor) if length_sigma_divisor > 0 else sigma
    gauss = torch.exp(-local_x**2 / (2 * sigma_l**2) - local_y**2 / (2 * sigma**2)) * valid[:, None]  # (T, G)
    nearest = torch.where(valid[:, None], dist2, torch.full_like(dist2, 1e9)).argmin(dim=0)  # (G,)
    in_grid = ((boxes[:, 0] >= grid.x_min) & (boxes[:, 0] < grid.x_max) & (boxes[:, 1] >= grid.y_min)
               & (boxes[:, 1] < grid.y_max))
    near_enough = (dist2[nearest, torch.arange(boxes.shape[0])] <= (boxes[:, 3:5].amax(1) / 2) ** 2) & in_grid
    gauss[nearest[near_enough], torch.arange(boxes.shape[0])[near_enough]] = 1.0
    one_hot = torch.nn.functional.one_hot(labels.long(), classes).to(torch.float32)  # (G, C)
    heat = (gauss[:, :, None] * one_hot[None]).amax(dim=1)  # (T, C)

    best = gauss.argmax(dim=1)  # (T,)
    inside_value, inside_best = torch.where(inside, gauss + 1.0, torch.zeros_like(gauss)).max(dim=1)
    in_box = inside_value > 0
    best = torch.where(in_box, inside_best, best)  # inside a box: that box, else the nearest centre
    per_box = torch.clamp(INSIDE_WEIGHT / inside.sum(dim=0).clamp(min=1), max=1.0)  # (G,)
    inside_weight = per_box[best] * in_box.to(torch.float32)
    box = boxes[best]  # (T, 7)
    v = grid.voxel_size
    reg = torch.cat([torch.stack([(box[:, 0] - xy[:, 0]) / v, (box[:, 1] - xy[:, 1]) / v, box[:, 2],
                                  torch.log(box[:, 3]), torch.log(box[:, 4]), torch.log(box[:, 5])], dim=1),
                     encode_heading(box[:, 6], axis)], dim=1)
    value = gauss.gather(1, best[:, None])[:, 0]  # the assigned box's Gaussian value
    centre_weight = torch.where(value >= 0.5, value, torch.zeros_like(value))
    weight = torch.maximum(centre_weight, inside_weight)
    return Targets(fg, heat, reg, weight, boxes, best)


@torch.no_grad()
def iou_targets(grid: Grid, coords: Tensor, regression: Tensor, targets: Targets) -> tuple[Tensor, Tensor]:
    """The IoU head's target: the 3D IoU of each supervised token's decoded box (the network's own
    regression) with the box it is assigned to, (T,), and the mask of the supervised tokens (T,)."""
    mask = targets.regression_weight > 0
    target = torch.zeros(coords.shape[0])
    rows = torch.nonzero(mask)[:, 0].cpu()
    if len(rows) == 0:
        return target.to(coords.device), mask
    pred = decode_boxes(grid, coords.cpu()[rows], regression.detach().cpu()[rows].float()).numpy()
    overlap = iou_3d(pred, targets.boxes.cpu().numpy())  # (n, G), only pairs that can overlap are clipped
    assigned = targets.assigned.cpu()[rows].numpy()
    target[rows] = torch.from_numpy(overlap[np.arange(len(rows)), assigned]).float()
    return target.to(coords.device), mask
