"""Points -> padded pillars. The one voxelizer: training data preparation and deployment both call it."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from .contract import DT, NUM_POINTS, PILLAR_COORDS, POINTS, PREV_FROM_CUR, Grid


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


def graph_inputs(grid: Grid, pillars: Pillars, history: Mapping[str, np.ndarray] | None = None,
                 prev_from_cur: np.ndarray | None = None, dt: float = 0.0) -> dict[str, np.ndarray]:
    """Every input of one graph call: the pillars, the history state (empty where None) and the alignment
    to the previous frame (4x4 prev_from_cur, identity where None, and dt in seconds)."""
    return {**pillars.as_inputs(), **(grid.empty_state() if history is None else history),
            PREV_FROM_CUR: np.asarray(np.eye(4) if prev_from_cur is None else prev_from_cur, np.float32),
            DT: np.array([dt], dtype=np.float32)}


def voxelize(points: np.ndarray, grid: Grid) -> Pillars:
    """Group (N, F) float points into at most P pillars of at most S points, deterministically.

    Column order is `grid.point_features` (x, y, z, intensity, ...). Rows that are not finite, or lie
    outside [x_min, x_max) x [y_min, y_max) x [z_min, z_max), are dropped and counted. Inside a pillar
    the points nearest to the sensor (BEV distance to the vehicle origin) are kept first; pillars are
    ranked by their nearest point, so an overflow trims the far field. Ties break by input order for
    points (distances are compared at sub-micrometre resolution, see `_sort_by_cell_then_distance`) and
    by cell (row-major) for pillars. Only the first F columns are read (finiteness
    included). The range is tested in the points' dtype, the cell computed in float64. The caller has
    already checked the dtype and column count (see `Detector.step`).
    """
    p_cap, s_cap, f = grid.max_pillars, grid.max_points_per_pillar, len(grid.point_features)
    n_in = len(points)
    columns = np.ascontiguousarray(points[:, :f].T)  # (F, N): each column contiguous, fast to scan
    x, y, z = columns[0], columns[1], columns[2]
    # The range test compares exactly, against the bounds as the points' dtype writes them (a float32
    # -51.2 is at x_min, so in; a float32 51.2 is at x_max, so out). NaN and Inf fail it, so only the
    # columns after z need their own finiteness test. The cell is computed in float64: float32
    # arithmetic (NumPy 2 keeps Python-float operands weak) would round points just below x_max /
    # y_max out of the grid and move points across cell edges.
    lo = np.array([grid.x_min, grid.y_min, grid.z_min]).astype(points.dtype)
    hi = np.array([grid.x_max, grid.y_max, grid.z_max]).astype(points.dtype)
    inside = (x >= lo[0]) & (x < hi[0]) & (y >= lo[1]) & (y < hi[1]) & (z >= lo[2]) & (z < hi[2])
    for i in range(3, f):
        inside &= np.isfinite(columns[i])
    rows_in = np.flatnonzero(inside)  # input rows kept, in input order
    rows_out = np.flatnonzero(~inside)
    nonfinite = int(np.count_nonzero(~np.isfinite(columns[:, rows_out]).all(axis=0)))
    x, y = x[rows_in].astype(np.float64), y[rows_in].astype(np.float64)
    # row = floor((y - y_min)/v), col = floor((x - x_min)/v); the clip only catches the float32
    # rounding of the bounds (a float32 x_min lies a hair below x_min) and a quotient that rounds up
    # to the cell count for a point just below the upper edge.
    col = _cell_index(x, grid.x_min, grid.voxel_size, grid.cols)
    row = _cell_index(y, grid.y_min, grid.voxel_size, grid.rows)
    cell = row * grid.cols + col
    x *= x
    y *= y
    dist = np.sqrt(np.add(x, y, out=x), out=x)  # BEV distance to the vehicle origin
    order, cell_sorted = _sort_by_cell_then_distance(cell, dist, grid)
    first_of_cell = np.ones(len(cell_sorted), dtype=bool)  # empty when no point is inside
    np.not_equal(cell_sorted[1:], cell_sorted[:-1], out=first_of_cell[1:])
    starts = np.flatnonzero(first_of_cell)
    counts = np.diff(np.r_[starts, len(cell_sorted)])

    first = order[starts]  # each pillar's nearest point
    pillar_order = _stable_argsort(dist[first])  # pillars by nearest point, then cell
    n_pillars = len(starts)
    kept_pillars = pillar_order[:p_cap]
    # Sorted point i of a pillar starting at `start` is kept below start + min(count, S) (a pillar past
    # the cap keeps none) and lands in slot * S + (i - start) of the padded points.
    limit = starts.copy()
    limit[kept_pillars] += np.minimum(counts[kept_pillars], s_cap)
    offset = np.zeros(n_pillars, dtype=np.int64)
    offset[kept_pillars] = starts[kept_pillars] - np.arange(len(kept_pillars)) * s_cap
    keep = np.flatnonzero(np.arange(len(cell_sorted)) < np.repeat(limit, counts))

    # Rows move as one opaque 4F-byte item each: 1-D fancy indexing, several times faster than on
    # (n, F) float rows.
    row_item = np.dtype((np.void, 4 * f))
    source = np.ascontiguousarray(points[:, :f], dtype=np.float32).view(row_item)[:, 0]
    out_points = np.zeros(p_cap * s_cap, dtype=row_item)
    out_points[keep - np.repeat(offset, counts)[keep]] = source[rows_in[order[keep]]]
    out_points = out_points.view(np.float32).reshape(p_cap, s_cap, f)
    num_points = np.zeros(p_cap, dtype=np.int32)
    num_points[: len(kept_pillars)] = np.minimum(counts[kept_pillars], s_cap)
    coords = np.zeros((p_cap, 2), dtype=np.int32)
    first = first[kept_pillars]
    coords[: len(kept_pillars), 0] = row[first]
    coords[: len(kept_pillars), 1] = col[first]

    in_dropped_pillars = int(counts.sum() - counts[kept_pillars].sum())
    return Pillars(
        points=out_points,
        num_points=num_points,
        coords=coords,
        points_in=n_in,
        dropped_nonfinite=nonfinite,
        dropped_out_of_range=n_in - nonfinite - len(rows_in),
        dropped_point_overflow=int(np.maximum(counts[kept_pillars] - s_cap, 0).sum()),
        dropped_pillar_overflow=in_dropped_pillars,
        pillars_total=n_pillars,
        pillars_dropped=max(n_pillars - p_cap, 0),
    )


def _cell_index(v: np.ndarray, low: float, size: float, cells: int) -> np.ndarray:
    """floor((v - low) / size) clipped to [0, cells - 1], as int64; v (float64) is left untouched."""
    q = np.subtract(v, low)
    q /= size
    np.floor(q, out=q)
    np.clip(q, 0, cells - 1, out=q)
    return q.astype(np.int64)


def _sort_by_cell_then_distance(cell: np.ndarray, dist: np.ndarray, grid: Grid
                                ) -> tuple[np.ndarray, np.ndarray]:
    """The order of the points by cell, then BEV distance, then input index, and the cells in that
    order: one sort of a packed key.

    The key packs cell | distance | index into 63 bits; the keys are distinct, so the low bits of the
    sorted keys are the order and the high bits the cells. The distance is quantised to what bits are
    left (the grid's farthest corner over 2**bits: 0.3 um for 120k points on the default grid, 9 um
    for 4M); points closer than that in distance count as tied and keep their input order. A key that
    cannot give the distance 16 bits falls back to an exact lexsort.
    """
    n = len(cell)
    cell_bits = max(grid.rows * grid.cols - 1, 1).bit_length()
    index_bits = max(n - 1, 1).bit_length()
    dist_bits = 63 - cell_bits - index_bits
    if dist_bits < 16:
        order = np.lexsort((dist, cell))
        return order, cell[order]
    far = np.hypot(max(abs(grid.x_min), abs(grid.x_max)), max(abs(grid.y_min), abs(grid.y_max)))
    scale = (2**dist_bits - 1) / far
    key = np.minimum(dist * scale, 2**dist_bits - 1).astype(np.int64)
    key <<= index_bits
    key |= cell << (dist_bits + index_bits)
    key |= np.arange(n, dtype=np.int64)
    key.sort()
    return key & ((1 << index_bits) - 1), key >> (dist_bits + index_bits)


def _stable_argsort(values: np.ndarray) -> np.ndarray:
    """argsort with equal values in index order. NumPy's stable sort is several times slower than
    its default one, so it runs only when the values hold an exact tie."""
    order = np.argsort(values)
    ranked = values[order]
    if np.any(ranked[1:] == ranked[:-1]):
        return np.argsort(values, kind="stable")
    return order
