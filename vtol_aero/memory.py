"""Keep freed memory in the process for XLA's next call (glibc's malloc, Linux).

XLA on the CPU allocates each compiled call's temporary buffers afresh and frees them when the
call returns. glibc's malloc serves a block above its mmap threshold (128 kB at start, raised
dynamically to at most 32 MB) with a fresh ``mmap`` and gives it back with ``munmap``, so every
call touches new pages, and each page costs a minor page fault that zeroes it. A PIML-A training
step on the 224 fitted trim rows took about 10 300 faults (40 MB of new pages) a call and
35.5-35.7 ms; with the thresholds below, about 1 000 faults and 18.2-24.1 ms (2026-12-18, 2
cores, alternating runs). How much of a call's memory is reused still varies from run to run
where a block comes from a worker thread's arena (at most 64 MB each): the low-fidelity model's
1000-point value fell from about 12 300 faults a call to between 0 and 5 000 in repeated runs.
A block larger than a thread arena's heap is mapped afresh whatever the threshold: the geometry
gradient of ``benchmarks/bench_geometry.py`` keeps its 30 700 faults a call (about 120 MB).
One arena for every thread (``M_ARENA_MAX`` 1) cut those to 3 100 and the gradient from 250 to
184 ms, but made the transition's 20-node Jacobian 7.6-7.9 ms against 4.8-5.1 (threads then
wait for one another's malloc), so it is not set.

:func:`keep_freed_memory` raises the mmap threshold to 128 MB, so blocks below it come from the
heap, and the trim threshold to 512 MB, so the heap keeps up to that much freed memory for reuse
instead of returning it to the system. ``import vtol_aero`` calls it once. It does nothing where
the C library is not glibc, where ``VTOL_AERO_MALLOC=off``, or where the user set glibc's own
``MALLOC_MMAP_THRESHOLD_`` or ``MALLOC_TRIM_THRESHOLD_`` (theirs stand).
"""

from __future__ import annotations

import os
import platform

__all__ = ["keep_freed_memory", "MMAP_THRESHOLD", "TRIM_THRESHOLD"]

MMAP_THRESHOLD = 128 * 1024**2  # [bytes] blocks below this come from the heap
TRIM_THRESHOLD = 512 * 1024**2  # [bytes] freed memory the heap keeps before returning any

_M_TRIM_THRESHOLD, _M_MMAP_THRESHOLD = -1, -3  # glibc's mallopt parameters (malloc.h)
_DONE: dict = {}


def keep_freed_memory() -> bool:
    """Set glibc's mmap and trim thresholds (see the module docstring), once per process.
    Returns whether they were set."""
    if "result" in _DONE:
        return _DONE["result"]
    ok = False
    off = os.environ.get("VTOL_AERO_MALLOC", "").lower() in ("off", "0", "no", "false")
    theirs = any(k in os.environ for k in ("MALLOC_MMAP_THRESHOLD_", "MALLOC_TRIM_THRESHOLD_"))
    if not off and not theirs and platform.system() == "Linux" \
            and platform.libc_ver()[0] == "glibc":
        try:
            import ctypes

            libc = ctypes.CDLL("libc.so.6")
            ok = bool(libc.mallopt(_M_MMAP_THRESHOLD, MMAP_THRESHOLD)) and bool(
                libc.mallopt(_M_TRIM_THRESHOLD, TRIM_THRESHOLD))
        except (OSError, AttributeError):  # no such library or symbol: malloc's defaults stay
            ok = False
    _DONE["result"] = ok
    return ok
