"""Property tests: voxelize, PointCloud2 decode/encode and Detector.step over random, adversarial input."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp
from lef_runtime.contract import Grid
from lef_runtime.errors import InputError
from lef_runtime.io.pointcloud2 import ROS_DATATYPES, decode_pointcloud2, encode_pointcloud2
from lef_runtime.voxelize import voxelize

# database=None: hermetic, nothing is written to .hypothesis/; derandomize: the same examples every run,
# so a failure in CI is the failure on every machine; failures print their example.
SETTINGS = settings(max_examples=60, deadline=None, database=None, derandomize=True,
                    suppress_health_check=[HealthCheck.too_slow])
DETECTOR_SETTINGS = settings(max_examples=25, deadline=None, database=None, derandomize=True,
                             suppress_health_check=[HealthCheck.too_slow,
                                                    HealthCheck.function_scoped_fixture])
GRIDS = [Grid(x_min=-3.2, x_max=3.2, y_min=-3.2, y_max=3.2, max_pillars=8, max_points_per_pillar=4,
              history_size=8, history_dim=4, max_boxes=4),
         Grid(x_min=-6.4, x_max=6.4, y_min=-6.4, y_max=6.4, z_min=-1.0, z_max=1.0, max_pillars=64,
              max_points_per_pillar=3, history_size=8, history_dim=4, max_boxes=4)]

special = st.sampled_from([np.nan, np.inf, -np.inf, 0.0, -0.0, 1e30, -1e30, 3.2, -3.2, 6.4, -6.4, 1.0, -1.0,
                           np.finfo(np.float32).max, np.finfo(np.float32).tiny])
coordinate = st.one_of(st.floats(-8, 8, width=32), special, st.floats(width=32))


@st.composite
def adversarial_points(draw) -> np.ndarray:
    """(N, 4..6) float32/float64 arrays: random, all identical, all in one pillar, NaN/Inf, huge, empty."""
    kind = draw(st.sampled_from(["random", "identical", "one_pillar", "empty", "special"]))
    cols = draw(st.integers(4, 6))
    dtype = draw(st.sampled_from([np.float32, np.float64]))
    n = draw(st.integers(0, 300))
    if kind == "empty":
        return np.zeros((0, cols), dtype)
    if kind == "identical":
        row = draw(hnp.arrays(np.float64, cols, elements=coordinate))
        with np.errstate(over="ignore"):
            return np.tile(row, (max(n, 1), 1)).astype(dtype)
    if kind == "one_pillar":
        seed = draw(st.integers(0, 2**32 - 1))
        rng = np.random.default_rng(seed)
        pts = np.zeros((max(n, 1), cols), dtype)
        pts[:, :2] = rng.uniform(0.0, 0.319, (len(pts), 2))
        pts[:, 2] = rng.uniform(-0.5, 0.5, len(pts))
        return pts
    elements = coordinate if kind == "special" else st.floats(-8, 8)
    values = draw(hnp.arrays(np.float64, (n, cols), elements=elements))
    with np.errstate(over="ignore"):
        return values.astype(dtype)  # float32: values beyond its range become +-Inf


@SETTINGS
@given(points=adversarial_points(), grid_index=st.integers(0, len(GRIDS) - 1))
def test_voxelize_never_raises_and_its_counts_add_up(points, grid_index):
    """Any (N, >=4) float array voxelizes without error, within the caps, with every row accounted for."""
    grid = GRIDS[grid_index]
    p = voxelize(points, grid)
    dropped = (p.dropped_nonfinite + p.dropped_out_of_range + p.dropped_point_overflow
               + p.dropped_pillar_overflow)
    assert p.points_in == len(points) == p.points_kept + dropped
    assert p.dropped_nonfinite == int((~np.isfinite(points[:, :4])).any(axis=1).sum())
    assert 0 <= p.num_pillars <= grid.max_pillars
    assert p.num_points.max(initial=0) <= grid.max_points_per_pillar
    assert p.num_pillars == int((p.num_points > 0).sum())
    assert p.pillars_dropped == p.pillars_total - p.num_pillars
    assert np.isfinite(p.points).all()
    valid = p.coords[: p.num_pillars]
    assert ((valid >= 0) & (valid < [grid.rows, grid.cols])).all()
    slot = np.arange(grid.max_points_per_pillar)[None, :]
    assert not p.points[slot >= p.num_points[:, None]].any() and not p.coords[p.num_pillars:].any()


def _msg(packed: dict) -> SimpleNamespace:
    """A decoded-message-like object from encode_pointcloud2's dict (fields as attribute objects)."""
    return SimpleNamespace(**{**packed, "fields": [SimpleNamespace(**f) for f in packed["fields"]]})


