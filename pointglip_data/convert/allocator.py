"""The C allocator's settings of a converting process: keep freed memory for the next keyframe.

A keyframe allocates and frees arrays of a megabyte or more (the cleaned points, the ring plan, the views' points
and scratch of the compiled passes). glibc's malloc serves blocks above its mmap threshold with fresh mappings
(the threshold starts at 128 KiB and rises only after such a block is freed) and gives the top of its heap back
to the system past its trim threshold; either way the next keyframe faults those pages in again. On the real
fixture that was ~900 page faults a keyframe, at several microseconds each on a virtual machine
(docs/benchmarks.md#convert). Raising both thresholds keeps the memory in the process and the pages mapped.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import os
import sys

MMAP_THRESHOLD = 64 << 20  # bytes: blocks below this come from the heap and are reused
TRIM_THRESHOLD = 256 << 20  # bytes of free heap top kept before any is given back
_M_TRIM_THRESHOLD, _M_MMAP_THRESHOLD = -1, -3  # glibc's mallopt parameters (malloc.h)
_TUNABLES = ("MALLOC_MMAP_THRESHOLD_", "MALLOC_TRIM_THRESHOLD_", "GLIBC_TUNABLES")


def keep_freed_memory() -> bool:
    """Raise glibc's mmap and trim thresholds for this process (`mallopt`); returns whether they were set.

    Nothing is changed off Linux, without glibc, or when the environment already tunes malloc (the user's
    settings win). Freed memory then stays in the process: its resident size is its peak, not less."""
    if not sys.platform.startswith("linux") or any(name in os.environ for name in _TUNABLES):
        return False
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        mallopt = libc.mallopt
    except (OSError, AttributeError):  # not glibc (musl has no mallopt)
        return False
    mallopt.argtypes = [ctypes.c_int, ctypes.c_int]
    mallopt.restype = ctypes.c_int
    return bool(mallopt(_M_MMAP_THRESHOLD, MMAP_THRESHOLD)) and bool(mallopt(_M_TRIM_THRESHOLD, TRIM_THRESHOLD))
