"""The loop reuses the C heap's memory: a frame's large temporaries do not page-fault anew each frame."""

from __future__ import annotations

import resource

import pytest
from lef_runtime.contract import Grid
from lef_runtime.detector import prepare_points
from lef_runtime.memory import keep_freed_memory
from lef_runtime.voxelize import voxelize
from lef_tools.bench import standard_frames


def test_voxelizing_frame_after_frame_does_not_page_fault_once_memory_is_kept():
    """With glibc's defaults each 100k-point frame costs thousands of minor page faults (its ~1 MB
    temporaries are mapped and unmapped, or trimmed, every frame); once the freed memory is kept, the
    frames after the first few reuse it. Other allocations between frames, as in the loop, included."""
    if not keep_freed_memory():
        pytest.skip("the C library is not glibc: malloc's thresholds cannot be set")
    grid = Grid()
    frames = [prepare_points(points, grid).points for points, _, _ in standard_frames(3)]
    faults = []
    for i in range(12):
        scratch = [bytearray(size << 20) for size in (1, 3, 5)]  # others' buffers, freed in between
        before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
        voxelize(frames[i % 3], grid)
        faults.append(resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before)
        del scratch
    assert max(faults[4:]) < 100, faults
