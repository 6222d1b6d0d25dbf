"""The runtime loop: raw points, pose and timestamp in, detections out, the recurrent state fed back.

One `Detector.step` is four visible stages:
  preprocess   check the frame, convert points to float32, rescale intensity, voxelize
  align        reset (empty history, identity, dt 0) or `prev_from_cur = inv(g_prev) @ g_cur`, dt
  graph        `backend.step(inputs) -> outputs` (the stateless per-frame graph)
  postprocess  thresholds, optional NMS; the next_history_* outputs become the next state
"""

from __future__ import annotations

import math
import numbers
import os
import zipfile
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from time import perf_counter
from typing import Any

import numpy as np

from .backend import Backend, OnnxBackend, tensor_mismatch
from .contract import (
    CONTRACT_VERSION,
    DIFFUSION_OVERFLOW,
    POINT_FEATURES,
    STATE_FEEDBACK,
    Grid,
    ModelMetadata,
    zone_problem,
)
from .errors import ContractVersionError, GraphSpecError, InputError, ModelLoadError, StateError
from .geometry import relative_pose, rigid_problem
from .memory import keep_freed_memory
from .postprocess import NMS_IOU, class_thresholds, postprocess
from .voxelize import graph_inputs, voxelize

BUNDLED_MODEL = Path(__file__).parent / "models" / "lef.onnx"
HISTORY_INPUTS = tuple(STATE_FEEDBACK.values())  # history_features, history_coords, history_valid
_POSE_EXPECTED = "a finite rigid 4x4 vehicle-to-world transform (or None)"


@dataclass(frozen=True)
class Diagnostics:
    """What happened to one frame."""

    points_in: int  # rows given
    points_dropped: dict[str, int]  # ego (inside the ego's point crop), nonfinite, out_of_range,
    # point_overflow, pillar_overflow
    pillars: int  # pillars fed to the graph
    pillars_dropped: int  # non-empty pillars beyond the capacity P
    history_size: int  # valid history tokens fed in
    diffusion_overflow: int  # cells voxel diffusion wanted beyond its capacity (left without a token)
    ego_boxes_dropped: int  # boxes above the thresholds centred in the ego's box zone
    reset: bool  # the history was emptied for this frame
    reset_reason: str | None
    intensity_scale_applied: float | None  # the intensity was divided by this, or None
    dtype_converted: str | None  # the points' dtype when it was not float32, or None
    columns_ignored: int  # point columns beyond x, y, z, intensity
    latency_ms: dict[str, float]  # voxelize, graph, postprocess, total
    warnings: tuple[str, ...]

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-ready values."""
        values = asdict(self)
        values["warnings"] = list(self.warnings)
        return values


@dataclass(frozen=True)
class Detections:
    """One frame's detections passing the thresholds (and NMS if on), by descending score.

    boxes (n, 7) float32 [x, y, z_centre, length, width, height, heading] in the current vehicle
    frame, heading in [-pi, pi); scores (n,) float32; labels (n,) int32 into class_names.
    """

    boxes: np.ndarray
    scores: np.ndarray
    labels: np.ndarray
    class_names: tuple[str, ...]
    diagnostics: Diagnostics


@dataclass(frozen=True)
class DetectorState:
    """The recurrent state between two frames: enough to resume a log after a restart.

    history: the three history inputs by contract name (history_features (K, D) float32,
    history_coords (K, 2) int32, history_valid (K,) bool); pose: the last frame's 4x4
    vehicle-to-world pose, or None; timestamp: the last frame's time in seconds, or None before
    the first frame; frames_since_reset: frames run since the last reset, the reset frame included.
    """

    history: dict[str, np.ndarray]
    pose: np.ndarray | None
    timestamp: float | None
    frames_since_reset: int

    def save(self, path: str | Path) -> None:
        """Write the state to exactly `path` as an uncompressed numpy .npz archive."""
        with open(path, "wb") as file:
            np.savez(file, contract_version=np.array(CONTRACT_VERSION), **self.history,
                     pose=np.zeros(0) if self.pose is None else self.pose,
                     timestamp=np.zeros(0) if self.timestamp is None else np.array([self.timestamp]),
                     frames_since_reset=np.array(self.frames_since_reset, dtype=np.int64))

    @classmethod
    def load(cls, path: str | Path) -> DetectorState:
        """Read a state written by `save`; StateError says what is wrong with a file that is not one."""
        try:
            data = np.load(path, allow_pickle=False)
            if not isinstance(data, np.lib.npyio.NpzFile):
                raise StateError(f"{path}: not a detector state file (one array, not a .npz archive)")
            with data:
                arrays = {key: data[key] for key in data.files}
        except (OSError, ValueError, EOFError, zipfile.BadZipFile) as error:
            raise StateError(f"{path}: cannot read a detector state file ({error})") from error
        for key in ("contract_version", *HISTORY_INPUTS, "pose", "timestamp", "frames_since_reset"):
            if key not in arrays:
                raise StateError(f"{path}: not a detector state file (no {key!r})")
        if str(arrays["contract_version"]) != CONTRACT_VERSION:
            raise StateError(f"{path}: saved under contract version {str(arrays['contract_version'])!r}, "
                             f"this runtime speaks {CONTRACT_VERSION!r}")
        timestamp, frames = arrays["timestamp"], arrays["frames_since_reset"]
        if timestamp.shape not in ((0,), (1,)) or frames.shape != () or frames.dtype.kind not in "iu":
            raise StateError(f"{path}: timestamp or frames_since_reset has the wrong shape or dtype")
        state = cls(history={name: arrays[name] for name in HISTORY_INPUTS},
                    pose=None if arrays["pose"].size == 0 else arrays["pose"],
                    timestamp=float(timestamp[0]) if timestamp.size else None,
                    frames_since_reset=int(frames))
        problem = state_problem(state)
        if problem:
            raise StateError(f"{path}: {problem}")
        return state


@dataclass(frozen=True)
class PreparedPoints:
    """A frame's points ready for `voxelize`, and what was done to them."""

    points: np.ndarray  # (N, 4) float32 x, y, z, intensity (a view of the caller's array when nothing
    # changed: read only)
    dtype_converted: str | None  # the input dtype when it was float16 or float64
    columns_ignored: int  # columns beyond the fourth
    intensity_scale_applied: float | None  # the divisor applied to the intensity, or None
    intensity_max: float  # the largest finite intensity given (0 if none)


