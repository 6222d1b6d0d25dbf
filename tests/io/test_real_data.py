"""The runtime on real LiDAR recordings (KITTI, nuScenes, Ouster, Velodyne): readers, voxelizer, Detector."""

from __future__ import annotations

import numpy as np
import pytest
from lef_runtime.contract import Grid
from lef_runtime.detector import prepare_points
from lef_runtime.io.readers import open_recording
from lef_runtime.voxelize import voxelize

# name -> (path in the real-data folder (the `real_data` fixture), frames, has poses, intensity divisor
# expected from the 0..255 range)
RECORDINGS = {
    "kitti_object": ("kitti_object/velodyne", 6, False, None),
    "kitti_raw_0002": ("kitti_raw_0002", 3, False, None),
    "nuscenes_keyframe": ("nuscenes_keyframe/LIDAR_TOP.pcd.bin", 1, False, 255.0),
    "ouster_os1_128": ("ouster_os1_128", 3, True, 255.0),
    "velodyne_vls128": ("velodyne_vls128.pcd", 1, False, None),
}

def recording_path(real_data, name: str):
    path = real_data / RECORDINGS[name][0]
    if not path.exists():
        pytest.skip(f"{path} is absent from the real-data folder")
    return path


@pytest.fixture(scope="module")
def detector():
    """A Detector on the bundled model: trained weights fill the history state (a random model's never
    do, so a check that a reset empties the history would hold whatever the loop did)."""
    from lef_runtime import Detector

    return Detector()


@pytest.mark.parametrize("name", list(RECORDINGS))
def test_real_recording_runs_through_the_detector_with_sane_diagnostics(detector, name, capsys, real_data):
    """Each real frame gives Detections; points in = points read; intensity rescale and resets as due."""
    from lef_runtime import Detections

    _, n_frames, has_poses, divisor = RECORDINGS[name]
    recording = open_recording(recording_path(real_data, name))
    detector.reset()
    grid = detector.grid
    seen = []
    for frame in recording.frames():
        result = detector.step(frame.points, frame.pose, frame.timestamp)
        assert isinstance(result, Detections)
        assert np.isfinite(result.boxes).all() and np.isfinite(result.scores).all()
        d = result.diagnostics
        assert d.points_in == len(frame.points) > 1000
        kept = d.points_in - sum(d.points_dropped.values())
        assert 0 <= kept <= grid.max_pillars * grid.max_points_per_pillar
        assert d.pillars <= kept <= d.pillars * grid.max_points_per_pillar and d.pillars <= grid.max_pillars
        assert d.intensity_scale_applied == divisor
        if len(seen) == 0:
            assert d.reset and d.reset_reason == "reset() called" and d.history_size == 0
        elif has_poses:
            assert not d.reset, d.reset_reason
            assert d.history_size > 0  # the previous frame's foreground, carried over
        else:
            assert d.reset and d.reset_reason == "no pose: unaligned" and d.history_size == 0
        assert (frame.pose is not None) == has_poses
        seen.append(d)
    assert len(seen) == n_frames and recording.report.complete and not recording.report.skipped
    with capsys.disabled():
        for i, d in enumerate(seen):
            print(f"\n[real] {name} frame {i}: in {d.points_in} dropped {d.points_dropped} "
                  f"pillars {d.pillars} (+{d.pillars_dropped} over cap) rescale {d.intensity_scale_applied} "
                  f"reset {d.reset_reason!r} history {d.history_size} total {d.latency_ms['total']:.1f} ms")


def test_first_real_frame_after_a_fresh_detector_reports_first_frame(small_onnx, real_data):
    """A new Detector's first real frame is reset with the reason "first frame"; the next posed one is not."""
    from lef_runtime import Detector

    detector = Detector(small_onnx)
    frames = list(open_recording(recording_path(real_data, "ouster_os1_128")).frames())
    first, second = (detector.step(f.points, f.pose, f.timestamp).diagnostics for f in frames[:2])
    assert (first.reset, first.reset_reason) == (True, "first frame")
    assert (second.reset, second.reset_reason) == (False, None)


@pytest.mark.parametrize("name", list(RECORDINGS))
def test_real_frames_voxelize_on_the_full_grid_with_every_point_accounted_for(name, capsys, real_data):
    """On the default 102.4 m grid each real frame fills >1000 pillars and its counts add up exactly."""
    grid = Grid()
    for frame in open_recording(recording_path(real_data, name)).frames():
        prepared = prepare_points(frame.points, grid)
        p = voxelize(prepared.points, grid)
        dropped = (p.dropped_nonfinite, p.dropped_out_of_range, p.dropped_point_overflow,
                   p.dropped_pillar_overflow)
        assert p.points_in == len(frame.points) == p.points_kept + sum(dropped)
        assert p.num_pillars > 1000 and p.points_kept > 0.2 * p.points_in  # dense near field: S overflows
        intensity = p.points[..., 3][np.arange(grid.max_points_per_pillar)[None] < p.num_points[:, None]]
        assert 0 <= intensity.min() and intensity.max() <= grid.intensity_scale
        with capsys.disabled():
            print(f"\n[full grid] {name} {frame.index}: in {p.points_in} nonfinite {dropped[0]} out_of_range "
                  f"{dropped[1]} point_overflow {dropped[2]} pillar_overflow {dropped[3]} pillars "
                  f"{p.num_pillars}/{p.pillars_total} rescale {prepared.intensity_scale_applied} "
                  f"intensity_max {prepared.intensity_max:g} z {np.nanmin(frame.points[:, 2]):.2f}.."
                  f"{np.nanmax(frame.points[:, 2]):.2f}")
