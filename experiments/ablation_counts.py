"""How many objects each figure of the ablation tables rests on: the LEVEL_1 ground truth of the plan's scored
frames, per class and per vehicle size and speed bucket, for the whole sequences and for the frame-length
table's frames (every `stride`-th from frame max(frame_lengths) - 1). The same for every run: the runs are
scored on the same frames, inside the grid that ships.

    python experiments/ablation_counts.py experiments/ablations_rt.json OUT.json
"""

from __future__ import annotations

import argparse
import json

import numpy as np
from lef_model.config import default_config
from lef_sim.evaluation import ground_truth_of
from lef_sim.metrics import evaluate
from lef_sim.sim import simulate_sequence
from lef_tools.ablation import history_frames, load_plan


def counts(ground_truth: list[dict]) -> dict:
    """num_gt at LEVEL_1 per class, and per vehicle size and speed bucket (no detections: only the counts)."""
    empty = [{"boxes": np.zeros((0, 7), np.float32), "labels": np.zeros(0, np.int64), "scores": np.zeros(0)}
             for _ in ground_truth]
    results = evaluate(ground_truth, empty)
    vehicle = {kind: results["breakdowns"][kind]["vehicle"] for kind in ("size", "speed")}
    return {"classes": {name: m["LEVEL_1"]["num_gt"] for name, m in results["classes"].items()},
            **{f"vehicle_{kind}": {bucket: v["LEVEL_1"]["num_gt"] for bucket, v in buckets.items()}
               for kind, buckets in vehicle.items()}}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("plan")
    parser.add_argument("out")
    args = parser.parse_args()
    ev = load_plan(args.plan)["eval"]
    grid = default_config().grid
    start, stride = history_frames(ev)
    whole, history = [], []
    for seed in ev["seeds"]:
        for t, frame in enumerate(simulate_sequence(seed, ev["frames"]).frames):
            gt = ground_truth_of(frame, grid)
            whole.append(gt)
            if t >= start and (t - start) % stride == 0:
                history.append(gt)
    out = {"seeds": ev["seeds"], "frames": ev["frames"], "whole_sequences": counts(whole),
           "frame_length_table": {"frames_scored": len(history), **counts(history)}}
    with open(args.out, "w") as f:
        json.dump(out, f, indent=2)
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
