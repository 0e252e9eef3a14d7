"""A design sweep on local processes and on a Dask LocalCluster: time and agreement; prints a table.

    python benchmarks/bench_sweep.py [--points 20] [--speeds 0,20,35] [--workers 2]
                                     [--model lowfi] [--param mass --lo 20 --hi 29.5]

Target (issue 13, 2-core CPU): a 20-point mass sweep at 3 speeds in at most 30 s on local
processes, and the same sweep on a Dask LocalCluster gives identical numbers. Times include the
processes' start-up and their compilation of the model (through the user's compilation cache,
as the CLI does: the first run on a machine compiles, later ones read the cache; --no-cache
turns it off). The cluster's start-up is not timed. Processes that compile the model each on
their own can differ in the last bits (XLA's code for a different thread count); reading the
same cached program, they agree bit for bit.
"""

from __future__ import annotations

import argparse
import math
import os
import time

import numpy as np
from _timing import print_table

from trim.sweep import sweep


def main():
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--points", type=int, default=20)
    ap.add_argument("--speeds", default="0,20,35")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--model", default="lowfi")
    ap.add_argument("--param", default="mass")
    ap.add_argument("--lo", type=float, default=20.0)
    ap.add_argument("--hi", type=float, default=29.5)
    ap.add_argument("--no-cache", action="store_true")
    args = ap.parse_args()
    if args.no_cache:
        os.environ["VTOL_AERO_CACHE"] = "off"
    from vtol_aero.cli import compile_cache

    compile_cache()
    grid = {args.param: list(np.linspace(args.lo, args.hi, args.points))}
    speeds = [float(v) for v in args.speeds.split(",")]
    rows = []
    t0 = time.perf_counter()
    local = sweep(grid, speeds, model=args.model, workers=args.workers, progress=False)
    t_local = time.perf_counter() - t0
    n_ok = sum(r["status"] == "trimmed" for r in local)
    rows.append((f"{args.points} x {len(speeds)} sweep, {args.workers} local processes",
                 f"{t_local:.1f} s", f"{n_ok} of {len(local)} trimmed; target <= 30 s"))
    from dask.distributed import Client, LocalCluster

    with LocalCluster(n_workers=args.workers, threads_per_worker=1, processes=True,
                      dashboard_address=None) as cluster, Client(cluster) as client:
        t0 = time.perf_counter()
        remote = sweep(grid, speeds, model=args.model, client=client, progress=False)
        t_dask = time.perf_counter() - t0
    same = all(a["status"] == b["status"] and (
        a["power_W"] == b["power_W"] or (math.isnan(a["power_W"]) and math.isnan(b["power_W"])))
        for a, b in zip(local, remote, strict=True))
    diff = max((abs(a["power_W"] - b["power_W"]) for a, b in zip(local, remote)
                if a["status"] == b["status"] == "trimmed"), default=0.0)
    statuses = all(a["status"] == b["status"] for a, b in zip(local, remote))
    verdict = ("bit-identical rows" if same else
               f"same statuses, powers agree within {diff:.1e} W" if statuses and diff < 1e-6
               else f"DIFFERENT rows (largest power difference {diff:.3g} W)")
    rows.append((f"  the same on a Dask LocalCluster ({args.workers} workers)",
                 f"{t_dask:.1f} s", verdict))
    print_table(rows)
    print(f"\n{os.cpu_count()} cores; model {args.model}; cache "
          f"{'off' if args.no_cache else 'on'}")


if __name__ == "__main__":  # workers are spawned
    main()
