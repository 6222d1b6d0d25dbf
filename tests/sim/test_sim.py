"""The synthetic LiDAR world: determinism, frames, ray casting and ground truth."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from lef_runtime.geometry import points_in_boxes, transform_points
from lef_sim.sim import Frame, SimConfig, iter_sequence, simulate_sequence
from lef_sim.sim_config import SENSOR_PRESETS, sensor_preset
from lef_sim.sim_lidar import RayGrid
from lef_sim.sim_world import build_world, ego_body
from scipy.spatial import cKDTree

FAST = SimConfig(azimuth_steps=500)  # a quarter of the rays: same world, coarser sweep


@pytest.fixture(scope="module")
def sequences() -> list:
    """Three short sequences at the coarse sweep, shared by the read-only checks."""
    return [simulate_sequence(seed, 4, FAST) for seed in (0, 1, 2)]


def _same_frame(a: Frame, b: Frame) -> bool:
    return all(np.array_equal(getattr(a, f.name), getattr(b, f.name)) for f in dataclasses.fields(Frame))


def test_a_seed_gives_bitwise_identical_frames_and_iter_matches_simulate():
    """Two runs of one seed agree bit for bit, and iter_sequence yields simulate_sequence's frames."""
    first = simulate_sequence(7, 3, FAST)
    again = simulate_sequence(7, 3, FAST)
    lazy = list(iter_sequence(7, 3, FAST))
    assert all(_same_frame(a, b) for a, b in zip(first.frames, again.frames, strict=True))
    assert all(_same_frame(a, b) for a, b in zip(first.frames, lazy, strict=True))


def test_different_seeds_give_different_worlds(sequences):
    """Seeds 0 and 1 differ in points and in ground truth."""
    a, b = sequences[0].frames[0], sequences[1].frames[0]
    assert not np.array_equal(a.points[:1000], b.points[:1000])
    assert a.boxes.shape != b.boxes.shape or not np.array_equal(a.boxes, b.boxes)


def test_frame_arrays_have_the_documented_layout(sequences):
    """Shapes, dtypes, ranges: points within max_range, intensity in [0, 1], headings in [-pi, pi)."""
    for frame in sequences[0].frames:
        m = len(frame.boxes)
        assert frame.points.dtype == np.float32 and frame.points.shape[1] == 4
        assert frame.pose.shape == (4, 4) and frame.pose.dtype == np.float64
        assert frame.boxes.dtype == np.float32 and frame.boxes.shape == (m, 7)
        assert frame.labels.dtype == np.int32 and frame.track_ids.dtype == np.int64
        assert frame.num_points.dtype == np.int32 and frame.speed.dtype == np.float32
        assert frame.size_bucket.dtype == np.int32 and all(len(x) == m for x in (frame.labels, frame.speed))
        rng = np.linalg.norm(frame.points[:, :3] - [0, 0, FAST.sensor_height], axis=1)
        assert rng.max() < FAST.max_range + 0.2
        assert 0 <= frame.points[:, 3].min() and frame.points[:, 3].max() <= 1
        assert np.all(frame.boxes[:, 6] >= -np.pi) and np.all(frame.boxes[:, 6] < np.pi)
        assert np.all(np.hypot(frame.boxes[:, 0], frame.boxes[:, 1]) <= FAST.max_range + 1e-3)


def test_frames_are_a_tenth_of_a_second_apart(sequences):
    """Timestamps start at 0 and step by 1 / frame_rate."""
    stamps = np.array([f.timestamp for f in sequences[0].frames])
    assert stamps[0] == 0.0
    np.testing.assert_allclose(np.diff(stamps), 0.1, atol=1e-9)


def test_static_returns_coincide_in_world_coordinates_across_frames():
    """High returns (buildings, poles, trees) of frames 0 and 8, taken to the world by their poses, meet."""
    seq = simulate_sequence(0, 9)  # the ego moves 7.6 m and turns by 0.2 rad
    first, last = seq.frames[0], seq.frames[8]
    assert np.linalg.norm(last.pose[:3, 3] - first.pose[:3, 3]) > 3.0  # the ego has moved

    def high_world(frame: Frame, pose: np.ndarray) -> np.ndarray:
        world = transform_points(pose, frame.points[:, :3].astype(np.float64))
        return world[world[:, 2] > 4.2]  # above the tallest vehicle

    tree = cKDTree(high_world(first, first.pose))
    gap, _ = tree.query(high_world(last, last.pose))
    wrong, _ = tree.query(high_world(last, first.pose))  # the points left in the wrong frame
    assert len(gap) > 50 and np.median(gap) < 0.3
    assert np.median(wrong) > 4 * np.median(gap)


