"""Cost of the optimisation problems with a trained PIML-A surrogate; prints a table.

    python benchmarks/bench_trim.py [--steps 400] [--speeds 0:45:1] [--tilts 0:110:2] [--nodes 60]
                                    [--workers 2] [--baseline] [--model DIR] [--no-cache]

PIML-A is trained on the bundled trim dataset's train rows (hover-rotor RPM sampled 0-6000, so it
can trim from hover to cruise). Then, with the surrogate:
- one trim point at 21 m/s (after a first at 20, which compiles): the median of 7 solves, its
  starts one after another and side by side (``solve_trim``'s default on several cores),
- the transition corridor on the grid (default 46 x 56: 1 m/s, 2 deg), elastic cells, rows shared
  by ``--workers`` processes (their start-up and compilation included in the time); with
  ``--baseline`` also the same grid in this one process with the plain NLP (the first version),
- the minimum-energy transition with the given number of nodes, its initial guess from that
  corridor.
The low-fidelity model's trim point is timed in the same run as a baseline.

Targets (issue 4, 2-core CPU): corridor 46 x 56 under 2 minutes, 60-node transition under 60 s.
(Issue 13: trim 40 ms, corridor 20 s, 60-node transition 5 s.)

Compiled programs are kept in the CLI's persistent compilation cache (``--no-cache``: none), so
the corridor's workers load the trim problem this process compiled; ``JAX_COMPILATION_CACHE_DIR``
set to a new folder measures a first run.
"""

from __future__ import annotations

import argparse
import math
import os
import platform
import time

import jax
import numpy as np
from _timing import print_table

import vtol_aero
from trim import TrimModel, corridor, solve_trim, transition
from vtol_aero.data import bundled
from vtol_aero.training import TrainConfig, train


def grid(text):
    lo, hi, step = (float(v) for v in text.split(":"))
    return np.arange(lo, hi + 0.5 * step, step)


def main():  # the corridor's workers are spawned: keep the __main__ guard below
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--steps", type=int, default=400)
    ap.add_argument("--speeds", default="0:45:1")
    ap.add_argument("--tilts", default="0:110:2")
    ap.add_argument("--nodes", type=int, default=60)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--baseline", action="store_true")
    ap.add_argument("--trim-only", action="store_true", help="stop after the trim points")
    ap.add_argument("--model", help="a saved PIML-A folder instead of training one")
    ap.add_argument("--no-cache", action="store_true",
                    help="no persistent compilation cache (the CLI keeps one, and so does this "
                         "benchmark by default: see vtol_aero.cli.compile_cache)")
    args = ap.parse_args()
    if not args.no_cache:
        from vtol_aero.cli import compile_cache

        compile_cache()
    rows = []
    ds = bundled("trim")
    tr = ds.part("train")
    if args.model:
        model = TrimModel.load(args.model)
        rows.append(("PIML-A", "-", f"loaded from {args.model}"))
    else:
        t0 = time.perf_counter()
        sur, hist = train("piml-a", tr.inputs, tr.columns(ds.output_names),
                          tc=TrainConfig(steps=args.steps), progress=False)
        rows.append(("train PIML-A on trim data", f"{time.perf_counter() - t0:.0f} s",
                     f"{len(tr)} rows, {hist.stopped}"))
        box = dict(ds.bounds)  # the dataset's declared sampling box (what vtol-aero train records)
        model = TrimModel.from_surrogate(sur, box, name="piml-a")
    lowfi = TrimModel.lowfi()
    for name, m in (("lowfi", lowfi), ("piml-a", model)):
        solve_trim(m, 20.0)  # compiles
        for threads, how in ((1, "starts one after another"), (None, "starts side by side")):
            times = []
            for _ in range(7):  # one solve varies by up to 1.5x from call to call: the median
                t0 = time.perf_counter()
                r = solve_trim(m, 21.0, threads=threads)
                times.append(time.perf_counter() - t0)
            rows.append((f"one trim point ({name}), {how}",
                         f"{np.median(times) * 1e3:.0f} ms",
                         f"{r.status}, {r.iterations} iterations over the starts; median of 7 "
                         f"(min {min(times) * 1e3:.0f} ms)"))
    if args.trim_only:
        print_table(rows, 9, 60)
        return
    speeds, tilts = grid(args.speeds), grid(args.tilts)
    res = corridor(model, speeds, tilts, progress=False, workers=args.workers)
    n = res.feasible.size
    rows.append((f"corridor {len(speeds)} x {len(tilts)} (piml-a), {args.workers} workers",
                 f"{res.time_s:.0f} s", f"{res.time_s / n * 1e3:.0f} ms/point, "
                 f"{int(res.feasible.sum())} of {n} feasible; target < 120 s"))
    if args.baseline:
        base = corridor(model, speeds, tilts, progress=False, workers=1, elastic=False)
        same = int((base.feasible == res.feasible).sum())
        rows.append(("  baseline: 1 process, plain NLP", f"{base.time_s:.0f} s",
                     f"{base.time_s / res.time_s:.2f}x the time; {int(base.feasible.sum())} "
                     f"feasible; {same} of {n} cells agree"))
    t0 = time.perf_counter()
    tr_res = transition(model, nodes=args.nodes, corridor=res)
    rows.append((f"transition {args.nodes} nodes (piml-a)", f"{time.perf_counter() - t0:.0f} s",
                 f"solve {tr_res.solve_time_s:.0f} s; {tr_res.message}; target < 60 s"))
    ranges = res.speed_range()
    print(f"\nvtol-aero trim benchmark - {platform.processor() or platform.machine()}, "
          f"{os.cpu_count()} CPUs, jax {jax.__version__}, vtol-aero {vtol_aero.__version__}\n")
    print_table(rows, 9, 60)
    print("\ncorridor speed range per tilt (piml-a):")
    for tilt, lo, hi in ranges[:: max(1, len(ranges) // 12)]:
        print(f"  tilt {tilt:5.1f} deg: " + ("closed" if math.isnan(lo) else f"{lo:g}-{hi:g} m/s"))


if __name__ == "__main__":
    main()
