"""The voxelizer's contract: what is dropped and counted, what is kept first, cells, padding, determinism."""

from __future__ import annotations

import numpy as np
import pytest
from lef_runtime.contract import STACKED_POINT_FEATURES, Grid
from lef_runtime.voxelize import Pillars, voxelize

GRID = Grid()  # the default 102.4 m x 102.4 m grid, 0.32 m pillars, z in [-2, 4)
TINY = Grid(x_min=-3.2, x_max=3.2, y_min=-3.2, y_max=3.2, max_pillars=8, max_points_per_pillar=4,
            history_size=8, history_dim=4, max_boxes=4)


def cloud(rng: np.random.Generator, n: int, grid: Grid = GRID, margin: float = 0.0) -> np.ndarray:
    """(n, 4) float32 points uniform over the grid (widened by `margin` metres), z inside, intensity 0..1."""
    x = rng.uniform(grid.x_min - margin, grid.x_max + margin, n)
    y = rng.uniform(grid.y_min - margin, grid.y_max + margin, n)
    z = rng.uniform(grid.z_min, grid.z_max, n)
    return np.stack([x, y, z, rng.uniform(0, 1, n)], axis=1).astype(np.float32)


def dropped(p: Pillars) -> int:
    return p.dropped_nonfinite + p.dropped_out_of_range + p.dropped_point_overflow + p.dropped_pillar_overflow


def pillar_contents(p: Pillars) -> dict[tuple[int, int], np.ndarray]:
    """(row, col) -> that pillar's valid points, rows sorted lexicographically (order-free view)."""
    out = {}
    for i in range(p.num_pillars):
        pts = p.points[i, : p.num_points[i]]
        out[tuple(p.coords[i].tolist())] = pts[np.lexsort(pts.T[::-1])]
    return out


def test_nonfinite_rows_are_dropped_and_counted_exactly():
    """Every row with a NaN or +-Inf in any model column is dropped and counted once as nonfinite."""
    pts = cloud(np.random.default_rng(0), 200)
    pts[:, 3] = np.arange(200) + 1  # the intensity names the row
    bad = [3, 17, 50, 51, 199]
    pts[3, 0], pts[17, 1], pts[50, 2], pts[51, 3] = np.nan, np.inf, -np.inf, np.nan
    pts[199] = np.nan
    p = voxelize(pts, Grid(max_pillars=8192))
    assert (p.dropped_nonfinite, p.dropped_out_of_range, p.points_kept) == (len(bad), 0, 200 - len(bad))
    assert np.isfinite(p.points).all()
    kept_ids = set(p.points[..., 3][p.points[..., 3] > 0].astype(int).tolist())
    assert kept_ids == set(range(1, 201)) - {i + 1 for i in bad}


def test_out_of_range_rows_are_dropped_and_counted_exactly():
    """Finite rows beyond any of the six range edges are dropped and counted as out_of_range, exactly."""
    inside = cloud(np.random.default_rng(1), 100)
    outside = np.array([[-60, 0, 0, 0], [60, 0, 0, 0], [0, -52, 0, 0], [0, 52, 0, 0],
                        [0, 0, -2.5, 0], [0, 0, 4.5, 0], [1e30, 1e30, 0, 0]], dtype=np.float32)
    p = voxelize(np.concatenate([inside, outside]), GRID)
    assert (p.dropped_out_of_range, p.dropped_nonfinite, p.points_kept) == (len(outside), 0, 100)


@pytest.mark.parametrize("axis", [0, 1, 2])
def test_point_at_the_upper_edge_is_out_and_at_the_lower_edge_is_in(axis):
    """A point at exactly x_max (y_max, z_max) is out of range; one at exactly x_min (y_min, z_min) is in."""
    lo = (GRID.x_min, GRID.y_min, GRID.z_min)[axis]
    hi = (GRID.x_max, GRID.y_max, GRID.z_max)[axis]
    for dtype in (np.float32, np.float64):
        at_lo, at_hi = np.zeros((1, 4), dtype), np.zeros((1, 4), dtype)
        at_lo[0, axis], at_hi[0, axis] = lo, hi
        assert voxelize(at_lo, GRID).points_kept == 1, dtype
        p = voxelize(at_hi, GRID)
        assert (p.points_kept, p.dropped_out_of_range) == (0, 1), dtype