def test_a_box_behind_another_gets_no_points_on_the_rays_the_front_one_takes():
    """Nearest hit wins: every ray through both boxes returns from the front one."""
    grid = RayGrid(np.deg2rad(np.linspace(2.4, -17.6, 64)), 720, 2.0)
    front = [10.0, 0.0, 1.0, 2.0, 2.0, 2.0, 0.3]
    back = [20.0, 0.5, 2.0, 4.0, 6.0, 4.0, -0.2]
    both = grid.cast(np.array([front, back]), 75.0)
    only_front = grid.cast(np.array([front]), 75.0).part == 0
    back_alone = grid.cast(np.array([back]), 75.0)
    only_back = back_alone.part == 0
    shared = only_front & only_back
    assert shared.sum() > 20 and (only_back & ~only_front).sum() > 20  # a shadow and a visible top
    assert np.all(both.part[shared] == 0)
    assert np.all(both.part[only_back & ~only_front] == 1)
    assert np.all(both.range[shared] < back_alone.range[shared])


def test_chords_enter_where_the_cast_hits_and_leave_behind_it():
    """RayGrid.chords sees through: a ray through both boxes enters the front one where `cast` hits it,
    and leaves it beyond; one box given as a plain list of 7 is taken as a (1, 7) array by both."""
    grid = RayGrid(np.deg2rad(np.linspace(2.4, -17.6, 64)), 720, 2.0)
    front = [10.0, 0.0, 1.0, 2.0, 2.0, 2.0, 0.3]
    hits = grid.cast(front, 75.0)
    entry, leave, part = grid.chords(np.array([front, [20.0, 0.5, 2.0, 4.0, 6.0, 4.0, -0.2]]), 75.0)
    on = hits.part == 0
    assert on.sum() > 20 and np.all(part[on] == 0)
    assert np.allclose(entry[on], hits.range[on]) and np.all(leave[on] > entry[on])
    assert np.all(np.isinf(entry[part < 0])) and np.all(part[~on] != 0)


def test_a_box_returns_only_its_near_faces():
    """Self-occlusion: hits on a box lie on the faces turned to the sensor."""
    grid = RayGrid(np.deg2rad(np.linspace(2.4, -17.6, 64)), 2000, 2.0)
    hits = grid.cast(np.array([[15.0, 0.0, 1.0, 4.0, 2.0, 2.0, 0.0]]), 75.0)
    on_box = hits.part == 0
    assert on_box.sum() > 100
    near_face = np.isclose(hits.local[on_box, 0], -2.0) | np.isclose(hits.local[on_box, 2], 1.0)
    assert np.all(near_face)


def test_ground_returns_lie_at_z_zero(sequences):
    """No return lies below the ground, and a large share lies on it."""
    z = sequences[1].frames[0].points[:, 2]
    assert z.min() > -0.03
    assert np.mean(np.abs(z) < 0.03) > 0.4


def test_a_tilted_ground_carries_the_returns_and_the_objects_and_no_tilt_changes_nothing():
    """max_tilt_deg: the ground returns lie on the sequence's tilted plane (not on z = 0), every box stands
    on that plane with its points inside it, and the same seed's world, objects and noise are kept."""
    from lef_sim.sim import ground_tilt

    level = simulate_sequence(5, 1, FAST).frames[0]
    tilted = simulate_sequence(5, 1, dataclasses.replace(FAST, max_tilt_deg=1.5)).frames[0]
    normal = ground_tilt(5, 1.5)[:, 2]
    assert np.degrees(np.arccos(normal[2])) > 0.3  # this seed draws a visible tilt
    height = tilted.points[:, :3] @ normal  # above the tilted plane through the origin
    assert np.mean(np.abs(height) < 0.03) > 0.4 and height.min() > -0.03
    assert np.mean(np.abs(tilted.points[:, 2]) < 0.03) < 0.5 * np.mean(np.abs(level.points[:, 2]) < 0.03)
    np.testing.assert_allclose(tilted.boxes[:, :3] @ normal, tilted.boxes[:, 5] / 2, atol=1e-3)
    np.testing.assert_array_equal(tilted.labels, level.labels)
    np.testing.assert_allclose(tilted.boxes[:, 3:], level.boxes[:, 3:])
    assert abs(int(tilted.num_points.sum()) - int(level.num_points.sum())) < 0.1 * level.num_points.sum()
    assert ground_tilt(5, 0.0) is None and _same_frame(simulate_sequence(5, 1, FAST).frames[0], level)


def test_no_return_comes_from_the_ego_body_even_with_steep_beams():
    """Rays blocked by the ego's own body return nothing; beams down to -40 deg reach the ground beyond it."""
    config = SimConfig(azimuth_steps=400, elevation_min_deg=-40.0)
    frame = next(iter_sequence(0, 1, config))
    body = ego_body(config.sensor_height)
    grown = (body + [0, 0, 0, 0.1, 0.1, 0.1, 0]).astype(np.float32)
    assert not points_in_boxes(frame.points, grown).any()
    near = np.hypot(frame.points[:, 0], frame.points[:, 1]) < 4.0
    assert near.sum() > 100  # the steep beams do return, around the body


