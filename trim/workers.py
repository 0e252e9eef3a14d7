"""Worker processes for grids of trims (corridor rows, sweep points): one core each.

JAX's threads contend with IPOPT's on a shared core, so each worker is pinned to one core of
this process's set, handed out through a queue.
"""

from __future__ import annotations

import os

__all__ = ["cores", "core_queue", "pin_to_core"]


def cores() -> int:
    """The cores this process may run on."""
    if hasattr(os, "sched_getaffinity"):
        return len(os.sched_getaffinity(0))
    return os.cpu_count() or 1


def core_queue(ctx):
    """A queue of this process's cores, for :func:`pin_to_core` in the workers of ``ctx``."""
    cpus = ctx.Queue()
    for c in sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else []:
        cpus.put(c)
    return cpus


def pin_to_core(cpus) -> None:
    """Pin this worker process to one core from ``cpus`` (see :func:`core_queue`). JAX's threads
    contend with IPOPT's on a shared core: one pinned corridor worker runs a row about 1.4x
    faster than an unpinned one, and two pinned sweep workers finish a sweep 2.6x sooner."""
    try:
        os.sched_setaffinity(0, {cpus.get_nowait()})
    except Exception:  # no affinity on this platform, or more workers than cores
        pass
