"""Shared timing and table helpers of the benchmark scripts."""

from __future__ import annotations

import time

import numpy as np


def timeit(fn, repeat=20, min_time=0.5, max_runs=2000):
    """Median wall time of ``fn()`` [s] after one warm-up call, over at least ``repeat`` runs and
    ``min_time`` seconds (at most ``max_runs``)."""
    fn()
    times = []
    t_end = time.perf_counter() + min_time
    while len(times) < repeat or time.perf_counter() < t_end:
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
        if len(times) >= max_runs:
            break
    return float(np.median(times))


def print_table(rows, time_width=12, rule_extra=40):
    """Print (case, time, note) rows as an aligned table."""
    w = max(len(r[0]) for r in rows)
    print(f"{'case':{w}s}  {'time':>{time_width}s}  note")
    print("-" * (w + rule_extra))
    for name, t, note in rows:
        print(f"{name:{w}s}  {t:>{time_width}s}  {note}")


def print_report(title: str, rows, time_width=12, rule_extra=40):
    """A benchmark's heading (vtol-aero's version, the machine, JAX's version), then its table."""
    import os
    import platform

    import jax

    import vtol_aero

    cpu = platform.processor() or platform.machine()
    print(f"\nvtol-aero {vtol_aero.__version__} {title} - {cpu}, {os.cpu_count()} CPUs, "
          f"jax {jax.__version__}\n")
    print_table(rows, time_width, rule_extra)
