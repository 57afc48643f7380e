"""Keeping freed memory in the process (`runtime.keep_freed_memory`): glibc's malloc settings.

glibc gives allocations above its mmap threshold (128 KB, rising with use to at most 32 MB)
fresh memory maps and unmaps them on free, and it gives the top of its heap back to the kernel
once more than its trim threshold is free. A training step allocates and frees the same large
tensors every step, so the kernel faults in and zeroes their pages again every step: on the
2-core Intel Xeon VM of bench/README.md section 7 that was 1.2 of the paper-config step's
6.4 s (1.10x faster without it) and 55 of the 65 s of a 384x1248 step (2.50x faster without).

`keep_freed_memory()` asks glibc (mallopt, at run time) to serve every allocation from its
heap (M_MMAP_MAX 0), never to trim it (M_TRIM_THRESHOLD -1) and to grow it 256 MB at a time
(M_TOP_PAD). It changes no value, only where memory comes from; the price is that the process
keeps its peak memory until it ends (peak RSS 12 % higher at the paper size in section 21,
no higher at the default profile's). It acts on the whole process, so a stage calls it once,
first. On another C library (macOS, musl) it does nothing and says so.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import functools

# mallopt's parameters (glibc's malloc.h)
M_TRIM_THRESHOLD = -1
M_TOP_PAD = -2
M_MMAP_MAX = -4
# -1 disables trimming altogether (mallopt(3)); one allocation's worth of headroom per growth
NEVER_TRIM = -1
TOP_PAD_BYTES = 256 * 2**20
KEEP_FREED_SETTINGS = ((M_MMAP_MAX, 0), (M_TRIM_THRESHOLD, NEVER_TRIM), (M_TOP_PAD, TOP_PAD_BYTES))


@functools.cache
def _mallopt():
    """glibc's mallopt, or None where the C library has none."""
    name = ctypes.util.find_library("c")
    try:
        function = ctypes.CDLL(name).mallopt
    except (OSError, AttributeError, TypeError):
        return None
    function.argtypes = (ctypes.c_int, ctypes.c_int)
    function.restype = ctypes.c_int
    return function


def keep_freed_memory() -> bool:
    """Keep freed memory in this process's heap (see the module's doc). Returns whether the C
    library took every setting: False on one without glibc's mallopt."""
    mallopt = _mallopt()
    if mallopt is None:
        return False
    return all(mallopt(parameter, value) == 1 for parameter, value in KEEP_FREED_SETTINGS)
