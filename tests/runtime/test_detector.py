"""The runtime loop (`Detector`) over a real tiny ONNX model, and post-processing by hand cases."""

from __future__ import annotations

import json

import numpy as np
import pytest
from lef_runtime import detector as detector_module
from lef_runtime.backend import OnnxBackend, RecordingBackend
from lef_runtime.contract import (
    BOX_VALID,
    BOXES,
    LABELS,
    SCORES,
    STACKED_POINT_FEATURES,
    STATE_FEEDBACK,
    Grid,
    ModelMetadata,
)
from lef_runtime.detector import Detector, DetectorState
from lef_runtime.errors import InputError, ModelError, ModelLoadError, StateError
from lef_runtime.geometry import relative_pose, wrap_angle, yaw_pose
from lef_runtime.postprocess import class_thresholds, nms_bev, postprocess
from tiny_model import TINY_GRID, expected_outputs, write_model

HISTORY = tuple(STATE_FEEDBACK.values())


@pytest.fixture(scope="module")
def model_path(tmp_path_factory):
    return write_model(tmp_path_factory.mktemp("model") / "tiny.onnx")


@pytest.fixture
def recorder(model_path):
    return RecordingBackend(OnnxBackend(model_path))


def cloud(seed: int, n: int = 60) -> np.ndarray:
    """(n, 4) float32 points inside the tiny grid, intensity in [0, 1]."""
    rng = np.random.default_rng(seed)
    return np.c_[rng.uniform(-6, 6, (n, 2)), rng.uniform(0, 2, n), rng.uniform(0, 1, n)].astype(np.float32)


def pose_at(i: int) -> np.ndarray:
    """A gentle drive: 0.5 m and 1 degree per frame."""
    return yaw_pose(100.0 + 0.5 * i, -20.0 + 0.1 * i, np.radians(1.0 * i), z=3.0)


def drive(detector: Detector, frames: range) -> list:
    return [detector.step(cloud(i), pose_at(i), 1000.0 + 0.1 * i) for i in frames]


def test_state_is_fed_back_exactly_frame_after_frame(recorder):
    """Each frame's history inputs are the previous frame's next_history outputs, bit for bit."""
    detections = drive(Detector(recorder), range(5))
    for i, (inputs, outputs) in enumerate(zip(recorder.inputs, recorder.outputs, strict=True)):
        for name, value in expected_outputs(inputs).items():
            np.testing.assert_array_equal(outputs[name], value, err_msg=f"frame {i} {name}")
        if i:
            for output, name in STATE_FEEDBACK.items():
                np.testing.assert_array_equal(inputs[name], recorder.outputs[i - 1][output])
    assert [d.diagnostics.reset_reason for d in detections] == ["first frame"] + [None] * 4
    assert [d.diagnostics.history_size for d in detections[1:]] == [16] * 4
    np.testing.assert_array_equal(recorder.inputs[4]["history_features"], np.full((16, 8), 4, np.float32))


def test_prev_from_cur_and_dt_come_from_consecutive_poses_and_times(recorder):
    """prev_from_cur is inv(g_prev) @ g_cur in float32 and dt is t - t_prev; identity and 0 on frame one."""
    drive(Detector(recorder), range(4))
    np.testing.assert_array_equal(recorder.inputs[0]["prev_from_cur"], np.eye(4, dtype=np.float32))
    np.testing.assert_array_equal(recorder.inputs[0]["dt"], np.zeros(1, np.float32))
    for i in range(1, 4):
        expected = relative_pose(pose_at(i - 1), pose_at(i)).astype(np.float32)
        np.testing.assert_array_equal(recorder.inputs[i]["prev_from_cur"], expected)
        dt = np.array([(1000.0 + 0.1 * i) - (1000.0 + 0.1 * (i - 1))], np.float32)
        np.testing.assert_array_equal(recorder.inputs[i]["dt"], dt)


