"""Overlap of boxes with heading-only rotation: BEV rotated-rectangle intersection and 3D IoU.

Boxes are (N, 7) `[x, y, z_centre, length, width, height, heading]` (docs/design.md §2). The BEV
intersection of two rectangles is found exactly by Sutherland-Hodgman clipping, vectorised over all
pairs whose circumscribed circles overlap (the others are 0 without clipping). Two convex
quadrilaterals meet in a convex polygon of at most 8 vertices, so polygons live in fixed (K, 8, 2)
arrays with a vertex count. Coordinates are taken relative to the first box's centre before
clipping, so far-away boxes lose no precision. Boxes of zero area or volume have IoU 0.
"""

from __future__ import annotations

import numpy as np

from .geometry import box_corners_bev

_MAX_VERTICES = 8


def _cross(origin: np.ndarray, direction: np.ndarray, points: np.ndarray) -> np.ndarray:
    """z of (direction x (points - origin)): > 0 left of the directed line. origin, direction (K, 2)."""
    rel = points - origin[:, None]
    return direction[:, None, 0] * rel[..., 1] - direction[:, None, 1] * rel[..., 0]


def _clip(poly: np.ndarray, count: np.ndarray, start: np.ndarray,
          end: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Clip (K, V, 2) convex polygons of `count` vertices to the left half-plane of start->end (K, 2)."""
    k, v = poly.shape[:2]
    idx = np.arange(v)
    valid = idx[None] < count[:, None]  # (K, V)
    prev_idx = np.where(idx[None] == 0, count[:, None] - 1, idx[None] - 1).clip(0)
    prev = np.take_along_axis(poly, prev_idx[..., None], axis=1)  # (K, V, 2)
    d_cur = _cross(start, end - start, poly)
    d_prev = np.take_along_axis(d_cur, prev_idx, axis=1)
    inside_cur, inside_prev = d_cur >= 0, d_prev >= 0
    crossing = valid & (inside_cur != inside_prev)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.where(crossing, d_prev / (d_prev - d_cur), 0.0)
    cut = prev + t[..., None] * (poly - prev)
    # Each input vertex emits its edge's crossing point, then itself if inside: slots 2i, 2i + 1.
    out = np.stack([cut, poly], axis=2).reshape(k, 2 * v, 2)
    keep = np.stack([crossing, valid & inside_cur], axis=2).reshape(k, 2 * v)
    order = np.argsort(~keep, axis=1, kind="stable")[:, :_MAX_VERTICES]
    return np.take_along_axis(out, order[..., None], axis=1), keep.sum(axis=1).clip(max=_MAX_VERTICES)


def _polygon_area(poly: np.ndarray, count: np.ndarray) -> np.ndarray:
    """Shoelace area of (K, V, 2) counter-clockwise polygons of `count` vertices (0 below 3)."""
    idx = np.arange(poly.shape[1])
    next_idx = np.where(idx[None] >= count[:, None] - 1, 0, idx[None] + 1)
    nxt = np.take_along_axis(poly, next_idx[..., None], axis=1)
    terms = poly[..., 0] * nxt[..., 1] - poly[..., 1] * nxt[..., 0]
    area = 0.5 * np.where(idx[None] < count[:, None], terms, 0.0).sum(axis=1)
    return np.where(count >= 3, np.maximum(area, 0.0), 0.0)


def bev_intersection_area(boxes_a: np.ndarray, boxes_b: np.ndarray) -> np.ndarray:
    """(N, M) float64 BEV intersection area in m^2 of (N, 7) and (M, 7) boxes' rotated rectangles."""
    a = np.asarray(boxes_a, dtype=np.float64).reshape(-1, 7)
    b = np.asarray(boxes_b, dtype=np.float64).reshape(-1, 7)
    area = np.zeros((len(a), len(b)))
    radius_a = 0.5 * np.hypot(a[:, 3], a[:, 4])
    radius_b = 0.5 * np.hypot(b[:, 3], b[:, 4])
    gap = np.hypot(a[:, None, 0] - b[None, :, 0], a[:, None, 1] - b[None, :, 1])
    ia, ib = np.nonzero(gap < radius_a[:, None] + radius_b[None, :])
    if len(ia) == 0:
        return area
    origin = a[ia, :2]
    poly = box_corners_bev(a)[ia] - origin[:, None]  # (K, 4, 2), counter-clockwise
    clipper = box_corners_bev(b)[ib] - origin[:, None]  # (K, 4, 2)
    count = np.full(len(ia), 4)
    for edge in range(4):
        poly, count = _clip(poly, count, clipper[:, edge], clipper[:, (edge + 1) % 4])
    area[ia, ib] = _polygon_area(poly, count)
    return area


def _ratio(intersection: np.ndarray, size_a: np.ndarray, size_b: np.ndarray) -> np.ndarray:
    union = size_a[:, None] + size_b[None, :] - intersection
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(union > 0, intersection / union, 0.0)


def bev_and_3d_iou(boxes_a: np.ndarray, boxes_b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """`(bev_iou, iou_3d)` of (N, 7) and (M, 7) boxes, both (N, M) float64, clipping the rectangles once."""
    a = np.asarray(boxes_a, dtype=np.float64).reshape(-1, 7)
    b = np.asarray(boxes_b, dtype=np.float64).reshape(-1, 7)
    area = bev_intersection_area(a, b)
    top = np.minimum(a[:, None, 2] + a[:, None, 5] / 2, b[None, :, 2] + b[None, :, 5] / 2)
    bottom = np.maximum(a[:, None, 2] - a[:, None, 5] / 2, b[None, :, 2] - b[None, :, 5] / 2)
    volume = area * np.maximum(top - bottom, 0.0)
    return (_ratio(area, a[:, 3] * a[:, 4], b[:, 3] * b[:, 4]),
            _ratio(volume, a[:, 3] * a[:, 4] * a[:, 5], b[:, 3] * b[:, 4] * b[:, 5]))


def bev_iou(boxes_a: np.ndarray, boxes_b: np.ndarray) -> np.ndarray:
    """(N, M) float64 BEV IoU of (N, 7) and (M, 7) boxes: rotated-rectangle intersection over union."""
    a = np.asarray(boxes_a, dtype=np.float64).reshape(-1, 7)
    b = np.asarray(boxes_b, dtype=np.float64).reshape(-1, 7)
    return _ratio(bev_intersection_area(a, b), a[:, 3] * a[:, 4], b[:, 3] * b[:, 4])


def iou_3d(boxes_a: np.ndarray, boxes_b: np.ndarray) -> np.ndarray:
    """(N, M) float64 3D IoU of (N, 7) and (M, 7) boxes: BEV intersection x z overlap over union volume."""
    return bev_and_3d_iou(boxes_a, boxes_b)[1]