@SETTINGS
@given(points=hnp.arrays(np.float32, st.tuples(st.integers(1, 4), st.integers(0, 40), st.just(4)),
                         elements=st.floats(width=32, allow_nan=True)),
       big_endian=st.booleans(), row_padding=st.integers(0, 24), stamp=st.floats(0, 2e9))
def test_encode_then_decode_pointcloud2_gives_the_points_back_bit_for_bit(points, big_endian, row_padding,
                                                                          stamp):
    """encode -> decode_pointcloud2 returns every float32 bit pattern (NaN included), in any layout."""
    organised = points if points.shape[0] > 1 else points[0]
    packed = encode_pointcloud2(organised, "lidar", stamp, big_endian=big_endian, row_padding=row_padding)
    assert packed["row_step"] == packed["width"] * 16 + row_padding
    assert 0 <= packed["header"]["stamp"]["nanosec"] < 10**9
    decoded = decode_pointcloud2(_msg(packed))
    assert decoded.dtype == np.float32
    assert decoded.view(np.uint32).tobytes() == points.reshape(-1, 4).view(np.uint32).tobytes()


@st.composite
def packed_layouts(draw):
    """A PointCloud2 of random field order, datatypes, gaps, extra fields, row padding and byte order."""
    intensity_name = draw(st.sampled_from(["intensity", "reflectivity", "i", None]))
    names = ["x", "y", "z"] + ([intensity_name] if intensity_name else []) + draw(
        st.lists(st.sampled_from(["ring", "t", "ambient"]), unique=True, max_size=2))
    names = draw(st.permutations(names))
    types = {name: draw(st.sampled_from([7, 8] if name in "xyz" else list(ROS_DATATYPES))) for name in names}
    offsets, offset = {}, 0
    for name in names:
        offset += draw(st.integers(0, 3))  # gaps between fields
        offsets[name] = offset
        offset += np.dtype(ROS_DATATYPES[types[name]]).itemsize
    point_step = offset + draw(st.integers(0, 5))
    height, width = draw(st.integers(1, 3)), draw(st.integers(0, 20))
    row_step = point_step * width + draw(st.integers(0, 7))
    big = draw(st.booleans())
    seed = draw(st.integers(0, 2**32 - 1))
    return names, types, offsets, point_step, height, width, row_step, big, intensity_name, seed


@SETTINGS
@given(layout=packed_layouts())
def test_decode_pointcloud2_reads_x_y_z_intensity_from_any_packed_layout(layout):
    """Whatever the field order, datatypes, padding and byte order, decode gives x, y, z, intensity."""
    names, types, offsets, point_step, height, width, row_step, big, intensity_name, seed = layout
    rng = np.random.default_rng(seed)
    order = ">" if big else "<"
    buffer = bytearray(rng.integers(0, 256, row_step * height, dtype=np.uint8).tobytes())  # junk padding
    record = np.dtype({"names": names, "formats": [order + ROS_DATATYPES[types[n]] for n in names],
                       "offsets": [offsets[n] for n in names], "itemsize": point_step})
    values = {}
    for name in names:
        dtype = record[name]
        if dtype.kind == "f":
            values[name] = rng.normal(0, 50, (height, width)).astype(dtype)
        else:
            info = np.iinfo(dtype)
            values[name] = rng.integers(info.min, info.max, (height, width), endpoint=True).astype(dtype)
    for r in range(height):  # write each row's points over the junk, leaving gaps and row ends as they are
        row = np.ndarray((width,), dtype=record, buffer=buffer, offset=r * row_step)
        for name in names:
            row[name] = values[name][r]
    fields = [SimpleNamespace(name=n, offset=offsets[n], datatype=types[n]) for n in names]
    msg = SimpleNamespace(height=height, width=width, is_bigendian=big, point_step=point_step,
                          row_step=row_step, data=bytes(buffer), fields=fields)
    decoded = decode_pointcloud2(msg)
    assert decoded.shape == (height * width, 4) and decoded.dtype == np.float32
    for column, name in enumerate(["x", "y", "z", intensity_name]):
        if name is None:
            want = np.zeros(height * width, np.float32)
        else:
            want = values[name].reshape(-1).astype(np.float32)
        np.testing.assert_array_equal(decoded[:, column], want)


