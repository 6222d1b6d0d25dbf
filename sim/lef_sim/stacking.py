"""Early-to-early point stacking (the baseline LEF is compared with): past sweeps moved into the
current vehicle frame, with a time-lag channel. Used by training and by the stacking runtime alike."""

from __future__ import annotations

import numpy as np
from lef_runtime.geometry import relative_pose, transform_points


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
