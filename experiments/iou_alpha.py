"""Choose the IoU-aware score's alpha per class, and whether NMS helps, on validation seeds apart from the
model card's (one pass of the model; every alpha rescored from the same dense outputs).

    python experiments/iou_alpha.py CHECKPOINT [--seeds 4-7] [--frames 20] [--out results/iou_alpha.json]

Prints LEVEL_1 3D AP per class for alpha in ALPHAS, without and with rotated-BEV NMS at 0.1 (the
graph's top-M boxes above its 0.05 floor, as `lef eval --score-threshold 0.05` scores them).
"""

from __future__ import annotations

import argparse
import json

import torch
from lef_model.checkpoint import load_checkpoint
from lef_model.diagnose import NMS_IOU, Recorder, select_boxes
from lef_runtime.detector import Detector
from lef_runtime.postprocess import nms_bev
from lef_tools.evaluation import ground_truth_of, parse_seeds
from lef_tools.metrics import evaluate
from lef_tools.sim import SimConfig, iter_sequence
from tqdm import tqdm

ALPHAS = (0.0, 0.25, 0.5, 0.75, 1.0)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("checkpoint")
    parser.add_argument("--seeds", default="4-7")
    parser.add_argument("--frames", type=int, default=20)
    parser.add_argument("--out", default=None)
    args = parser.parse_args()
    torch.set_num_threads(2)
    model, _ = load_checkpoint(args.checkpoint)
    if model.heads.iou is None:
        raise SystemExit(f"{args.checkpoint}: the model has no IoU head")
    recorder = Recorder(model)
    detector = Detector(recorder, score_threshold=model.cfg.min_box_score)
    classes = len(model.cfg.grid.class_names)
    truth, preds = [], {(a, nms): [] for a in ALPHAS for nms in (False, True)}
    for seed in tqdm(parse_seeds(args.seeds), desc="sequences"):
        detector.reset()
        for frame in iter_sequence(seed, args.frames, SimConfig()):
            detector.step(frame.points, frame.pose, frame.timestamp)
            truth.append(ground_truth_of(frame, model.cfg.grid))
            out = recorder.dense
            for a in ALPHAS:
                got = select_boxes(model, out, out["heat_logits"], out["regression"], True, (a,) * classes)
                preds[(a, False)].append(got)
                order = nms_bev(got["boxes"], got["scores"], got["labels"], NMS_IOU)
                preds[(a, True)].append({k: v[order] for k, v in got.items()})
    report = {}
    names = model.cfg.grid.class_names
    print(f"{'alpha':>6}{'nms':>5}" + "".join(f"{n:>12}" for n in names))
    for (a, nms), p in preds.items():
        classes_ap = evaluate(truth, p)["classes"]
        aps = {n: classes_ap[n]["LEVEL_1"]["ap_3d"] for n in names}
        counts = {n: classes_ap[n]["LEVEL_1"]["num_gt"] for n in names}
        report[f"alpha={a} nms={nms}"] = {**aps, "num_gt": counts}
        print(f"{a:>6}{'on' if nms else 'off':>5}" + "".join(f"{100 * (aps[n] or 0):>12.1f}" for n in names))
    if args.out:
        with open(args.out, "w") as f:
            json.dump({"checkpoint": args.checkpoint, "seeds": args.seeds, "frames": args.frames,
                       "results": report}, f, indent=2)


if __name__ == "__main__":
    main()
