"""CPU training: stop glibc from returning activation memory to the OS after every update.

glibc's malloc serves blocks above its mmap threshold (32 MiB at most) with fresh pages and trims
the heap top after frees, so every update re-maps its large activations: about 1 us per page,
measured here at 88-143k page faults per RAD update and 570-600k per S2R update (its 2-view
encoder batch is 256). Raising the mmap and trim thresholds keeps the memory in the process:
S2R 1283 -> 859 ms per update on 2 cores (benchmarks/update_speed.py). The process keeps its
peak memory instead. GPU memory is unaffected (the CUDA caching allocator already reuses).
"""

from __future__ import annotations

import ctypes
import ctypes.util
import sys

_M_TRIM_THRESHOLD = -1
_M_MMAP_THRESHOLD = -3
_applied = False


def keep_freed_memory() -> bool:
    """Raise glibc's mmap / trim thresholds once per process; False where there is no glibc."""
    global _applied
    if _applied:
        return True
    if not sys.platform.startswith("linux"):
        return False
    name = ctypes.util.find_library("c")
    if name is None:
        return False
    try:
        libc = ctypes.CDLL(name)
        mallopt = libc.mallopt
    except (OSError, AttributeError):  # musl and other libcs have no mallopt
        return False
    ok = mallopt(_M_MMAP_THRESHOLD, 1 << 30) == 1 and mallopt(_M_TRIM_THRESHOLD, 2**31 - 1) == 1
    _applied = ok
    return ok
