"""The street's clutter (sim_config.Clutter, the "clutter" and "foliage" worlds): unlabelled hard negatives,
off the road, leaves that scatter, foliage that rays see through, the ego's own returns, and a validation
world that stays as it was."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
from lef_runtime.geometry import points_in_boxes
from lef_sim.sim import SimConfig, _render, simulate_sequence
from lef_sim.sim_config import WORLDS, Clutter, sensor_preset, world_clutter
from lef_sim.sim_lidar import RayGrid
from lef_sim.sim_world import World, build_world, ego_body
from lef_tools.clutter_vs_real import clutter_vs_real

REAL = Path(__file__).resolve().parents[3] / "shared" / "data" / "real"
KINDS = [f.name for f in dataclasses.fields(Clutter) if f.name.endswith("_per_100m")]


def test_the_clutter_world_keeps_the_labelled_objects_and_adds_unlabelled_returns():
    """Same seed, both worlds: the same labelled boxes, labels and tracks, and more points off them."""
    plain = simulate_sequence(4, 2).frames
    clutter = simulate_sequence(4, 2, SimConfig(clutter=WORLDS["clutter"])).frames
    for a, b in zip(plain, clutter, strict=True):
        assert np.array_equal(a.boxes, b.boxes) and np.array_equal(a.labels, b.labels)
        assert np.array_equal(a.track_ids, b.track_ids)
        off = [int((~points_in_boxes(f.points, f.boxes).any(axis=1) & (f.points[:, 2] > 0.3)).sum())
               for f in (a, b)]
        assert off[1] > off[0] * 1.05, off


@pytest.mark.parametrize("kind", KINDS)
def test_each_kind_adds_things_of_its_size_off_the_road(kind):
    """A world with one kind alone holds the plain world's scenery and then new boxes: upright things no
    taller than a pole, standing on the ground, none on the ego lane."""
    config = SimConfig(clutter=Clutter(**{kind: 20.0}))
    plain = build_world(np.random.default_rng(6), 5, SimConfig())
    world = build_world(np.random.default_rng(6), 5, config)
    n = len(plain.static_box)
    assert np.array_equal(world.static_box[:n], plain.static_box)
    new = world.static_box[n:]
    assert len(new) >= 10, len(new)
    bottom, top = new[:, 2] - new[:, 5] / 2, new[:, 2] + new[:, 5] / 2
    assert bottom.min() >= -1e-9 and top.max() <= 9.5
    assert new[:, 3:5].max() <= 3.0  # a hedge or a fence is many short boxes (rails <= 3 m), not one long one
    behind = (new[:, 0] > -40) & (new[:, 0] < 0)  # every road is straight behind its start (the margin)
    assert behind.any() and np.abs(new[behind, 1]).min() > 5.0  # beyond the kerbs (>= 5.3 m out)


def _one_box_world(box: list[float], scatter: float = 0.0, see_through: float = 0.0,
                   behind: list[float] | None = None) -> World:
    boxes = [box] + ([behind] if behind else [])
    return World(ego_poses=np.zeros((1, 3)), ego_speed=np.zeros(1), poses=np.zeros((1, 0, 3)),
                 speed=np.zeros((1, 0)), labels=np.zeros(0, np.int32), extents=np.zeros((0, 3)),
                 part_owner=np.zeros(0, np.int64), part_box=np.zeros((0, 7)), part_intensity=np.zeros(0),
                 part_plate=np.zeros(0, bool), static_box=np.array(boxes),
                 static_intensity=np.full(len(boxes), 0.2),
                 static_scatter=np.array([scatter] + [0.0] * (len(boxes) - 1)),
                 static_see_through=np.array([see_through] + [0.0] * (len(boxes) - 1)))


def test_leaves_return_from_inside_and_hard_things_from_their_face():
    """One box 10 m ahead, taller than the sensor (so no ray meets its top): with leaves' scatter most
    returns lie deeper than 0.1 m behind its near face; a hard box's lie on it (no range noise here)."""
    config = SimConfig(azimuth_steps=2000, range_noise=0.0, beam_dropout=0.0)
    rays = RayGrid(np.deg2rad(config.beam_elevations_deg()), config.azimuth_steps, config.sensor_height)
    ego = rays.cast(ego_body(config.sensor_height), np.inf)
    depth = []
    for scatter in (0.0, 0.3):
        world = _one_box_world([10.5, 0, 1.5, 1.0, 1.0, 3.0, 0.0], scatter=scatter)
        frame = _render(world, 0, rays, ego, np.random.default_rng(0), config)
        on = frame.points[(frame.points[:, 2] > 0.2) & (np.abs(frame.points[:, 1]) < 0.5)]
        depth.append(on[:, 0] - 10.0)
    assert len(depth[0]) > 50 and np.abs(depth[0]).max() < 1e-3
    assert np.mean(depth[1] > 0.1) > 0.5 and depth[1].max() <= 0.9 + 1e-6


