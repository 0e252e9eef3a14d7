"""Does the hover-to-cruise transition converge for every surrogate a user trains? Prints a table.

    python benchmarks/bench_transition.py [--seeds 10] [--nodes 20,40,60] [--final-speed 35]
                                          [--models DIR ...] [--cache DIR] [--guess ramp]
                                          [--inplane] [--pitch-penalty 100|none]
                                          [--ipopt KEY=VALUE ...] [--no-cache]

Trains default-config PIML-A (``vtol-aero train --model piml-a --data trim``, seeds 0 .. N-1) on
the bundled trim data, or takes saved model folders (``--models``), then solves the
minimum-energy transition to ``--final-speed`` with the default settings of
``trim.transition`` at each node count (a full solve, and mesh refinement from 20 nodes where it
does not converge in 300 iterations: the ``stages`` column), for each model and for the
low-fidelity model (``--inplane``: and the low-fidelity model with the rotors' in-plane force;
``--pitch-penalty none``: the pitch balance as a hard equality, the form before 2026-12-15).
Trained
models are kept in ``--cache`` (default ``benchmarks/.transition_models``) and reused on a rerun.

Targets (issue 13, 2-core CPU): optimal for 10 of 10 seeds and for the low-fidelity model at
20, 40 and 60 nodes; median wall time at 60 nodes at most 5 s. Wall time is the whole call of
``transition`` (initial guess and the first build of the node function included; the model's
own compilation is not, it is done once before). Where the time goes: ``model s`` is spent in
the model's callbacks (value and Jacobian evaluations, ``J evals`` of them), ``ipopt s`` in IPOPT
and CasADi's own evaluation of the NLP, ``guess s`` in the initial guess's trims, ``build s`` in
the node function's first build (its trace, or its kept traced program, and its compiled program
read from the cache: see vtol_aero/exported.py).

Compiled programs are kept in the CLI's persistent compilation cache (``--no-cache``: none), as
``vtol-aero transition`` keeps them; ``JAX_COMPILATION_CACHE_DIR`` set to a new folder measures a
first run. ``--ipopt KEY=VALUE`` (repeatable) passes an IPOPT option over transition's defaults.
"""

from __future__ import annotations

import argparse
import os
import platform
import time
from pathlib import Path

import numpy as np

import vtol_aero  # noqa: F401  (float64)
from trim import TrimModel
from trim.transition import PITCH_PENALTIES, transition


