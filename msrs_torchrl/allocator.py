"""Keep freed memory in the process instead of handing it back to the system after every tensor.

glibc's ``malloc`` serves blocks above its mmap threshold (128 KiB to start with) with fresh
pages from the kernel and returns memory at the top of the heap once more than its trim
threshold is free. A training step allocates and frees the same few-hundred-KiB to MiB tensors
(activations of a 512 x 256 batch, the factorised network's tokens) thousands of times, so
every one of them comes back as fresh pages that fault in on first touch: hundreds of page
faults per 4-module gradient step, over 100,000 per 6-module collection epoch of the
factorised network, at a few microseconds each on this machine (``benchmarks/allocator.py``).
Raising both thresholds to 1 GiB keeps that memory in the process (its peak working set,
which it needs anyway) and removes most of those faults. No effect on results; a no-op where
the C library is not glibc.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import os

__all__ = ["keep_freed_memory"]

_M_TRIM_THRESHOLD, _M_MMAP_THRESHOLD = -1, -3  # glibc's mallopt parameters (malloc.h)
_THRESHOLD = 1 << 30


def keep_freed_memory() -> bool:
    """Set glibc's trim and mmap thresholds to 1 GiB for this process; True when it took.

    ``MSRS_KEEP_FREED_MEMORY=0`` in the environment turns it off (for comparisons)."""
    if os.environ.get("MSRS_KEEP_FREED_MEMORY", "1") == "0":
        return False
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        mallopt = libc.mallopt
    except (OSError, AttributeError):  # not glibc (macOS, musl without mallopt, Windows)
        return False
    took = bool(mallopt(_M_MMAP_THRESHOLD, _THRESHOLD)) and bool(mallopt(_M_TRIM_THRESHOLD, _THRESHOLD))
    if took:  # processes started from this one (collector workers) read these at start-up
        os.environ.setdefault("MALLOC_MMAP_THRESHOLD_", str(_THRESHOLD))
        os.environ.setdefault("MALLOC_TRIM_THRESHOLD_", str(_THRESHOLD))
    return took
