"""How far off the matched boxes are: python experiments/box_errors.py MODEL.onnx [--seeds 0 1] [--frames 16]

For vehicles and pedestrians with at least 30 points within 50 m, the nearest prediction of the same
class scoring above 0.2: the share found within 2 m, then over those the median centre distance, 3D IoU,
size and heading errors, and the share of 180-degree heading flips (which do not change the IoU).
Frames 0-2 of each sequence (history warming up) are skipped.
"""

from __future__ import annotations

import argparse

import numpy as np
from lef_runtime.detector import Detector
from lef_runtime.iou import iou_3d
from lef_tools.sim import iter_sequence


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("model")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1])
    parser.add_argument("--frames", type=int, default=16)
    args = parser.parse_args()
    detector = Detector(args.model, threads=2)
    rows = {0: [], 1: []}
    for seed in args.seeds:
        detector.reset()
        for i, frame in enumerate(iter_sequence(seed, args.frames)):
            det = detector.step(frame.points, frame.pose, frame.timestamp)
            if i < 3:
                continue
            for label in rows:
                wanted = (frame.labels == label) & (frame.num_points >= 30) \
                    & (np.abs(frame.boxes[:, :2]).max(axis=1) < 50)
                truth, pred = frame.boxes[wanted], det.boxes[(det.labels == label) & (det.scores > 0.2)]
                for box in truth:
                    if len(pred) == 0:
                        rows[label].append([np.inf] + [np.nan] * 5)
                        continue
                    j = int(np.linalg.norm(pred[:, :2] - box[:2], axis=1).argmin())
                    p = pred[j]
                    heading = (p[6] - box[6] + np.pi) % (2 * np.pi) - np.pi
                    iou = float(iou_3d(box[None], p[None])[0, 0])
                    rows[label].append([np.linalg.norm(p[:2] - box[:2]), iou, p[3] - box[3], p[4] - box[4],
                                        p[5] - box[5], heading])
    for label, name in ((0, "vehicle"), (1, "pedestrian")):
        r = np.array(rows[label], dtype=float)
        found = r[r[:, 0] < 2.0]
        flip = np.abs(found[:, 5]) > 2.5
        share = 100 * len(found) / max(len(r), 1)
        print(f"{name}: {len(r)} objects, {share:.0f} % with a prediction within 2 m")
        print(f"  median centre error {np.median(found[:, 0]):.2f} m, 3D IoU {np.median(found[:, 1]):.2f} "
              f"(> 0.7: {100 * np.mean(found[:, 1] > 0.7):.0f} %), length {np.median(found[:, 2]):+.2f} m, "
              f"width {np.median(found[:, 3]):+.2f} m, height {np.median(found[:, 4]):+.2f} m")
        print(f"  heading: {100 * flip.mean():.0f} % flipped by 180 degrees; the rest off by a median of "
              f"{np.degrees(np.median(np.abs(found[~flip, 5]))):.1f} degrees")


if __name__ == "__main__":
    main()