def prepare_points(points: np.ndarray, grid: Grid) -> PreparedPoints:
    """Check (N, >=4) points and bring them to what the model expects.

    float16 and float64 are converted to float32; other dtypes are refused (InputError). Columns
    beyond x, y, z, intensity are ignored. When the largest finite intensity exceeds
    `grid.intensity_scale` by more than 0.1 %, the intensity is taken as 0..255 (largest <= 255.5) or
    as 0..largest, and mapped onto [0, intensity_scale] (for the usual scale 1: divided by 255 or by
    the largest).
    """
    if not isinstance(points, np.ndarray):
        raise InputError("points", "a numpy array (N, >=4)", type(points).__name__)
    if points.ndim != 2 or points.shape[1] < 4:
        raise InputError("points", "shape (N, >=4): x, y, z, intensity[, ignored columns]", f"{points.shape}")
    if points.dtype not in (np.float16, np.float32, np.float64):
        raise InputError("points dtype", "float32 (float16 and float64 are converted)", points.dtype.name)
    xyzi = points[:, :4]  # a view until it must change: the caller's array is never written
    intensity = xyzi[:, 3]
    peak = float(intensity.max()) if len(intensity) else 0.0  # NaN or Inf if any is not finite
    if not math.isfinite(peak):
        finite = intensity[np.isfinite(intensity)]
        peak = float(finite.max()) if len(finite) else 0.0
    divisor = (255.0 if peak <= 255.5 else peak) if peak > grid.intensity_scale * 1.001 else None
    if points.dtype != np.float32 or divisor is not None:
        xyzi = np.array(xyzi, dtype=np.float32)
    if divisor is not None:
        with np.errstate(invalid="ignore"):  # non-finite intensities stay so; voxelize drops and counts them
            xyzi[:, 3] = xyzi[:, 3] / np.float32(divisor) * np.float32(grid.intensity_scale)
    converted = None if points.dtype == np.float32 else points.dtype.name
    return PreparedPoints(points=xyzi, dtype_converted=converted, columns_ignored=points.shape[1] - 4,
                          intensity_scale_applied=divisor, intensity_max=peak)