def test_detections_are_valid_boxes_above_threshold_by_score_with_wrapped_headings(recorder):
    """Detections hold the graph's valid boxes scoring >= the threshold, best first, headings in [-pi, pi)."""
    points = np.r_[cloud(1, 12), np.tile([[0.3, 0.3, 1.0, 0.5]], (3, 1)).astype(np.float32)]
    found = Detector(recorder, score_threshold=0.5).step(points, pose_at(0), 0.0)
    out = recorder.outputs[0]
    keep = out[BOX_VALID] & (out[SCORES] >= 0.5)
    order = np.argsort(-out[SCORES][keep], kind="stable")
    assert keep.sum() >= 1
    np.testing.assert_array_equal(found.scores, out[SCORES][keep][order])
    np.testing.assert_array_equal(found.labels, out[LABELS][keep][order])
    np.testing.assert_array_equal(found.boxes[:, :6], out[BOXES][keep][order][:, :6])
    np.testing.assert_allclose(found.boxes[:, 6], wrap_angle(out[BOXES][keep][order][:, 6]), atol=1e-6)
    assert (found.boxes[:, 6] >= -np.pi).all() and (found.boxes[:, 6] < np.float32(np.pi)).all()
    assert found.boxes.dtype == np.float32 and found.labels.dtype == np.int32
    assert found.class_names == ("vehicle", "pedestrian", "cyclist")


@pytest.mark.parametrize(("pose", "t", "reason"), [
    (pose_at(1), 1000.0, "timestamp went backwards by 0.1 s"),
    (pose_at(1), 1000.1, "timestamp repeated"),
    (pose_at(1), 1000.7, "time gap of 0.6 s > max_gap_s 0.5 s"),
    (pose_at(0) @ yaw_pose(6.0, 0.0, 0.0), 1000.2, "pose jumped 6 m > max_jump_m 5 m"),
    (pose_at(0) @ yaw_pose(0.0, 0.0, np.radians(40)), 1000.2, "pose rotated 40 deg > max_jump_deg 30 deg"),
    (None, 1000.2, "no pose: unaligned"),
])
def test_each_reset_reason_empties_the_history_and_is_reported(recorder, pose, t, reason):
    """A backwards or repeated time, a gap, a jump, a turn or no pose resets the state and says why."""
    detector = Detector(recorder)
    detector.step(cloud(0), pose_at(0), 1000.1)
    found = detector.step(cloud(1), pose, t)
    assert found.diagnostics.reset and found.diagnostics.reset_reason == reason
    assert f"history reset: {reason}" in found.diagnostics.warnings
    fed = recorder.inputs[1]
    for name, empty in TINY_GRID.empty_state().items():
        np.testing.assert_array_equal(fed[name], empty)
    np.testing.assert_array_equal(fed["prev_from_cur"], np.eye(4, dtype=np.float32))
    np.testing.assert_array_equal(fed["dt"], np.zeros(1, np.float32))
    assert found.diagnostics.history_size == 0 and detector.state.frames_since_reset == 1


def test_a_frame_after_an_unposed_frame_resets(recorder):
    """A posed frame after a frame without pose cannot be aligned, so it resets and says so."""
    detector = Detector(recorder)
    detector.step(cloud(0), None, 0.0)
    found = detector.step(cloud(1), pose_at(1), 0.1)
    assert found.diagnostics.reset_reason == "previous frame had no pose: unaligned"


def test_reset_call_is_reported_on_the_next_frame(recorder):
    """After reset() the next frame runs on an empty history and reports "reset() called"."""
    detector = Detector(recorder)
    drive(detector, range(2))
    detector.reset()
    assert detector.state.timestamp is None
    found = detector.step(cloud(2), pose_at(2), 1000.2)
    assert found.diagnostics.reset_reason == "reset() called" and found.diagnostics.history_size == 0


def test_reset_limits_are_configurable(recorder):
    """A wider max_gap_s keeps the history over a 0.6 s gap that the default would reset on."""
    detector = Detector(recorder, max_gap_s=1.0)
    detector.step(cloud(0), pose_at(0), 0.0)
    assert not detector.step(cloud(1), pose_at(1), 0.6).diagnostics.reset


def test_saved_state_restored_in_a_fresh_detector_continues_identically(model_path, tmp_path):
    """save -> load -> restore into a new Detector gives the same detections and state as never stopping."""
    through = Detector(model_path)
    drive(through, range(3))
    through.state.save(tmp_path / "state.npz")
    resumed = Detector(model_path)
    resumed.restore(DetectorState.load(tmp_path / "state.npz"))
    for a, b in zip(drive(through, range(3, 6)), drive(resumed, range(3, 6)), strict=True):
        assert not b.diagnostics.reset
        for name in ("boxes", "scores", "labels"):
            np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    for name in HISTORY:
        np.testing.assert_array_equal(through.state.history[name], resumed.state.history[name])
    assert resumed.state.timestamp == through.state.timestamp and resumed.state.frames_since_reset == 6


