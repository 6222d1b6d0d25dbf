"""Training targets: heatmap peaks and which tokens regress which box, with what weight."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from lef_model.targets import INSIDE_WEIGHT, build_targets, token_centres
from lef_runtime.contract import Grid

GRID = Grid()


def _all_cells_near(x: float, y: float, radius: float) -> torch.Tensor:
    """Every cell whose centre lies within `radius` metres (BEV square) of (x, y), as (T, 2) rows, cols."""
    v = GRID.voxel_size
    cols = torch.arange(int((x - radius - GRID.x_min) / v), int((x + radius - GRID.x_min) / v) + 1)
    rows = torch.arange(int((y - radius - GRID.y_min) / v), int((y + radius - GRID.y_min) / v) + 1)
    r, c = torch.meshgrid(rows, cols, indexing="ij")
    return torch.stack([r.reshape(-1), c.reshape(-1)], dim=1)


def test_a_car_seen_only_on_its_side_has_a_peak_and_every_side_token_regresses_its_centre():
    """Tokens on the visible side only: the nearest gets heat 1, all of them regress the car with
    offsets that point at its centre, and their weights share INSIDE_WEIGHT."""
    car = torch.tensor([[10.0, 5.0, 0.8, 4.4, 1.9, 1.6, 0.0]])
    cells = _all_cells_near(10.0, 5.0, 3.0)
    xy = token_centres(GRID, cells)
    side = (xy[:, 1] - 5.0 > 0.6) & ((xy[:, 0] - 10.0).abs() < 2.2) & (xy[:, 1] - 5.0 < 0.95)
    coords = cells[side]
    t = build_targets(GRID, coords, torch.ones(len(coords), dtype=torch.bool), car, torch.tensor([0]), 0.32)
    assert len(coords) > 10 and (t.foreground == 1).all()
    assert t.heatmap[:, 0].max() == 1.0 and (t.heatmap[:, 1:] == 0).all()
    assert (t.regression_weight > 0).all()
    side_xy = token_centres(GRID, coords)
    centre = side_xy + t.regression[:, :2] * GRID.voxel_size
    torch.testing.assert_close(centre, car[:, :2].expand_as(centre), atol=1e-4, rtol=0)
    peak = t.heatmap[:, 0].argmax()
    off_peak = torch.arange(len(coords)) != peak
    torch.testing.assert_close(t.regression_weight[off_peak].sum(),
                               torch.tensor(INSIDE_WEIGHT * (len(coords) - 1) / len(coords)))


def test_tokens_outside_every_box_regress_only_near_a_centre_and_small_boxes_weigh_one_per_token():
    """Outside all boxes, only Gaussian values >= 0.5 regress; a pedestrian with two tokens gives each
    weight 1 (the per-box share is capped at 1), and a token far from everything has weight 0."""
    ped = torch.tensor([[-5.0, -5.0, 0.9, 0.8, 0.8, 1.8, 0.0]])
    cells = _all_cells_near(-5.0, -5.0, 2.0)
    t = build_targets(GRID, cells, torch.ones(len(cells), dtype=torch.bool), ped, torch.tensor([1]), 0.32)
    xy = token_centres(GRID, cells)
    inside = ((xy - ped[:, :2]).abs() <= 0.4).all(dim=1)
    assert 2 <= int(inside.sum()) <= 9
    assert (t.regression_weight[inside] >= min(1.0, INSIDE_WEIGHT / int(inside.sum())) - 1e-6).all()
    far = (xy - ped[:, :2]).abs().amax(dim=1) > 1.5
    assert far.any() and (t.regression_weight[far] == 0).all()
    assert (t.foreground[~inside] == 0).all() and (t.foreground[inside] == 1).all()


@pytest.mark.parametrize("heading", ["axis", "sincos"])
def test_the_corner_loss_is_zero_at_the_target_blind_to_a_half_turn_and_weighs_length_by_size(heading):
    """The decoded box's corners against its box's: zero for the target regression, also with the heading
    turned by 180 degrees; the same log-length error costs a 12 m bus more than three times what it costs
    a 4 m car (its corners move three times as far, and SmoothL1 is quadratic below 0.1 m). A quarter
    turn costs."""
    from lef_model.losses import corner_loss

    coords = _all_cells_near(0.0, 0.0, 3.0)
    valid = torch.ones(len(coords), dtype=torch.bool)

    def loss(length: float, change) -> float:
        boxes = torch.tensor([[0.0, 0.0, 0.8, length, 2.0, 1.6, 0.4]])
        t = build_targets(GRID, coords, valid, boxes, torch.tensor([0]), 0.32, heading=heading)
        reg = t.regression.clone()
        change(reg)
        return float(corner_loss(GRID, coords, reg, t))

    def turn(reg):  # 180 degrees: the direction's sign, or sin and cos of the heading
        if heading == "axis":
            reg[:, 8] *= -1
        else:
            reg[:, 6:8] *= -1

    def quarter(reg):  # 90 degrees: sin 2θ, cos 2θ negated, or (sin, cos) -> (cos, -sin)
        if heading == "axis":
            reg[:, 6:8] *= -1
        else:
            reg[:, 6:8] = torch.stack([reg[:, 7], -reg[:, 6]], dim=1)

    def longer(reg):
        reg[:, 3] += 0.1

    assert loss(4.0, lambda reg: None) < 1e-6 and loss(4.0, turn) < 1e-6
    assert loss(4.0, quarter) > 0.5
    car, bus = loss(4.0, longer), loss(12.0, longer)
    assert car > 0.05 and bus > 3.0 * car


@pytest.mark.parametrize("axis", [True, False])
def test_the_heading_encoding_decodes_to_the_heading_in_every_direction(axis):
    """encode_heading -> decode_heading returns every heading (the axis ones included, where 2θ wraps)
    within 1e-5 rad, in (-180, 180] degrees; the axis encoding's first two columns are the same for θ and
    θ + 180 degrees, and its direction tells them apart."""
    from lef_model.heads import REG_DIM, decode_heading, encode_heading

    theta = torch.cat([torch.linspace(-np.pi + 1e-4, np.pi, 721), torch.tensor([0.0, np.pi / 2, -np.pi / 2])])
    columns = encode_heading(theta, axis)
    reg = torch.cat([torch.zeros(len(theta), 6), columns], dim=1)
    assert reg.shape[1] == REG_DIM + int(axis)
    back = decode_heading(reg)
    error = torch.remainder(back - theta + np.pi, 2 * np.pi) - np.pi
    assert error.abs().max() < 1e-5
    assert (back > -np.pi - 1e-6).all() and (back <= np.pi + 1e-6).all()
    if axis:
        turned = encode_heading(torch.remainder(theta + 2 * np.pi, 2 * np.pi) - np.pi, axis)
        assert torch.allclose(turned[:, :2], columns[:, :2], atol=1e-5)
        middle = (theta.abs() - np.pi / 2).abs() > 1e-3  # away from the axis' own ends
        assert (turned[middle, 2] == -columns[middle, 2]).all()


def test_long_targets_stretch_the_heatmap_along_a_bus_but_not_a_car():
    """With a length divisor of 12 the Gaussian of a 12 m bus reaches 1.5 m along it at about 0.34 (0.07
    round), across it stays as it was, and a 4.4 m car's heatmap is unchanged."""
    coords = _all_cells_near(0.0, 0.0, 7.0)
    valid = torch.ones(len(coords), dtype=torch.bool)
    xy = token_centres(GRID, coords)

    def heat(box, divisor, x, y):
        t = build_targets(GRID, coords, valid, torch.tensor([box]), torch.tensor([0]), 0.32, divisor)
        return float(t.heatmap[((xy - torch.tensor([x, y])).abs() < 0.17).all(dim=1), 0].max())

    bus, car = [0.0, 0.0, 1.6, 12.0, 2.5, 3.2, 0.0], [0.0, 0.0, 0.8, 4.4, 1.9, 1.6, 0.0]
    assert heat(bus, 0.0, 1.5, 0.0) < 0.1 and 0.25 < heat(bus, 12.0, 1.5, 0.0) < 0.45
    assert heat(bus, 12.0, 0.0, 1.0) == pytest.approx(heat(bus, 0.0, 0.0, 1.0), rel=0.05)  # cells 0.16 m off
    for x, y in ((0.5, 0.0), (1.0, 0.3), (0.0, 0.6)):
        assert heat(car, 12.0, x, y) == heat(car, 0.0, x, y)


def test_a_box_whose_centre_lies_outside_the_grid_is_foreground_and_regressed_without_a_peak():
    """A bus cut by the grid's edge (a training crop): its tokens inside the grid are foreground and
    regress it, but no token takes the heatmap peak at the edge."""
    edge = GRID.x_max
    bus = torch.tensor([[edge + 2.0, 0.0, 1.6, 12.0, 2.5, 3.2, 0.0]])
    coords = _all_cells_near(edge - 2.0, 0.0, 1.1)
    coords = coords[coords[:, 1] < GRID.cols]
    valid = torch.ones(len(coords), dtype=torch.bool)
    t = build_targets(GRID, coords, valid, bus, torch.tensor([0]), 0.32, 12.0)
    assert (t.foreground == 1).all() and (t.regression_weight > 0).all()
    assert float(t.heatmap.max()) < 0.5
    inside = bus.clone()
    inside[0, 0] = edge - 1.0  # the same bus with its centre in the grid has its peak
    peak = build_targets(GRID, coords, valid, inside, torch.tensor([0]), 0.32, 12.0).heatmap.max()
    assert float(peak) == 1.0