@pytest.mark.parametrize("grid", [GRID, TINY, Grid(x_min=-6.4, x_max=6.4, y_min=-6.4, y_max=6.4)])
def test_float32_point_just_below_the_upper_edge_stays_in_the_last_cell(grid):
    """The largest float32 below x_max (y_max) is inside [min, max) and lands in the last column (row)."""
    below_x = np.nextafter(np.float32(grid.x_max), np.float32(0))
    below_y = np.nextafter(np.float32(grid.y_max), np.float32(0))
    if below_x >= grid.x_max:  # x_max rounds down in float32: its neighbour below is the boundary itself
        below_x = np.nextafter(below_x, np.float32(0))
    if below_y >= grid.y_max:
        below_y = np.nextafter(below_y, np.float32(0))
    pts = np.array([[below_x, below_y, 0, 0]], dtype=np.float32)
    p = voxelize(pts, grid)
    assert (p.points_kept, p.dropped_out_of_range) == (1, 0)
    assert p.coords[0].tolist() == [grid.rows - 1, grid.cols - 1]


def test_coords_follow_the_design_cell_formula():
    """Each kept point's pillar is (floor((y - y_min)/v), floor((x - x_min)/v)) of its own float32 values."""
    pts = cloud(np.random.default_rng(2), 5000)
    grid = Grid(max_pillars=8192)
    p = voxelize(pts, grid)
    assert p.pillars_dropped == 0 and p.points_kept == 5000
    for i in range(p.num_pillars):
        xy = p.points[i, : p.num_points[i], :2].astype(np.float64)
        rows = np.floor((xy[:, 1] - grid.y_min) / grid.voxel_size)
        cols = np.floor((xy[:, 0] - grid.x_min) / grid.voxel_size)
        assert (rows == p.coords[i, 0]).all() and (cols == p.coords[i, 1]).all()


def test_points_on_cell_edges_go_to_the_upper_cell():
    """A point exactly on an interior cell edge belongs to the cell above it (floor, half-open cells)."""
    grid = Grid(x_min=-4.0, x_max=4.0, y_min=-4.0, y_max=4.0, voxel_size=0.25)  # edges exact in binary
    for dtype in (np.float32, np.float64):
        p = voxelize(np.array([[-3.0, 1.5, 0, 0], [-3.0 - 2**-20, 1.5 - 2**-20, 0, 0]], dtype=dtype), grid)
        assert p.num_pillars == 2
        assert sorted(p.coords[:2].tolist()) == [[21, 3], [22, 4]], dtype


def test_a_pillar_keeps_at_most_s_points_nearest_to_the_sensor_first():
    """A pillar of more than S points keeps the S nearest (BEV), in ascending distance, counting the rest."""
    rng = np.random.default_rng(3)
    n = 50
    pts = np.zeros((n, 4), dtype=np.float32)
    pts[:, 0] = 1.0 + rng.uniform(0, 0.25, n)  # one pillar: x in [0.96, 1.28), y in [0, 0.32)
    pts[:, 1] = rng.uniform(0.0, 0.3, n)
    pts[:, 3] = np.arange(n)
    p = voxelize(pts, TINY)
    s = TINY.max_points_per_pillar
    assert (p.num_pillars, p.num_points[0], p.dropped_point_overflow) == (1, s, n - s)
    dist = np.hypot(pts[:, 0].astype(np.float64), pts[:, 1].astype(np.float64))
    nearest = np.argsort(dist, kind="stable")[:s]
    np.testing.assert_array_equal(p.points[0, :, 3], pts[nearest, 3])


def test_pillar_overflow_keeps_the_nearest_pillars_and_trims_the_far_field():
    """With more than P non-empty pillars the P whose nearest point is closest are kept, not a random set."""
    rng = np.random.default_rng(4)
    pts = cloud(rng, 400, TINY)
    p = voxelize(pts, TINY)
    assert p.pillars_total > TINY.max_pillars and p.num_pillars == TINY.max_pillars
    assert p.pillars_dropped == p.pillars_total - TINY.max_pillars
    xy = pts[:, :2].astype(np.float64)
    cells = np.floor((xy[:, 1] - TINY.y_min) / 0.32) * TINY.cols + np.floor((xy[:, 0] - TINY.x_min) / 0.32)
    dist = np.hypot(xy[:, 0], xy[:, 1])
    nearest_of_cell = {c: dist[cells == c].min() for c in np.unique(cells)}
    ranked = sorted(nearest_of_cell, key=lambda c: (nearest_of_cell[c], c))
    kept = [int(r * TINY.cols + c) for r, c in p.coords[: p.num_pillars]]
    assert kept == [int(c) for c in ranked[: TINY.max_pillars]]  # slot order = distance order
    farthest_kept = max(nearest_of_cell[c] for c in kept)
    dropped_cells = set(nearest_of_cell) - set(kept)
    assert min(nearest_of_cell[c] for c in dropped_cells) >= farthest_kept
    in_dropped = sum(int((cells == c).sum()) for c in dropped_cells)
    assert p.dropped_pillar_overflow == in_dropped


