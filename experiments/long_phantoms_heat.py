"""What the network sees at the long vehicle boxes (#35): for each vehicle box longer than 7 m that the
shipped LEF keeps (PyTorch, the runtime's loop, boxes above the model's floor, NMS), on an object (3D IoU
>= 0.1 with a ground-truth box) or on none: its score, the strongest vehicle heatmap value within 1 m of
its centre and the foreground score there, whether that token is a filled pillar, and the filled pillars
inside the box with their median foreground score.
    python experiments/long_phantoms_heat.py [OUT.json] (seeds 4-5, frames 4-11 of 12)
"""

from __future__ import annotations

import json
import sys

import numpy as np
import torch
from lef_model.checkpoint import load_checkpoint
from lef_model.targets import token_centres
from lef_runtime import contract as c
from lef_runtime.detector import Detector
from lef_runtime.iou import iou_3d
from lef_runtime.postprocess import NMS_IOU, nms_bev
from lef_sim.evaluation import ground_truth_of
from lef_sim.sim import SimConfig, iter_sequence
from lef_tools.diagnose import Recorder, select_boxes

LONG_M = 7.0


def probe(box: np.ndarray, xy: np.ndarray, valid: np.ndarray, heat: np.ndarray, seg: np.ndarray,
          pillars: int) -> tuple[float, float, bool, int, float] | None:
    near = np.flatnonzero(valid & (np.hypot(xy[:, 0] - box[0], xy[:, 1] - box[1]) < 1.0))
    if not len(near):
        return None
    peak = near[np.argmax(heat[near])]
    cos, sin = np.cos(box[6]), np.sin(box[6])
    along = (xy[:, 0] - box[0]) * cos + (xy[:, 1] - box[1]) * sin
    across = -(xy[:, 0] - box[0]) * sin + (xy[:, 1] - box[1]) * cos
    inside = (valid & (np.abs(along) < box[3] / 2) & (np.abs(across) < box[4] / 2))[:pillars]
    return (float(heat[peak]), float(seg[peak]), bool(peak < pillars), int(inside.sum()),
            float(np.median(seg[:pillars][inside])) if inside.any() else float("nan"))


def main(out: str | None) -> None:
    torch.set_num_threads(1)
    model, _ = load_checkpoint("model_src/lef_model/weights/lef.pt")
    recorder = Recorder(model)
    detector = Detector(recorder, score_threshold=model.cfg.min_box_score, nms_iou=None)
    grid = model.cfg.grid
    rows = {"on_an_object": [], "on_no_object": []}
    for seed in (4, 5):
        detector.reset()
        for i, frame in enumerate(iter_sequence(seed, 12, SimConfig())):
            detector.step(frame.points, frame.pose, frame.timestamp)
            if i < 4:
                continue
            dense = recorder.dense
            pillars = int((recorder.inputs[c.NUM_POINTS] > 0).sum())
            kept = select_boxes(model, dense, dense["heat_logits"], dense["regression"], rescore=True)
            order = nms_bev(kept["boxes"], kept["scores"], kept["labels"], NMS_IOU)
            boxes, scores, labels = (kept[k][order] for k in ("boxes", "scores", "labels"))
            pick = (labels == 0) & (boxes[:, 3] > LONG_M)
            truth = ground_truth_of(frame, grid)["boxes"].astype(np.float64)
            long = boxes[pick].astype(np.float64)
            on = (iou_3d(long, truth).max(axis=1) >= 0.1 if len(truth) and len(long)
                  else np.zeros(len(long), bool))
            xy = token_centres(grid, dense["token_coords"]).numpy()
            valid = dense["token_valid"].numpy()
            heat = torch.sigmoid(dense["heat_logits"][:, 0]).numpy()
            seg = torch.sigmoid(dense["seg_logits"]).numpy()
            for box, score, hit in zip(long, scores[pick], on, strict=True):
                got = probe(box, xy, valid, heat, seg, pillars)
                if got is not None:
                    rows["on_an_object" if hit else "on_no_object"].append((float(score), *got))
    report = {"model": "model_src/lef_model/weights/lef.pt", "seeds": [4, 5], "frames": "4-11"}
    for name, part in rows.items():
        a = np.array(part, np.float64).reshape(-1, 6)
        report[name] = {"boxes": len(a), "median_score": float(np.median(a[:, 0])),
                        "median_peak_heat": float(np.median(a[:, 1])),
                        "median_peak_foreground": float(np.median(a[:, 2])),
                        "peak_on_a_filled_pillar": float(a[:, 3].mean()),
                        "filled_pillars_inside_p10_p50_p90": np.percentile(a[:, 4], [10, 50, 90]).tolist(),
                        "median_foreground_of_those": float(np.nanmedian(a[:, 5]))}
    text = json.dumps(report, indent=1)
    print(text)
    if out:
        with open(out, "w") as f:
            f.write(text + "\n")


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else None)
