"""Points -> padded pillars. The one voxelizer: training data preparation and deployment both call it."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .contract import NUM_POINTS, PILLAR_COORDS, POINTS, Grid


@dataclass(frozen=True)
class Pillars:
    """A frame's padded pillars and what voxelization dropped.

    points (P, S, F) float32, num_points (P,) int32 (0 = padded), coords (P, 2) int32 (row, col).
    Padded slots are zero.
    """

    points: np.ndarray
    num_points: np.ndarray
    coords: np.ndarray
    points_in: int  # rows given
    dropped_nonfinite: int  # rows with NaN or Inf
    dropped_out_of_range: int  # finite rows outside the grid or the z range
    dropped_point_overflow: int  # points beyond S in a pillar (the farthest from the sensor go)
    dropped_pillar_overflow: int  # points of pillars beyond P (the farthest pillars go)
    pillars_total: int  # non-empty pillars before the cap
    pillars_dropped: int

    @property
    def num_pillars(self) -> int:
        return self.pillars_total - self.pillars_dropped

    @property
    def points_kept(self) -> int:
        return int(self.num_points.sum())

    def as_inputs(self) -> dict[str, np.ndarray]:
        return {POINTS: self.points, NUM_POINTS: self.num_points, PILLAR_COORDS: self.coords}


def voxelize(points: np.ndarray, grid: Grid) -> Pillars:
    """Group (N, F) float points into at most P pillars of at most S points, deterministically.

    Column order is `grid.point_features` (x, y, z, intensity, ...). Rows that are not finite, or lie
    outside [x_min, x_max) x [y_min, y_max) x [z_min, z_max), are dropped and counted. Inside a pillar
    the points nearest to the sensor (BEV distance to the vehicle origin) are kept first; pillars are
    ranked by their nearest point, so an overflow trims the far field. Ties break by input order.
    The caller has already checked the dtype and column count (see `Detector.step`).
    """
    p_cap, s_cap, f = grid.max_pillars, grid.max_points_per_pillar, len(grid.point_features)
    n_in = len(points)
    finite = np.isfinite(points).all(axis=1)
    pts = points[finite]
    col = np.floor((pts[:, 0] - grid.x_min) / grid.voxel_size)
    row = np.floor((pts[:, 1] - grid.y_min) / grid.voxel_size)
    inside = ((col >= 0) & (col < grid.cols) & (row >= 0) & (row < grid.rows)
              & (pts[:, 2] >= grid.z_min) & (pts[:, 2] < grid.z_max))
    pts, row, col = pts[inside], row[inside].astype(np.int64), col[inside].astype(np.int64)

    cell = row * grid.cols + col
    dist = np.hypot(pts[:, 0], pts[:, 1])
    order = np.lexsort((dist, cell))  # by cell, then nearest first; stable for ties
    cell_sorted = cell[order]
    starts = np.flatnonzero(np.r_[True, cell_sorted[1:] != cell_sorted[:-1]])
    counts = np.diff(np.r_[starts, len(cell_sorted)])
    rank = np.arange(len(cell_sorted)) - np.repeat(starts, counts)  # rank inside the pillar

    pillar_order = np.argsort(dist[order][starts], kind="stable")  # pillars by nearest point
    n_pillars = len(starts)
    kept_pillars = pillar_order[:p_cap]
    slot_of_pillar = np.full(n_pillars, -1, dtype=np.int64)
    slot_of_pillar[kept_pillars] = np.arange(len(kept_pillars))
    pillar_of_point = np.repeat(np.arange(n_pillars), counts)
    slot = slot_of_pillar[pillar_of_point]
    keep = (slot >= 0) & (rank < s_cap)

    out_points = np.zeros((p_cap, s_cap, f), dtype=np.float32)
    out_points[slot[keep], rank[keep]] = pts[order[keep], :f]
    num_points = np.zeros(p_cap, dtype=np.int32)
    num_points[: len(kept_pillars)] = np.minimum(counts[kept_pillars], s_cap)
    coords = np.zeros((p_cap, 2), dtype=np.int32)
    first = order[starts[kept_pillars]]
    coords[: len(kept_pillars), 0] = row[first]
    coords[: len(kept_pillars), 1] = col[first]

    in_dropped_pillars = int(counts.sum() - counts[kept_pillars].sum())
    return Pillars(
        points=out_points,
        num_points=num_points,
        coords=coords,
        points_in=n_in,
        dropped_nonfinite=int(n_in - finite.sum()),
        dropped_out_of_range=int(finite.sum() - inside.sum()),
        dropped_point_overflow=int(np.maximum(counts[kept_pillars] - s_cap, 0).sum()),
        dropped_pillar_overflow=in_dropped_pillars,
        pillars_total=n_pillars,
        pillars_dropped=max(n_pillars - p_cap, 0),
    )
