"""Two graphs on the same inputs, frame by frame: the median time of each frame of a recording, alternating.

python experiments/graph_per_frame.py NEW.onnx OLD.onnx [RECORDING] [THREADS]
The inputs are those the Detector loop on NEW builds (`lef_tools.compare.graph_inputs`); each of 6 rounds
runs every frame through one graph, then the other. Prints the pillars and both graphs' medians in ms.
"""

import sys
import time

import numpy as np
import onnxruntime as ort
from lef_runtime import contract as c
from lef_runtime.backend import session_options
from lef_tools.compare import graph_inputs, recording_frames

ROUNDS = 6
new, old = sys.argv[1:3]
recording = sys.argv[3] if len(sys.argv) > 3 else "../shared/data/real/kitti_object/velodyne"
threads = int(sys.argv[4]) if len(sys.argv) > 4 else 1
feeds = graph_inputs(new, recording_frames(recording, 6), 1, threads)
sessions = [ort.InferenceSession(m, session_options(threads), providers=["CPUExecutionProvider"])
            for m in (new, old)]
times = np.zeros((2, len(feeds), ROUNDS))
for r in range(ROUNDS):
    for i, feed in enumerate(feeds):
        for j, session in enumerate(sessions):
            start = time.perf_counter()
            session.run(None, feed)
            times[j, i, r] = time.perf_counter() - start
print("pillars", [int((f[c.NUM_POINTS] > 0).sum()) for f in feeds])
for name, t in zip((new, old), times, strict=True):
    print(name, np.round(np.median(t, axis=1) * 1000, 1).tolist())