def _state_with(**changes) -> DetectorState:
    history = TINY_GRID.empty_state()
    history["history_valid"][0] = True
    values = {"history": history, "pose": np.eye(4), "timestamp": 1.0, "frames_since_reset": 1}
    for key, value in changes.items():
        if key in HISTORY:
            values["history"][key] = value
        else:
            values[key] = value
    return DetectorState(**values)


@pytest.mark.parametrize(("state", "message"), [
    (_state_with(history_features=np.zeros((32, 8), np.float32)),
     "history_features dimension 0: expected 16"),
    (_state_with(history_coords=np.zeros((16, 2), np.int64)), "history_coords dtype: expected int32"),
    (_state_with(history_coords=np.full((16, 2), 16, np.int32)), "outside the model's 16 x 16 grid"),
    (_state_with(history_features=np.full((16, 8), np.nan, np.float32)), "non-finite"),
    (_state_with(pose=np.diag([2.0, 2.0, 2.0, 1.0])), "pose is not a finite rigid.*orthonormal"),
    (_state_with(timestamp=float("inf")), "timestamp inf"),
    (_state_with(frames_since_reset=-1), "frames_since_reset -1"),
])
def test_restore_refuses_a_state_that_does_not_fit_the_model(model_path, state, message):
    """restore() raises StateError naming what does not fit: shape, dtype, grid range, finiteness."""
    with pytest.raises(StateError, match=message):
        Detector(model_path).restore(state)


def test_invalid_history_coords_outside_the_grid_are_accepted():
    """Coords of invalid history slots are not checked: a model may leave anything there."""
    coords = np.full((16, 2), 99, np.int32)
    state = _state_with(history_coords=coords, history_valid=np.zeros(16, bool))
    assert detector_module.state_problem(state, TINY_GRID) is None


def test_load_refuses_files_that_are_not_detector_states(tmp_path):
    """DetectorState.load raises StateError on a missing file, garbage, a .npy, an archive missing a key."""
    with pytest.raises(StateError, match="absent.npz: cannot read"):
        DetectorState.load(tmp_path / "absent.npz")
    (tmp_path / "garbage.npz").write_bytes(b"not a state" * 10)
    with pytest.raises(StateError, match="garbage.npz: cannot read"):
        DetectorState.load(tmp_path / "garbage.npz")
    np.save(tmp_path / "one.npy", np.zeros(3))
    with pytest.raises(StateError, match="one.npy: not a detector state file .one array"):
        DetectorState.load(tmp_path / "one.npy")
    np.savez(tmp_path / "partial.npz", history_features=np.zeros((16, 8), np.float32))
    with pytest.raises(StateError, match="partial.npz: not a detector state file .*'contract_version'"):
        DetectorState.load(tmp_path / "partial.npz")


def test_load_checks_the_values_it_reads(tmp_path):
    """A saved state whose features hold NaN is refused on load with the file named."""
    _state_with(history_features=np.full((16, 8), np.nan, np.float32)).save(tmp_path / "nan.npz")
    with pytest.raises(StateError, match="nan.npz: history_features has non-finite values"):
        DetectorState.load(tmp_path / "nan.npz")


def test_state_round_trips_without_a_pose_or_timestamp(tmp_path):
    """The state of a fresh detector (no pose, no time) saves and loads back as such."""
    DetectorState(TINY_GRID.empty_state(), None, None, 0).save(tmp_path / "fresh.npz")
    loaded = DetectorState.load(tmp_path / "fresh.npz")
    assert loaded.pose is None and loaded.timestamp is None and loaded.frames_since_reset == 0


def test_stored_state_does_not_alias_backend_buffers_or_the_caller(recorder):
    """Changing the backend's returned arrays or a state copy later leaves the detector's state intact."""
    detector = Detector(recorder)
    detector.step(cloud(0), pose_at(0), 0.0)
    before = detector.state
    recorder.outputs[0]["next_history_features"][:] = 42.0
    before.history["history_valid"][:] = False
    assert detector.state.history["history_features"].max() == 1.0
    assert detector.state.history["history_valid"].any()