def main():
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", type=int, default=10)
    ap.add_argument("--nodes", default="20,40,60")
    ap.add_argument("--final-speed", type=float, default=35.0)
    ap.add_argument("--models", nargs="*", default=None)
    ap.add_argument("--cache", default=str(Path(__file__).parent / ".transition_models"))
    ap.add_argument("--guess", default="ramp", choices=["ramp", "corridor"])
    ap.add_argument("--no-lowfi", action="store_true")
    ap.add_argument("--inplane", action="store_true",
                    help="also the low-fidelity model with the rotors' in-plane force")
    ap.add_argument("--pitch-penalty", default=str(PITCH_PENALTIES[0]),
                    help="the pitch balance's elastic weight, or 'none' for a hard equality "
                         "(the form before 2026-12-15)")
    ap.add_argument("--ipopt", action="append", default=[], metavar="KEY=VALUE",
                    help="an IPOPT option over transition's defaults (repeatable), e.g. "
                         "limited_memory_max_history=100")
    ap.add_argument("--no-cache", action="store_true",
                    help="no persistent compilation cache (the CLI keeps one: see "
                         "vtol_aero.cli.compile_cache); every model then compiles its own")
    args = ap.parse_args()
    if not args.no_cache:
        from vtol_aero.cli import compile_cache

        cache = compile_cache()
    else:
        cache = None
    ipopt = {}
    for item in args.ipopt:
        key, _, text = item.partition("=")
        try:
            ipopt[key] = int(text) if text.lstrip("-").isdigit() else float(text)
        except ValueError:
            ipopt[key] = text
    pitch = None if args.pitch_penalty.lower() == "none" else float(args.pitch_penalty)
    nodes = [int(n) for n in args.nodes.split(",")]
    folders = args.models
    if folders is None:
        from vtol_aero.cli import main as cli

        folders = []
        for s in range(args.seeds):
            out = Path(args.cache) / f"piml-a-seed{s}"
            if not (out / "model.json").exists():
                cli(["train", "--model", "piml-a", "--data", "trim", "--seed", str(s), "--out",
                     str(out), "--quiet", "--force"])
            folders.append(str(out))
    models = ([] if args.no_lowfi else [("lowfi", TrimModel.lowfi())]) + (
        [("lowfi+inplane", TrimModel.lowfi(inplane_force=True))] if args.inplane else []) + [
        (Path(f).name, TrimModel.load(f)) for f in folders]
    rows = []
    print(f"{'model':22s} {'nodes':>5s} {'status':>8s} {'iter':>5s} {'wall s':>7s} "
          f"{'solve s':>7s} {'model s':>7s} {'J evals':>7s} {'ipopt s':>7s} {'guess s':>7s} "
          f"{'build s':>7s} "
          f"{'kJ':>6s} {'T s':>6s} {'defect':>8s}  stages", flush=True)
    for name, model in models:
        model.outputs_at(np.array([20.0, 2.0, 6000, 6000, 20, 20, 0, 3000]))  # compile once
        corr = None
        if args.guess == "corridor":
            from trim import corridor

            corr = corridor(model, np.arange(0.0, args.final_speed + 1e-9, 2.5),
                            np.arange(0.0, 110.0 + 1e-9, 10.0), progress=False, workers=1)
        for n in nodes:
            t0 = time.perf_counter()
            r = transition(model, v_final=args.final_speed, nodes=n, corridor=corr,
                           progress=False, pitch_penalty=pitch, ipopt_options=ipopt or None)
            wall = time.perf_counter() - t0
            rows.append((name, n, r.status, wall))
            tm = r.extra.get("timing", {})
            print(f"{name:22s} {n:5d} {r.status:>8s} {r.iterations:5d} {wall:7.1f} "
                  f"{r.solve_time_s:7.1f} {tm.get('model_s', np.nan):7.1f} "
                  f"{tm.get('model_evaluations', {}).get('jacobian', -1):7d} "
                  f"{tm.get('ipopt_and_casadi_s', np.nan):7.1f} {tm.get('guess_s', np.nan):7.1f} "
                  f"{tm.get('build_s', np.nan):7.2f} "
                  f"{r.energy_J / 1e3:6.1f} {r.duration_s:6.1f} {r.defects:8.1e}  "
                  + " > ".join(f"{d['stage']} {d['nodes']} {d['status']} {d['iterations']}"
                               for d in r.extra.get("stages", [])), flush=True)
    print()
    print(f"{'nodes':>5s} {'optimal (surrogates)':>22s} {'lowfi':>8s} {'median wall s':>14s}")
    for n in nodes:
        sur = [r for r in rows if r[1] == n and not r[0].startswith("lowfi")]
        low = [r for r in rows if r[1] == n and r[0] == "lowfi"]
        ok = sum(r[2] == "optimal" for r in sur)
        print(f"{n:5d} {f'{ok} of {len(sur)}':>22s} "
              f"{(low[0][2] if low else '-'):>8s} "
              f"{np.median([r[3] for r in rows if r[1] == n]):14.1f}")
    print(f"\n{platform.processor() or platform.machine()}, {os.cpu_count()} cores; guess "
          f"{args.guess}, final speed {args.final_speed:g} m/s, pitch penalty "
          f"{args.pitch_penalty}" + (f", IPOPT {ipopt}" if ipopt else "")
          + f"; compilation cache {cache or 'off'}")


if __name__ == "__main__":
    main()
