"""The synthetic LiDAR world: frames of a spinning LiDAR on an ego vehicle driving through simulated traffic.

`simulate_sequence(seed, num_frames)` draws a world (see `sim_world`) and ray-casts a LiDAR sweep in it
at every frame (see `sim_lidar`); `iter_sequence` yields the same frames one at a time. A seed fixes
everything: one `np.random.default_rng(seed)` draws the world, then each frame's noise, in order.
Frames follow docs/design.md §2: points and boxes in the vehicle frame of the ego pose, pose 4x4
vehicle-to-world, boxes [x, y, z_centre, length, width, height, heading], labels 0 vehicle,
1 pedestrian, 2 cyclist.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np
from lef_runtime.geometry import points_in_boxes, size_bucket, transform_boxes, wrap_angle, yaw_pose

from .sim_config import SimConfig
from .sim_lidar import Hits, RayGrid
from .sim_world import World, build_world, ego_body


@dataclass(frozen=True)
class Frame:
    """One LiDAR sweep and its ground truth. M = labelled objects within max_range (BEV) of the sensor."""

    points: np.ndarray  # (N, 4) float32 x, y, z, intensity in [0, 1], vehicle frame
    pose: np.ndarray  # (4, 4) float64 vehicle-to-world
    timestamp: float  # seconds, 1 / frame_rate apart, 0 at the first frame
    boxes: np.ndarray  # (M, 7) float32 x, y, z_centre, length, width, height, heading, vehicle frame
    labels: np.ndarray  # (M,) int32: 0 vehicle, 1 pedestrian, 2 cyclist
    track_ids: np.ndarray  # (M,) int64, stable over the sequence
    num_points: np.ndarray  # (M,) int32 points of this frame inside each box (geometry.points_in_boxes)
    speed: np.ndarray  # (M,) float32 ground speed m/s
    size_bucket: np.ndarray  # (M,) int32 from lef_runtime.geometry.size_bucket


@dataclass(frozen=True)
class Sequence:
    seed: int
    config: SimConfig
    frames: list[Frame]


def simulate_sequence(seed: int, num_frames: int, config: SimConfig | None = None) -> Sequence:
    """A whole sequence of `num_frames` frames, deterministic for `seed` (the same as `iter_sequence`)."""
    config = config or SimConfig()
    return Sequence(seed=seed, config=config, frames=list(iter_sequence(seed, num_frames, config)))


def iter_sequence(seed: int, num_frames: int, config: SimConfig | None = None) -> Iterator[Frame]:
    """Yield the frames of `simulate_sequence(seed, num_frames, config)` one at a time, made on demand."""
    config = config or SimConfig()
    if num_frames < 1:
        raise ValueError(f"num_frames must be at least 1, got {num_frames}")
    rng = np.random.default_rng(seed)
    world = build_world(rng, num_frames, config)
    rays = RayGrid(np.deg2rad(config.beam_elevations_deg()), config.azimuth_steps, config.sensor_height)
    ego = rays.cast(ego_body(config.sensor_height, mirrors=config.clutter.ego_return_share > 0), np.inf)
    tilt = ground_tilt(seed, config.max_tilt_deg)
    for k in range(num_frames):
        yield _render(world, k, rays, ego, rng, config, tilt)


def ground_tilt(seed: int, max_deg: float) -> np.ndarray | None:
    """(3, 3) the rotation of the world against the sensor for one sequence: a roll and a pitch drawn
    uniformly from +-max_deg by a generator of its own (the world and the noise stay those of `seed`);
    None where max_deg is 0."""
    if max_deg <= 0:
        return None
    roll, pitch = np.deg2rad(np.random.default_rng([seed, 11]).uniform(-max_deg, max_deg, 2))
    cr, sr, cp, sp = np.cos(roll), np.sin(roll), np.cos(pitch), np.sin(pitch)
    return np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]]) @ np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])


def _render(world: World, k: int, rays: RayGrid, ego: Hits, rng: np.random.Generator,
            config: SimConfig, tilt: np.ndarray | None = None) -> Frame:
    """Frame k of a world: ray-cast the sweep, add noise, dropout and intensity, and the ground truth.
    ego: the rays cast against the ego's own body, which blocks them; they return nothing (as in Waymo
    data), or, for a share `config.clutter.ego_return_share` drawn each frame, a point on the body.
    tilt (3, 3): the ground and every box centre (the ground truth's too) turned by it about the origin;
    the boxes stay upright."""
    ex, ey, eyaw = world.ego_poses[k]
    pose = yaw_pose(ex, ey, eyaw)
    to_vehicle = np.linalg.inv(pose)

    movers = world.poses[k]  # (N, 3)
    owner, part = world.part_owner, world.part_box
    c, s = np.cos(movers[owner, 2]), np.sin(movers[owner, 2])
    moving = part.copy()
    moving[:, 0] = movers[owner, 0] + c * part[:, 0] - s * part[:, 1]
    moving[:, 1] = movers[owner, 1] + s * part[:, 0] + c * part[:, 1]
    moving[:, 6] = movers[owner, 2]
    solid = world.static_see_through <= 0
    boxes = np.concatenate([world.static_box[solid], moving])  # (K, 7) world
    intensity = np.concatenate([world.static_intensity[solid], world.part_intensity])
    scatter = np.concatenate([world.static_scatter[solid], np.zeros(len(moving))])
    plate = np.concatenate([np.zeros(int(solid.sum()), dtype=bool), world.part_plate])
    reach = config.max_range + np.hypot(boxes[:, 3], boxes[:, 4])
    near = np.hypot(boxes[:, 0] - ex, boxes[:, 1] - ey) < reach
    boxes = transform_boxes(to_vehicle, boxes[near])
    intensity, plate, scatter = intensity[near], plate[near], scatter[near]

    if tilt is not None:
        boxes[:, :3] = boxes[:, :3] @ tilt.T
    hits = rays.cast(boxes, config.max_range, None if tilt is None else tilt[:, 2])
    ranges, leaf = hits.range, None
    if not solid.all():  # no draw in a world without see-through foliage
        ranges, leaf = _see_through(world, ~solid, to_vehicle, tilt, rays, hits.range, rng, config.max_range)
    ego_mask = ego.part >= 0
    keep = (ranges < config.max_range) & ~ego_mask & (rng.random(rays.num_rays) >= config.beam_dropout)
    own = None
    if config.clutter.ego_return_share > 0:  # no draw without it: the validation world's noise stays
        own = ego_mask & (rng.random(rays.num_rays) < config.clutter.ego_return_share)
        keep |= own
        ranges = np.where(own, ego.range, ranges)
    ray = np.flatnonzero(keep)
    distance = ranges[ray] + rng.normal(0.0, config.range_noise, len(ray))
    if scatter.any():  # leaves: the return comes from inside them (no draw in a world without any)
        hit = hits.part[ray]
        depth = np.where(hit >= 0, scatter[np.maximum(hit, 0)], 0.0)
        if own is not None:
            depth[own[ray]] = 0.0
        if leaf is not None:
            depth[leaf[ray] >= 0] = 0.0
        distance += np.minimum(rng.exponential(1.0, len(ray)), 3.0) * depth  # at most 3 means deep
    xyz = rays.directions[ray] * distance[:, None]
    xyz[:, 2] += config.sensor_height
    points = np.empty((len(ray), 4), dtype=np.float32)
    points[:, :3] = xyz
    points[:, 3] = _intensity(hits, ray, boxes, intensity, plate, rng)
    if own is not None:
        on_ego = own[ray]
        points[on_ego, 3] = rng.uniform(0.05, 0.4, int(on_ego.sum()))
    if leaf is not None:
        on_leaf = leaf[ray] >= 0
        value = world.static_intensity[~solid][leaf[ray][on_leaf]]
        points[on_leaf, 3] = np.clip(value + rng.normal(0.0, 0.03, int(on_leaf.sum())), 0.02, 1.0)
    if config.intensity_gamma != 1.0:  # no draw: the same returns, on another intensity scale
        points[:, 3] **= np.float32(config.intensity_gamma)

    in_range = np.hypot(world.poses[k, :, 0] - ex, world.poses[k, :, 1] - ey) <= config.max_range
    ids = np.flatnonzero(in_range)
    extent = world.extents[ids]
    gt = np.column_stack([world.poses[k, ids, :2], extent[:, 2] / 2, extent, world.poses[k, ids, 2]])
    gt = transform_boxes(to_vehicle, gt.reshape(-1, 7))
    if tilt is not None:
        gt[:, :3] = gt[:, :3] @ tilt.T
    gt[:, 6] = wrap_angle(gt[:, 6])
    gt = gt.astype(np.float32)
    # float32 rounding can carry a heading just below pi up to pi: keep it inside [-pi, pi)
    gt[:, 6] = np.clip(gt[:, 6], np.nextafter(np.float32(-np.pi), 0), np.nextafter(np.float32(np.pi), 0))
    return Frame(
        points=points, pose=pose, timestamp=k / config.frame_rate, boxes=gt,
        labels=world.labels[ids].copy(), track_ids=ids.astype(np.int64),
        num_points=_count_points(points, gt),
        speed=world.speed[k, ids].astype(np.float32), size_bucket=size_bucket(gt),
    )


def _see_through(world: World, foliage: np.ndarray, to_vehicle: np.ndarray, tilt: np.ndarray | None,
                 rays: RayGrid, ranges: np.ndarray, rng: np.random.Generator, max_range: float
                 ) -> tuple[np.ndarray, np.ndarray]:
    """The ranges of the rays with the see-through foliage (World.static_see_through) in front of what
    they hit: a ray that crosses a foliage box returns from inside it at an exponential depth of mean
    1 / rate, if that lies before the box's far side and before its solid hit; otherwise it goes on.
    Returns the (R,) ranges and (R,) the index among `foliage`'s boxes a ray returned from (-1: none)."""
    boxes = transform_boxes(to_vehicle, world.static_box[foliage])
    if tilt is not None:
        boxes[:, :3] = boxes[:, :3] @ tilt.T
    entry, leave, part = rays.chords(boxes, max_range)
    rate = world.static_see_through[foliage][np.maximum(part, 0)]
    depth = entry + rng.exponential(1.0, len(entry)) / rate
    inside = (part >= 0) & (depth < leave) & (depth < ranges)
    return np.where(inside, depth, ranges), np.where(inside, part, -1)


def _intensity(hits: Hits, ray: np.ndarray, boxes: np.ndarray, value: np.ndarray, plate: np.ndarray,
               rng: np.random.Generator) -> np.ndarray:
    """(n,) intensity in [0, 1] of the returns of rays `ray`: ground 0.05-0.15; a box its material value
    scaled by the incidence; number plates (on the front and rear faces of plated bodies) near 1."""
    part = hits.part[ray]
    on_box = part >= 0
    out = rng.uniform(0.05, 0.15, len(ray))
    p = part[on_box]
    local = hits.local[ray[on_box]]
    lit = value[p] * (0.5 + 0.5 * hits.cos_incidence[ray[on_box]]) + rng.normal(0.0, 0.02, len(p))
    height = local[:, 2] + boxes[p, 2]  # above the ground
    on_plate = (plate[p] & (np.abs(local[:, 0]) > boxes[p, 3] / 2 - 1e-6) & (np.abs(local[:, 1]) < 0.26)
                & (height > 0.35) & (height < 0.55))
    out[on_box] = np.where(on_plate, rng.uniform(0.9, 1.0, len(p)), lit)
    return np.clip(out, 0.0, 1.0)


def _count_points(points: np.ndarray, boxes: np.ndarray) -> np.ndarray:
    """(M,) int32 `points_in_boxes(points, boxes)` counts, each box tested only on points near it."""
    order = np.argsort(points[:, 0], kind="stable")
    xs = points[order, 0]
    reach = np.hypot(boxes[:, 3], boxes[:, 4]) / 2 + 0.01
    lo = np.searchsorted(xs, boxes[:, 0] - reach, side="left")
    hi = np.searchsorted(xs, boxes[:, 0] + reach, side="right")
    counts = np.zeros(len(boxes), dtype=np.int32)
    for b in range(len(boxes)):
        near = points[order[lo[b]:hi[b]]]
        near = near[np.abs(near[:, 1] - boxes[b, 1]) <= reach[b]]
        counts[b] = points_in_boxes(near, boxes[b:b + 1]).sum()
    return counts