@pytest.mark.parametrize(("points", "pose", "t", "message"), [
    ([[0, 0, 0, 0]], pose_at(0), 0.0, "points: expected a numpy array"),
    (np.zeros(4, np.float32), pose_at(0), 0.0, r"points: expected shape \(N, >=4\).*got \(4,\)"),
    (np.zeros((5, 3), np.float32), pose_at(0), 0.0, r"points: expected shape \(N, >=4\).*got \(5, 3\)"),
    (np.zeros((5, 4), np.int32), pose_at(0), 0.0, "points dtype: expected float32.*got int32"),
    (np.zeros((5, 4), bool), pose_at(0), 0.0, "points dtype: .*got bool"),
    (cloud(0), np.eye(3), 0.0, r"pose: .*got shape \(3, 3\)"),
    (cloud(0), np.full((4, 4), np.nan), 0.0, "pose: .*got non-finite values"),
    (cloud(0), np.diag([2.0, 2.0, 2.0, 1.0]), 0.0, "pose: .*not orthonormal"),
    (cloud(0), np.diag([1.0, 1.0, -1.0, 1.0]), 0.0, "pose: .*determinant -1"),
    (cloud(0), np.r_[np.eye(4)[:3], [[0, 0, 1, 1]]], 0.0, "pose: .*last row"),
    (cloud(0), "identity", 0.0, "pose: .*got str"),
    (cloud(0), pose_at(0), float("nan"), "timestamp: expected a finite float.*got nan"),
    (cloud(0), pose_at(0), "0.0", "timestamp: .*got str"),
    (cloud(0), pose_at(0), None, "timestamp: .*got NoneType"),
    (cloud(0), pose_at(0), True, "timestamp: .*got bool"),
])
def test_bad_frame_inputs_raise_input_error_naming_the_input(recorder, points, pose, t, message):
    """Wrong points, pose or timestamp raise InputError naming the input; nothing runs, no state changes."""
    detector = Detector(recorder)
    with pytest.raises(InputError, match=message):
        detector.step(points, pose, t)
    assert not recorder.inputs and detector.state.timestamp is None


@pytest.mark.parametrize("dtype", [np.float16, np.float64])
def test_float16_and_float64_points_are_converted_and_reported(recorder, dtype):
    """Points of float16/float64 are run as float32, reported in dtype_converted and the warnings."""
    points = cloud(3).astype(dtype)
    found = Detector(recorder).step(points, pose_at(0), 0.0)
    assert found.diagnostics.dtype_converted == np.dtype(dtype).name
    assert f"points converted from {np.dtype(dtype).name} to float32" in found.diagnostics.warnings
    Detector(recorder).step(points.astype(np.float32), pose_at(0), 0.0)
    np.testing.assert_array_equal(recorder.inputs[0]["points"], recorder.inputs[1]["points"])
    assert recorder.inputs[0]["points"].dtype == np.float32


@pytest.mark.parametrize("scale", [1.0, 255.0])
def test_the_callers_points_are_never_written(recorder, scale):
    """Whether the intensity is rescaled (0..255) or not, step leaves the caller's array as it was."""
    points = cloud(3)
    points[:, 3] *= scale
    before = points.copy()
    Detector(recorder).step(points, pose_at(0), 0.0)
    np.testing.assert_array_equal(points, before)


def test_float32_points_are_not_reported_as_converted(recorder):
    """float32 points pass with dtype_converted None and no warnings."""
    found = Detector(recorder).step(cloud(3), pose_at(0), 0.0)
    assert found.diagnostics.dtype_converted is None and found.diagnostics.warnings == ()


def test_extra_columns_are_ignored_and_counted(recorder):
    """Columns beyond intensity (even NaN ones) are ignored, counted, and change nothing fed to the graph."""
    points = cloud(4)
    detector = Detector(recorder)
    plain = detector.step(points, pose_at(0), 0.0)
    detector.reset()
    wide = detector.step(np.c_[points, np.full((len(points), 2), np.nan, np.float32)], pose_at(0), 0.0)
    assert wide.diagnostics.columns_ignored == 2 and plain.diagnostics.columns_ignored == 0
    assert wide.diagnostics.points_dropped == plain.diagnostics.points_dropped
    np.testing.assert_array_equal(recorder.inputs[0]["points"], recorder.inputs[1]["points"])


