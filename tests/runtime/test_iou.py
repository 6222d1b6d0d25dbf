"""BEV and 3D box overlap against shapely's polygon intersection."""

from __future__ import annotations

import numpy as np
import pytest
from lef_runtime.geometry import box_corners_bev
from lef_runtime.iou import bev_and_3d_iou, bev_intersection_area, bev_iou, iou_3d
from shapely.geometry import Polygon


def shapely_areas(boxes_a: np.ndarray, boxes_b: np.ndarray) -> np.ndarray:
    polys_a = [Polygon(c) for c in box_corners_bev(boxes_a)]
    polys_b = [Polygon(c) for c in box_corners_bev(boxes_b)]
    return np.array([[pa.intersection(pb).area for pb in polys_b] for pa in polys_a]).reshape(
        len(boxes_a), len(boxes_b))


def random_boxes(rng: np.random.Generator, n: int, spread: float) -> np.ndarray:
    return np.column_stack([
        rng.uniform(-spread, spread, (n, 2)), rng.uniform(-1, 1, n),
        rng.uniform(0.3, 6.0, (n, 3)), rng.uniform(-np.pi, np.pi, n),
    ])


def box(x: float = 0.0, y: float = 0.0, z: float = 0.0, length: float = 4.0, width: float = 2.0,
        height: float = 1.5, heading: float = 0.0) -> np.ndarray:
    return np.array([[x, y, z, length, width, height, heading]])


def test_random_box_intersection_areas_match_shapely() -> None:
    """Intersection areas of 60 x 60 random rotated boxes agree with shapely to 1e-9 m^2."""
    rng = np.random.default_rng(0)
    a, b = random_boxes(rng, 60, 4.0), random_boxes(rng, 60, 4.0)
    expected = shapely_areas(a, b)
    assert (expected > 0).mean() > 0.3  # the draw really exercises overlaps
    np.testing.assert_allclose(bev_intersection_area(a, b), expected, atol=1e-9)


def test_far_from_origin_boxes_keep_precision() -> None:
    """Boxes 1000 km from the origin overlap exactly as the same boxes at the origin do."""
    rng = np.random.default_rng(1)
    a, b = random_boxes(rng, 20, 3.0), random_boxes(rng, 20, 3.0)
    near = bev_intersection_area(a, b)
    a[:, :2] += 1e6
    b[:, :2] += 1e6
    np.testing.assert_allclose(bev_intersection_area(a, b), near, atol=1e-6)


@pytest.mark.parametrize(("other", "expected"), [
    (box(), 8.0),  # identical
    (box(x=4.0), 0.0),  # touching along an edge
    (box(x=4.0, y=2.0), 0.0),  # touching at a corner
    (box(x=0.5, y=0.2, length=1.0, width=0.5), 0.5),  # contained
    (box(length=7.0, width=4.0, heading=0.3), 8.0),  # containing
    (box(x=1.0, y=0.5, heading=np.pi / 4), None),  # 45 degrees
    (box(heading=np.pi / 2), 4.0),  # crossed: a 2 x 2 square
    (box(heading=np.pi), 8.0),  # reversed: same rectangle
    (box(x=0.3, y=-0.2, length=1e-3, width=1e-3, heading=0.7), 1e-6),  # tiny
    (box(x=20.0), 0.0),  # far apart
    (box(x=4.5, heading=np.pi / 4), None),  # circumscribed circles overlap, rectangles do not
])
def test_degenerate_pairs_match_shapely(other: np.ndarray, expected: float | None) -> None:
    """Identical, touching, contained, 45-degree, tiny and disjoint pairs give shapely's area."""
    reference = shapely_areas(box(), other)[0, 0]
    if expected is not None:
        assert reference == pytest.approx(expected, abs=1e-12)
    assert bev_intersection_area(box(), other)[0, 0] == pytest.approx(reference, abs=1e-9)
    assert bev_intersection_area(other, box())[0, 0] == pytest.approx(reference, abs=1e-9)


def test_bev_iou_is_intersection_over_union() -> None:
    """BEV IoU of half-shifted boxes is 4 / 12 and identical boxes give exactly 1."""
    assert bev_iou(box(), box(x=2.0))[0, 0] == pytest.approx(4.0 / 12.0)
    assert bev_iou(box(heading=0.4), box(heading=0.4))[0, 0] == pytest.approx(1.0, abs=1e-12)


def test_iou_3d_multiplies_bev_overlap_by_z_overlap() -> None:
    """3D IoU of random boxes equals shapely area x z overlap over the union volume."""
    rng = np.random.default_rng(2)
    a, b = random_boxes(rng, 30, 3.0), random_boxes(rng, 40, 3.0)
    dz = np.minimum(a[:, None, 2] + a[:, None, 5] / 2, b[None, :, 2] + b[None, :, 5] / 2) - np.maximum(
        a[:, None, 2] - a[:, None, 5] / 2, b[None, :, 2] - b[None, :, 5] / 2)
    inter = shapely_areas(a, b) * np.maximum(dz, 0)
    vol_a, vol_b = a[:, 3:6].prod(axis=1), b[:, 3:6].prod(axis=1)
    expected = inter / (vol_a[:, None] + vol_b[None] - inter)
    np.testing.assert_allclose(iou_3d(a, b), expected, atol=1e-9)


def test_bev_and_3d_iou_together_equal_the_separate_functions() -> None:
    """The one-clip pair (bev, 3d) equals bev_iou and iou_3d and is symmetric in its arguments."""
    rng = np.random.default_rng(3)
    a, b = random_boxes(rng, 25, 3.0), random_boxes(rng, 35, 3.0)
    bev, full = bev_and_3d_iou(a, b)
    np.testing.assert_array_equal(bev, bev_iou(a, b))
    np.testing.assert_array_equal(full, iou_3d(a, b))
    np.testing.assert_allclose(bev_and_3d_iou(b, a)[0], bev.T, atol=1e-12)
    assert (full <= bev + 1e-12).all() and full.max() > 0


def test_iou_3d_of_stacked_boxes_is_zero_and_half_lifted_is_a_third() -> None:
    """Boxes stacked on top of each other have 3D IoU 0 (BEV IoU 1); lifting by half the height gives 1/3."""
    assert iou_3d(box(), box(z=1.5))[0, 0] == 0.0
    assert bev_iou(box(), box(z=1.5))[0, 0] == pytest.approx(1.0)
    assert iou_3d(box(), box(z=0.75))[0, 0] == pytest.approx(1.0 / 3.0)


def test_empty_and_zero_size_inputs_give_zero_shaped_results() -> None:
    """Empty inputs give (N, 0) / (0, M) matrices and a zero-size box has IoU 0, not NaN."""
    assert bev_iou(np.zeros((0, 7)), box()).shape == (0, 1)
    assert iou_3d(box(), np.zeros((0, 7))).shape == (1, 0)
    assert bev_iou(box(length=0.0), box(length=0.0))[0, 0] == 0.0
    assert iou_3d(box(height=0.0), box(height=0.0))[0, 0] == 0.0
    assert bev_iou(box(), box()).dtype == np.float64
