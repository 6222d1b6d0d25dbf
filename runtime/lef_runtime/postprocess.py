"""Graph outputs -> final detections: validity and score thresholds, optional rotated-BEV NMS, wrapped
headings, sorted by score. numpy only."""

from __future__ import annotations

import math
import numbers
from collections.abc import Mapping, Sequence

import numpy as np

from .contract import BOX_VALID, BOXES, LABELS, SCORES, ModelMetadata
from .errors import InputError, ModelError
from .geometry import wrap_angle
from .iou import bev_iou

# the runtime's default per-class rotated-BEV NMS IoU: on the bundled model's held-out seeds it adds
# 0.8 vehicle LEVEL_1 3D AP (3.8 on vehicles longer than 7 m) and moves no class down (README, model card)
NMS_IOU = 0.1


def class_thresholds(
        metadata: ModelMetadata, score_threshold: float | None = None,
        class_score_thresholds: Mapping[str, float] | Sequence[float] | None = None) -> np.ndarray:
    """(C,) float32 score threshold of each class in `metadata.grid.class_names` order.

    Start from the metadata defaults (`class_score_thresholds` if the file gives them, else
    `score_threshold` for every class); a `score_threshold` given here replaces them all; then
    `class_score_thresholds` given here (a mapping class name -> threshold, or one value per class)
    replaces the named classes. Thresholds must be finite.
    """
    names = metadata.grid.class_names
    if score_threshold is not None:
        base = [score_threshold] * len(names)
    elif metadata.class_score_thresholds:
        base = list(metadata.class_score_thresholds)
    else:
        base = [metadata.score_threshold] * len(names)
    if len(base) != len(names):
        raise ModelError(f"metadata gives {len(base)} class score thresholds for the {len(names)} "
                         f"classes {names}")
    if isinstance(class_score_thresholds, Mapping):
        unknown = sorted(set(class_score_thresholds) - set(names))
        if unknown:
            raise InputError("class_score_thresholds", f"class names from {names}", f"{unknown}")
        base = [class_score_thresholds.get(name, value) for name, value in zip(names, base, strict=True)]
    elif class_score_thresholds is not None:
        if len(class_score_thresholds) != len(names):
            raise InputError("class_score_thresholds", f"{len(names)} values, one per class {names}",
                             f"{len(class_score_thresholds)} values")
        base = list(class_score_thresholds)
    if not all(isinstance(v, numbers.Real) and math.isfinite(v) for v in base):
        raise InputError("score thresholds", "finite numbers", f"{base}")
    return np.asarray(base, dtype=np.float32)


def nms_bev(boxes: np.ndarray, scores: np.ndarray, labels: np.ndarray, iou_threshold: float) -> np.ndarray:
    """Greedy rotated-BEV non-maximum suppression per class.

    boxes (N, 7), scores (N,), labels (N,). Inside each class, boxes are visited by descending
    score (ties by index); a box is dropped when its BEV IoU with an already kept box of its class
    exceeds `iou_threshold` (strictly). Returns the kept indices (int64), by descending score.
    """
    order = np.argsort(-scores, kind="stable")
    keep = np.zeros(len(boxes), dtype=bool)
    for label in np.unique(labels):
        members = order[labels[order] == label]  # this class, best first
        iou = bev_iou(boxes[members], boxes[members])  # (n, n)
        suppressed = np.zeros(len(members), dtype=bool)
        for i in range(len(members)):
            if not suppressed[i]:
                keep[members[i]] = True
                suppressed |= iou[i] > iou_threshold
    return order[keep[order]]


def postprocess(outputs: Mapping[str, np.ndarray], thresholds: np.ndarray,
                nms_iou: float | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Select the final detections from one frame's graph outputs.

    outputs: the contract's boxes (M, 7), scores (M,), labels (M,) int32 and box_valid (M,) bool;
    thresholds: (C,) per-class score threshold (`class_thresholds`). Keeps `box_valid & score >=
    threshold[label]`, then NMS per class if `nms_iou` is given, wraps headings to [-pi, pi) (in
    float32, so pi itself maps to -pi) and sorts by descending score.
    Returns boxes (n, 7) float32, scores (n,) float32, labels (n,) int32. A valid box whose label is
    not a class index raises ModelError.
    """
    boxes, scores = outputs[BOXES], outputs[SCORES]
    labels, valid = outputs[LABELS], outputs[BOX_VALID]
    bad = valid & ((labels < 0) | (labels >= len(thresholds)))
    if bad.any():
        raise ModelError(f"model output a valid box with label {int(labels[bad][0])}, "
                         f"outside the {len(thresholds)} classes")
    keep = valid & (scores >= thresholds[np.where(valid, labels, 0)])
    boxes, scores, labels = boxes[keep], scores[keep], labels[keep]
    order = (np.argsort(-scores, kind="stable") if nms_iou is None
             else nms_bev(boxes, scores, labels, nms_iou))
    boxes = boxes[order].astype(np.float32)
    heading = wrap_angle(boxes[:, 6].astype(np.float64)).astype(np.float32)
    boxes[:, 6] = np.where(heading >= np.float32(np.pi), np.float32(-np.pi), heading)
    return boxes, scores[order].astype(np.float32), labels[order].astype(np.int32)
