"""A spinning multi-beam LiDAR ray-cast against the ground plane z = 0 and heading-rotated boxes (numpy).

Rays form a (beam, azimuth) grid: ray r = beam * A + j has elevation `elevations[beam]` and azimuth
-pi + 2 pi j / A, and starts at the sensor (0, 0, sensor_height) of the vehicle frame. The sweep is
instantaneous. Ground hits are closed form; box hits use the slab method on (ray, box) pairs, where each
box is tested only against the rays of the beam range and azimuth sector it covers. Nearest hit wins, so
boxes occlude each other and their own far faces.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Hits:
    """Nearest surface of every ray; arrays have one row per ray (R = beams * azimuth_steps).

    range: (R,) float64 metres from the sensor, inf where nothing is hit.
    part: (R,) int64 index of the box hit, -1 for the ground or nothing.
    cos_incidence: (R,) float64 |cos| of the angle between the ray and the surface normal.
    local: (R, 3) float64 hit point in the hit box's frame (box centre origin, x along its heading);
        zero for ground hits.
    """

    range: np.ndarray
    part: np.ndarray
    cos_incidence: np.ndarray
    local: np.ndarray


class RayGrid:
    """The fixed ray geometry of one LiDAR; `cast` traces it against a set of boxes.

    elevations: (B,) radians, any order; azimuth_steps: A; sensor_height: metres above the ground.
    """

    def __init__(self, elevations: np.ndarray, azimuth_steps: int, sensor_height: float) -> None:
        self.elevations = np.asarray(elevations, dtype=np.float64)  # (B,)
        self.azimuth_steps = int(azimuth_steps)
        self.sensor_height = float(sensor_height)
        self.beam_order = np.argsort(self.elevations, kind="stable")  # beams by rising elevation
        self.sorted_elevations = self.elevations[self.beam_order]
        azimuths = -np.pi + 2 * np.pi * np.arange(self.azimuth_steps) / self.azimuth_steps  # (A,)
        cos_e, sin_e = np.cos(self.elevations), np.sin(self.elevations)
        self.directions = np.stack([  # (R, 3) unit vectors, beam-major
            (cos_e[:, None] * np.cos(azimuths)[None]).ravel(),
            (cos_e[:, None] * np.sin(azimuths)[None]).ravel(),
            np.repeat(sin_e, self.azimuth_steps),
        ], axis=1)
        self._dx, self._dy, self._dz = (np.ascontiguousarray(self.directions[:, i]) for i in range(3))
        with np.errstate(divide="ignore"):
            ground = np.where(self._dz < 0, -self.sensor_height / self._dz, np.inf)
        self.ground_range = ground  # (R,) distance to z = 0, inf for rays that never reach it

    @property
    def num_rays(self) -> int:
        return len(self._dz)

    def cast(self, boxes: np.ndarray, max_range: float, ground_normal: np.ndarray | None = None) -> Hits:
        """Trace every ray against the ground and (K, 7) boxes [x, y, z_centre, l, w, h, heading].

        Boxes are in the vehicle frame. Boxes farther than `max_range` (BEV) are skipped; ranges beyond
        `max_range` are still reported, the caller drops them. Boxes must not contain the sensor.
        ground_normal (3,): the ground is the plane through the origin with this unit normal (a sloped or
        crowned road, a car that rolls or pitches); None: z = 0.
        """
        n_rays = self.num_rays
        best, cos_inc = self.ground_range.copy(), np.abs(self._dz).copy()
        if ground_normal is not None:
            n = np.asarray(ground_normal, dtype=np.float64)
            towards = self.directions @ n  # (R,) < 0 where the ray heads down onto the plane
            with np.errstate(divide="ignore"):
                best = np.where(towards < 0, -self.sensor_height * n[2] / towards, np.inf)
            cos_inc = np.abs(towards)
        part = np.full(n_rays, -1, dtype=np.int64)
        local = np.zeros((n_rays, 3))
        pairs = self._slabs(boxes, max_range)
        if pairs is None:
            return Hits(best, part, cos_inc, local)
        box_of, ray, near, _, hit, enter, origin, direction = pairs
        np.minimum.at(best, ray, near)
        nearest = near == best[ray]
        win, ray_w, t_w = hit[nearest], ray[nearest], near[nearest]  # pairs holding their ray's nearest hit
        face = np.where(enter[0][win] == t_w, 0, np.where(enter[1][win] == t_w, 1, 2))  # slab entered last
        part[ray_w] = box_of[nearest]
        cos_inc[ray_w] = np.abs(np.choose(face, [d[win] for d in direction]))
        local[ray_w] = np.stack([o[win] + t_w * d[win] for o, d in zip(origin, direction, strict=True)], 1)
        return Hits(best, part, cos_inc, local)

    def chords(self, boxes: np.ndarray, max_range: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Where each ray enters and leaves the nearest-entered of (K, 7) boxes, ignoring the ground and
        any other box: (R,) entry and exit ranges (inf where the ray meets none) and (R,) int64 box index
        (-1). For see-through things (foliage) cast apart from the solid world."""
        entry, leave = np.full(self.num_rays, np.inf), np.full(self.num_rays, np.inf)
        part = np.full(self.num_rays, -1, dtype=np.int64)
        pairs = self._slabs(boxes, max_range)
        if pairs is None:
            return entry, leave, part
        box_of, ray, near, far, _, _, _, _ = pairs
        np.minimum.at(entry, ray, near)
        nearest = near == entry[ray]
        part[ray[nearest]] = box_of[nearest]
        leave[ray[nearest]] = far[nearest]
        return entry, leave, part

    def _slabs(self, boxes: np.ndarray, max_range: float) -> tuple | None:
        """The (ray, box) pairs where a ray meets a box in front of the sensor, by the slab method: box
        and ray index, entry and exit range, the pairs' positions among the candidates, and per candidate
        the three slabs' entry ranges, the ray's origin and direction in the box frame. None: no pair."""
        boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 7)
        box_of, ray = self._candidate_pairs(boxes, max_range)
        if len(ray) == 0:
            return None
        cx, cy, cz, length, width, height, yaw = boxes.T
        c, s = np.cos(yaw), np.sin(yaw)
        cb, sb = c[box_of], s[box_of]
        dx, dy = self._dx[ray], self._dy[ray]
        direction = (dx * cb + dy * sb, dy * cb - dx * sb, self._dz[ray])  # per pair, in the box frame
        origin = ((-(cx * c + cy * s))[box_of], (cx * s - cy * c)[box_of], (self.sensor_height - cz)[box_of])
        half = ((length / 2)[box_of], (width / 2)[box_of], (height / 2)[box_of])
        enter, leave = [], []
        with np.errstate(divide="ignore", invalid="ignore"):
            for o, d, h in zip(origin, direction, half, strict=True):  # the three slabs
                inverse = 1.0 / d
                t1, t2 = (-h - o) * inverse, (h - o) * inverse
                enter.append(np.minimum(t1, t2))
                leave.append(np.maximum(t1, t2))
        near = np.maximum(np.maximum(enter[0], enter[1]), enter[2])
        far = np.minimum(np.minimum(leave[0], leave[1]), leave[2])
        hit = np.flatnonzero((near <= far) & (near > 0))
        return box_of[hit], ray[hit], near[hit], far[hit], hit, enter, origin, direction

    def _candidate_pairs(self, boxes: np.ndarray, max_range: float) -> tuple[np.ndarray, np.ndarray]:
        """(box index, ray index) of every ray inside a box's beam range and azimuth sector."""
        cx, cy, cz, length, width, height, yaw = boxes.T
        c, s = np.cos(yaw), np.sin(yaw)
        lx, ly = np.abs(cx * c + cy * s), np.abs(cx * s - cy * c)  # sensor offset in the box frame
        gap_x, gap_y = np.maximum(lx - length / 2, 0), np.maximum(ly - width / 2, 0)
        d_min = np.hypot(gap_x, gap_y)  # BEV distance from the sensor to the footprint
        d_max = np.hypot(lx + length / 2, ly + width / 2)
        top, bottom = cz + height / 2 - self.sensor_height, cz - height / 2 - self.sensor_height
        e_hi = np.arctan2(top, np.where(top > 0, d_min, d_max))
        e_lo = np.arctan2(bottom, np.where(bottom < 0, d_min, d_max))
        b0 = np.searchsorted(self.sorted_elevations, e_lo, side="left")
        b1 = np.searchsorted(self.sorted_elevations, e_hi, side="right")

        corner_x = cx[:, None] + np.array([1, 1, -1, -1]) * (length / 2)[:, None] * c[:, None] \
            - np.array([1, -1, -1, 1]) * (width / 2)[:, None] * s[:, None]
        corner_y = cy[:, None] + np.array([1, 1, -1, -1]) * (length / 2)[:, None] * s[:, None] \
            + np.array([1, -1, -1, 1]) * (width / 2)[:, None] * c[:, None]
        centre_az = np.arctan2(cy, cx)
        delta = (np.arctan2(corner_y, corner_x) - centre_az[:, None] + np.pi) % (2 * np.pi) - np.pi
        steps = self.azimuth_steps / (2 * np.pi)
        a0 = np.floor((centre_az + delta.min(axis=1) + np.pi) * steps).astype(np.int64)
        a1 = np.ceil((centre_az + delta.max(axis=1) + np.pi) * steps).astype(np.int64)
        around = (gap_x == 0) & (gap_y == 0)  # sensor above the footprint: every azimuth
        n_az = np.where(around, self.azimuth_steps, np.minimum(a1 - a0 + 1, self.azimuth_steps))
        a0 = np.where(around, 0, a0)
        n_beam = np.where(d_min < max_range, np.maximum(b1 - b0, 0), 0)
        counts = n_beam * n_az
        box_of = np.repeat(np.arange(len(boxes)), counts)
        offset = np.arange(counts.sum()) - np.repeat(np.cumsum(counts) - counts, counts)
        n_az_t = n_az[box_of]
        beam = self.beam_order[b0[box_of] + offset // n_az_t]
        azimuth = (a0[box_of] + offset % n_az_t) % self.azimuth_steps
        return box_of, beam * self.azimuth_steps + azimuth
