"""The heatmap at a vehicle's centre token, by length (#35): for every LEVEL_1 vehicle of validation seeds 4-5
(frames 4-11 of 12; the shipped LEF in PyTorch, the runtime's loop), the distance from its centre to the
nearest valid token (where the training target puts its peak), that token's vehicle heatmap value, and the
strongest value within 1.5 m of the centre; vehicles up to 7 m against longer ones.
    python experiments/long_centre_heat.py [OUT.json]
"""

from __future__ import annotations

import json
import sys

import numpy as np
import torch
from lef_model.checkpoint import load_checkpoint
from lef_model.targets import token_centres
from lef_runtime.detector import Detector
from lef_sim.evaluation import ground_truth_of
from lef_sim.metrics import LEVEL_1_MIN_POINTS
from lef_sim.sim import SimConfig, iter_sequence
from lef_tools.diagnose import Recorder

LONG_M = 7.0


def main(out: str | None) -> None:
    torch.set_num_threads(1)
    model, _ = load_checkpoint("model_src/lef_model/weights/lef.pt")
    recorder = Recorder(model)
    detector = Detector(recorder, score_threshold=model.cfg.min_box_score, nms_iou=None)
    grid = model.cfg.grid
    rows = []  # length, distance to the nearest token, heat there, strongest heat within 1.5 m
    for seed in (4, 5):
        detector.reset()
        for i, frame in enumerate(iter_sequence(seed, 12, SimConfig())):
            detector.step(frame.points, frame.pose, frame.timestamp)
            if i < 4:
                continue
            dense, gt = recorder.dense, ground_truth_of(frame, grid)
            boxes = gt["boxes"][(gt["labels"] == 0) & (gt["num_points"] >= LEVEL_1_MIN_POINTS)]
            xy = token_centres(grid, dense["token_coords"]).numpy()
            valid = dense["token_valid"].numpy()
            heat = torch.sigmoid(dense["heat_logits"][:, 0]).numpy()
            for box in boxes:
                d = np.where(valid, np.hypot(xy[:, 0] - box[0], xy[:, 1] - box[1]), np.inf)
                near = d < 1.5
                rows.append((box[3], d.min(), heat[d.argmin()], heat[near].max() if near.any() else 0.0))
    a = np.array(rows, np.float64)
    report = {"model": "model_src/lef_model/weights/lef.pt", "seeds": [4, 5], "frames": "4-11"}
    for name, keep in (("up_to_7m", a[:, 0] <= LONG_M), ("over_7m", a[:, 0] > LONG_M)):
        p = a[keep]
        report[name] = {"vehicles": int(keep.sum()),
                        "nearest_token_m_p50_p90": np.percentile(p[:, 1], [50, 90]).round(2).tolist(),
                        "heat_at_nearest_token_p50": float(np.median(p[:, 2])),
                        "strongest_heat_within_1.5m_p50": float(np.median(p[:, 3]))}
    text = json.dumps(report, indent=1)
    print(text)
    if out:
        with open(out, "w") as f:
            f.write(text + "\n")


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else None)
