"""How well a model places its boxes: LEVEL_1 3D and BEV AP at the strict (Waymo), a looser and a loose
IoU, on validation seeds 4-5 x 20 frames (not the model card's 0-3), boxes above 0.05, one thread.

A model that finds its objects but places them loosely keeps its AP at the loose IoU and loses it at the
strict one; the dense stride-2 head did so on pedestrians and cyclists (docs/performance.md).
    python experiments/dense_head_accuracy.py OUT.json NAME=CHECKPOINT ...
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from lef_model.backend import checkpoint_backend
from lef_runtime.detector import Detector
from lef_sim.evaluation import run_sequence
from lef_sim.metrics import evaluate

SEEDS, FRAMES = (4, 5), 20
IOUS = {"strict": (0.7, 0.5, 0.5), "looser": (0.5, 0.3, 0.3), "loose": (0.3, 0.1, 0.1)}


def placement(checkpoint: str) -> dict:
    detector = Detector(checkpoint_backend(checkpoint, 1), score_threshold=0.05)
    runs = [run_sequence(detector, seed, FRAMES) for seed in SEEDS]
    truth = [g for run in runs for g in run.ground_truth]
    found = [p for run in runs for p in run.predictions]
    out = {}
    for name, ious in IOUS.items():
        classes = evaluate(truth, found, iou_thresholds=ious)["classes"]
        level1 = {c: m["LEVEL_1"] for c, m in classes.items()}
        out[name] = {"iou": list(ious),
                     **{c: {"ap_3d": m["ap_3d"], "ap_bev": m["ap_bev"], "objects": m["num_gt"]}
                        for c, m in level1.items()}}
    return out


def main(out: Path, models: dict[str, str]) -> None:
    report = {"seeds": list(SEEDS), "frames": FRAMES, "models": {}}
    for name, checkpoint in models.items():
        report["models"][name] = {"checkpoint": checkpoint, **placement(checkpoint)}
        strict = report["models"][name]["strict"]
        print(name, {c: round(100 * strict[c]["ap_3d"], 1) for c in ("vehicle", "pedestrian", "cyclist")},
              flush=True)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(report, indent=1) + "\n")


if __name__ == "__main__":
    main(Path(sys.argv[1]), dict(arg.split("=", 1) for arg in sys.argv[2:]))
