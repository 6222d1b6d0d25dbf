"""What the network sees at the long vehicles (#35), in one pass of the shipped LEF (PyTorch, the runtime's
loop) over validation seeds 4-5, frames 4-11 of 12:

- long_boxes: each vehicle box longer than 7 m that it keeps (boxes above the model's floor, NMS), on an
  object (3D IoU >= 0.1 with a ground-truth box) or on none: its score, the strongest vehicle heatmap value
  within 1 m of its centre and the foreground score there, whether that token is a filled pillar, and the
  filled pillars inside the box with their median foreground score;
- centre_tokens: each LEVEL_1 vehicle, up to 7 m or longer: the distance from its centre to the nearest
  valid token (where the training target puts its peak), that token's vehicle heatmap value, and the
  strongest value within 1.5 m of the centre.
    python experiments/long_heat.py [OUT.json]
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
from lef_sim.metrics import LEVEL_1_MIN_POINTS
from lef_sim.sim import SimConfig, iter_sequence
from lef_tools.diagnose import Recorder, select_boxes

LONG_M = 7.0


def at_box(box: np.ndarray, xy: np.ndarray, valid: np.ndarray, heat: np.ndarray, seg: np.ndarray,
           pillars: int) -> tuple[float, ...] | None:
    near = np.flatnonzero(valid & (np.hypot(xy[:, 0] - box[0], xy[:, 1] - box[1]) < 1.0))
    if not len(near):
        return None
    peak = near[np.argmax(heat[near])]
    cos, sin = np.cos(box[6]), np.sin(box[6])
    along = (xy[:, 0] - box[0]) * cos + (xy[:, 1] - box[1]) * sin
    across = -(xy[:, 0] - box[0]) * sin + (xy[:, 1] - box[1]) * cos
    inside = (valid & (np.abs(along) < box[3] / 2) & (np.abs(across) < box[4] / 2))[:pillars]
    return (float(heat[peak]), float(seg[peak]), float(peak < pillars), float(inside.sum()),
            float(np.median(seg[:pillars][inside])) if inside.any() else float("nan"))


def at_centre(box: np.ndarray, xy: np.ndarray, valid: np.ndarray, heat: np.ndarray) -> tuple[float, ...]:
    d = np.where(valid, np.hypot(xy[:, 0] - box[0], xy[:, 1] - box[1]), np.inf)
    near = d < 1.5
    strongest = float(heat[near].max()) if near.any() else 0.0
    return float(box[3]), float(d.min()), float(heat[d.argmin()]), strongest


def frame_rows(model, recorder: Recorder, frame, boxes_rows: dict, centre_rows: list) -> None:
    grid, dense = model.cfg.grid, recorder.dense
    pillars = int((recorder.inputs[c.NUM_POINTS] > 0).sum())
    xy = token_centres(grid, dense["token_coords"]).numpy()
    valid = dense["token_valid"].numpy()
    heat = torch.sigmoid(dense["heat_logits"][:, 0]).numpy()
    seg = torch.sigmoid(dense["seg_logits"]).numpy()
    gt = ground_truth_of(frame, grid)
    truth = gt["boxes"].astype(np.float64)
    kept = select_boxes(model, dense, dense["heat_logits"], dense["regression"], rescore=True)
    order = nms_bev(kept["boxes"], kept["scores"], kept["labels"], NMS_IOU)
    boxes, scores, labels = (kept[k][order] for k in ("boxes", "scores", "labels"))
    pick = (labels == 0) & (boxes[:, 3] > LONG_M)
    long = boxes[pick].astype(np.float64)
    on = (iou_3d(long, truth).max(axis=1) >= 0.1 if len(truth) and len(long) else np.zeros(len(long), bool))
    for box, score, hit in zip(long, scores[pick], on, strict=True):
        got = at_box(box, xy, valid, heat, seg, pillars)
        if got is not None:
            boxes_rows["on_an_object" if hit else "on_no_object"].append((float(score), *got))
    for box in truth[(gt["labels"] == 0) & (gt["num_points"] >= LEVEL_1_MIN_POINTS)]:
        centre_rows.append(at_centre(box, xy, valid, heat))


def main(out: str | None) -> None:
    torch.set_num_threads(1)
    model, _ = load_checkpoint("model_src/lef_model/weights/lef.pt")
    recorder = Recorder(model)
    detector = Detector(recorder, score_threshold=model.cfg.min_box_score, nms_iou=None)
    boxes_rows, centre_rows = {"on_an_object": [], "on_no_object": []}, []
    for seed in (4, 5):
        detector.reset()
        for i, frame in enumerate(iter_sequence(seed, 12, SimConfig())):
            detector.step(frame.points, frame.pose, frame.timestamp)
            if i >= 4:
                frame_rows(model, recorder, frame, boxes_rows, centre_rows)
    report = {"model": "model_src/lef_model/weights/lef.pt", "seeds": [4, 5], "frames": "4-11",
              "long_boxes": {}, "centre_tokens": {}}
    for name, part in boxes_rows.items():
        a = np.array(part, np.float64).reshape(-1, 6)
        report["long_boxes"][name] = {
            "boxes": len(a), "median_score": float(np.median(a[:, 0])),
            "median_peak_heat": float(np.median(a[:, 1])),
            "median_peak_foreground": float(np.median(a[:, 2])),
            "peak_on_a_filled_pillar": float(a[:, 3].mean()),
            "filled_pillars_inside_p10_p50_p90": np.percentile(a[:, 4], [10, 50, 90]).tolist(),
            "median_foreground_of_those": float(np.nanmedian(a[:, 5]))}
    a = np.array(centre_rows, np.float64).reshape(-1, 4)
    for name, keep in (("up_to_7m", a[:, 0] <= LONG_M), ("over_7m", a[:, 0] > LONG_M)):
        p = a[keep]
        report["centre_tokens"][name] = {
            "vehicles": int(keep.sum()),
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