# --- Detector.step -----------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def detector(tmp_path_factory):
    """One Detector on tests/tiny_model.py's graph, reset by each example: every filled pillar joins its
    next history state, so the state fills whenever a frame has pillars (a random-weight model's never
    does, and the reset check below would hold whatever the loop did). These random poses and times
    reset every frame; the state fed back between frames is tested in test_detector.py."""
    from lef_runtime import Detector
    from tiny_model import write_model

    return Detector(write_model(tmp_path_factory.mktemp("tiny") / "tiny.onnx"))


def random_pose(rng: np.random.Generator, step_m: float) -> np.ndarray:
    """A rigid 4x4 pose: a random unit quaternion's rotation, a translation of up to `step_m` per axis."""
    q = rng.normal(size=4)
    w, x, y, z = q / np.linalg.norm(q)
    pose = np.eye(4)
    pose[:3, :3] = [[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                    [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                    [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]]
    pose[:3, 3] = rng.uniform(-step_m, step_m, 3)
    return pose


@st.composite
def frames(draw) -> list[tuple[np.ndarray, np.ndarray | None, float]]:
    """1-4 frames of random points (dtypes, widths, NaN/Inf rows, empty, one point, strided views),
    random rigid poses or None, strictly increasing timestamps."""
    seed = draw(st.integers(0, 2**32 - 1))
    rng = np.random.default_rng(seed)
    out, t = [], draw(st.floats(-1e6, 1e9))
    for _ in range(draw(st.integers(1, 4))):
        dtype = draw(st.sampled_from([np.float16, np.float32, np.float64]))
        cols = draw(st.integers(4, 6))
        n = draw(st.sampled_from([0, 1, 2, 50, 400, 3000]))
        view = draw(st.sampled_from(["contiguous", "row_stride", "fortran", "column_slice"]))
        base = rng.uniform(-8, 8, (2 * n, cols + 2))
        base[:, 3] = rng.uniform(0, draw(st.sampled_from([1.0, 255.0, 4096.0])), 2 * n)
        if n and draw(st.booleans()):
            rows = rng.choice(2 * n, size=max(1, n // 10), replace=True)
            bad = rng.choice([np.nan, np.inf, -np.inf, 1e300], len(rows))
            base[rows, rng.integers(0, 4, len(rows))] = bad
        with np.errstate(over="ignore"):
            base = base.astype(dtype)
        points = {"contiguous": np.ascontiguousarray(base[:n, :cols]), "row_stride": base[::2, :cols],
                  "fortran": np.asfortranarray(base[:n, :cols]), "column_slice": base[:n, 1:cols + 1]}[view]
        pose = None if draw(st.integers(0, 5)) == 0 else random_pose(rng, draw(st.sampled_from([0.1, 10.0])))
        t = t + draw(st.floats(1e-3, 1.0))
        out.append((points, pose, t))
    return out


@DETECTOR_SETTINGS
@given(sequence=frames())
def test_detector_step_on_random_valid_frames_returns_finite_detections_with_counts_adding_up(detector,
                                                                                              sequence):
    """Valid frames of any dtype, width, layout and content give finite detections, consistent diagnostics."""
    from lef_runtime import Detections

    grid = detector.grid
    detector.reset()
    for i, (points, pose, t) in enumerate(sequence):
        before = points.copy()
        result = detector.step(points, pose, t)
        assert isinstance(result, Detections)
        np.testing.assert_array_equal(points, before)  # the caller's array is never touched
        n = len(result.scores)
        assert result.boxes.shape == (n, 7) and result.labels.shape == (n,)
        assert np.isfinite(result.boxes).all() and np.isfinite(result.scores).all()
        assert ((result.labels >= 0) & (result.labels < len(result.class_names))).all()
        d = result.diagnostics
        assert d.points_in == len(points)
        xyzi = points[:, :4].astype(np.float32)
        finite = np.isfinite(xyzi).all(axis=1)
        assert d.points_dropped["nonfinite"] == int((~finite).sum())
        kept = d.points_in - sum(d.points_dropped.values())
        assert 0 <= kept <= grid.max_pillars * grid.max_points_per_pillar
        assert 0 <= d.pillars <= grid.max_pillars
        assert d.pillars <= kept <= d.pillars * grid.max_points_per_pillar
        assert d.columns_ignored == points.shape[1] - 4
        assert d.dtype_converted == (None if points.dtype == np.float32 else points.dtype.name)
        assert 0 <= d.history_size <= grid.history_size
        if i == 0:
            assert d.reset and d.reset_reason == "reset() called" and d.history_size == 0
        if pose is None and i > 0:
            assert d.reset and d.reset_reason.startswith("no pose")
        if d.reset:  # the tiny graph's state after a frame with pillars is not empty: a reset must drop it
            assert d.history_size == 0
        assert all(math.isfinite(v) and v >= 0 for v in d.latency_ms.values())


invalid_points = st.one_of(
    st.builds(lambda n: np.zeros((n, 3), np.float32), st.integers(0, 5)),  # too few columns
    st.builds(lambda n: np.zeros(n, np.float32), st.integers(0, 5)),  # 1-D
    st.builds(lambda n: np.zeros((n, 4, 1), np.float32), st.integers(0, 5)),  # 3-D
    st.builds(lambda n, dt: np.zeros((n, 4), dt), st.integers(0, 5),
              st.sampled_from([np.int32, np.int64, np.uint8, np.bool_, np.complex64, object])),
    st.just([[0.0, 0.0, 0.0, 0.0]]), st.just(None), st.just("points"))


@DETECTOR_SETTINGS
@given(points=invalid_points)
def test_detector_step_refuses_invalid_points_with_input_error_naming_points(detector, points):
    """Points that are not a float (N, >=4) array raise InputError naming the points, nothing else."""
    with pytest.raises(InputError, match="points"):
        detector.step(points, np.eye(4), 1.0)


@DETECTOR_SETTINGS
@given(timestamp=st.one_of(st.just(math.nan), st.just(math.inf), st.just(-math.inf), st.just(True),
                           st.just("1.0"), st.just(None), st.just(np.array([1.0]))))
def test_detector_step_refuses_an_invalid_timestamp_with_input_error(detector, timestamp):
    """A timestamp that is not a finite real number raises InputError naming the timestamp."""
    with pytest.raises(InputError, match="timestamp"):
        detector.step(np.zeros((1, 4), np.float32), np.eye(4), timestamp)


def _bad_poses() -> st.SearchStrategy:
    def scaled(s):
        pose = np.eye(4)
        pose[:3, :3] *= s
        return pose

    def sheared(s):
        pose = np.eye(4)
        pose[0, 1] = s
        return pose

    def with_value(i, j, v):
        pose = np.eye(4)
        pose[i, j] = v
        return pose

    def last_row(v):
        pose = np.eye(4)
        pose[3, 0] = v
        return pose

    return st.one_of(
        st.builds(scaled, st.floats(0.5, 0.99) | st.floats(1.01, 3.0)),
        st.builds(sheared, st.floats(0.01, 2.0)),
        st.builds(with_value, st.integers(0, 3), st.integers(0, 3),
                  st.sampled_from([np.nan, np.inf, -np.inf])),
        st.builds(last_row, st.floats(0.01, 5.0)),
        st.just(np.diag([1.0, 1.0, -1.0, 1.0])),  # a reflection
        st.just(np.zeros((4, 4))), st.just(np.eye(3)), st.just(np.eye(4)[:3]), st.just("identity"),
        st.just([[1, 0], [0, 1]]))


@DETECTOR_SETTINGS
@given(pose=_bad_poses())
def test_non_rigid_or_non_finite_pose_raises_input_error_naming_pose(detector, pose):
    """Scaled, sheared, reflected, non-finite or misshapen poses raise InputError whose name is "pose"."""
    with pytest.raises(InputError, match="pose") as caught:
        detector.step(np.zeros((1, 4), np.float32), pose, 1.0)
    assert caught.value.name == "pose"
