"""The in-graph box refinement: a vehicle box's heading and centre refit to its points."""

from __future__ import annotations

import math

import numpy as np
import torch
from lef_model.refine import MAX_SHIFT_M, MIN_POINTS, refine_boxes
from model_fixtures import SMALL_GRID

G = SMALL_GRID


def _outline(centre, length, width, heading, sides=("near_long", "near_short"), z=(0.3, 1.4), step=0.1):
    """Points on the sides of a box the sensor at the origin sees (an L), at a few heights."""
    c, s = math.cos(heading), math.sin(heading)
    local = []
    xs, ys = np.arange(-length / 2, length / 2, step), np.arange(-width / 2, width / 2, step)
    # the sides nearer the origin: the box centre lies at +x, +y, so the near sides are the -x, -y ones
    to_sensor = np.array([[c, s], [-s, c]]) @ -np.asarray(centre)
    if "near_long" in sides:
        local += [(x, np.sign(to_sensor[1]) * width / 2) for x in xs]
    if "near_short" in sides:
        local += [(np.sign(to_sensor[0]) * length / 2, y) for y in ys]
    local = np.array(local)
    xy = local @ np.array([[c, s], [-s, c]]) + centre
    return np.concatenate([np.c_[xy, np.full(len(xy), h)] for h in np.linspace(*z, 3)])


def _pillars(points):
    """The points binned into padded pillars: points (P, S, 4), rows, num_points, coords (row, col)."""
    cols = np.floor((points[:, 0] - G.x_min) / G.voxel_size).astype(int)
    rows = np.floor((points[:, 1] - G.y_min) / G.voxel_size).astype(int)
    cells = sorted(set(zip(rows.tolist(), cols.tolist(), strict=True)))
    s = G.max_points_per_pillar
    padded = np.full((len(cells), s, 4), np.nan, np.float32)  # padding is NaN: never read
    count = np.zeros(len(cells), np.int64)
    for i, cell in enumerate(cells):
        mine = points[(rows == cell[0]) & (cols == cell[1])][:s]
        padded[i, :len(mine), :3], padded[i, :len(mine), 3] = mine, 0.5
        count[i] = len(mine)
    return (torch.from_numpy(padded), torch.arange(len(cells)), torch.from_numpy(count),
            torch.tensor(cells, dtype=torch.int64))


def _refine(points, boxes, labels, foreground=None):
    padded, rows, count, coords = _pillars(points)
    fg = torch.ones(len(rows)) if foreground is None else foreground(coords)
    boxes = torch.tensor(np.asarray(boxes), dtype=torch.float32)
    n = len(boxes)
    return refine_boxes(G, padded, rows, count, coords, fg, 0.3, boxes, torch.linspace(0.9, 0.5, n),
                        torch.tensor(labels, dtype=torch.int32), torch.ones(n, dtype=torch.bool)).numpy()


def test_a_loose_vehicle_box_is_refit_to_the_heading_and_centre_of_its_outline():
    """A car at 30 degrees seen as an L; the network's box sits on the grid's axis, 0.3 m off: the refit
    box has the car's axis within the 3-degree step and its centre within 0.1 m."""
    truth = np.array([2.5, 3.5, 0.85, 4.5, 1.9, 1.6, math.radians(30.0)])
    points = _outline(truth[:2], truth[3], truth[4], truth[6])
    loose = truth.copy()
    loose[0] += 0.3
    loose[6] = 0.0
    out = _refine(points, [loose], [0])[0]
    assert abs(math.degrees(out[6]) - 30.0) <= 1.5
    assert np.hypot(*(out[:2] - truth[:2])) < 0.1
    assert np.allclose(out[2:6], loose[2:6])  # z and size stay the network's


def test_the_refit_keeps_the_front_the_network_gave():
    """The axis comes from the points, the front from the network: a box facing the other way keeps
    facing that way (210 degrees, not 30)."""
    truth = np.array([6.0, 4.0, 0.85, 4.5, 1.9, 1.6, math.radians(30.0)])
    points = _outline(truth[:2], truth[3], truth[4], truth[6])
    back = truth.copy()
    back[6] = math.radians(-170.0)
    out = _refine(points, [back], [0])[0]
    assert abs(math.degrees(out[6]) - -150.0) <= 1.5


def test_boxes_without_enough_points_and_other_classes_are_left_as_they_were():
    truth = np.array([6.0, 4.0, 0.85, 4.5, 1.9, 1.6, math.radians(30.0)])
    points = _outline(truth[:2], truth[3], truth[4], truth[6])
    far = [-6.0, -6.0, 0.85, 4.5, 1.9, 1.6, 0.0]  # no point near it
    low = [6.0, 4.0, 3.5, 4.5, 1.9, 0.4, 0.0]  # the points lie below its bottom
    walker = [6.0, 4.0, 0.85, 4.5, 1.9, 1.6, 0.0]  # on the points, but a pedestrian
    boxes = np.array([far, low, walker], np.float32)
    out = _refine(points, boxes, [0, 0, 1])
    assert np.array_equal(out, boxes)
    jump = [6.0 - MAX_SHIFT_M - 0.6, 4.0, 0.85, 4.5, 1.9, 1.6, 0.0]  # its refit would move it too far
    assert np.array_equal(_refine(points, [jump], [0]), np.array([jump], np.float32))
    few = points[:MIN_POINTS - 1]
    assert np.array_equal(_refine(few, [walker], [0]), np.array([walker], np.float32))


def test_only_the_points_of_foreground_pillars_count():
    """With no pillar marked foreground there is nothing to fit: the box stays."""
    truth = np.array([6.0, 4.0, 0.85, 4.5, 1.9, 1.6, math.radians(30.0)])
    points = _outline(truth[:2], truth[3], truth[4], truth[6])
    loose = truth.copy()
    loose[6] = 0.0
    out = _refine(points, [loose], [0], foreground=lambda coords: torch.full((len(coords),), 0.2))
    assert np.array_equal(out[0], loose.astype(np.float32))


def test_a_vehicle_seen_end_to_end_is_centred_on_the_middle_of_its_points():
    """Where the sensor lies within the points' extent along an axis (a car beside the ego, both ends
    seen), the centre sits on the middle of that extent, not a length from one end."""
    truth = np.array([0.5, 3.0, 0.85, 4.5, 1.9, 1.6, 0.0])
    points = _outline(truth[:2], truth[3], truth[4], truth[6], sides=("near_long",))
    loose = truth.copy()
    loose[:2] += [0.2, 0.2]
    out = _refine(points, [loose], [0])[0]
    assert np.hypot(*(out[:2] - truth[:2])) < 0.1