def test_pillar_ties_break_by_cell_not_by_input_order():
    """Two pillars whose nearest points are equally far: the lower cell index wins, whatever the row order."""
    pts = np.array([[1.0, 1.0, 0, 1], [1.0, -1.0, 0, 2]], dtype=np.float32)
    grid = Grid(x_min=-3.2, x_max=3.2, y_min=-3.2, y_max=3.2, max_pillars=1, max_points_per_pillar=4,
                history_size=8, history_dim=4, max_boxes=4)
    for order in ([0, 1], [1, 0]):
        p = voxelize(pts[order], grid)
        assert p.points[0, 0, 3] == 2 and p.coords[0].tolist() == [6, 13]


def test_same_input_gives_bitwise_identical_output():
    """Voxelizing the same array twice gives identical arrays and counts, bit for bit."""
    pts = cloud(np.random.default_rng(5), 3000, TINY, margin=1.0)
    pts[::97, 1] = np.nan
    a, b = voxelize(pts, TINY), voxelize(pts.copy(), TINY)
    for name in ("points", "num_points", "coords"):
        assert getattr(a, name).tobytes() == getattr(b, name).tobytes()
    counts = ("points_in", "dropped_nonfinite", "dropped_out_of_range", "dropped_point_overflow",
              "dropped_pillar_overflow", "pillars_total", "pillars_dropped")
    assert [getattr(a, k) for k in counts] == [getattr(b, k) for k in counts]


def test_permuting_rows_changes_nothing_when_no_points_tie():
    """A random permutation of distinct-distance rows gives bitwise the same pillars, including overflow."""
    rng = np.random.default_rng(6)
    pts = cloud(rng, 600, TINY, margin=0.5)
    pts[::50, 0] = np.inf
    dist = np.hypot(pts[:, 0].astype(np.float64), pts[:, 1].astype(np.float64))
    assert len(np.unique(dist[np.isfinite(dist)])) == np.isfinite(dist).sum()
    a = voxelize(pts, TINY)
    for _ in range(3):
        b = voxelize(pts[rng.permutation(len(pts))], TINY)
        assert a.points.tobytes() == b.points.tobytes() and a.coords.tobytes() == b.coords.tobytes()
        assert a.num_points.tobytes() == b.num_points.tobytes()
        assert dropped(a) == dropped(b) and a.dropped_point_overflow == b.dropped_point_overflow


def test_permuting_rows_only_reorders_points_that_tie():
    """With points tied in distance (same x, y), a permutation may reorder them in a slot and nothing else."""
    rng = np.random.default_rng(7)
    base = cloud(rng, 30, TINY)
    pts = np.repeat(base, 3, axis=0)
    pts[:, 3] = rng.uniform(0, 1, len(pts))  # tied triples that differ in intensity and z
    pts[:, 2] = rng.uniform(0, 1, len(pts))
    grid = Grid(x_min=-3.2, x_max=3.2, y_min=-3.2, y_max=3.2, max_pillars=64, max_points_per_pillar=16,
                history_size=8, history_dim=4, max_boxes=4)
    a = voxelize(pts, grid)
    b = voxelize(pts[rng.permutation(len(pts))], grid)
    np.testing.assert_array_equal(a.coords, b.coords)
    np.testing.assert_array_equal(a.num_points, b.num_points)
    np.testing.assert_array_equal(a.points[..., :2], b.points[..., :2])  # the tie key is the same
    ca, cb = pillar_contents(a), pillar_contents(b)
    assert ca.keys() == cb.keys() and all(np.array_equal(ca[k], cb[k]) for k in ca)


def test_padded_point_slots_and_padded_pillars_are_zero():
    """Every slot beyond num_points, and every pillar beyond the last, is zero in points and coords."""
    pts = cloud(np.random.default_rng(8), 40, TINY) + np.float32(0.5)
    p = voxelize(pts, Grid(x_min=-3.2, x_max=3.2, y_min=-3.2, y_max=3.2, max_pillars=128,
                           max_points_per_pillar=6, history_size=8, history_dim=4, max_boxes=4))
    slot = np.arange(p.points.shape[1])[None, :]
    assert not p.points[slot >= p.num_points[:, None]].any()
    assert not p.coords[p.num_pillars:].any() and not p.num_points[p.num_pillars:].any()
    assert (p.num_points[: p.num_pillars] > 0).all()
    assert p.points[slot < p.num_points[:, None]][:, 3].min() > 0  # valid slots carry the real points