@pytest.mark.parametrize(("peak", "divisor"), [(0.99, None), (1.0005, None), (200.0, 255.0), (255.5, 255.0),
                                               (1000.0, 1000.0)])
def test_intensity_beyond_the_model_scale_is_rescaled_and_reported(recorder, peak, divisor):
    """Intensity up to 255.5 is divided by 255, larger by its maximum; within 0.1 % of the scale it stays."""
    points = cloud(5)
    points[:, 3] = np.linspace(0, peak, len(points))
    caller_copy = points.copy()
    found = Detector(recorder).step(points, pose_at(0), 0.0)
    assert found.diagnostics.intensity_scale_applied == divisor
    fed = recorder.inputs[0]["points"][..., 3]
    np.testing.assert_allclose(fed.max(), np.float32(peak) / (divisor or 1.0), rtol=1e-6)
    np.testing.assert_array_equal(points, caller_copy)  # the caller's array is not touched
    assert any("intensity divided by" in w for w in found.diagnostics.warnings) == (divisor is not None)


def test_points_dropped_are_counted_by_reason(recorder):
    """NaN rows, rows outside the grid and points beyond S per pillar are counted under their reason."""
    inside = np.tile([[0.1, 0.1, 1.0, 0.5]], (6, 1))  # 6 points in one pillar, S = 4
    points = np.r_[inside, [[np.nan, 0, 0, 0]], [[50.0, 0, 0, 0]], [[0, 0, 9.0, 0]]].astype(np.float32)
    found = Detector(recorder).step(points, pose_at(0), 0.0)
    assert found.diagnostics.points_in == 9 and found.diagnostics.pillars == 1
    assert found.diagnostics.points_dropped == {"ego": 0, "nonfinite": 1, "out_of_range": 2,
                                                "point_overflow": 2, "pillar_overflow": 0}
    assert "1 points with NaN or Inf dropped" in found.diagnostics.warnings


def test_diagnostics_time_each_stage_and_serialise_to_json(recorder):
    """latency_ms has voxelize, graph, postprocess and total (non-negative), and to_dict is JSON-ready."""
    found = Detector(recorder).step(cloud(6), pose_at(0), 0.0)
    latency = found.diagnostics.latency_ms
    assert set(latency) == {"voxelize", "graph", "postprocess", "total"}
    assert min(latency.values()) >= 0 and latency["total"] >= latency["graph"]
    assert json.loads(json.dumps(found.diagnostics.to_dict()))["reset_reason"] == "first frame"


def test_point_stacking_model_is_refused_at_construction(tmp_path):
    """A model whose points carry a time lag (F = 5) is refused, naming the loop that runs it."""
    stacked = Grid(**{**TINY_GRID.to_dict(), "point_features": STACKED_POINT_FEATURES})
    with pytest.raises(ModelLoadError, match="run it with lef_runtime.StackingDetector"):
        Detector(write_model(tmp_path / "stacked.onnx", stacked))


def test_no_model_loads_the_bundled_file_or_says_it_is_missing(model_path, tmp_path, monkeypatch):
    """Detector() opens BUNDLED_MODEL; when it is absent the ModelError says the bundled model is missing."""
    monkeypatch.setattr(detector_module, "BUNDLED_MODEL", tmp_path / "lef.onnx")
    with pytest.raises(ModelError, match="bundled model is missing"):
        Detector()
    monkeypatch.setattr(detector_module, "BUNDLED_MODEL", model_path)
    assert Detector().grid == TINY_GRID


def test_model_argument_must_be_a_path_or_a_backend(recorder):
    """An object without step()/metadata, or threads or spin with a backend object, raises InputError."""
    with pytest.raises(InputError, match="model: expected a path, None, or a backend"):
        Detector(object())
    with pytest.raises(InputError, match="providers/threads/spin"):
        Detector(recorder, threads=2)
    with pytest.raises(InputError, match="spin=True"):
        Detector(recorder, spin=True)


