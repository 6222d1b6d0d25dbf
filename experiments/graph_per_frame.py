"""Graphs on the same inputs, frame by frame: the median time of each frame of a recording, alternating.

python experiments/graph_per_frame.py NEW.onnx OLD.onnx [MORE.onnx ...] [RECORDING] [THREADS] [--pillars N]
    [--json OUT]
The inputs are those the Detector loop on NEW builds (`lef_tools.compare.graph_inputs`); each of 6 rounds
runs every frame through each graph in turn (`lef_tools.compare.alternate`). Prints the pillars and each
graph's medians in ms, its p50 over all frames and rounds and its ratio to the last graph's; --json
writes the same to OUT.
"""

import argparse
import json

import numpy as np
from lef_runtime import contract as c
from lef_tools.compare import alternate, fit_pillars, graph_inputs, recording_frames

ROUNDS = 6
parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
parser.add_argument("inputs", nargs="+", help="two or more .onnx graphs, then [RECORDING] [THREADS]")
parser.add_argument("--pillars", type=int, help="every graph gets the same first N pillars of each frame")
parser.add_argument("--json", help="write the report to this file")
args = parser.parse_args()
graphs = [a for a in args.inputs if a.endswith(".onnx")]
rest = [a for a in args.inputs if not a.endswith(".onnx")]
recording = rest[0] if rest else "../shared/data/real/kitti_object/velodyne"
threads = int(rest[1]) if len(rest) > 1 else 1
pillars, out = args.pillars, args.json
feeds = graph_inputs(graphs[0], recording_frames(recording, 6), 1, threads)
if pillars:  # the first N rows, zero-padded back to the capacity (the graph drops rows with no point)
    feeds = [fit_pillars(fit_pillars(f, pillars), len(f[c.NUM_POINTS])) for f in feeds]
times = alternate({g: g for g in graphs}, feeds, ROUNDS, threads)
p50 = {g: float(np.median(t)) for g, t in times.items()}
per_frame = {g: np.median(np.reshape(t, (ROUNDS, len(feeds))), axis=0) for g, t in times.items()}
report = {"recording": recording, "threads": threads, "rounds": ROUNDS, "same_pillars": pillars,
          "pillars": [int((f[c.NUM_POINTS] > 0).sum()) for f in feeds],
          "graphs": {g: {"per_frame_ms": np.round(per_frame[g], 1).tolist(), "p50_ms": round(p50[g], 1),
                         "p50_ratio_to_last": round(p50[g] / p50[graphs[-1]], 3)} for g in graphs}}
print("pillars", report["pillars"])
for g, r in report["graphs"].items():
    print(g, r["per_frame_ms"], "p50", r["p50_ms"], "ratio", r["p50_ratio_to_last"])
if out:
    with open(out, "w") as f:
        json.dump(report, f, indent=1)