@pytest.mark.parametrize("points", [np.zeros((0, 4), np.float32), np.full((5, 4), np.nan, np.float32),
                                    np.full((5, 4), 100.0, np.float32)], ids=["empty", "all_nan", "all_out"])
def test_input_without_usable_points_gives_no_pillars(points):
    """No usable point (empty, all NaN, all out of range) gives no pillars, zero arrays, counts adding up."""
    p = voxelize(points, GRID)
    assert (p.num_pillars, p.pillars_total, p.pillars_dropped, p.points_kept) == (0, 0, 0, 0)
    assert not p.points.any() and not p.coords.any() and not p.num_points.any()
    assert p.points.shape == (GRID.max_pillars, GRID.max_points_per_pillar, 4)
    assert dropped(p) == p.points_in == len(points)


def test_extra_feature_columns_of_the_grid_pass_through():
    """A grid with a fifth feature (time lag) carries that column through to the pillars unchanged."""
    grid = Grid(point_features=STACKED_POINT_FEATURES, max_pillars=4096)
    rng = np.random.default_rng(9)
    pts = np.concatenate([cloud(rng, 500), rng.uniform(0, 0.5, (500, 1)).astype(np.float32)], axis=1)
    p = voxelize(pts, grid)
    assert p.points.shape[2] == 5 and p.points_kept == 500
    kept = p.points[np.arange(p.points.shape[1])[None] < p.num_points[:, None]]
    order_in, order_out = np.lexsort(pts.T[::-1]), np.lexsort(kept.T[::-1])
    np.testing.assert_array_equal(kept[order_out], pts[order_in])


def test_columns_beyond_the_grid_features_are_ignored_even_when_not_finite():
    """Columns past F are not copied and a NaN there does not drop the point (only model columns count)."""
    pts = np.concatenate([cloud(np.random.default_rng(10), 20), np.full((20, 2), np.nan, np.float32)], axis=1)
    p = voxelize(pts, GRID)
    assert (p.points.shape[2], p.points_kept, p.dropped_nonfinite) == (4, 20, 0)


def test_counts_add_up_on_a_simulated_frame_with_overflow():
    """On a simulated 100k-point frame: points_in = kept + nonfinite + out_of_range + both overflows."""
    sim = pytest.importorskip("lef_sim.sim", reason="the simulator is the root package's, not lef-runtime's")
    pts = sim.simulate_sequence(0, 1).frames[0].points.copy()
    pts[::1000, 2] = np.nan
    grid = Grid(max_pillars=4096, max_points_per_pillar=8)
    p = voxelize(pts, grid)
    assert p.points_in == len(pts) == p.points_kept + dropped(p)
    assert p.dropped_nonfinite == len(pts[::1000]) and p.pillars_dropped > 0 and p.dropped_point_overflow > 0
    assert p.num_pillars == grid.max_pillars and int((p.num_points > 0).sum()) == p.num_pillars
    assert p.num_points.max() <= grid.max_points_per_pillar
    kept_dist = np.hypot(p.points[..., 0], p.points[..., 1])[:, 0]  # each pillar's nearest point
    assert (np.diff(kept_dist) >= -1e-4).all()  # pillars are in ascending nearest-point distance


@pytest.mark.parametrize("grid", [GRID, Grid(x_min=-1e5, x_max=1e5, y_min=-1e5, y_max=1e5, voxel_size=0.005)])
def test_the_point_order_is_cell_then_distance_then_input_index(grid):
    """The packed-key sort (and, on a grid too fine to pack, its lexsort fallback) orders points by cell,
    then distance, then input index, exactly as a three-key lexsort does."""
    from lef_runtime.voxelize import _sort_by_cell_then_distance

    rng = np.random.default_rng(5)
    n = 20_000
    cell = rng.integers(0, 300, n).astype(np.int64)
    dist = np.round(rng.uniform(0, 70, n), 3)  # distances 1 mm apart or tied: ties fall back to the index
    want = np.lexsort((np.arange(n), dist, cell))
    order, cell_sorted = _sort_by_cell_then_distance(cell, dist, grid)
    np.testing.assert_array_equal(order, want)
    np.testing.assert_array_equal(cell_sorted, cell[want])


def test_the_stable_argsort_keeps_ties_in_index_order():
    from lef_runtime.voxelize import _stable_argsort

    rng = np.random.default_rng(6)
    distinct = rng.permutation(5000).astype(np.float64)
    tied = np.round(rng.uniform(0, 10, 5000), 1)  # about 100 distinct values: many exact ties
    for values in (distinct, tied, np.zeros(0)):
        np.testing.assert_array_equal(_stable_argsort(values), np.argsort(values, kind="stable"))
