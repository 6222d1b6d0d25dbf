"""Where the vehicle boxes longer than 7 m that overlap no object lie (#35, the long vehicles).

Runs an ONNX graph through the runtime's loop over validation seeds, boxes above 0.05 and the runtime's
NMS, and splits the long vehicle boxes into those on an object (3D IoU >= 0.1 with a ground-truth box)
and those on none: how many, their scores, lengths, ranges, and the points they hold more than 0.5 m
above their floor. A BEV picture of each sequence's last frame marks them (red on nothing, blue on an
object; ground truth green).
    python experiments/long_phantoms.py MODEL.onnx OUT_DIR [SEEDS (default 4-7)] [FRAMES (default 16)]
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import matplotlib
import numpy as np
from lef_runtime.detector import Detector
from lef_runtime.geometry import points_in_boxes
from lef_runtime.iou import iou_3d
from lef_sim.evaluation import ground_truth_of
from lef_sim.sim import SimConfig, iter_sequence

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

LONG_M = 7.0


def outline(ax, box, style: str) -> None:
    x, y, _, length, width, _, h = box[:7]
    corners = np.array([[1, 1], [1, -1], [-1, -1], [-1, 1], [1, 1]]) * [length / 2, width / 2]
    c, s = np.cos(h), np.sin(h)
    xy = corners @ np.array([[c, s], [-s, c]]) + [x, y]
    ax.plot(xy[:, 0], xy[:, 1], style, lw=1)


def main(model: str, out: Path, seeds: list[int], frames: int) -> None:
    out.mkdir(parents=True, exist_ok=True)
    det = Detector(model, threads=1, score_threshold=0.05)
    rows = []  # score, length, range, points above the floor, on an object
    for seed in seeds:
        det.reset()
        for i, frame in enumerate(iter_sequence(seed, frames, SimConfig())):
            got = det.step(frame.points, frame.pose, frame.timestamp)
            gt = ground_truth_of(frame, det.grid)
            pick = (got.labels == 0) & (got.boxes[:, 3] > LONG_M)
            boxes = got.boxes[pick].astype(np.float64)
            if len(gt["boxes"]) and len(boxes):
                on = iou_3d(boxes, gt["boxes"].astype(np.float64)).max(axis=1) >= 0.1
            else:
                on = np.zeros(len(boxes), bool)
            raised = boxes.copy()
            raised[:, 2] += 0.25
            raised[:, 5] -= 0.5  # the box without its bottom 0.5 m
            above = points_in_boxes(frame.points[:, :3].astype(np.float64), raised).sum(axis=0)
            rows += [(s, b[3], np.hypot(b[0], b[1]), n, o) for s, b, n, o in
                     zip(got.scores[pick], boxes, above, on, strict=True)]
            if i == frames - 1:
                fig, ax = plt.subplots(figsize=(10, 10))
                p = frame.points
                ax.scatter(p[:, 0], p[:, 1], s=0.2, c=p[:, 2], cmap="viridis", vmin=-2, vmax=3)
                for b in gt["boxes"]:
                    outline(ax, b, "g-")
                for b, o in zip(boxes, on, strict=True):
                    outline(ax, b, "b-" if o else "r-")
                ax.set_aspect("equal")
                ax.set_title(f"seed {seed}, frame {i}: vehicle boxes > 7 m (red: on no object)")
                fig.savefig(out / f"seed_{seed}.png", dpi=70)
                plt.close(fig)
    a = np.array(rows, np.float64).reshape(-1, 5)
    report = {"model": model, "seeds": seeds, "frames": frames}
    for name, keep in (("on_an_object", a[:, 4] > 0), ("on_no_object", a[:, 4] == 0)):
        part = a[keep]
        report[name] = {"boxes": int(keep.sum()), **({} if not len(part) else {
            "median_score": float(np.median(part[:, 0])),
            "length_m_p10_p50_p90": np.percentile(part[:, 1], [10, 50, 90]).round(2).tolist(),
            "range_m_p10_p50_p90": np.percentile(part[:, 2], [10, 50, 90]).round(1).tolist(),
            "points_above_floor_p10_p50_p90": np.percentile(part[:, 3], [10, 50, 90]).round(1).tolist()})}
    (out / "long_phantoms.json").write_text(json.dumps(report, indent=1))
    print(json.dumps(report, indent=1))


if __name__ == "__main__":
    first, last = (sys.argv[3] if len(sys.argv) > 3 else "4-7").split("-")
    main(sys.argv[1], Path(sys.argv[2]), list(range(int(first), int(last) + 1)),
         int(sys.argv[4]) if len(sys.argv) > 4 else 16)
