"""BEV foreground segmentation (psi, paper III-B) and the CenterPoint-style head with its decoding."""

from __future__ import annotations

from collections.abc import Callable

import torch
from lef_runtime.contract import Grid
from torch import Tensor, nn

from .sparse import lookup, mask_rows, take_rows

REG_DIM = 8  # dx, dy (cells), z (m), log l, log w, log h, then the heading: sin, cos of θ, or of 2θ
# (heading "axis": then a 9th column, the direction logit: > 0 where θ lies within 90° of the axis angle
# atan2(sin 2θ, cos 2θ) / 2, in (-90°, 90°])


def mlp_head(dim: int, out: int, bias: float = 0.0) -> nn.Sequential:
    head = nn.Sequential(nn.Linear(dim, dim), nn.LayerNorm(dim), nn.ReLU(), nn.Linear(dim, out))
    nn.init.constant_(head[-1].bias, bias)
    return head


class Heads(nn.Module):
    """Per stride-1 token: the foreground logit (`seg`); per token of the head's set (the same tokens, or
    the stride-2 cells of the dense head): class heatmap logits (`heatmap`, C), the box regression
    (`regress`: 8, or 9 with `axis`, the direction logit last) and, with `iou`, the logit of the 3D IoU of
    the token's own decoded box with its object."""

    def __init__(self, dim: int, classes: int, iou: bool = False, axis: bool = False) -> None:
        super().__init__()
        self.seg = mlp_head(dim, 1, bias=-2.0)
        self.heatmap = mlp_head(dim, classes, bias=-2.2)  # CenterNet's prior of ~0.1
        self.regression = mlp_head(dim, REG_DIM)
        # its own head: a checkpoint of the "sincos" model initialises every other weight (`lef train --init`)
        self.direction = mlp_head(dim, 1) if axis else None
        self.iou = mlp_head(dim, 1) if iou else None

    def regress(self, x: Tensor) -> Tensor:
        """The box regression of tokens (n, d): (n, 8), or (n, 9) with the direction logit."""
        if self.direction is None:
            return self.regression(x)
        return torch.cat([self.regression(x), self.direction(x)], dim=1)


def encode_heading(theta: Tensor, axis: bool) -> Tensor:
    """Headings (n,) -> the regression's heading columns: sin, cos (n, 2), or with `axis` sin 2θ, cos 2θ
    and the direction as +-1 (n, 3), +1 where θ lies within 90° of the axis angle (a logit's sign)."""
    if not axis:
        return torch.stack([torch.sin(theta), torch.cos(theta)], dim=1)
    s2, c2 = torch.sin(2 * theta), torch.cos(2 * theta)
    front = torch.cos(theta - torch.atan2(s2, c2) / 2) > 0
    return torch.stack([s2, c2, 2.0 * front.to(theta.dtype) - 1.0], dim=1)


def decode_heading(reg: Tensor) -> Tensor:
    """The heading (n,) of a regression (n, 8) or (n, 9), in (-180°, 180°]."""
    if reg.shape[1] == REG_DIM:
        return torch.atan2(reg[:, 6], reg[:, 7])
    axis = torch.atan2(reg[:, 6], reg[:, 7]) / 2  # (-90°, 90°]
    back = (reg[:, 8] <= 0).to(reg.dtype)
    return axis + torch.pi * back * (1.0 - 2.0 * (axis > 0).to(reg.dtype))  # turned by 180° towards 0


def decode_boxes(grid: Grid, coords: Tensor, reg: Tensor) -> Tensor:
    """Regression (T, 8 or 9) at token cells (T, 2) -> boxes (T, 7) [x, y, z, l, w, h, heading]."""
    v = grid.voxel_size
    x = grid.x_min + (coords[:, 1].to(reg.dtype) + 0.5 + reg[:, 0]) * v
    y = grid.y_min + (coords[:, 0].to(reg.dtype) + 0.5 + reg[:, 1]) * v
    size = torch.exp(reg[:, 3:6].clamp(-5.0, 4.0))
    heading = decode_heading(reg)
    return torch.stack([x, y, reg[:, 2], size[:, 0], size[:, 1], size[:, 2], heading], dim=1)


