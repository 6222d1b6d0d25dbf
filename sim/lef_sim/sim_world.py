"""The simulated world of one sequence: road, ego path, traffic, pedestrians, cyclists and static scenery.

Everything is in world coordinates (x, y on the ground, z up, metres). The road is the ego lane's
centreline, built from pieces of constant curvature; every other lane, kerb, sidewalk and building row
is a lateral offset d of it (d > 0 to the left). Movers follow directed polylines ("lanes") driven by
speed profiles ("flows": piecewise constant acceleration, speed clamped); a mover's position along its
lane is u0 + S(t) + A sin(S(t) / wavelength + phase), with S the distance its flow has covered, so
vehicles sharing a flow keep their order. Movers that would overlap the ego or an earlier mover while
in sensor range are removed, which leaves crossing traffic to pass when the ego is elsewhere.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from lef_runtime import contract
from scipy.spatial import cKDTree

from .sim_config import SimConfig

VEHICLE, PEDESTRIAN, CYCLIST = 0, 1, 2
EGO_BOX = contract.EGO_BOX  # ego footprint in its own frame: x centre, y centre, length, width
_SUBSTEPS = 4  # flow integration steps per frame
_ROAD_STEP = 1.0  # metres between road centreline samples
_MARGIN = 150.0  # road built beyond the ego's first and last positions


@dataclass(frozen=True)
class World:
    """A sequence's world; F frames, N labelled movers, P mover parts, S static boxes.

    ego_poses (F, 3) x, y, yaw; ego_speed (F,) m/s.
    poses (F, N, 3) x, y, yaw of each mover's box centre (BEV); speed (F, N) m/s.
    labels (N,) int32; extents (N, 3) length, width, height (the box's z centre is height / 2).
    part_owner (P,) int64 mover of each part; part_box (P, 7) the part in its mover's frame
    [x, y, z_centre, l, w, h, 0]; part_intensity (P,); part_plate (P,) bool: a body with number plates
    on its front and rear faces. static_box (S, 7) world boxes; static_intensity (S,); static_scatter (S,)
    the mean depth (m) a ray goes into a static box before it returns, exponentially drawn (leaves: a hedge
    returns from inside it, not from its face); 0, a hard surface, everywhere but the clutter's leaves.
    static_see_through (S,) for foliage that rays pass through (canopies, shrubs): the returns per metre of
    leaves a ray crosses, so that a ray returns from inside it with probability 1 - exp(-rate * chord) and
    otherwise goes on to what lies behind; 0, every box that stops its rays (the default).
    """

    ego_poses: np.ndarray
    ego_speed: np.ndarray
    poses: np.ndarray
    speed: np.ndarray
    labels: np.ndarray
    extents: np.ndarray
    part_owner: np.ndarray
    part_box: np.ndarray
    part_intensity: np.ndarray
    part_plate: np.ndarray
    static_box: np.ndarray
    static_intensity: np.ndarray
    static_scatter: np.ndarray
    static_see_through: np.ndarray | None = None  # None: all zeros

    def __post_init__(self) -> None:
        if self.static_see_through is None:
            object.__setattr__(self, "static_see_through", np.zeros(len(self.static_box)))


class _Lane:
    """A directed polyline; position, heading and road arclength by distance u along it."""

    def __init__(self, xy: np.ndarray, road_s: np.ndarray | None = None) -> None:
        self.xy = xy  # (n, 2)
        step = np.diff(xy, axis=0)
        self.arc = np.r_[0.0, np.cumsum(np.hypot(step[:, 0], step[:, 1]))]  # (n,)
        seg = np.unwrap(np.arctan2(step[:, 1], step[:, 0]))
        self.heading = np.r_[seg[0], (seg[1:] + seg[:-1]) / 2, seg[-1]]  # (n,) at the vertices
        self.road_s = road_s  # (n,) the road arclength of each vertex, for lanes offset from the road

    @property
    def length(self) -> float:
        return float(self.arc[-1])

    def at(self, u: np.ndarray) -> np.ndarray:
        """(..., 3) x, y, yaw at distances u (clamped to the lane's ends)."""
        return np.stack([np.interp(u, self.arc, self.xy[:, 0]), np.interp(u, self.arc, self.xy[:, 1]),
                         np.interp(u, self.arc, self.heading)], axis=-1)

    def s_of_u(self, u: float) -> float:
        return float(np.interp(u, self.arc, self.road_s))


@dataclass
class _Mover:
    lane: int
    flow: int
    u0: float
    label: int
    parts: np.ndarray  # (k, 8): x, y, z_centre, l, w, h, intensity, plate; extent centred on x, y = 0
    extent: tuple[float, float, float]
    amp: float = 0.0
    wavelength: float = 50.0
    phase: float = 0.0
    lateral: float = 0.0
    bounce: bool = False  # walks back and forth along its lane


def ego_body(sensor_height: float, mirrors: bool = False) -> np.ndarray:
    """(2, 7) boxes of the ego's body in its vehicle frame: bonnet-to-boot 1 m high and a cabin up to 1.5 m,
    scaled down to stay below a sensor mounted lower than 1.9 m; with `mirrors`, (4, 7): a wing mirror
    beside each front corner of the cabin."""
    cx, cy, length, width = EGO_BOX
    k = min(1.0, 0.8 * sensor_height / 1.5)
    body = [[cx, cy, 0.5 * k, length, width, 1.0 * k, 0.0],
            [cx - 0.4, cy, 1.25 * k, 2.2, width - 0.2, 0.5 * k, 0.0]]
    if mirrors:
        body += [[cx + 0.6, cy + side * (width / 2 + 0.1), 1.05 * k, 0.12, 0.2, 0.15 * k, 0.0]
                 for side in (-1, 1)]
    return np.array(body)


# ---------------------------------------------------------------- shapes


def _assemble(rng: np.random.Generator, pieces: list[tuple], paint: float, plate: int) -> tuple:
    """Pieces (x0, x1, width, z0, z1, intensity) -> (parts (k, 8), extent), centred on the overall extent."""
    p = np.array(pieces, dtype=np.float64)
    x_mid = (p[:, 0].min() + p[:, 1].max()) / 2
    parts = np.zeros((len(p), 8))
    parts[:, 0] = (p[:, 0] + p[:, 1]) / 2 - x_mid
    parts[:, 2] = (p[:, 3] + p[:, 4]) / 2
    parts[:, 3], parts[:, 4], parts[:, 5] = p[:, 1] - p[:, 0], p[:, 2], p[:, 4] - p[:, 3]
    parts[:, 6] = np.clip(p[:, 5] * paint + rng.normal(0, 0.02, len(p)), 0.02, 0.9)
    if plate >= 0:
        parts[plate, 7] = 1.0
    extent = (float(p[:, 1].max() - p[:, 0].min()), float(p[:, 2].max()), float(p[:, 4].max()))
    return parts, extent


def _vehicle(rng: np.random.Generator, large_share: float, parked: bool) -> tuple:
    """A car, van, box truck, semi-trailer, bus or (parked only) trailer, built from 2-3 boxes."""
    paint = rng.uniform(0.3, 1.0)
    if rng.random() < large_share:
        kind = rng.choice(["box_truck", "semi", "bus", "trailer"] if parked else ["box_truck", "semi", "bus"])
    else:
        kind = rng.choice(["car", "car", "car", "van"])
    if kind == "car":
        L, W, H = rng.uniform(3.5, 5.0), rng.uniform(1.65, 2.0), rng.uniform(1.4, 1.75)
        hb = rng.uniform(0.5, 0.6) * H
        pieces = [(-L / 2, L / 2, W, 0, hb, 0.5), (-0.35 * L, 0.2 * L, W - 0.25, hb, H, 0.2)]
    elif kind == "van":
        L, W, H = rng.uniform(5.0, 6.5), rng.uniform(1.9, 2.1), rng.uniform(2.0, 2.7)
        pieces = [(-L / 2, L / 2 - 0.9, W, 0, H, 0.5), (L / 2 - 0.9, L / 2, W - 0.1, 0, 1.1, 0.5)]
    elif kind == "box_truck":
        L, W, H = rng.uniform(7.5, 10.0), rng.uniform(2.3, 2.5), rng.uniform(3.0, 3.6)
        pieces = [(L / 2 - 2.3, L / 2, W - 0.1, 0, 2.7, 0.5), (-L / 2, L / 2 - 2.6, W, 0.5, H, 0.6)]
    elif kind == "semi":
        L, W, H = rng.uniform(13.0, 18.0), rng.uniform(2.5, 2.6), rng.uniform(3.8, 4.1)
        pieces = [(L / 2 - 3.0, L / 2, W - 0.1, 0, 3.3, 0.5), (-L / 2, L / 2 - 3.8, W, 1.1, H, 0.6),
                  (-L / 2 + 0.5, -L / 2 + 2.5, W - 0.2, 0, 1.1, 0.3)]
    elif kind == "bus":
        L, W, H = rng.uniform(10.0, 18.0), 2.55, rng.uniform(3.0, 3.3)
        if L > 14.0:  # articulated: two bodies and a bellows gap
            front = 0.55 * L
            pieces = [(L / 2 - front, L / 2, W, 0.3, H, 0.5), (-L / 2, L / 2 - front - 0.5, W, 0.3, H, 0.5)]
        else:
            pieces = [(-L / 2, L / 2, W, 0.3, H - 0.35, 0.5), (-L / 4, L / 4, W - 0.6, H - 0.35, H, 0.4)]
    else:  # trailer without a tractor
        L, W, H = rng.uniform(8.0, 14.0), 2.55, rng.uniform(3.8, 4.0)
        pieces = [(-L / 2, L / 2, W, 1.1, H, 0.6), (L / 2 - 2.5, L / 2 - 2.2, W - 0.4, 0, 1.1, 0.3),
                  (-L / 2 + 0.5, -L / 2 + 2.5, W - 0.2, 0, 1.1, 0.3)]
    plate = 0 if kind in ("car", "van", "box_truck", "semi") else -1
    return _assemble(rng, pieces, paint, plate)


def _pedestrian(rng: np.random.Generator) -> tuple:
    """Legs, torso and head."""
    k = rng.uniform(0.85, 1.1)
    pieces = [(-0.35 * k, 0.35 * k, 0.45 * k, 0, 0.85 * k, 0.5),
              (-0.15 * k, 0.2 * k, 0.65 * k, 0.85 * k, 1.5 * k, 0.6),
              (-0.1 * k, 0.15 * k, 0.25 * k, 1.5 * k, 1.8 * k, 0.4)]
    return _assemble(rng, pieces, rng.uniform(0.2, 0.7), -1)


def _cyclist(rng: np.random.Generator) -> tuple:
    """Bicycle, legs, torso and head."""
    L = rng.uniform(1.65, 1.9)
    pieces = [(-L / 2, L / 2, 0.25, 0, 1.0, 0.7), (-0.15, 0.25, 0.5, 0.5, 1.05, 0.5),
              (-0.35, 0.15, 0.55, 1.05, 1.55, 0.6), (-0.05, 0.2, 0.25, 1.5, 1.75, 0.4)]
    return _assemble(rng, pieces, rng.uniform(0.4, 0.9), -1)


# ---------------------------------------------------------------- road and flows


def _speed_profile(rng: np.random.Generator, n: int, dt: float, v0: float, v_max: float,
                   stops: bool) -> np.ndarray:
    """(n,) speeds on a grid of step dt: piecewise constant acceleration, clamped to [0, v_max]."""
    accel = np.empty(n)
    i = 0
    while i < n:
        mode = rng.choice(4, p=[0.4, 0.25, 0.2, 0.15] if stops else [0.5, 0.25, 0.25, 0.0])
        if mode == 3:  # brake to a halt and wait
            length, a = int((v_max / 2.0 + rng.uniform(1, 5)) / dt), -rng.uniform(2.0, 4.0)
        else:
            a = (0.0, rng.uniform(0.4, 2.0), rng.uniform(-2.5, -0.4))[mode]
            length = int(rng.uniform(1.5, 5.0) / dt)
        accel[i:i + length] = a
        i += length
    v = np.empty(n)
    speed = v0
    for k in range(n):
        v[k] = speed
        speed = min(max(speed + accel[k] * dt, 0.0), v_max)
    return v


def _road(rng: np.random.Generator, length: float) -> tuple[np.ndarray, list[tuple[float, float]]]:
    """Centreline samples (n, 4) s, x, y, heading from s = -_MARGIN, and the straight pieces (s0, s1)."""
    curvature, straights, s = [], [], 0.0
    n_back = int(_MARGIN / _ROAD_STEP)
    curvature.extend([0.0] * n_back)
    straights.append((-_MARGIN, 0.0))
    while s < length:
        kind = rng.choice(3, p=[0.5, 0.25, 0.25])
        if kind == 0:
            piece, kappa = rng.uniform(40, 160), 0.0
            straights.append((s, s + piece))
        elif kind == 1:
            piece, kappa = rng.uniform(30, 120), rng.uniform(-1 / 150, 1 / 150)
        else:  # a turn of 45 to 90 degrees on a 25-45 m radius
            radius = rng.uniform(25, 45)
            piece, kappa = radius * rng.uniform(np.pi / 4, np.pi / 2), rng.choice([-1, 1]) / radius
        curvature.extend([kappa] * int(round(piece / _ROAD_STEP)))
        s += int(round(piece / _ROAD_STEP)) * _ROAD_STEP
    kappa = np.array(curvature)
    heading = np.r_[0.0, np.cumsum(kappa * _ROAD_STEP)]
    mid = (heading[1:] + heading[:-1]) / 2
    x = np.r_[0.0, np.cumsum(np.cos(mid) * _ROAD_STEP)]
    y = np.r_[0.0, np.cumsum(np.sin(mid) * _ROAD_STEP)]
    x, y = x - x[n_back], y - y[n_back]  # the ego starts at the origin
    s_all = -_MARGIN + _ROAD_STEP * np.arange(len(heading))
    return np.stack([s_all, x, y, heading], axis=1), straights


def _offset(road: np.ndarray, d: float, reverse: bool = False) -> _Lane:
    """The road's centreline shifted by d to the left, optionally driven the other way."""
    xy = road[:, 1:3] + d * np.stack([-np.sin(road[:, 3]), np.cos(road[:, 3])], axis=1)
    s = road[:, 0]
    return _Lane(xy[::-1], s[::-1]) if reverse else _Lane(xy, s)


def _road_point(road: np.ndarray, s: float, d: float) -> tuple[np.ndarray, float]:
    """World xy and road heading at road arclength s, lateral offset d."""
    heading = float(np.interp(s, road[:, 0], road[:, 3]))
    xy = np.array([np.interp(s, road[:, 0], road[:, 1]), np.interp(s, road[:, 0], road[:, 2])])
    return xy + d * np.array([-np.sin(heading), np.cos(heading)]), heading


# ---------------------------------------------------------------- the world


def build_world(rng: np.random.Generator, num_frames: int, config: SimConfig) -> World:
    """Draw a sequence's world: ego path, movers and static scenery over `num_frames` frames."""
    dt = 1.0 / config.frame_rate / _SUBSTEPS
    n_fine = (num_frames - 1) * _SUBSTEPS + 1
    flows_v = [np.zeros(n_fine), _speed_profile(rng, n_fine, dt, rng.uniform(0, 15), 20.0, stops=True)]
    travel = float(np.sum(flows_v[1][:-1]) * dt)  # flow 0: standing still, flow 1: the ego
    road, straights = _road(rng, travel + _MARGIN)

    w = rng.uniform(3.2, 3.8)  # lane width
    n_same, n_opp = int(rng.integers(1, 3)), int(rng.integers(1, 3))
    left_edge = (n_same + n_opp - 0.5) * w
    kerbs = (-w / 2 - 3.7, left_edge + 3.7)  # bike lane 1.5 m and parking lane 2.2 m inside each kerb
    walk = rng.uniform(2.5, 5.0)  # sidewalk width
    crossings = [s0 + rng.uniform(25, s1 - s0 - 25) for s0, s1 in straights
                 if s1 - s0 > 60 and rng.random() < config.intersection_probability]
    cross_half = w + 1.5
    lanes: list[_Lane] = []
    movers: list[_Mover] = []

    def add_lane(lane: _Lane) -> int:
        lanes.append(lane)
        return len(lanes) - 1

    def add_flow(v0: float, v_max: float, stops: bool) -> int:
        flows_v.append(_speed_profile(rng, n_fine, dt, v0, v_max, stops))
        return len(flows_v) - 1

    def near_crossing(s: float, clear: float) -> bool:
        return any(abs(s - sx) < clear for sx in crossings)

    def fill_lane(lane: int, flow: int, per_100m: float, parked: bool, u_to: float,
                  row: bool = False) -> None:
        """Vehicles along a lane with random gaps (0.8-2.5 m in a `row`); a wobble bounded by the gaps keeps
        them apart."""
        u = rng.exponential(100 / per_100m)
        while u < u_to:
            parts, extent = _vehicle(rng, config.large_share, parked)
            gap = rng.uniform(0.8, 2.5) if row else 2.0 + rng.exponential(100 / per_100m)
            centre = u + extent[0] / 2
            road_side = lanes[lane].road_s is not None
            if not (parked and road_side and near_crossing(lanes[lane].s_of_u(centre), cross_half + 5)):
                amp = rng.uniform(0, min(2.0, 0.2 * gap)) if flow else 0.0
                movers.append(_Mover(lane, flow, centre, VEHICLE, parts, extent, amp, rng.uniform(20, 80),
                                     rng.uniform(0, 2 * np.pi), rng.uniform(-0.2, 0.2) if parked else 0.0))
            u += extent[0] + gap

    # Parked vehicles on both kerbs, facing the traffic of their side.
    for d, reverse in ((-w / 2 - 2.6, False), (left_edge + 2.6, True)):
        lane = add_lane(_offset(road, d, reverse))
        row = config.parked_row_share > 0 and rng.random() < config.parked_row_share  # no draw at 0
        fill_lane(lane, 0, config.parked_per_100m / 2, True, lanes[lane].length, row)

    # Moving traffic: the ego lane holds a leader and a follower on the ego's own flow; the other lanes
    # have flows of their own, so they overtake and are overtaken.
    ego_lane = add_lane(_offset(road, 0.0))
    for sign in (1, -1):
        parts, extent = _vehicle(rng, config.large_share, False)
        gap = rng.uniform(8, 35)
        u0 = _MARGIN + sign * (gap + extent[0] / 2 + 2.8)
        movers.append(_Mover(ego_lane, 1, u0, VEHICLE, parts, extent, rng.uniform(0, min(3.0, gap / 3)),
                             rng.uniform(30, 80), rng.uniform(0, 2 * np.pi)))
    traffic = [(i * w, False) for i in range(1, n_same)] + [((n_same + j) * w, True) for j in range(n_opp)]
    for d, reverse in traffic:
        lane = add_lane(_offset(road, d, reverse))
        flow = add_flow(rng.uniform(0, 15), rng.uniform(8, 20), True)
        fill_lane(lane, flow, config.vehicles_per_100m, False, lanes[lane].length)

    # Cyclists in the bike lanes, pedestrians on the sidewalks (a quarter of them standing).
    for d, reverse in ((-w / 2 - 0.75, False), (left_edge + 0.75, True)):
        lane = add_lane(_offset(road, d, reverse))
        count = rng.poisson(config.cyclists_per_100m / 2 * lanes[lane].length / 100)
        for u in rng.uniform(0, lanes[lane].length, count):
            parts, extent = _cyclist(rng)
            movers.append(_Mover(lane, add_flow(rng.uniform(2, 8), rng.uniform(3, 8), False), u, CYCLIST,
                                 parts, extent, lateral=rng.uniform(-0.3, 0.3)))
    for d in (kerbs[0] - walk / 2, kerbs[1] + walk / 2):
        for reverse in (False, True):
            lane = add_lane(_offset(road, d, reverse))
            count = rng.poisson(config.pedestrians_per_100m / 4 * lanes[lane].length / 100)
            for u in rng.uniform(0, lanes[lane].length, count):
                parts, extent = _pedestrian(rng)
                standing = rng.random() < 0.25
                flow = 0 if standing else add_flow(rng.uniform(0.3, 2.0), rng.uniform(0.5, 2.0), False)
                movers.append(_Mover(lane, flow, u, PEDESTRIAN, parts, extent,
                                     lateral=rng.uniform(-0.3, 0.3) * walk))

    # Intersections: cross traffic both ways, vehicles turning onto the road, pedestrians crossing it.
    cross_lines = []
    ticks = np.arange(-_MARGIN, _MARGIN + 1, _ROAD_STEP)[:, None]
    for sx in crossings:
        centre, heading = _road_point(road, sx, (kerbs[0] + kerbs[1]) / 2)
        along = np.array([np.cos(heading), np.sin(heading)])
        normal = np.array([-np.sin(heading), np.cos(heading)])
        cross_lines.append(centre + ticks * normal)
        for direction in (1, -1):  # driving on the right of the cross street
            lane = add_lane(_Lane(centre + direction * (w / 2 * along + ticks * normal)))
            fill_lane(lane, add_flow(rng.uniform(0, 12), rng.uniform(6, 15), True), config.vehicles_per_100m,
                      False, _MARGIN - 10)
        for _ in range(rng.poisson(config.turns_per_intersection)):
            lanes.append(_turn_lane(rng, road, sx, w, kerbs, n_same * w, normal))
            parts, extent = _vehicle(rng, config.large_share, False)
            movers.append(_Mover(len(lanes) - 1, add_flow(rng.uniform(0, 10), rng.uniform(5, 12), True),
                                 rng.uniform(0, _MARGIN), VEHICLE, parts, extent))
        for _ in range(rng.poisson(config.crossing_pedestrians)):
            s_walk = sx + rng.choice([-1, 1]) * (cross_half + rng.uniform(-1.0, 1.5))
            a, _ = _road_point(road, s_walk, kerbs[0] - walk / 2)
            b, _ = _road_point(road, s_walk, kerbs[1] + walk / 2)
            lane = add_lane(_Lane(np.linspace(a, b, 30)))
            parts, extent = _pedestrian(rng)
            flow = add_flow(rng.uniform(0.5, 1.8), 2.0, False)
            u0 = rng.uniform(0, 2 * lanes[lane].length)
            movers.append(_Mover(lane, flow, u0, PEDESTRIAN, parts, extent, bounce=True))

    flow_v = np.stack(flows_v)  # (n_flows, n_fine)
    covered = np.concatenate([np.zeros((len(flow_v), 1)),
                              np.cumsum((flow_v[:, 1:] + flow_v[:, :-1]) / 2 * dt, axis=1)], axis=1)
    dist, vel = covered[:, ::_SUBSTEPS], flow_v[:, ::_SUBSTEPS]  # (n_flows, F) at the frame times
    ego_poses = lanes[ego_lane].at(_MARGIN + dist[1])
    poses, speed = _trajectories(movers, lanes, dist, vel)
    keep = _collision_free(poses, np.array([m.extent[:2] for m in movers]).reshape(-1, 2), ego_poses,
                           config.max_range)
    kept = [m for m, k in zip(movers, keep, strict=True) if k]
    parts = np.concatenate([m.parts for m in kept])

    clear = [(_offset(road, (kerbs[0] + kerbs[1]) / 2).xy, (kerbs[1] - kerbs[0]) / 2 + 0.2)]
    clear += [(line, cross_half) for line in cross_lines]
    def at_crossing(s: float, half: float) -> bool:
        return near_crossing(s, cross_half + 3 + half)

    static_box, static_intensity, group, overhead = _scenery(rng, road, kerbs, walk, at_crossing, config)
    scatter, see_through = np.zeros(len(static_box)), np.zeros(len(static_box))
    if config.clutter.any:  # drawn last, so a world without clutter keeps every draw it had
        extra = _clutter(rng, road, kerbs, walk, at_crossing, config)
        extra[2][:] += group.max(initial=0) + 1
        static_box, static_intensity, group, overhead, scatter, see_through = (
            np.concatenate(pair) for pair in zip(
                (static_box, static_intensity, group, overhead, scatter, see_through), extra, strict=True))
    touching = np.zeros(group.max(initial=-1) + 1, dtype=bool)
    touching[group[_touches(static_box, clear) & ~overhead]] = True
    stay = ~touching[group]
    return World(
        ego_poses=ego_poses, ego_speed=vel[1].copy(), poses=poses[:, keep], speed=speed[:, keep],
        labels=np.array([m.label for m in kept], dtype=np.int32),
        extents=np.array([m.extent for m in kept]).reshape(-1, 3),
        part_owner=np.concatenate([np.full(len(m.parts), i) for i, m in enumerate(kept)]).astype(np.int64),
        part_box=np.concatenate([parts[:, :6], np.zeros((len(parts), 1))], axis=1),
        part_intensity=parts[:, 6], part_plate=parts[:, 7] > 0,
        static_box=static_box[stay], static_intensity=static_intensity[stay], static_scatter=scatter[stay],
        static_see_through=see_through[stay],
    )


def _turn_lane(rng: np.random.Generator, road: np.ndarray, sx: float, w: float, kerbs: tuple[float, float],
               opposite_d: float, normal: np.ndarray) -> _Lane:
    """A cross-street approach that turns onto the road, into the ego's direction or the opposite one.

    From the right kerb the approach runs along +normal at road arclength sx + w/2, from the left
    along -normal at sx - w/2; the turn is a quadratic Bezier whose control point is where the
    approach meets the target lane.
    """
    sign = 1 if rng.random() < 0.5 else -1  # +1: from the right side of the road
    s_entry, d_entry = sx + sign * w / 2, kerbs[0] if sign > 0 else kerbs[1]
    reverse = rng.random() < 0.5
    d_target = opposite_d if reverse else 0.0
    s_exit = s_entry + (-1 if reverse else 1) * abs(d_target - d_entry)
    entry, _ = _road_point(road, s_entry, d_entry)
    corner, _ = _road_point(road, s_entry, d_target)
    exit_xy, _ = _road_point(road, s_exit, d_target)
    inbound = entry - sign * np.arange(_MARGIN, 0, -_ROAD_STEP)[:, None] * normal
    b = np.linspace(0, 1, 20)[:, None]
    turn = (1 - b) ** 2 * entry + 2 * b * (1 - b) * corner + b ** 2 * exit_xy
    target = _offset(road, d_target, reverse)
    rest = target.xy[target.road_s < s_exit] if reverse else target.xy[target.road_s > s_exit]
    return _Lane(np.concatenate([inbound, turn, rest]))


def _trajectories(movers: list[_Mover], lanes: list[_Lane], dist: np.ndarray,
                  vel: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Poses (F, N, 3) x, y, yaw and ground speeds (F, N) of the movers from their flows' progress."""
    num_frames = dist.shape[1]
    poses = np.zeros((num_frames, len(movers), 3))
    speed = np.zeros((num_frames, len(movers)))
    for i, m in enumerate(movers):
        lane = lanes[m.lane]
        phase = dist[m.flow] / m.wavelength + m.phase
        u = m.u0 + dist[m.flow] + m.amp * (np.sin(phase) - np.sin(m.phase))
        rate = vel[m.flow] * (1 + m.amp / m.wavelength * np.cos(phase))
        back = np.zeros(num_frames, dtype=bool)
        if m.bounce:  # to and fro along the lane
            u = u % (2 * lane.length)
            back = u > lane.length
            u = np.where(back, 2 * lane.length - u, u)
        else:  # parked at the ends of the lane
            rate = np.where((u < 0) | (u > lane.length), 0.0, rate)
        pose = lane.at(u)
        pose[:, 2] += np.where(back, np.pi, 0.0)
        pose[:, :2] += m.lateral * np.stack([-np.sin(pose[:, 2]), np.cos(pose[:, 2])], axis=1)
        poses[:, i], speed[:, i] = pose, rate
    return poses, speed


def _collision_free(poses: np.ndarray, extents: np.ndarray, ego_poses: np.ndarray,
                    max_range: float) -> np.ndarray:
    """(N,) bool: movers kept, in order, so that no two kept ones (nor one and the ego) overlap in BEV at a
    frame where the later one is within range of the ego. poses (F, N, 3) x, y, yaw; extents (N, 2) l, w."""
    ego_cx, ego_cy, ego_l, ego_w = EGO_BOX
    c, s = np.cos(ego_poses[:, 2]), np.sin(ego_poses[:, 2])
    ego = np.stack([ego_poses[:, 0] + c * ego_cx - s * ego_cy, ego_poses[:, 1] + s * ego_cx + c * ego_cy,
                    ego_poses[:, 2]], axis=1)
    boxes = np.concatenate([ego[:, None], poses], axis=1)  # (F, 1 + N, 3)
    half = np.concatenate([[[ego_l / 2, ego_w / 2]], extents / 2 + 0.2])  # (1 + N, 2), with a margin
    radius = np.hypot(half[:, 0], half[:, 1])
    keep = np.zeros(len(half), dtype=bool)
    keep[0] = True
    for n in range(1, len(keep)):
        visible = np.hypot(*(boxes[:, n, :2] - ego[:, :2]).T) < max_range + 20  # (F,)
        others = np.flatnonzero(keep)
        a, b = boxes[visible, n], boxes[visible][:, others]  # (Fv, 3), (Fv, K, 3)
        close = np.hypot(*(a[:, None, :2] - b[..., :2]).transpose(2, 0, 1)) < radius[n] + radius[others]
        frame, other = np.nonzero(close)
        keep[n] = not _overlap(a[frame], np.broadcast_to(half[n], (len(frame), 2)), b[frame, other],
                               half[others[other]]).any()
    return keep[1:]


def _overlap(a: np.ndarray, half_a: np.ndarray, b: np.ndarray, half_b: np.ndarray) -> np.ndarray:
    """(T,) bool: BEV rectangles a and b overlap (separating axes). a, b (T, 3) x, y, yaw; half_* (T, 2)."""
    def axes(yaw: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return np.stack([np.cos(yaw), np.sin(yaw)], 1), np.stack([-np.sin(yaw), np.cos(yaw)], 1)

    ax, ay = axes(a[:, 2])
    bx, by = axes(b[:, 2])
    d = b[:, :2] - a[:, :2]
    separated = np.zeros(len(a), dtype=bool)
    for u in (ax, ay, bx, by):
        reach = (half_a[:, 0] * np.abs((ax * u).sum(1)) + half_a[:, 1] * np.abs((ay * u).sum(1))
                 + half_b[:, 0] * np.abs((bx * u).sum(1)) + half_b[:, 1] * np.abs((by * u).sum(1)))
        separated |= np.abs((d * u).sum(1)) > reach
    return ~separated


def _touches(boxes: np.ndarray, clear: list[tuple[np.ndarray, float]]) -> np.ndarray:
    """(S,) bool: a box footprint comes within a clear zone: polyline samples (n, 2) and a half width."""
    samples = np.concatenate([xy for xy, _ in clear])
    width = np.concatenate([np.full(len(xy), half) for xy, half in clear])
    c, s = np.cos(boxes[:, 6]), np.sin(boxes[:, 6])
    reach = np.hypot(boxes[:, 3], boxes[:, 4]) / 2 + width.max()
    out = np.zeros(len(boxes), dtype=bool)
    for i, near in enumerate(cKDTree(samples).query_ball_point(boxes[:, :2], reach)):
        if near:
            d = samples[near] - boxes[i, :2]
            gap_x = np.maximum(np.abs(d[:, 0] * c[i] + d[:, 1] * s[i]) - boxes[i, 3] / 2, 0)
            gap_y = np.maximum(np.abs(d[:, 1] * c[i] - d[:, 0] * s[i]) - boxes[i, 4] / 2, 0)
            out[i] = bool((np.hypot(gap_x, gap_y) < width[near]).any())
    return out


def _scenery(rng: np.random.Generator, road: np.ndarray, kerbs: tuple[float, float], walk: float,
             at_crossing, config: SimConfig) -> tuple[np.ndarray, ...]:
    """Buildings, walls, poles, signs, lamps, trees and bushes along both sides of the road.

    Returns (S, 7) world boxes, (S,) intensity, (S,) group (boxes of one thing share it: they are kept or
    dropped together) and (S,) overhead (a lamp arm, allowed above the road). `at_crossing(s, half)`
    says whether a thing of half length `half` at road arclength s would block a cross street.
    """
    boxes: list[list[float]] = []
    values: list[float] = []
    groups: list[int] = []
    overhead: list[bool] = []

    def put(s: float, d: float, size: tuple, z0: float, value: float, above: bool = False) -> None:
        """A box of size (l along the road, w across it, h) at road arclength s and offset d."""
        xy, heading = _road_point(road, s, d)
        boxes.append([xy[0], xy[1], z0 + size[2] / 2, size[0], size[1], size[2], heading])
        values.append(float(np.clip(value + rng.normal(0, 0.02), 0.02, 1.0)))
        groups.append(group)
        overhead.append(above)

    group = 0
    for side, kerb in ((-1, kerbs[0]), (1, kerbs[1])):
        front = kerb + side * walk  # back edge of the sidewalk
        s = road[0, 0]
        while s < road[-1, 0]:  # a row of buildings with gaps holding walls or bushes
            frontage = rng.uniform(8, 35)
            if at_crossing(s + frontage / 2, frontage / 2):
                s += 5.0
                continue
            setback, mid = rng.uniform(0.5, 5.0), s + frontage / 2
            group += 1
            if rng.random() < config.building_fill:
                depth = rng.uniform(8, 20)
                height = rng.uniform(4, 8) if rng.random() < 0.6 else rng.uniform(8, 25)
                d = front + side * (setback + depth / 2)
                put(mid, d, (frontage, depth, height), 0, rng.uniform(0.2, 0.45))
                if rng.random() < 0.5:  # a roof structure
                    roof = (0.5 * frontage, 0.5 * depth, rng.uniform(1, 3))
                    put(mid, d, roof, height, rng.uniform(0.2, 0.45))
            elif rng.random() < 0.5:
                wall = (frontage, 0.3, rng.uniform(1.0, 2.5))
                put(mid, front + side * setback, wall, 0, rng.uniform(0.2, 0.45))
            else:
                for _ in range(int(rng.integers(3, 8))):
                    put(s + rng.uniform(0, frontage), front + side * rng.uniform(0.5, setback + 2),
                        tuple(rng.uniform(0.4, 1.2, 3)), 0, rng.uniform(0.1, 0.3))
            s += frontage + rng.uniform(0, 6)
        s = road[0, 0] + rng.uniform(0, 10)
        while s < road[-1, 0]:  # poles with signs or lamp arms, and trees, on the kerb strip
            group += 1
            if not at_crossing(s, 1.0):
                d = kerb + side * 0.6
                if rng.random() < 0.6:
                    height = rng.uniform(5.5, 9)
                    put(s, d, (0.25, 0.25, height), 0, rng.uniform(0.3, 0.5))
                    if rng.random() < 0.4:  # a retro-reflective sign facing the traffic
                        put(s + 0.15, d, (0.05, 0.7, 0.7), rng.uniform(2.0, 2.6), rng.uniform(0.9, 0.98))
                    elif rng.random() < 0.5:  # a lamp arm over the road
                        arm = (0.15, 2.0, 0.15)
                        put(s, d - side * 1.0, arm, height - 0.2, rng.uniform(0.3, 0.5), above=True)
                else:
                    trunk = rng.uniform(2.0, 3.5)
                    put(s, d + side * 0.4, (0.3, 0.3, trunk), 0, rng.uniform(0.15, 0.3))
                    for _ in range(int(rng.integers(4, 9))):
                        leaves = tuple(rng.uniform(0.6, 1.6, 3))
                        put(s + rng.uniform(-1.5, 1.5), d + side * (0.4 + rng.uniform(0.0, 1.5)), leaves,
                            trunk + rng.uniform(0, 2.5), rng.uniform(0.1, 0.3))
            s += rng.exponential(100 / config.poles_per_100m)
    return (np.array(boxes).reshape(-1, 7), np.array(values), np.array(groups, dtype=np.int64),
            np.array(overhead, dtype=bool))


# ---------------------------------------------------------------- clutter (SimConfig.clutter)
# A thing is a list of parts (dx, dy, z0, l, w, h, value[, scatter[, see_through]]) in its own frame, x along
# the road (World.static_scatter and World.static_see_through; both 0 when left out).

LEAF_SCATTER = 0.3  # metres: the mean depth a ray goes into a hedge, a bush or a canopy before it returns


def _pole(rng: np.random.Generator) -> list[tuple]:
    width = rng.uniform(0.06, 0.4)
    height = float(np.exp(rng.uniform(np.log(1.0), np.log(9.0))))
    return [(0, 0, 0, width, width, height, rng.uniform(0.25, 0.6))]


def _sign_post(rng: np.random.Generator) -> list[tuple]:
    post, height = rng.uniform(0.05, 0.1), rng.uniform(2.0, 3.2)
    parts = [(0, 0, 0, post, post, height, rng.uniform(0.3, 0.5))]
    top = height
    for _ in range(int(rng.integers(1, 3))):  # plates facing the traffic, the backs dull
        w, h = rng.uniform(0.3, 0.9), rng.uniform(0.3, 0.9)
        shine = rng.uniform(0.85, 0.98) if rng.random() < 0.6 else rng.uniform(0.3, 0.5)
        parts.append((0.05, 0, max(top - h, 1.2), 0.03, w, h, shine))
        top -= h + 0.05
    return parts


def _bollards(rng: np.random.Generator) -> list[tuple]:
    n, gap = int(rng.integers(2, 9)), rng.uniform(1.2, 2.0)
    width, height, value = rng.uniform(0.12, 0.3), rng.uniform(0.6, 1.2), rng.uniform(0.3, 0.8)
    return [((i - (n - 1) / 2) * gap, 0, 0, width, width, height, value) for i in range(n)]


def _hydrant(rng: np.random.Generator) -> list[tuple]:
    body, height, value = rng.uniform(0.25, 0.35), rng.uniform(0.5, 0.8), rng.uniform(0.4, 0.8)
    return [(0, 0, 0, body, body, height, value), (0, 0, 0.35 * height, 0.15, body + 0.2, 0.12, value),
            (0, 0, height, 0.6 * body, 0.6 * body, 0.08, value)]


def _bins(rng: np.random.Generator) -> list[tuple]:
    size, height = rng.uniform(0.45, 0.8, 2), rng.uniform(0.8, 1.25)
    count = 1 if rng.random() < 0.6 else 2
    return [((i - (count - 1) / 2) * (size[0] + 0.1), 0, 0, size[0], size[1], height, rng.uniform(0.15, 0.5))
            for i in range(count)]


def _tree(rng: np.random.Generator) -> list[tuple]:
    trunk, height = rng.uniform(0.15, 0.5), rng.uniform(1.5, 3.5)
    parts = [(0, 0, 0, trunk, trunk, height + 0.5, rng.uniform(0.15, 0.3))]
    for _ in range(int(rng.integers(4, 11))):  # the canopy: leaf boxes around and above the trunk's top
        leaves = rng.uniform(0.5, 1.8, 3)
        parts.append((rng.uniform(-1.8, 1.8), rng.uniform(-1.8, 1.8), height + rng.uniform(0, 3.0), *leaves,
                      rng.uniform(0.1, 0.3), LEAF_SCATTER))
    return parts


def _hedge(rng: np.random.Generator) -> list[tuple]:
    """Segments 0.4-0.8 m long with jittered heights, depths and a tenth missing: leaves scatter."""
    length, depth, height = rng.uniform(2.0, 15.0), rng.uniform(0.5, 1.2), rng.uniform(0.6, 1.8)
    parts, x = [], -length / 2
    while x < length / 2:
        seg = rng.uniform(0.4, 0.8)
        if rng.random() > 0.1:
            parts.append((x + seg / 2, rng.uniform(-0.15, 0.15), 0, seg, depth * rng.uniform(0.7, 1.0),
                          max(0.3, height + rng.uniform(-0.25, 0.25)), rng.uniform(0.08, 0.3), LEAF_SCATTER))
        x += seg
    return parts


def _bush(rng: np.random.Generator) -> list[tuple]:
    return [(rng.uniform(-0.6, 0.6), rng.uniform(-0.4, 0.4), 0, *rng.uniform(0.3, 1.2, 2),
             rng.uniform(0.4, 1.6), rng.uniform(0.08, 0.3), LEAF_SCATTER)
            for _ in range(int(rng.integers(2, 7)))]


def _fence(rng: np.random.Generator) -> list[tuple]:
    """Posts every 1.5-3 m with 1-3 rails between them; a fifth of the sections (rails and posts) missing."""
    length, spacing, height = rng.uniform(4.0, 20.0), rng.uniform(1.5, 3.0), rng.uniform(1.0, 1.8)
    post, value, rails = rng.uniform(0.06, 0.12), rng.uniform(0.2, 0.6), int(rng.integers(1, 4))
    n = max(2, int(length / spacing) + 1)
    parts = []
    for i in range(n - 1):
        if rng.random() < 0.2:
            continue
        x0 = (i - (n - 1) / 2) * spacing
        parts.append((x0, 0, 0, post, post, height, value))
        for r in range(rails):
            rail = height * (r + 1) / (rails + 1)
            parts.append((x0 + spacing / 2, 0, rail, spacing - post, 0.04, 0.05, value))
    return parts


def _bicycle_rack(rng: np.random.Generator) -> list[tuple]:
    """1-6 bicycles side by side, across the thing's axis: two wheels, a frame and a handlebar each."""
    count, gap = int(rng.integers(1, 7)), rng.uniform(0.5, 0.8)
    parts = []
    for i in range(count):
        x, length, wheel = (i - (count - 1) / 2) * gap, rng.uniform(1.6, 1.85), rng.uniform(0.6, 0.7)
        value = rng.uniform(0.3, 0.8)
        for end in (-1, 1):
            parts.append((x, end * (length - wheel) / 2, 0, 0.05, wheel, wheel, value))
        parts.append((x, 0, 0.45, 0.06, 0.5 * length, 0.35, value))
        parts.append((x, 0.35 * length, 0.95, rng.uniform(0.45, 0.6), 0.05, 0.05, value))
    return parts


def _motorcycle(rng: np.random.Generator) -> list[tuple]:
    length, width, value = rng.uniform(1.7, 2.3), rng.uniform(0.6, 0.85), rng.uniform(0.3, 0.85)
    wheel = rng.uniform(0.5, 0.65)
    return [(end * (length - wheel) / 2, 0, 0, wheel, 0.15, wheel, value) for end in (-1, 1)] + [
        (0, 0, 0.3, 0.65 * length, 0.5 * width, rng.uniform(0.45, 0.65), value),
        (0.35 * length, 0, rng.uniform(0.95, 1.15), 0.1, width, 0.1, value)]


def _terrace(rng: np.random.Generator) -> list[tuple]:
    """2-6 café tables in a row along the building, 2-4 chairs each, a parasol over some."""
    count, gap = int(rng.integers(2, 7)), rng.uniform(1.3, 1.9)
    parts = []
    for i in range(count):
        x, top, value = (i - (count - 1) / 2) * gap, rng.uniform(0.6, 0.8), rng.uniform(0.2, 0.6)
        parts += [(x, 0, 0, 0.08, 0.08, 0.72, value), (x, 0, 0.72, top, top, 0.04, value)]
        for k in range(int(rng.integers(2, 5))):
            angle = k * np.pi / 2 + rng.uniform(-0.3, 0.3)
            cx, cy = x + 0.6 * np.cos(angle), 0.6 * np.sin(angle)
            parts += [(cx, cy, 0, 0.42, 0.42, 0.04, value), (cx, cy, 0.41, 0.42, 0.42, 0.04, value),
                      (cx + 0.2 * np.cos(angle), cy + 0.2 * np.sin(angle), 0.45, 0.04, 0.42, 0.45, value)]
        if rng.random() < 0.4:
            parts += [(x, 0, 0.76, 0.05, 0.05, 1.5, 0.5), (x, 0, 2.2, 2.0, 2.0, 0.25, rng.uniform(0.2, 0.6))]
    return parts


def _canopy(rng: np.random.Generator) -> list[tuple]:
    """A tree's crown that the rays see through: 4-12 volumes of leaves 0.8-2.5 m across, their bottoms
    1.0-4 m up, 0.08-0.6 returns per metre of leaves each (the rest of the rays go on behind them:
    sparse returns spread through the crown, as the real frames' foliage shows); a trunk under 70 %."""
    base = rng.uniform(1.0, 2.5)
    parts = []
    if rng.random() < 0.7:
        trunk = rng.uniform(0.12, 0.4)
        parts.append((0, 0, 0, trunk, trunk, base + 1.0, rng.uniform(0.15, 0.3)))
    for _ in range(int(rng.integers(4, 13))):
        parts.append((rng.uniform(-2.0, 2.0), rng.uniform(-1.2, 1.2), base + rng.uniform(0, 1.5),
                      *rng.uniform(0.8, 2.5, 3), rng.uniform(0.05, 0.5), 0.0, rng.uniform(0.08, 0.6)))
    return parts


def _shrub(rng: np.random.Generator) -> list[tuple]:
    """Shrubs the rays see into: 1-4 volumes of leaves from the ground, 0.8-3 m long, 0.5-2.5 m tall,
    0.4-1.5 returns per metre of leaves each."""
    return [(rng.uniform(-1.5, 1.5), rng.uniform(-0.3, 0.3), 0, rng.uniform(0.8, 3.0), rng.uniform(0.6, 1.6),
             rng.uniform(0.5, 2.5), rng.uniform(0.05, 0.5), 0.0, rng.uniform(0.4, 1.5))
            for _ in range(int(rng.integers(1, 5)))]


# kind: (density field of Clutter, shape, where it stands: the "kerb" strip or the "back" of the sidewalk)
_CLUTTER_KINDS = (
    ("poles_per_100m", _pole, "kerb"), ("sign_posts_per_100m", _sign_post, "kerb"),
    ("bollard_rows_per_100m", _bollards, "kerb"), ("hydrants_per_100m", _hydrant, "kerb"),
    ("bins_per_100m", _bins, "kerb"), ("trees_per_100m", _tree, "kerb"), ("hedges_per_100m", _hedge, "back"),
    ("bushes_per_100m", _bush, "back"), ("fences_per_100m", _fence, "back"),
    ("bicycle_racks_per_100m", _bicycle_rack, "kerb"), ("motorcycles_per_100m", _motorcycle, "kerb"),
    ("terraces_per_100m", _terrace, "back"), ("canopies_per_100m", _canopy, "kerb"),
    ("shrubs_per_100m", _shrub, "back"),
)


def _clutter(rng: np.random.Generator, road: np.ndarray, kerbs: tuple[float, float], walk: float,
             at_crossing, config: SimConfig) -> tuple[np.ndarray, ...]:
    """The street's hard negatives of `config.clutter` along both sides, as `_scenery` returns its things:
    (S, 7) world boxes, (S,) intensity, (S,) group (one a thing) and (S,) overhead (all False), then (S,)
    the scatter depth of each box (World.static_scatter) and its see-through rate (World.static_see_through).

    "kerb" things stand on the sidewalk's kerb strip, "back" things along the back of the sidewalk; a thing
    that reaches the road (or a crossing) is dropped whole by the caller, like any scenery."""
    boxes: list[list[float]] = []
    values: list[float] = []
    groups: list[int] = []
    scatter: list[float] = []
    see_through: list[float] = []
    group = 0
    s_lo, s_hi = float(road[0, 0]), float(road[-1, 0])
    for name, shape, where in _CLUTTER_KINDS:
        density = getattr(config.clutter, name)
        if density <= 0:
            continue
        for side, kerb in ((-1, kerbs[0]), (1, kerbs[1])):
            count = rng.poisson(density * (s_hi - s_lo) / 100)
            for s in rng.uniform(s_lo, s_hi, count):
                parts = np.array([(*part, 0.0, 0.0)[:9] for part in shape(rng)], dtype=np.float64)
                parts = parts.reshape(-1, 9)
                if not len(parts):  # a fence whose every section is missing
                    continue
                half = float(np.max(np.abs(parts[:, 1]) + parts[:, 4] / 2))  # reach across the road
                if at_crossing(float(s), float(np.max(np.abs(parts[:, 0]) + parts[:, 3] / 2))):
                    continue
                if where == "kerb":
                    d = kerb + side * (0.4 + half + rng.uniform(0.0, 0.5))
                else:
                    d = kerb + side * max(0.4 + half, walk - half - rng.uniform(0.0, 0.4))
                group += 1
                centre, heading = _road_point(road, float(s), d)
                c, sn = np.cos(heading), np.sin(heading)
                for dx, dy, z0, length, width, height, value, depth, rate in parts:
                    boxes.append([centre[0] + c * dx - sn * dy, centre[1] + sn * dx + c * dy, z0 + height / 2,
                                  length, width, height, heading])
                    values.append(float(np.clip(value + rng.normal(0, 0.02), 0.02, 1.0)))
                    groups.append(group)
                    scatter.append(depth)
                    see_through.append(rate)
    return (np.array(boxes).reshape(-1, 7), np.array(values), np.array(groups, dtype=np.int64),
            np.zeros(len(boxes), dtype=bool), np.array(scatter), np.array(see_through))
