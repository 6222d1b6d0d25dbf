"""Keep the C heap's freed memory for reuse, so a frame's large temporaries do not page-fault anew.

The voxelizer allocates a dozen arrays of about 1 MB per frame. glibc's malloc serves blocks that
size with mmap, or trims the freed heap back to the kernel, so each frame touches fresh pages: about
3,600 minor page faults per frame on the default grid, which made the voxelize stage 1.5x slower
inside the loop than alone. Raising the trim and mmap thresholds keeps that memory in the heap
between frames; the resident memory then stays near its peak instead of dropping between frames.
"""

from __future__ import annotations

import ctypes
import ctypes.util

_M_TRIM_THRESHOLD, _M_MMAP_THRESHOLD = -1, -3  # mallopt parameters (glibc malloc.h)
_TRIM_BYTES = 256 << 20  # freed memory at the top of the heap kept up to this much
_MMAP_BYTES = 32 << 20  # blocks below this come from the heap (glibc's own upper bound)
_applied: bool | None = None


def keep_freed_memory() -> bool:
    """Set glibc malloc's trim and mmap thresholds for this process (once); False where the C library
    is not glibc (macOS, musl, Windows) or refuses, and nothing changes there."""
    global _applied
    if _applied is None:
        _applied = False
        name = ctypes.util.find_library("c")
        try:
            mallopt = ctypes.CDLL(name).mallopt if name else None
        except (OSError, AttributeError):
            mallopt = None
        if mallopt is not None:
            mallopt.argtypes, mallopt.restype = [ctypes.c_int, ctypes.c_int], ctypes.c_int
            _applied = bool(mallopt(_M_TRIM_THRESHOLD, _TRIM_BYTES)) and bool(mallopt(_M_MMAP_THRESHOLD,
                                                                                     _MMAP_BYTES))
    return _applied
