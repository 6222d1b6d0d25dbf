"""Does the network read a vehicle's orientation? The turn test (`lef diagnose --turns 0,20,45`).

Each simulated validation frame is turned by a yaw about the sensor, points and boxes together, and run
through the runtime's `Detector` loop; every LEVEL_1 vehicle within `RADIUS_M` of the sensor is matched to
the best-scoring vehicle box whose centre lies within `MATCH_M` of its own. A network that reads
orientation turns its boxes with the scene: its heading error stays as small as at 0 degrees. One that
has learnt only the prior of the training data (vehicles along the ego's axis) keeps its boxes on the
grid's axes: its error grows with the turn, and its boxes' angle to the nearer axis stays near 0.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from lef_model.backend import TorchBackend
from lef_model.model import LEF
from lef_runtime.detector import Detector
from lef_runtime.geometry import transform_boxes, wrap_angle
from lef_sim.metrics import LEVEL_1_MIN_POINTS
from lef_sim.progress import Progress, quiet
from lef_sim.sim import SimConfig, iter_sequence

RADIUS_M = 40.0  # vehicles this close to the sensor stay inside the grid at any turn
MATCH_M = 1.5  # a box matches a vehicle whose centre lies this close to its own


def yaw_transform(degrees: float) -> np.ndarray:
    """4x4 turn about the sensor's z axis."""
    a = np.radians(degrees)
    out = np.eye(4)
    out[:2, :2] = [[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]]
    return out


def axis_error_deg(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """|a - b| in degrees with a box's 180-degree turn counted as the same box, in [0, 90]."""
    return np.degrees(np.abs(wrap_angle(2.0 * (a - b)) / 2.0))


def match_headings(gt: np.ndarray, boxes: np.ndarray, scores: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """For each ground-truth box (G, 7), the best-scoring box (P, 7) whose centre lies within MATCH_M:
    (heading error in degrees, that box's heading), NaN where none does."""
    errors, headings = np.full(len(gt), np.nan), np.full(len(gt), np.nan)
    for i, b in enumerate(gt):
        near = np.flatnonzero(np.hypot(boxes[:, 0] - b[0], boxes[:, 1] - b[1]) < MATCH_M)
        if len(near):
            j = near[np.argmax(scores[near])]
            errors[i], headings[i] = axis_error_deg(boxes[j, 6], b[6]), boxes[j, 6]
    return errors, headings


def turn_test(model: LEF, seeds: Sequence[int], frames: int, degrees: Sequence[float],
              progress: Progress = quiet) -> list[dict]:
    """Per turn: the LEVEL_1 vehicles within RADIUS_M, how many a box matched, the matched boxes' median
    heading error and share under 10 degrees, and their median angle to the grid's nearer axis."""
    detector = Detector(TorchBackend(model), score_threshold=model.cfg.min_box_score, nms_iou=None)
    rows = []
    for deg in degrees:
        turn = yaw_transform(deg)
        errors, headings, count = [], [], 0
        for seed in seeds:
            detector.reset()
            for frame in progress(iter_sequence(seed, frames, SimConfig()), f"turn {deg:g} seed {seed}",
                                  frames, "frame"):
                points = frame.points.copy()
                points[:, :2] = frame.points[:, :2] @ turn[:2, :2].T
                got = detector.step(points, frame.pose @ np.linalg.inv(turn), frame.timestamp)
                gt = transform_boxes(turn, frame.boxes)
                keep = ((frame.labels == 0) & (frame.num_points >= LEVEL_1_MIN_POINTS)
                        & (np.hypot(gt[:, 0], gt[:, 1]) < RADIUS_M))
                vehicle = got.labels == 0
                e, h = match_headings(gt[keep], got.boxes[vehicle], got.scores[vehicle])
                count += int(keep.sum())
                errors.append(e[~np.isnan(e)])
                headings.append(h[~np.isnan(h)])
        e, h = np.concatenate(errors), np.concatenate(headings)
        to_axis = np.minimum(axis_error_deg(h, 0.0), 90.0 - axis_error_deg(h, 0.0))
        rows.append({"turn_deg": float(deg), "vehicles": count, "matched": len(e),
                     "heading_error_deg": float(np.median(e)) if len(e) else None,
                     "under_10_deg": float((e < 10).mean()) if len(e) else None,
                     "angle_to_grid_axis_deg": float(np.median(to_axis)) if len(e) else None})
    return rows


def format_turns(rows: list[dict]) -> str:
    lines = ["turn test: the scene turned about the sensor; LEVEL_1 vehicles within "
             f"{RADIUS_M:g} m, each matched to the best box within {MATCH_M:g} m",
             f"{'turn':>6}{'vehicles':>10}{'matched':>9}{'head err':>10}{'<10 deg':>9}{'box to axis':>13}"]
    for r in rows:
        if r["matched"]:
            lines.append(f"{r['turn_deg']:>6g}{r['vehicles']:>10}{r['matched']:>9}"
                         f"{r['heading_error_deg']:>10.1f}{100 * r['under_10_deg']:>8.0f}%"
                         f"{r['angle_to_grid_axis_deg']:>13.1f}")
        else:
            lines.append(f"{r['turn_deg']:>6g}{r['vehicles']:>10}{0:>9}{'-':>10}{'-':>9}{'-':>13}")
    return "\n".join(lines)