def test_a_custom_backend_of_another_contract_version_is_refused(recorder):
    """A backend object whose metadata speaks another contract version raises ContractVersionError."""
    from lef_runtime.errors import ContractVersionError

    recorder.metadata = ModelMetadata(TINY_GRID, contract_version="0")
    with pytest.raises(ContractVersionError, match="'0'"):
        Detector(recorder)


# --- post-processing, by hand ------------------------------------------------------------------

def _outputs(boxes, scores, labels, valid=None) -> dict[str, np.ndarray]:
    boxes = np.asarray(boxes, np.float32).reshape(-1, 7)
    return {BOXES: boxes, SCORES: np.asarray(scores, np.float32), LABELS: np.asarray(labels, np.int32),
            BOX_VALID: np.ones(len(boxes), bool) if valid is None else np.asarray(valid)}


def test_class_thresholds_resolve_metadata_defaults_then_overrides():
    """Thresholds come from metadata, a global override replaces all, per-class values replace their class."""
    plain, per_class = ModelMetadata(TINY_GRID, score_threshold=0.3), ModelMetadata(
        TINY_GRID, class_score_thresholds=(0.5, 0.2, 0.1))
    np.testing.assert_allclose(class_thresholds(plain), [0.3] * 3)
    np.testing.assert_allclose(class_thresholds(per_class), [0.5, 0.2, 0.1])
    np.testing.assert_allclose(class_thresholds(per_class, 0.4), [0.4] * 3)
    np.testing.assert_allclose(class_thresholds(plain, None, {"cyclist": 0.9}), [0.3, 0.3, 0.9])
    np.testing.assert_allclose(class_thresholds(plain, 0.6, [0.1, 0.2, 0.3]), [0.1, 0.2, 0.3])
    with pytest.raises(InputError, match="class_score_thresholds: expected class names"):
        class_thresholds(plain, None, {"truck": 0.5})
    with pytest.raises(InputError, match="expected 3 values"):
        class_thresholds(plain, None, [0.5])


def test_postprocess_keeps_valid_boxes_at_or_above_their_class_threshold_best_first():
    """Invalid boxes and scores below the class threshold go; a score equal to it stays; sorted by score."""
    boxes = [[i, 0, 0, 1, 1, 1, 0] for i in range(5)]
    out = _outputs(boxes, [0.5, 0.9, 0.2, 0.95, 0.6], [0, 1, 1, 2, 0], [True, True, True, False, True])
    kept, scores, labels = postprocess(out, np.array([0.5, 0.3, 0.1], np.float32))
    np.testing.assert_array_equal(scores, np.float32([0.9, 0.6, 0.5]))
    np.testing.assert_array_equal(labels, [1, 0, 0])
    np.testing.assert_array_equal(kept[:, 0], [1, 4, 0])


def test_postprocess_wraps_headings_into_minus_pi_to_pi():
    """Headings 4, pi and -4 come out wrapped to [-pi, pi) in float32 (pi itself becomes -pi)."""
    out = _outputs([[0, 0, 0, 1, 1, 1, h] for h in (4.0, np.pi, -4.0)], [0.9, 0.8, 0.7], [0, 0, 0])
    boxes, _, _ = postprocess(out, np.zeros(3, np.float32))
    np.testing.assert_allclose(boxes[:, 6], [4.0 - 2 * np.pi, -np.pi, 2 * np.pi - 4.0], atol=1e-6)
    assert (boxes[:, 6] < np.float32(np.pi)).all()


def test_postprocess_refuses_a_valid_box_with_an_unknown_label():
    """A valid box labelled 3 with three classes raises ModelError naming the label."""
    with pytest.raises(ModelError, match="label 3"):
        postprocess(_outputs([[0, 0, 0, 1, 1, 1, 0]], [0.9], [3]), np.zeros(3, np.float32))


def test_nms_drops_a_same_class_box_overlapping_a_better_one_beyond_the_iou():
    """Boxes 4x2 shifted 1 m overlap with IoU 0.6: dropped at nms_iou 0.5, kept at 0.7; other classes kept."""
    a, shifted, far = [0, 0, 0, 4, 2, 1, 0], [1, 0, 0, 4, 2, 1, 0], [20, 0, 0, 4, 2, 1, 0]
    boxes = np.array([shifted, a, far, a], np.float32)
    scores, labels = np.float32([0.7, 0.9, 0.8, 0.6]), np.int32([0, 0, 0, 1])
    np.testing.assert_array_equal(nms_bev(boxes, scores, labels, 0.5), [1, 2, 3])
    np.testing.assert_array_equal(nms_bev(boxes, scores, labels, 0.7), [1, 2, 0, 3])


