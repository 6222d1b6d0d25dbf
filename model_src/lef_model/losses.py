"""Training losses: L = lambda1 * L_seg + lambda2 * L_center + L_box (paper III-B)."""

from __future__ import annotations

import torch
import torch.nn.functional as F
from lef_runtime.contract import Grid
from torch import Tensor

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
    """SmoothL1 on offsets, z, log sizes and sin/cos heading, weighted per token."""
    loss = F.smooth_l1_loss(regression, target, reduction="none", beta=1.0 / 9).sum(dim=1)
    return (loss * weight).sum() / torch.clamp(weight.sum(), min=1.0)


def iou_loss(logits: Tensor, target: Tensor, mask: Tensor) -> Tensor:
    """Binary cross-entropy of the predicted IoU against the IoU of the token's own box, over `mask`."""
    loss = F.binary_cross_entropy_with_logits(logits, target, reduction="none") * mask
    return loss.sum() / torch.clamp(mask.sum(), min=1.0)


def detection_loss(out: dict[str, Tensor], targets: Targets, grid: Grid, seg_weight: float = 1.0,
                   center_weight: float = 1.0) -> dict[str, Tensor]:
    """The terms and their weighted sum, from the model's stride-1 token outputs (the IoU term where the
    model has an IoU head)."""
    mask = out["token_valid"].to(torch.float32)
    seg = sigmoid_focal_loss(out["seg_logits"], targets.foreground, mask)
    center = center_focal_loss(out["heat_logits"], targets.heatmap, mask)
    box = box_loss(out["regression"], targets.regression, targets.regression_weight)
    terms = {"seg": seg, "center": center, "box": box}
    if out.get("iou_logits") is not None:
        target, supervised = iou_targets(grid, out["token_coords"], out["regression"], targets)
        terms["iou"] = iou_loss(out["iou_logits"], target, supervised.to(torch.float32))
    total = seg_weight * seg + center_weight * center + box + terms.get("iou", 0.0)
    return {"loss": total, **terms}
