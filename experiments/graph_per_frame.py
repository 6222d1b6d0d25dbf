"""Two graphs on the same inputs, frame by frame: the median time of each frame of a recording, alternating.

python experiments/graph_per_frame.py NEW.onnx OLD.onnx [RECORDING] [THREADS]
The inputs are those the Detector loop on NEW builds (`lef_tools.compare.graph_inputs`); each of 6 rounds
runs every frame through one graph, then the other (`lef_tools.compare.alternate`). Prints the pillars and
both graphs' medians in ms.
"""

import sys

import numpy as np
from lef_runtime import contract as c
from lef_tools.compare import alternate, graph_inputs, recording_frames

ROUNDS = 6
new, old = sys.argv[1:3]
recording = sys.argv[3] if len(sys.argv) > 3 else "../shared/data/real/kitti_object/velodyne"
threads = int(sys.argv[4]) if len(sys.argv) > 4 else 1
feeds = graph_inputs(new, recording_frames(recording, 6), 1, threads)
times = alternate({new: new, old: old}, feeds, ROUNDS, threads)
print("pillars", [int((f[c.NUM_POINTS] > 0).sum()) for f in feeds])
for name, t in times.items():
    print(name, np.round(np.median(np.reshape(t, (ROUNDS, len(feeds))), axis=0), 1).tolist())
