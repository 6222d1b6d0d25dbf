"""Point stacking in the runtime: `stack_sweeps`, and the loop that keeps the past sweeps
(`StackingDetector`), over a real tiny ONNX model whose points carry a time lag."""

from __future__ import annotations

import numpy as np
import pytest
from lef_runtime import StackingDetector, detector_for, stack_sweeps
from lef_runtime.backend import OnnxBackend, RecordingBackend
from lef_runtime.contract import HISTORY_VALID, POINTS, STACKED_POINT_FEATURES, Grid
from lef_runtime.detector import Detector
from lef_runtime.errors import InputError, ModelLoadError, StateError
from lef_runtime.geometry import transform_points, yaw_pose
from lef_runtime.voxelize import graph_inputs, voxelize
from tiny_model import TINY_GRID, write_model

STACKED_GRID = Grid(**{**TINY_GRID.to_dict(), "point_features": STACKED_POINT_FEATURES, "max_pillars": 256,
                       "max_points_per_pillar": 8})


@pytest.fixture(scope="module")
def stacked_path(tmp_path_factory):
    return write_model(tmp_path_factory.mktemp("model") / "stacked.onnx", STACKED_GRID)


def cloud(seed: int, n: int = 40) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return np.c_[rng.uniform(-5, 5, (n, 2)), rng.uniform(0, 2, n), rng.uniform(0, 1, n)].astype(np.float32)


def pose_at(i: int) -> np.ndarray:
    return yaw_pose(50.0 + 0.4 * i, 10.0 - 0.1 * i, np.radians(2.0 * i))


def test_stack_sweeps_puts_a_fixed_world_point_at_one_place_with_each_sweeps_time_lag():
    """A point fixed in the world, seen from three poses, lands on one spot of the last vehicle frame;
    each row keeps its intensity and carries the time since its sweep."""
    world = np.array([[60.0, 12.0, 1.0]])
    poses, times = [pose_at(i) for i in range(3)], [5.0, 5.1, 5.25]
    sweeps = [np.c_[transform_points(np.linalg.inv(p), world), [[0.1 * i]]] for i, p in enumerate(poses)]
    stacked = stack_sweeps(sweeps, poses, times)
    assert stacked.shape == (3, 5) and stacked.dtype == np.float32
    expected = transform_points(np.linalg.inv(poses[-1]), world)[0]
    np.testing.assert_allclose(stacked[:, :3], np.repeat(expected[None], 3, axis=0), atol=1e-4)
    np.testing.assert_allclose(stacked[:, 3], [0.0, 0.1, 0.2], atol=1e-7)
    np.testing.assert_allclose(stacked[:, 4], [0.25, 0.15, 0.0], atol=1e-6)


def test_the_loop_stacks_the_last_sweeps_as_stack_sweeps_does_and_feeds_no_history(stacked_path):
    """With sweeps=3, frame k's graph gets exactly the voxelized stack of frames k-2..k, and an empty
    history; the counts in the diagnostics are those of the stacked cloud."""
    recorder = RecordingBackend(OnnxBackend(stacked_path))
    detector = StackingDetector(recorder, sweeps=3, ego_point_crop=())
    clouds = [cloud(i) for i in range(5)]
    for k in range(5):
        found = detector.step(clouds[k], pose_at(k), 1.0 + 0.1 * k)
        window = range(max(0, k - 2), k + 1)
        want = graph_inputs(STACKED_GRID, voxelize(stack_sweeps(
            [clouds[i] for i in window], [pose_at(i) for i in window], [1.0 + 0.1 * i for i in window]),
            STACKED_GRID))
        np.testing.assert_array_equal(recorder.inputs[k][POINTS], want[POINTS])
        assert found.diagnostics.points_in == 40 * len(window)
        assert not recorder.inputs[k][HISTORY_VALID].any() and found.diagnostics.history_size == 0
        assert found.diagnostics.reset == (k == 0)


def test_a_reset_forgets_the_past_sweeps(stacked_path):
    """A time gap, a frame without a pose, and reset() each start the stack again from the frame itself."""
    detector = StackingDetector(stacked_path, sweeps=3, ego_point_crop=())
    detector.step(cloud(0), pose_at(0), 1.0)
    assert detector.step(cloud(1), pose_at(1), 1.1).diagnostics.points_in == 80
    gap = detector.step(cloud(2), pose_at(2), 9.0)
    assert gap.diagnostics.reset and "time gap" in gap.diagnostics.reset_reason
    assert gap.diagnostics.points_in == 40
    assert detector.step(cloud(3), None, 9.1).diagnostics.points_in == 40
    detector.step(cloud(4), pose_at(4), 9.2)
    detector.reset()
    after = detector.step(cloud(5), pose_at(5), 9.3)
    assert after.diagnostics.points_in == 40 and after.diagnostics.reset_reason == "reset() called"


def test_the_past_sweeps_are_copies_not_the_callers_buffer(stacked_path):
    """A caller that reuses its point buffer after a step does not change what the next frame stacks."""
    recorder = RecordingBackend(OnnxBackend(stacked_path))
    detector = StackingDetector(recorder, sweeps=2, ego_point_crop=())
    buffer = cloud(0)
    first = buffer.copy()
    detector.step(buffer, pose_at(0), 1.0)
    buffer[:] = cloud(1)  # the caller's next frame, read into the same array
    detector.step(buffer, pose_at(1), 1.1)
    want = graph_inputs(STACKED_GRID, voxelize(stack_sweeps([first, cloud(1)], [pose_at(0), pose_at(1)],
                                                             [1.0, 1.1]), STACKED_GRID))
    np.testing.assert_array_equal(recorder.inputs[1][POINTS], want[POINTS])


def test_each_loop_refuses_the_other_kind_of_model_and_detector_for_picks_the_right_one(stacked_path,
                                                                                         tmp_path):
    history_path = write_model(tmp_path / "tiny.onnx")
    with pytest.raises(ModelLoadError, match="run it with lef_runtime.Detector"):
        StackingDetector(history_path)
    assert type(detector_for(history_path)) is Detector
    stacking = detector_for(stacked_path, sweeps=4, score_threshold=0.2)
    assert type(stacking) is StackingDetector and stacking.sweeps == 4
    np.testing.assert_allclose(stacking.thresholds, 0.2)


@pytest.mark.parametrize("sweeps", [0, -1, 2.0, True, "3"])
def test_sweeps_must_be_a_positive_int(stacked_path, sweeps):
    with pytest.raises(InputError, match="sweeps"):
        StackingDetector(stacked_path, sweeps=sweeps)


def test_restoring_a_saved_state_is_refused(stacked_path):
    """The past sweeps are not in a DetectorState, so restoring one would silently drop them."""
    detector = StackingDetector(stacked_path)
    detector.step(cloud(0), pose_at(0), 1.0)
    with pytest.raises(StateError, match="past sweeps"):
        detector.restore(detector.state)