def test_nms_uses_rotated_overlap():
    """A 4x2 box and the same box turned 90 degrees overlap with IoU 1/3: kept at 0.4, dropped at 0.3."""
    boxes = np.array([[0, 0, 0, 4, 2, 1, 0], [0, 0, 0, 4, 2, 1, np.pi / 2]], np.float32)
    scores, labels = np.float32([0.9, 0.8]), np.int32([0, 0])
    np.testing.assert_array_equal(nms_bev(boxes, scores, labels, 0.4), [0, 1])
    np.testing.assert_array_equal(nms_bev(boxes, scores, labels, 0.3), [0])


def test_the_detector_runs_nms_at_0_1_by_default_and_none_turns_it_off(recorder):
    """Detector's default per-class NMS IoU is postprocess.NMS_IOU (0.1); nms_iou=None keeps every box."""
    from lef_runtime.postprocess import NMS_IOU

    assert NMS_IOU == 0.1 and Detector(recorder).nms_iou == NMS_IOU
    assert Detector(recorder, nms_iou=None).nms_iou is None


def test_postprocess_applies_nms_when_asked():
    """postprocess with nms_iou removes the overlapped box that it keeps without."""
    out = _outputs([[0, 0, 0, 4, 2, 1, 0], [1, 0, 0, 4, 2, 1, 0]], [0.9, 0.7], [0, 0])
    assert len(postprocess(out, np.zeros(3, np.float32))[0]) == 2
    assert len(postprocess(out, np.zeros(3, np.float32), nms_iou=0.5)[0]) == 1


def test_the_ego_zones_drop_boxes_centred_on_the_ego_and_its_own_points_and_count_them(recorder):
    """Points inside the ego's point crop never reach the graph and boxes centred in its box zone are
    dropped; both counts are in the diagnostics. The zones are the model's unless given; () turns one off,
    and a malformed one is refused."""
    from lef_runtime.contract import ego_zones
    from lef_runtime.detector import crop_box

    zone, crop = ego_zones()
    away, _ = crop_box(cloud(6), crop)
    ego_points = np.array([[0.0, 0.0, 1.0, 0.5], [1.0, 0.5, 1.5, 0.5]], dtype=np.float32)
    points = np.r_[away, ego_points]
    detector = Detector(recorder, ego_box_zone=zone, ego_point_crop=crop)
    found = detector.step(points, pose_at(0), 0.0)
    given = recorder.inputs[-1]
    assert found.diagnostics.points_dropped["ego"] == 2 and found.diagnostics.points_in == len(points)
    assert int(given["num_points"].sum()) <= len(points) - 2
    off = Detector(recorder, ego_box_zone=(), ego_point_crop=())
    assert off.step(points, pose_at(0), 0.0).diagnostics.points_dropped["ego"] == 0
    with pytest.raises(InputError, match="ego_box_zone"):
        Detector(recorder, ego_box_zone=(1.0, 0.0, -1.0, 1.0))
    with pytest.raises(InputError, match="ego_point_crop"):
        Detector(recorder, ego_point_crop=(0.0, 1.0))


def test_a_box_centred_in_the_ego_zone_is_dropped_and_counted():
    from lef_runtime.detector import centres_in, crop_box

    boxes = np.array([[0.1, -1.2, 0.8, 4.2, 1.8, 1.5, 0.0], [8.0, 0.0, 0.8, 4.2, 1.8, 1.5, 0.0]])
    assert centres_in(boxes, (-2.65, 3.25, -1.5, 1.5)).tolist() == [True, False]
    assert centres_in(boxes, ()).tolist() == [False, False]
    kept, count = crop_box(np.array([[0.0, 0.0, 1.0, 0.0], [0.0, 0.0, 3.0, 0.0]]), (-1, 1, -1, 1, -5, 2))
    assert count == 1 and kept[:, 2].tolist() == [3.0]
