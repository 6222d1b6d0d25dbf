"""Early-to-early point stacking, the baseline LEF is compared with: the past sweeps moved into the current
vehicle frame with a time-lag channel (`stack_sweeps`), and the loop that keeps them (`StackingDetector`).
Training builds its stacked samples with the same function."""

from __future__ import annotations

from collections import deque

import numpy as np

from .contract import STACKED_POINT_FEATURES
from .detector import Detector, DetectorState, open_backend
from .errors import InputError, ModelLoadError, StateError
from .geometry import relative_pose, transform_points


def stack_sweeps(points: list[np.ndarray], poses: list[np.ndarray], timestamps: list[float]) -> np.ndarray:
    """(N, 5) float32 x, y, z, intensity, time lag (s) in the vehicle frame of the LAST sweep.

    points[i] (N_i, >= 4) in sweep i's vehicle frame, poses[i] vehicle-to-world, oldest first.
    """
    cur_pose, cur_t = poses[-1], timestamps[-1]
    out = []
    for pts, pose, t in zip(points, poses, timestamps, strict=True):
        cur_from_past = relative_pose(cur_pose, pose)  # maps sweep coordinates into the current frame
        xyz = transform_points(cur_from_past, pts[:, :3].astype(np.float64))
        lag = np.full((len(pts), 1), cur_t - t)
        out.append(np.concatenate([xyz, pts[:, 3:4], lag], axis=1))
    return np.concatenate(out).astype(np.float32)


class StackingDetector(Detector):
    """The loop of a point-stacking model: each frame's points (after the ego crop) are stacked with those of
    the `sweeps - 1` frames before it, moved into its vehicle frame, and the graph sees no history.

    Everything else is `Detector`'s: the checks, the ego zones, thresholds, NMS and diagnostics (whose point
    and pillar counts are those of the stacked cloud). A reset (no pose, a gap, a jump, `reset()`) forgets
    the past sweeps. The past sweeps are not part of `state`, so `restore` is refused.
    """

    def __init__(self, model=None, *, sweeps: int = 3, **options) -> None:
        if isinstance(sweeps, bool) or not isinstance(sweeps, int) or sweeps < 1:
            raise InputError("sweeps", "an int >= 1 (the frames stacked, the current one included)",
                             repr(sweeps))
        self.sweeps = sweeps
        self._past: deque[tuple[np.ndarray, np.ndarray, float]] = deque(maxlen=max(sweeps - 1, 0))
        super().__init__(model, **options)

    def _check_point_features(self, source: str) -> None:
        if self.grid.point_features != STACKED_POINT_FEATURES:
            raise ModelLoadError(source, f"its points carry {self.grid.point_features}: a history-state "
                                 f"model, run it with lef_runtime.Detector; a stacking model's points "
                                 f"carry {STACKED_POINT_FEATURES}")

    def reset(self) -> None:
        super().reset()
        self._past.clear()

    def restore(self, state: DetectorState) -> None:
        raise StateError("a stacking detector's state is its past sweeps, which a DetectorState does not "
                         "hold: step it through the frames before instead")

    def _graph_points(self, points: np.ndarray, pose: np.ndarray | None, t: float, reset: str | None
                      ) -> np.ndarray:
        if reset:
            self._past.clear()
        sweeps = [*self._past, (points, np.eye(4) if pose is None else pose, t)]
        if self._past.maxlen:  # a copy: the points may be a view of the caller's buffer, which it may reuse
            self._past.append((np.array(points[:, :4]), sweeps[-1][1], t))
        return stack_sweeps(*(list(column) for column in zip(*sweeps, strict=True)))

    def _fed_history(self, previous: DetectorState, reset: str | None) -> None:
        return None


def detector_for(model=None, *, sweeps: int = 3, providers: list[str] | None = None,
                 threads: int | None = None, spin: bool | None = None, **options) -> Detector:
    """The loop a model needs: a `StackingDetector` of `sweeps` frames for a point-stacking model, else a
    `Detector`. model, providers, threads and spin as `Detector` takes them; options are the loop's own."""
    backend = open_backend(model, providers, threads, spin)
    if backend.metadata.grid.point_features == STACKED_POINT_FEATURES:
        return StackingDetector(backend, sweeps=sweeps, **options)
    return Detector(backend, **options)