@pytest.mark.parametrize("rate", [0.3, 2.0])
def test_see_through_foliage_returns_from_inside_with_the_share_its_rate_gives(rate):
    """A 1 m deep crown 10 m ahead, 1-3 m up, before a wall at 14 m: of the rays that cross it, about
    1 - exp(-rate) return from inside it, the rest from the wall behind; none return from in front of it
    or between it and the wall."""
    config = SimConfig(azimuth_steps=2000, range_noise=0.0, beam_dropout=0.0)
    rays = RayGrid(np.deg2rad(config.beam_elevations_deg()), config.azimuth_steps, config.sensor_height)
    ego = rays.cast(ego_body(config.sensor_height), np.inf)
    world = _one_box_world([10.5, 0, 2.0, 1.0, 2.0, 2.0, 0.0], see_through=rate,
                           behind=[14.5, 0, 2.5, 1.0, 8.0, 5.0, 0.0])
    frame = _render(world, 0, rays, ego, np.random.default_rng(0), config)
    p = frame.points
    cone = (np.abs(p[:, 1] / p[:, 0]) < 0.9 / 10.5) & (p[:, 0] > 1)  # the rays through the crown's middle
    cone &= (p[:, 2] - config.sensor_height) / p[:, 0] > (1.1 - config.sensor_height) / 10
    cone &= (p[:, 2] - config.sensor_height) / p[:, 0] < (2.9 - config.sensor_height) / 11
    x = p[cone, 0]
    inside, wall = (x > 10.0 - 1e-6) & (x < 11.0 + 1e-6), x > 14.0 - 1e-6
    assert len(x) > 200 and np.all(inside | wall)
    expected = 1 - np.exp(-rate)
    assert abs(inside.mean() - expected) < 0.06, (inside.mean(), expected)
    assert np.std(x[inside]) > 0.1  # spread through the crown, not on its face


def test_the_foliage_world_draws_see_through_crowns_and_shrubs_only():
    world = build_world(np.random.default_rng(6), 5, SimConfig(clutter=WORLDS["foliage"]))
    plain = build_world(np.random.default_rng(6), 5, SimConfig())
    new = slice(len(plain.static_box), None)
    assert np.all(world.static_see_through[:len(plain.static_box)] == 0)
    leaves = world.static_see_through[new] > 0
    assert leaves.sum() >= 20 and (~leaves).sum() < leaves.sum()  # the trunks are solid
    assert np.all(world.static_scatter[new][leaves] == 0)


def test_the_ego_returns_only_in_the_clutter_world():
    """A steep sensor (nuScenes' HDL-32E) sees the ego's body: no point inside the ego in the validation
    world, and about `ego_return_share` of the blocked rays return in the clutter world."""
    body = (ego_body(1.84, mirrors=True) + [0, 0, 0, 0.2, 0.2, 0.2, 0]).astype(np.float32)
    inside = []
    for clutter in (Clutter(), WORLDS["clutter"]):
        frame = simulate_sequence(2, 1, sensor_preset("hdl32e", clutter=clutter)).frames[0]
        inside.append(int(points_in_boxes(frame.points, body).any(axis=1).sum()))
    assert inside[0] == 0 and inside[1] > 1000, inside


def test_bad_clutter_and_unknown_worlds_are_refused():
    with pytest.raises(ValueError, match="bins_per_100m"):
        Clutter(bins_per_100m=-1.0)
    with pytest.raises(ValueError, match="ego_return_share"):
        Clutter(ego_return_share=1.5)
    with pytest.raises(ValueError, match="one of"):
        world_clutter("city")
    assert not WORLDS["validation"].any and WORLDS["clutter"].any


@pytest.mark.skipif(not REAL.is_dir(), reason=f"the shared real frames are not at {REAL}")
def test_clutter_vs_real_draws_the_kinds_beside_real_phantoms(tmp_path):
    report = clutter_vs_real(REAL, tmp_path)
    assert Path(report["picture"]).stat().st_size > 10_000
    shown = {thing["kind"] for thing in report["simulated"]}
    assert len(shown) == len(KINDS), shown
    assert report["real_phantoms"] and all(p["points"] > 0 for p in report["real_phantoms"])