def test_num_points_equals_a_points_in_boxes_recount(sequences):
    """Each box's num_points is the points_in_boxes count over the frame's points."""
    for seq in sequences:
        for frame in seq.frames[::2]:
            np.testing.assert_array_equal(frame.num_points, points_in_boxes(frame.points, frame.boxes).sum(0))


def test_ground_truth_includes_boxes_with_no_points(sequences):
    """Labelled objects in range are kept even when occluded (num_points 0), and some have points."""
    counts = np.concatenate([f.num_points for s in sequences for f in s.frames])
    assert (counts == 0).any() and (counts > 20).any()


def test_every_label_and_vehicle_size_bucket_occurs_and_large_vehicles_are_common(sequences):
    """Vehicles, pedestrians and cyclists all occur; vehicles span large, medium and small; >= 15 % large."""
    frames = [s.frames[0] for s in sequences]
    labels = np.concatenate([f.labels for f in frames])
    buckets = np.concatenate([f.size_bucket[f.labels == 0] for f in frames])
    assert set(labels.tolist()) == {0, 1, 2}
    assert set(buckets.tolist()) == {0, 1, 2}
    assert np.mean(buckets == 0) >= 0.15


def test_speeds_cover_every_waymo_speed_bucket():
    """Over a few worlds, moving objects span stationary, slow, medium, fast and very fast."""
    speeds = np.concatenate([build_world(np.random.default_rng(s), 40, FAST).speed.ravel() for s in range(3)])
    edges = [0.2, 1.0, 3.0, 10.0]
    assert set(np.digitize(speeds, edges).tolist()) == {0, 1, 2, 3, 4}


def test_track_ids_are_stable_and_boxes_move_at_their_speed():
    """A track's world displacement between frames matches its reported speed."""
    seq = simulate_sequence(4, 3, SimConfig(azimuth_steps=100))
    a, b = seq.frames[1], seq.frames[2]
    common, ia, ib = np.intersect1d(a.track_ids, b.track_ids, return_indices=True)
    assert len(common) > 10
    np.testing.assert_array_equal(a.labels[ia], b.labels[ib])
    wa = transform_points(a.pose, a.boxes[ia, :3].astype(np.float64))
    wb = transform_points(b.pose, b.boxes[ib, :3].astype(np.float64))
    moved = np.linalg.norm(wb - wa, axis=1) / 0.1
    np.testing.assert_allclose(moved, (a.speed[ia] + b.speed[ib]) / 2, atol=0.3, rtol=0.1)


def test_ego_drives_at_0_to_20_m_s_and_both_stops_and_turns():
    """The ego's speed stays in [0, 20]; over a few worlds it stands still, drives fast and turns."""
    worlds = [build_world(np.random.default_rng(s), 300, FAST) for s in range(4)]
    speed = np.concatenate([w.ego_speed for w in worlds])
    assert speed.min() >= 0 and speed.max() <= 20
    assert (speed < 0.2).any() and (speed > 10).any()
    yaw_change = [abs(w.ego_poses[-1, 2] - w.ego_poses[0, 2]) for w in worlds]
    assert max(yaw_change) > np.pi / 6


def test_pose_steps_match_an_ego_speed_within_limits(sequences):
    """Consecutive poses are at most 20 m/s x 0.1 s apart."""
    for seq in sequences:
        positions = np.array([f.pose[:3, 3] for f in seq.frames])
        assert np.all(np.linalg.norm(np.diff(positions, axis=0), axis=1) <= 2.0 + 1e-9)


def test_objects_are_built_from_several_boxes_inside_their_extent():
    """Every labelled object has two or more parts, and its parts span exactly its box."""
    world = build_world(np.random.default_rng(5), 2, FAST)
    assert np.all(np.bincount(world.part_owner) >= 2)
    box = world.part_box
    for n, (length, width, height) in enumerate(world.extents):
        own = box[world.part_owner == n]
        np.testing.assert_allclose([(own[:, 0] + own[:, 3] / 2).max(), (own[:, 0] - own[:, 3] / 2).min()],
                                   [length / 2, -length / 2], atol=1e-9)
        np.testing.assert_allclose((own[:, 4] / 2).max(), width / 2, atol=1e-9)
        np.testing.assert_allclose((own[:, 2] + own[:, 5] / 2).max(), height, atol=1e-9)


