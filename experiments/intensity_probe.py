"""How much the bundled model's real-frame boxes hang on the absolute intensity (docs/real_sweeps.md,
"Intensity"): every labelled real frame run with its intensity (in [0, 1]) as read, set to 0, set to 0.1,
halved, doubled (clipped at 1) and raised to the powers 0.5 and 2, then scored as `lef eval-real` scores it.

    python experiments/intensity_probe.py OUT.json [MODEL.onnx]
Prints, per change, the lenient vehicle BEV AP and per class the boxes, those near their class and the
phantoms; also the intensity quantiles of each real frame and of a simulated validation frame.
"""

import json
import sys

import numpy as np
from lef_runtime import Detector
from lef_runtime.geometry import points_in_boxes
from lef_sim.sim import simulate_sequence
from lef_tools.phantoms import frame_phantoms, total_phantoms
from lef_tools.real_eval import _scored, _scores, real_frames

CHANGES = {
    "as read": lambda i: i,
    "zero": np.zeros_like,
    "0.1": lambda i: np.full_like(i, 0.1),
    "halved": lambda i: i * 0.5,
    "doubled": lambda i: np.clip(i * 2, 0, 1),
    "power 0.5": lambda i: i**0.5,
    "power 2": lambda i: i**2,
}


def unit(points: np.ndarray) -> np.ndarray:
    """The intensity in [0, 1], as the runtime maps a 0..255 one."""
    i = points[:, 3].astype(np.float64)
    return i / 255.0 if i.max() > 1.001 else i


def main(out: str, model: str | None = None) -> None:
    frames = real_frames("../shared/data/real")
    report = {"quantiles_10_50_90": {f.name: np.quantile(unit(f.points), [0.1, 0.5, 0.9]).round(3).tolist()
                                     for f in frames}}
    sim = simulate_sequence(7, 1).frames[0].points[:, 3]
    report["quantiles_10_50_90"]["simulated seed 7"] = np.quantile(sim, [0.1, 0.5, 0.9]).round(3).tolist()
    detector = Detector(model, threads=1)
    report["changes"] = {}
    for name, change in CHANGES.items():
        truth, preds, phantoms = [], [], []
        for f in frames:
            points = f.points.copy()
            points[:, 3] = change(unit(f.points)).astype(np.float32)
            detector.reset()
            found = detector.step(points, None, 0.0)
            keep_gt = _scored(f.boxes, f, detector.grid)
            boxes, labels = f.boxes[keep_gt], f.labels[keep_gt]
            counts = points_in_boxes(f.points[:, :3], boxes).sum(axis=0) if len(boxes) else np.zeros(0, int)
            keep = _scored(found.boxes.astype(np.float64), f, detector.grid)
            truth.append({"boxes": boxes, "labels": labels, "num_points": counts})
            drawn, drawn_labels = found.boxes[keep], found.labels[keep]
            preds.append({"boxes": drawn, "labels": drawn_labels, "scores": found.scores[keep]})
            others = f.others[_scored(f.others, f, detector.grid)]  # of no scored class: not phantoms
            phantoms.append(frame_phantoms(drawn, drawn_labels, np.concatenate([boxes, others]),
                                           np.concatenate([labels, np.full(len(others), -1)]),
                                           detector.grid.class_names))
        scores, total = _scores(truth, preds), total_phantoms(phantoms)
        report["changes"][name] = {"vehicle_lenient_ap_bev": scores["vehicle"]["lenient_ap_bev_level_2"],
                                   "boxes": total}
        ap = 100 * scores["vehicle"]["lenient_ap_bev_level_2"]
        counts = [f"{c} {v['boxes']} boxes, {v['near_own']} near, {v['phantoms']} phantoms"
                  for c, v in total.items()]
        print(f"{name:<10} vehicle BEV AP {ap:5.1f}  " + "  ".join(counts))
    with open(out, "w") as f:
        json.dump(report, f, indent=1)


if __name__ == "__main__":
    main(*sys.argv[1:])
