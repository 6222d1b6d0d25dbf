"""The loop reuses the C heap's memory: a frame's large temporaries do not page-fault anew each frame."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

# One process per setting, since malloc's thresholds stay set for the life of a process. It voxelizes 12
# random frames of 100k-120k points, allocating and freeing others' buffers in between as the loop does,
# and prints the minor page faults of each frame's voxelize.
LOOP = """
import json, resource, sys
from lef_runtime.contract import Grid
from lef_runtime.detector import prepare_points
from lef_runtime.memory import keep_freed_memory
from lef_runtime.voxelize import voxelize
import numpy as np
kept = keep_freed_memory() if sys.argv[1] == "kept" else None
grid = Grid()
rng = np.random.default_rng(0)
clouds = [np.c_[rng.uniform(-60, 60, (n, 2)), rng.uniform(-2, 3, (n, 1)), rng.uniform(0, 1, (n, 1))]
          for n in (100_000, 110_000, 120_000)]
frames = [prepare_points(cloud.astype(np.float32), grid).points for cloud in clouds]
faults = []
for i in range(12):
    scratch = [bytearray(size << 20) for size in (1, 3, 5)]
    before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    voxelize(frames[i % 3], grid)
    faults.append(resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before)
    del scratch
print(json.dumps({"kept": kept, "faults": faults}))
"""


def _faults(setting: str) -> dict:
    run = subprocess.run([sys.executable, "-c", LOOP, setting], capture_output=True, text=True, check=True)
    return json.loads(run.stdout)


def test_keeping_freed_memory_stops_the_page_faults_the_defaults_take_every_frame():
    """With glibc's defaults each 100k-point frame's ~1 MB temporaries are mapped and unmapped (or trimmed)
    every frame, thousands of minor page faults; once the freed memory is kept, the frames after the first
    few reuse it: a tenth of the defaults' faults at most, in the same loop."""
    kept = _faults("kept")
    if not kept["kept"]:
        pytest.skip("the C library is not glibc: malloc's thresholds cannot be set")
    default = _faults("default")
    steady_default, steady_kept = sorted(default["faults"][4:]), max(kept["faults"][4:])
    assert steady_default[len(steady_default) // 2] > 500, default  # the problem the setting solves
    assert steady_kept * 10 < steady_default[len(steady_default) // 2], (kept, default)
