"""Boxes as every writer and picture takes them, checked, and the colours they are drawn in."""

from __future__ import annotations

import numpy as np

from ..errors import InputError

CLASS_COLORS = ((0.12, 0.47, 0.71), (0.84, 0.15, 0.16), (1.0, 0.5, 0.05))  # vehicle, pedestrian, cyclist
GROUND_TRUTH_COLOR = (0.17, 0.63, 0.17)


def as_boxes(boxes: np.ndarray, labels: np.ndarray, scores: np.ndarray | None, track_ids: np.ndarray | None,
             num_classes: int) -> tuple[np.ndarray, np.ndarray, np.ndarray | None, np.ndarray | None]:
    """Boxes as float64 (M, 7) (an empty input may have any shape), labels int64 (M,) in [0, num_classes),
    scores float64 (M,) and track ids (M,) where given; InputError names the array that does not fit."""
    boxes = np.asarray(boxes, dtype=np.float64)
    boxes = boxes.reshape(0, 7) if boxes.size == 0 else boxes
    if boxes.ndim != 2 or boxes.shape[1] != 7:
        raise InputError("boxes", "shape (M, 7)", str(boxes.shape))
    labels = np.asarray(labels, dtype=np.int64).reshape(-1)
    scores = None if scores is None else np.asarray(scores, dtype=np.float64).reshape(-1)
    track_ids = None if track_ids is None else np.asarray(track_ids).reshape(-1)
    for name, values in (("labels", labels), ("scores", scores), ("track_ids", track_ids)):
        if values is not None and values.shape != (len(boxes),):
            raise InputError(name, f"shape ({len(boxes)},) to match boxes", str(values.shape))
    if len(labels) and (labels.min() < 0 or labels.max() >= num_classes):
        raise InputError("labels", f"class indices in [0, {num_classes})", f"{labels.min()}..{labels.max()}")
    return boxes, labels, scores, track_ids
