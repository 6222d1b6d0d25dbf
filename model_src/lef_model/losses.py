"""Training losses: L = lambda1 * L_seg + lambda2 * L_center + L_box (paper III-B), plus a corner loss on
the decoded box and the IoU head's term."""

from __future__ import annotations

import torch
import torch.nn.functional as F
from lef_runtime.contract import Grid
from torch import Tensor

from .heads import REG_DIM, decode_boxes
from .targets import Targets, iou_targets


def sigmoid_focal_loss(logits: Tensor, target: Tensor, mask: Tensor, alpha: float = 0.25,
                       gamma: float = 2.0) -> Tensor:
    """Focal loss (RetinaNet) for the foreground segmentation, averaged over foreground tokens (>= 1)."""
    p = torch.sigmoid(logits)
    ce = F.binary_cross_entropy_with_logits(logits, target, reduction="none")
    p_t = p * target + (1 - p) * (1 - target)
    a_t = alpha * target + (1 - alpha) * (1 - target)
    loss = a_t * (1 - p_t) ** gamma * ce * mask
    return loss.sum() / torch.clamp((target * mask).sum(), min=1.0)


def center_focal_loss(logits: Tensor, target: Tensor, mask: Tensor, alpha: float = 2.0,
                      beta: float = 4.0) -> Tensor:
    """CenterNet's penalty-reduced focal loss on Gaussian heatmaps, normalised by the positives."""
    p = torch.sigmoid(logits).clamp(1e-4, 1 - 1e-4)
    pos = (target >= 1.0).to(p.dtype) * mask[:, None]
    neg = (1 - pos) * mask[:, None]
    pos_loss = -torch.log(p) * (1 - p) ** alpha * pos
    neg_loss = -torch.log(1 - p) * p**alpha * (1 - target) ** beta * neg
    return (pos_loss.sum() + neg_loss.sum()) / torch.clamp(pos.sum(), min=1.0)


def box_loss(regression: Tensor, target: Tensor, weight: Tensor) -> Tensor:
    """SmoothL1 on offsets, z, log sizes and the heading's sin/cos (of θ, or of 2θ), weighted per token;
    with the "axis" heading, plus the direction logit's binary cross-entropy against the target's sign."""
    loss = F.smooth_l1_loss(regression[:, :REG_DIM], target[:, :REG_DIM], reduction="none",
                            beta=1.0 / 9).sum(dim=1)
    if regression.shape[1] > REG_DIM:
        loss = loss + F.binary_cross_entropy_with_logits(regression[:, REG_DIM], (target[:, REG_DIM] > 0).to(
            regression.dtype), reduction="none")
    return (loss * weight).sum() / torch.clamp(weight.sum(), min=1.0)


def box_corners(centre: Tensor, z: Tensor, size: Tensor, cos: Tensor, sin: Tensor) -> Tensor:
    """The 8 corners (n, 8, 3) of boxes: centre (n, 2), z (n,), size (n, 3) l, w, h, heading cos, sin (n,)."""
    signs = torch.tensor([[sx, sy, sz] for sx in (-0.5, 0.5) for sy in (-0.5, 0.5) for sz in (-0.5, 0.5)],
                         dtype=size.dtype, device=size.device)  # (8, 3)
    local = signs[None] * size[:, None, :]  # (n, 8, 3)
    x = centre[:, None, 0] + local[..., 0] * cos[:, None] - local[..., 1] * sin[:, None]
    y = centre[:, None, 1] + local[..., 0] * sin[:, None] + local[..., 1] * cos[:, None]
    return torch.stack([x, y, z[:, None] + local[..., 2]], dim=-1)


def corner_loss(grid: Grid, coords: Tensor, regression: Tensor, targets: Targets) -> Tensor:
    """SmoothL1 (metres) between the corners of each supervised token's decoded box and those of its
    assigned box, the nearer of the box and its 180-degree turn; weighted like `box_loss`.

    The offsets, log sizes and heading are errors in different units in `box_loss`; through the corners
    they count by what they move the box, so a long vehicle's length and heading weigh what they cost
    its IoU."""
    rows = torch.nonzero(targets.regression_weight > 0)[:, 0]
    if len(rows) == 0:
        return regression.sum() * 0.0
    reg, weight = regression[rows], targets.regression_weight[rows]
    decoded = decode_boxes(grid, coords[rows], reg)
    cos, sin = _heading_vector(reg)
    pred = box_corners(decoded[:, :2], decoded[:, 2], decoded[:, 3:6], cos, sin)
    box = targets.boxes[targets.assigned[rows]]
    cos, sin = torch.cos(box[:, 6]), torch.sin(box[:, 6])
    errors = [F.smooth_l1_loss(pred, box_corners(box[:, :2], box[:, 2], box[:, 3:6], c, s), reduction="none",
                               beta=0.1).sum(-1).mean(-1) for c, s in ((cos, sin), (-cos, -sin))]
    loss = torch.minimum(*errors)
    return (loss * weight).sum() / torch.clamp(weight.sum(), min=1.0)


def _heading_vector(reg: Tensor) -> tuple[Tensor, Tensor]:
    """The regressed heading's cos, sin (n,) without atan2 (whose gradient is unbounded near 0). For the
    "axis" encoding, the axis' (cos a, sin a) up to sign, by the half angle: (1 + cos 2a, sin 2a) is
    2 cos a (cos a, sin a); the corner loss takes the nearer of a box and its turn, so the sign is free."""
    norm = torch.sqrt(reg[:, 6] ** 2 + reg[:, 7] ** 2 + 1e-6)
    c, s = reg[:, 7] / norm, reg[:, 6] / norm
    if reg.shape[1] == REG_DIM:
        return c, s
    half = torch.sqrt((1.0 + c) ** 2 + s**2 + 1e-6)
    return (1.0 + c) / half, s / half


def iou_loss(logits: Tensor, target: Tensor, mask: Tensor) -> Tensor:
    """Binary cross-entropy of the predicted IoU against the IoU of the token's own box, over `mask`."""
    loss = F.binary_cross_entropy_with_logits(logits, target, reduction="none") * mask
    return loss.sum() / torch.clamp(mask.sum(), min=1.0)


def detection_loss(out: dict[str, Tensor], targets: Targets, grid: Grid, seg_weight: float = 1.0,
                   center_weight: float = 1.0, corner_weight: float = 1.0, head: Targets | None = None,
                   head_grid: Grid | None = None) -> dict[str, Tensor]:
    """The terms and their weighted sum: the segmentation on the stride-1 tokens (`targets`), the rest on
    the head's tokens (`head` on `head_grid`; by default the same as the stride-1 ones), the IoU term where
    the model has an IoU head."""
    head, head_grid = head or targets, head_grid or grid
    seg = sigmoid_focal_loss(out["seg_logits"], targets.foreground, out["token_valid"].to(torch.float32))
    center = center_focal_loss(out["heat_logits"], head.heatmap, out["head_valid"].to(torch.float32))
    box = box_loss(out["regression"], head.regression, head.regression_weight)
    corner = corner_loss(head_grid, out["head_coords"], out["regression"], head)
    terms = {"seg": seg, "center": center, "box": box, "corner": corner}
    if out.get("iou_logits") is not None:
        target, supervised = iou_targets(head_grid, out["head_coords"], out["regression"], head)
        terms["iou"] = iou_loss(out["iou_logits"], target, supervised.to(torch.float32))
    total = seg_weight * seg + center_weight * center + box + corner_weight * corner + terms.get("iou", 0.0)
    return {"loss": total, **terms}