def check_pose(pose: Any) -> np.ndarray | None:
    """A float64 copy of a rigid 4x4 pose, or None for no pose; InputError otherwise."""
    if pose is None:
        return None
    try:
        array = np.array(pose, dtype=np.float64)
    except (TypeError, ValueError) as error:
        raise InputError("pose", _POSE_EXPECTED, type(pose).__name__) from error
    problem = rigid_problem(array)
    if problem:
        raise InputError("pose", _POSE_EXPECTED, problem)
    return array


def check_timestamp(timestamp: Any) -> float:
    """The timestamp as a finite float; InputError otherwise."""
    if isinstance(timestamp, bool) or not isinstance(timestamp, numbers.Real):
        raise InputError("timestamp", "a finite float in seconds", type(timestamp).__name__)
    if not math.isfinite(timestamp):
        raise InputError("timestamp", "a finite float in seconds", repr(float(timestamp)))
    return float(timestamp)


def state_problem(state: DetectorState, grid: Grid | None = None) -> str | None:
    """What is wrong with a state, or None. Without a grid, ranks, dtypes and values are checked;
    with one, also the history shapes and that the valid history coords lie inside the grid."""
    specs = (grid or Grid()).input_specs()
    for name in HISTORY_INPUTS:
        array = state.history.get(name)
        if not isinstance(array, np.ndarray):
            return f"history {name!r} is missing or not an array"
        shape, dtype = specs[name]
        if grid is None and array.ndim == len(shape):
            shape = array.shape  # any K, D: only rank and dtype are checked
        mismatch = tensor_mismatch(array.shape, array.dtype.name, (shape, dtype))
        if mismatch:
            aspect, expected, got = mismatch
            return f"{name} {aspect}: expected {expected}, got {got}"
    features, coords, valid = (state.history[name] for name in HISTORY_INPUTS)
    if not len(features) == len(coords) == len(valid) or coords.shape[1] != 2:
        return (f"history shapes {features.shape}, {coords.shape}, {valid.shape} are not "
                "(K, D), (K, 2), (K,) of one K")
    if not np.isfinite(features).all():
        return "history_features has non-finite values"
    if grid is not None:
        rows, cols = coords[valid, 0], coords[valid, 1]
        if ((rows < 0) | (rows >= grid.rows) | (cols < 0) | (cols >= grid.cols)).any():
            return f"valid history_coords lie outside the model's {grid.rows} x {grid.cols} grid"
    if state.pose is not None:
        if not isinstance(state.pose, np.ndarray) or state.pose.dtype.kind != "f":
            return "pose is not a float array"
        problem = rigid_problem(state.pose.astype(np.float64))
        if problem:
            return f"pose is not {_POSE_EXPECTED}: {problem}"
    if state.timestamp is not None and not (isinstance(state.timestamp, numbers.Real)
                                            and math.isfinite(state.timestamp)):
        return f"timestamp {state.timestamp!r} is not a finite number"
    if isinstance(state.frames_since_reset, bool) or not isinstance(state.frames_since_reset, int) \
            or state.frames_since_reset < 0:
        return f"frames_since_reset {state.frames_since_reset!r} is not a non-negative int"
    return None


def frame_alignment(prev_pose: np.ndarray | None, prev_t: float, pose: np.ndarray | None, t: float, *,
                    max_gap_s: float, max_jump_m: float, max_jump_deg: float,
                    ) -> tuple[str | None, np.ndarray, float]:
    """(reset reason or None, prev_from_cur (4, 4) float64, dt s) of a frame after one at (prev_pose, prev_t).

    A reset gives identity and dt 0: no pose now or before, a timestamp that repeats or goes back,
    a gap above max_gap_s, a translation above max_jump_m or a rotation above max_jump_deg.
    """
    identity = np.eye(4)
    dt = t - prev_t
    if pose is None:
        return "no pose: unaligned", identity, 0.0
    if prev_pose is None:
        return "previous frame had no pose: unaligned", identity, 0.0
    if dt < 0:
        return f"timestamp went backwards by {-dt:.6g} s", identity, 0.0
    if dt == 0:
        return "timestamp repeated", identity, 0.0
    if dt > max_gap_s:
        return f"time gap of {dt:.6g} s > max_gap_s {max_gap_s:g} s", identity, 0.0
    prev_from_cur = relative_pose(prev_pose, pose)
    jump = float(np.linalg.norm(prev_from_cur[:3, 3]))
    if jump > max_jump_m:
        return f"pose jumped {jump:.3g} m > max_jump_m {max_jump_m:g} m", identity, 0.0
    cos = np.clip((np.trace(prev_from_cur[:3, :3]) - 1) / 2, -1.0, 1.0)
    angle = math.degrees(math.acos(cos))
    if angle > max_jump_deg:
        return f"pose rotated {angle:.3g} deg > max_jump_deg {max_jump_deg:g} deg", identity, 0.0
    return None, prev_from_cur, dt


