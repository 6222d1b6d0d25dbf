"""The BEV pictures of `lef detect --png-dir`, `lef eval-real` and the demo: written and read back."""

from __future__ import annotations

import math

import numpy as np
import pytest
from lef_runtime.errors import InputError
from lef_runtime.io.boxes import GROUND_TRUTH_COLOR
from lef_tools.bev import draw_bev
from matplotlib.image import imread

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
BOXES = np.array([[10.0, 5.0, 0.8, 4.5, 2.0, 1.6, math.pi / 2],
                  [-8.0, -3.0, 0.9, 0.8, 0.8, 1.8, -0.4]])


def random_points(n: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return np.c_[rng.uniform(-40, 40, (n, 2)), rng.uniform(-1, 3, n), rng.uniform(0, 1, n)].astype(np.float32)


def green_pixels(image: np.ndarray) -> int:
    """Pixels within a small tolerance of the ground-truth green."""
    return int((np.abs(image[..., :3] - np.array(GROUND_TRUTH_COLOR)) < 0.06).all(axis=-1).sum())


def test_bev_png_has_the_requested_pixel_size_and_draws_ground_truth_in_green(tmp_path):
    """draw_bev writes a PNG of size_inches * dpi pixels; ground-truth outlines add green pixels."""
    points = random_points(2000)
    detections = {"boxes": BOXES + 0.3, "labels": np.array([0, 1]), "scores": np.array([0.9, 0.6])}
    draw_bev(tmp_path / "with.png", points, ground_truth={"boxes": BOXES, "labels": np.array([0, 1])},
             detections=detections, title="frame 3", dpi=50, size_inches=6.0)
    draw_bev(tmp_path / "without.png", points, detections=detections, dpi=50, size_inches=6.0)
    assert (tmp_path / "with.png").read_bytes()[:8] == PNG_SIGNATURE
    with_gt, without_gt = imread(tmp_path / "with.png"), imread(tmp_path / "without.png")
    assert with_gt.shape[:2] == (300, 300)
    assert green_pixels(with_gt) > 20 and green_pixels(without_gt) == 0


def test_bev_draws_empty_points_and_empty_boxes(tmp_path):
    """No points, no ground truth and no detections still give a picture of the requested size."""
    empty = {"boxes": np.zeros((0, 7)), "labels": np.zeros(0, np.int32), "scores": np.zeros(0)}
    draw_bev(tmp_path / "empty.png", np.zeros((0, 4), np.float32), ground_truth=empty, detections=empty,
             dpi=40, size_inches=5.0)
    draw_bev(tmp_path / "none.png", np.zeros((0, 4), np.float32), dpi=40, size_inches=5.0)
    assert imread(tmp_path / "empty.png").shape[:2] == (200, 200)
    assert imread(tmp_path / "none.png").shape[:2] == (200, 200)


def test_bev_refuses_points_without_xyz(tmp_path):
    """Points with fewer than three columns raise InputError and write no file."""
    with pytest.raises(InputError, match="points"):
        draw_bev(tmp_path / "bad.png", np.zeros((4, 2)))
    assert not (tmp_path / "bad.png").exists()