def test_an_explicit_beam_pattern_sets_the_elevations():
    """With elevations_deg given, every return lies on one of those beams; the default has 64 beams."""
    config = SimConfig(azimuth_steps=400, elevations_deg=(-5.0, -10.0))
    frame = next(iter_sequence(0, 1, config))
    xyz = frame.points[:, :3].astype(np.float64)
    elevation = np.degrees(np.arctan2(xyz[:, 2] - config.sensor_height, np.hypot(xyz[:, 0], xyz[:, 1])))
    assert set(np.round(elevation, 2).tolist()) == {-5.0, -10.0}
    assert len(SimConfig().beam_elevations_deg()) == 64


def test_intensity_is_low_on_the_ground_and_plates_and_signs_shine(sequences):
    """Ground returns read 0.05-0.15; some returns (plates, signs) read above 0.85."""
    points = np.concatenate([s.frames[0].points for s in sequences])
    ground = points[np.abs(points[:, 2]) < 0.01, 3]
    assert np.quantile(ground, 0.02) >= 0.05 - 1e-6 and np.quantile(ground, 0.98) <= 0.15 + 1e-6
    assert (points[:, 3] > 0.85).sum() > 5


def test_a_default_frame_has_the_density_of_a_driving_scene():
    """A full-resolution frame has 60k-120k returns and 20-60 labelled objects in range."""
    frame = next(iter_sequence(11, 1))
    assert 60_000 <= len(frame.points) <= 120_000
    assert 20 <= len(frame.boxes) <= 60


def test_bad_config_and_frame_count_are_refused():
    """A dropout of 1, a negative range or zero frames raise ValueError naming the value."""
    with pytest.raises(ValueError, match="beam_dropout"):
        SimConfig(beam_dropout=1.0)
    with pytest.raises(ValueError, match="max_range"):
        SimConfig(max_range=-1.0)
    with pytest.raises(ValueError, match="max_tilt_deg"):
        SimConfig(max_tilt_deg=-1.0)
    with pytest.raises(ValueError, match="num_frames"):
        simulate_sequence(0, 0)


@pytest.mark.parametrize("name", sorted(SENSOR_PRESETS))
def test_each_sensor_preset_casts_its_beams_from_its_mounting_height(name):
    """A frame of each real sensor's preset: its beam count, and every return beyond 5 m at one of its
    elevations seen from its height (within the range noise)."""
    config = sensor_preset(name, azimuth_steps=360)
    table = np.asarray(SENSOR_PRESETS[name]["elevations_deg"])
    assert len(config.beam_elevations_deg()) == len(table) and config.sensor_height == SENSOR_PRESETS[name][
        "sensor_height"]
    points = simulate_sequence(3, 1, config).frames[0].points
    xyz = points[:, :3].astype(np.float64)
    dist = np.linalg.norm(xyz - [0, 0, config.sensor_height], axis=1)
    far = dist > 5
    elevation = np.degrees(np.arcsin((xyz[far, 2] - config.sensor_height) / dist[far]))
    nearest = np.abs(elevation[:, None] - table[None]).min(axis=1)
    assert far.sum() > 1000 and np.quantile(nearest, 0.99) < 0.1, (name, np.quantile(nearest, 0.99))


def test_an_unknown_sensor_preset_is_refused_naming_the_known_ones():
    with pytest.raises(ValueError, match="hdl64e"):
        sensor_preset("hdl65")


def test_the_sim64_preset_is_the_simulators_own_sensor():
    """`sim64` lets a training mix keep the default sensor: the same returns as SimConfig()'s."""
    own = simulate_sequence(3, 1).frames[0].points
    assert np.array_equal(simulate_sequence(3, 1, sensor_preset("sim64")).frames[0].points, own)


def test_the_intensity_response_rescales_the_intensity_alone():
    """intensity_gamma raises every return's intensity to its power and changes nothing else (no extra
    draw: the same points); one outside (0, 100) is refused."""
    own = simulate_sequence(3, 1).frames[0].points
    bright = simulate_sequence(3, 1, SimConfig(intensity_gamma=0.5)).frames[0].points
    assert np.array_equal(bright[:, :3], own[:, :3])
    assert np.allclose(bright[:, 3], own[:, 3] ** 0.5, atol=1e-6)
    with pytest.raises(ValueError, match="intensity_gamma"):
        SimConfig(intensity_gamma=0.0)


def test_parked_rows_line_the_kerbs():
    """parked_row_share = 1 packs both kerbs bumper to bumper (several times the parked cars); a share
    outside [0, 1] is refused."""
    rows = simulate_sequence(1, 1, SimConfig(parked_row_share=1.0)).frames[0]
    plain = simulate_sequence(1, 1).frames[0]
    parked = [int(((f.labels == 0) & (f.speed < 0.1)).sum()) for f in (plain, rows)]
    assert parked[1] >= 3 * parked[0], parked
    with pytest.raises(ValueError, match="parked_row_share"):
        SimConfig(parked_row_share=1.5)