def local_maxima(scores: Tensor, coords: Tensor, index: Tensor, shape: tuple[int, int]) -> Tensor:
    """(T, C) bool: a token's class score is >= that of each of its 8 grid neighbours present."""
    dr = torch.tensor([-1, -1, -1, 0, 0, 1, 1, 1], device=scores.device)
    dc = torch.tensor([-1, 0, 1, -1, 1, -1, 0, 1], device=scores.device)
    neighbours = lookup(index, coords[:, 0:1] + dr, coords[:, 1:2] + dc, shape)  # (T, 8)
    neighbour_scores = take_rows(scores, neighbours)  # (T, 8, C)
    return scores >= neighbour_scores.amax(dim=1)


def top_boxes(grid: Grid, heat_logits: Tensor, regress: Callable[[Tensor], Tensor], coords: Tensor,
              valid: Tensor, index: Tensor, min_score: float,
              iou: Callable[[Tensor], Tensor] | None = None, alpha: tuple[float, ...] = ()
              ) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """Local-maximum suppression and top-M: boxes (M, 7), scores (M,), labels (M,) int32, valid (M,).

    regress(tokens (n,)) -> the box regression (n, 8) of those tokens: the rows of a dense regression,
    or the regression head run on the M tokens alone (the same rows, 56x fewer at the default sizes).
    With iou(tokens (n,)) -> IoU logits (n,), every peak's score is rectified to heat^(1 - a) * iou^a,
    a = alpha[class] (AFDetV2), so the best-placed of two peaks ranks first, and the top M are cut by that
    final score: a box left out scores at most the lowest kept one, whichever library ran the graph. The
    IoU runs only on the peaks that can pass `min_score` (heat^(1 - a) > min_score, since iou <= 1)."""
    m = grid.max_boxes
    classes = heat_logits.shape[1]
    scores = mask_rows(torch.sigmoid(heat_logits), valid)
    scores = scores * local_maxima(scores, coords, index, (grid.rows, grid.cols)).to(scores.dtype)
    if iou is not None:
        a = torch.tensor(alpha, dtype=scores.dtype, device=scores.device)  # (C,)
        bound = scores ** (1.0 - a)  # the rescored score with a perfect IoU (scores >= 0)
        candidate = torch.nonzero((bound > min_score).any(dim=1))[:, 0]  # tokens; data-dependent count
        rows = torch.sigmoid(iou(candidate))[:, None] ** a * bound[candidate]  # (n, C)
        scores = torch.zeros_like(scores).index_copy(0, candidate, rows)
    top, idx = torch.topk(torch.cat([scores.reshape(-1), scores.new_zeros(m)]), m)  # zeros: < M peaks
    token = (idx // classes).clamp(max=coords.shape[0] - 1)
    keep = top > min_score
    boxes = decode_boxes(grid, coords[token], regress(token))
    labels = ((idx % classes) * keep.to(idx.dtype)).to(torch.int32)
    return mask_rows(boxes, keep), top * keep.to(top.dtype), labels, keep


def next_state(features: Tensor, coords: Tensor, valid: Tensor, seg_logits: Tensor, k: int,
               threshold: float) -> tuple[Tensor, Tensor, Tensor]:
    """The next history: the K most confident foreground tokens' late-stage features and cells, among
    the tokens where `valid` (the model passes the observed ones)."""
    fg = torch.where(valid, torch.sigmoid(seg_logits), torch.full_like(seg_logits, -1.0))
    top, idx = torch.topk(torch.cat([fg, fg.new_full((k,), -1.0)]), k)  # -1: fewer than K tokens
    idx = idx.clamp(max=fg.shape[0] - 1)
    keep = top > threshold
    return mask_rows(features[idx], keep), mask_rows(coords[idx], keep).to(torch.int32), keep