def open_backend(model: str | os.PathLike | Backend | None, providers: list[str] | None = None,
                 threads: int | None = None, spin: bool | None = None) -> Backend:
    """A path -> OnnxBackend; a backend object (step() + ModelMetadata metadata) -> itself; None -> the
    bundled model (`BUNDLED_MODEL`). providers, threads and spin configure OnnxBackend only."""
    if model is None:
        if not BUNDLED_MODEL.is_file():
            raise ModelLoadError(str(BUNDLED_MODEL), "the bundled model is missing from this installation; "
                                 "pass model=PATH to a LEF .onnx file")
        model = BUNDLED_MODEL
    if isinstance(model, (str, os.PathLike)):
        return OnnxBackend(model, providers=providers, threads=threads, spin=bool(spin))
    if not callable(getattr(model, "step", None)) or not isinstance(getattr(model, "metadata", None),
                                                                    ModelMetadata):
        raise InputError("model", "a path, None, or a backend with step() and a ModelMetadata metadata",
                         type(model).__name__)
    if providers is not None or threads is not None or spin is not None:
        raise InputError("providers/threads/spin", "None when model is a backend object (they configure "
                         "OnnxBackend)", f"providers={providers!r}, threads={threads!r}, spin={spin!r}")
    return model


def _copy_state(state: DetectorState) -> DetectorState:
    return DetectorState(history={name: state.history[name].copy() for name in HISTORY_INPUTS},
                         pose=None if state.pose is None else state.pose.astype(np.float64),
                         timestamp=state.timestamp, frames_since_reset=state.frames_since_reset)


class Detector:
    """The LEF runtime loop over one model.

    model: a path to a .onnx file, a backend object (as the PyTorch reference), or None for the
    bundled model; providers, threads and spin configure its `OnnxBackend`. score_threshold /
    class_score_thresholds override the model's defaults (see `postprocess.class_thresholds`); nms_iou
    is the per-class rotated-BEV NMS IoU (default `postprocess.NMS_IOU`, 0.1; None: no NMS). The
    history is reset after a gap above max_gap_s seconds, a translation above max_jump_m metres or a
    rotation above max_jump_deg degrees between consecutive frames. ego_box_zone (x_min, x_max, y_min,
    y_max) and ego_point_crop (the same and z_min, z_max), in metres in the vehicle frame, replace the
    model's ego zones (None: the model's; (): none): boxes centred in the first and points inside the
    second are dropped, and counted in the diagnostics.
    Constructing one keeps the C heap's freed memory for reuse in this process (`memory.py`: glibc
    only), so the frames' large temporaries do not page-fault again every frame.
    """

    def __init__(self, model: str | os.PathLike | Backend | None = None, *,
                 providers: list[str] | None = None, threads: int | None = None, spin: bool | None = None,
                 score_threshold: float | None = None,
                 class_score_thresholds: dict[str, float] | list[float] | None = None,
                 nms_iou: float | None = NMS_IOU, max_gap_s: float = 0.5, max_jump_m: float = 5.0,
                 max_jump_deg: float = 30.0, ego_box_zone: Sequence[float] | None = None,
                 ego_point_crop: Sequence[float] | None = None) -> None:
        self.backend = open_backend(model, providers, threads, spin)
        self.metadata = self.backend.metadata
        self.grid = self.metadata.grid
        source = str(getattr(self.backend, "path", type(self.backend).__name__))
        if self.metadata.contract_version != CONTRACT_VERSION:
            raise ContractVersionError(self.metadata.contract_version, CONTRACT_VERSION, source)
        self._check_point_features(source)
        self.thresholds = class_thresholds(self.metadata, score_threshold, class_score_thresholds)
        if nms_iou is not None and not 0.0 <= nms_iou <= 1.0:
            raise InputError("nms_iou", "None or an IoU in [0, 1]", repr(nms_iou))
        self.limits = {"max_gap_s": max_gap_s, "max_jump_m": max_jump_m, "max_jump_deg": max_jump_deg}
        for name, value in self.limits.items():
            if not value > 0:
                raise InputError(name, "a positive number", repr(value))
        self.nms_iou = nms_iou
        self.ego_box_zone = self._zone("ego_box_zone", ego_box_zone, self.metadata.ego_box_zone, 4)
        self.ego_point_crop = self._zone("ego_point_crop", ego_point_crop, self.metadata.ego_point_crop, 6)
        self._source = source
        self._empty = DetectorState(history=self.grid.empty_state(), pose=None, timestamp=None,
                                    frames_since_reset=0)
        self._state = self._empty
        self._next_reset_reason = "first frame"  # the reason given when no frame came before
        keep_freed_memory()

    def _check_point_features(self, source: str) -> None:
        if self.grid.point_features != POINT_FEATURES:
            raise ModelLoadError(source, f"its points carry {self.grid.point_features} (a point-stacking "
                                 f"variant): run it with lef_runtime.StackingDetector; this loop runs "
                                 f"history-state models, whose points carry {POINT_FEATURES}")

    @staticmethod
    def _zone(name: str, given: Sequence[float] | None, model: tuple[float, ...], size: int
              ) -> tuple[float, ...]:
        """The model's zone, or the one given (() turns it off); InputError on a malformed one."""
        if given is None:
            return model
        try:
            zone = tuple(float(v) for v in given)
        except (TypeError, ValueError) as error:
            raise InputError(name, f"{size} numbers or () for none", repr(given)) from error
        problem = zone_problem(zone, size)
        if problem:
            raise InputError(name, problem, repr(given))
        return zone

    @property
    def state(self) -> DetectorState:
        """A copy of the state the next frame continues from."""
        return _copy_state(self._state)

    def reset(self) -> None:
        """Forget the history; the next frame reports "reset() called"."""
        self._state = self._empty
        self._next_reset_reason = "reset() called"

    def restore(self, state: DetectorState) -> None:
        """Continue from a saved state; StateError if it does not fit this model."""
        problem = state_problem(state, self.grid)
        if problem:
            raise StateError(f"state does not fit model {self._source}: {problem}")
        self._state = _copy_state(state)
        self._next_reset_reason = "first frame"

    def step(self, points: np.ndarray, pose: np.ndarray | None, timestamp: float) -> Detections:
        """Detect in one frame. points (N, >=4) x, y, z, intensity[, ignored] in the vehicle frame;
        pose 4x4 vehicle-to-world or None (unknown: the history is reset); timestamp in seconds."""
        start = perf_counter()
        prepared = prepare_points(points, self.grid)
        pose, t = check_pose(pose), check_timestamp(timestamp)
        kept_points, ego_points = crop_box(prepared.points, self.ego_point_crop)
        previous = self._state
        if previous.timestamp is None:
            reason, prev_from_cur, dt = self._next_reset_reason, np.eye(4), 0.0
        else:
            reason, prev_from_cur, dt = frame_alignment(previous.pose, previous.timestamp, pose, t,
                                                        **self.limits)
        pillars = voxelize(self._graph_points(kept_points, pose, t, reason), self.grid)
        inputs = graph_inputs(self.grid, pillars, self._fed_history(previous, reason), prev_from_cur, dt)
        voxelized = perf_counter()
        outputs = self.backend.step(inputs)
        graph_done = perf_counter()
        self._check_outputs(outputs)
        boxes, scores, labels = postprocess(outputs, self.thresholds, self.nms_iou)
        away = ~centres_in(boxes, self.ego_box_zone)
        ego_boxes = int(len(boxes) - away.sum())
        boxes, scores, labels = boxes[away], scores[away], labels[away]
        self._state = DetectorState(
            history={name: np.array(outputs[output], copy=True) for output, name in STATE_FEEDBACK.items()},
            pose=pose, timestamp=t, frames_since_reset=1 if reason else previous.frames_since_reset + 1)
        done = perf_counter()
        diagnostics = Diagnostics(
            points_in=pillars.points_in + ego_points,
            points_dropped={"ego": ego_points, "nonfinite": pillars.dropped_nonfinite,
                            "out_of_range": pillars.dropped_out_of_range,
                            "point_overflow": pillars.dropped_point_overflow,
                            "pillar_overflow": pillars.dropped_pillar_overflow},
            pillars=pillars.num_pillars, pillars_dropped=pillars.pillars_dropped,
            history_size=int(inputs[HISTORY_INPUTS[2]].sum()),
            diffusion_overflow=int(outputs[DIFFUSION_OVERFLOW][0]), ego_boxes_dropped=ego_boxes,
            reset=reason is not None, reset_reason=reason,
            intensity_scale_applied=prepared.intensity_scale_applied,
            dtype_converted=prepared.dtype_converted, columns_ignored=prepared.columns_ignored,
            latency_ms={"voxelize": 1e3 * (voxelized - start), "graph": 1e3 * (graph_done - voxelized),
                        "postprocess": 1e3 * (done - graph_done), "total": 1e3 * (done - start)},
            warnings=_warnings(prepared, pillars.dropped_nonfinite, pillars.pillars_dropped, reason,
                               self.grid, int(outputs[DIFFUSION_OVERFLOW][0])))
        return Detections(boxes=boxes, scores=scores, labels=labels, class_names=self.grid.class_names,
                          diagnostics=diagnostics)

    def _graph_points(self, points: np.ndarray, pose: np.ndarray | None, t: float, reset: str | None
                      ) -> np.ndarray:
        """The points this frame's graph voxelizes: the frame's own (a stacking loop adds its past sweeps)."""
        return points

    def _fed_history(self, previous: DetectorState, reset: str | None) -> dict[str, np.ndarray] | None:
        """The history inputs of this frame: the previous frame's state, or none after a reset."""
        return None if reset else previous.history

    def _check_outputs(self, outputs: dict[str, np.ndarray]) -> None:
        """GraphSpecError unless the backend returned every contract output in its shape and dtype."""
        for name, spec in self.grid.output_specs().items():
            if name not in outputs:
                raise GraphSpecError(self._source, name, "backend output", "present", "missing")
            array = np.asarray(outputs[name])
            mismatch = tensor_mismatch(array.shape, array.dtype.name, spec)
            if mismatch:
                aspect, expected, got = mismatch
                raise GraphSpecError(self._source, name, f"backend output {aspect}", expected, got)


def crop_box(points: np.ndarray, crop: tuple[float, ...]) -> tuple[np.ndarray, int]:
    """The points outside the box crop (x_min, x_max, y_min, y_max, z_min, z_max), and how many were inside
    (() crops nothing). The input array is returned as it is when nothing is inside."""
    if not crop or len(points) == 0:
        return points, 0
    x, y, z = points[:, 0], points[:, 1], points[:, 2]
    inside = ((x >= crop[0]) & (x < crop[1]) & (y >= crop[2]) & (y < crop[3]) & (z >= crop[4])
              & (z < crop[5]))
    count = int(inside.sum())
    return (points[~inside], count) if count else (points, 0)


def centres_in(boxes: np.ndarray, zone: tuple[float, ...]) -> np.ndarray:
    """(n,) bool: the box's BEV centre lies in the zone (x_min, x_max, y_min, y_max); () is nowhere."""
    if not zone:
        return np.zeros(len(boxes), dtype=bool)
    x, y = boxes[:, 0], boxes[:, 1]
    return (x >= zone[0]) & (x < zone[1]) & (y >= zone[2]) & (y < zone[3])


def _warnings(prepared: PreparedPoints, nonfinite: int, pillars_dropped: int, reason: str | None,
              grid: Grid, diffusion_overflow: int = 0) -> tuple[str, ...]:
    """Human-readable notes on whatever was unusual about a frame."""
    notes = []
    if prepared.dtype_converted:
        notes.append(f"points converted from {prepared.dtype_converted} to float32")
    if prepared.intensity_scale_applied:
        notes.append(f"intensity divided by {prepared.intensity_scale_applied:g}: its maximum "
                     f"{prepared.intensity_max:g} exceeds the model's scale {grid.intensity_scale:g}")
    if nonfinite:
        notes.append(f"{nonfinite} points with NaN or Inf dropped")
    if pillars_dropped:
        notes.append(f"{pillars_dropped} pillars beyond the capacity of {grid.max_pillars} dropped")
    if diffusion_overflow:
        notes.append(f"{diffusion_overflow} cells around the foreground beyond the diffusion capacity left "
                     "without a token")
    if reason and reason != "first frame":
        notes.append(f"history reset: {reason}")
    return tuple(notes)
