"""Issue 12's targets: refine default PIML-A until its trims hold on the reference model.

    python benchmarks/bench_refine.py --kind lowfi-gp        # the same for another surrogate

    python benchmarks/bench_refine.py                        # trim data (budget 40), paper (60)
    python benchmarks/bench_refine.py --data trim --seeds 3
    python benchmarks/bench_refine.py --truth                # + the reference's own trims
    python benchmarks/bench_refine.py --data trim --budget 80 --transition 35 --lhs ''
    python benchmarks/bench_refine.py --data trim --budget 120 --slopes 0.02 --truth --lhs ''

For each dataset and training seed: train PIML-A with the defaults ``vtol-aero train`` uses, trim
it at 0, 5, ..., 45 m/s and check the trims on the reference model (before), then run
``trim.refine`` with the reference oracle and the dataset's budget of extra oracle rows, and check
the refined model's trims again, re-solved from scratch (after; the same check ``vtol-aero
verify`` makes, not the loop's own bookkeeping). Tolerances: 1 % of W (forces), 1 % of W c
(pitching moment), power within 3 % of the reference's at the same state.

Then the Latin-hypercube baseline (``--lhs 1,2,4``, multiples of the budget; ``--lhs ''`` for
none): the same correction refine fits, on Latin-hypercube rows over the dataset's box, at the
rows refine used and at those multiples, its trims verified the same way; the table says how many
more rows it needs for as many trims that hold.

``--transition V`` also refines the minimum-energy transition to V m/s (``refine(...,
transition=V)``, ``--transition-nodes`` nodes, default 20, its rows from the same budget) and
checks a schedule of ``--check-nodes`` nodes (default 40) of the model before and after refine
node by node on the reference model (``verify_schedule``; issue 12's target: force residuals
below 2 % of W at every node). ``--max-rounds`` caps refine's rounds.

``--truth`` also trims the reference model itself through the CasADi bridge at each speed (9-130 s
a point on one core; cached in benchmarks/.cache/reference_trims.json) and prints the refined trims'
power against the reference's least-power trim (in the trim data's box; the paper data's box
holds the hover rotors at 5000 RPM, another problem, not compared).

``--slopes STEP`` runs ``refine(..., slopes=STEP)``: after a trim holds, rows at its slopes along
the trim manifold too (the fourth target's; more rows than the budget of the first target).
"""

from __future__ import annotations

import argparse
import json
import math
import subprocess
import sys
import time
from pathlib import Path

import jax
import numpy as np

import trim
from trim.refine import refine
from trim.verify import verify_schedule, verify_trims
from vtol_aero.data import load_dataset
from vtol_aero.oracle import ReferenceOracle
from vtol_aero.surrogates import SurrogateConfig
from vtol_aero.training import TrainConfig, train

BUDGET = {"trim": 40, "paper": 60}
CACHE = Path(__file__).parent / ".cache" / "reference_trims.json"


def _physics_stamp() -> str:
    """sha256 of the default aircraft file and of every module of the vtol_aero and trim
    packages (more than the physics and the trim solver: a change anywhere in them recomputes
    the reference trims, never too few)."""
    import hashlib

    import vtol_aero

    pkg = Path(vtol_aero.__file__).parent
    h = hashlib.sha256()
    for f in [pkg / "data" / "default_aircraft.toml", *sorted(pkg.glob("*.py")),
              *sorted(Path(trim.__file__).parent.glob("*.py"))]:
        h.update(f.name.encode() + f.read_bytes())
    return h.hexdigest()


def reference_trims(speeds):
    """Least-power trims of the reference model itself (cached: they take minutes)."""
    import jax.numpy as jnp

    from vtol_aero.paper import OUTPUTS, paper_operating_point
    from vtol_aero.reference import ReferenceModel

    # keyed by what the reference trims depend on: the aircraft file and the package's sources (a
    # cache from before a physics change would otherwise be compared with today's model)
    stamp = _physics_stamp()
    cache = json.loads(CACHE.read_text()) if CACHE.is_file() else {}
    if cache.get("_physics") != stamp:
        cache = {"_physics": stamp}
    todo = [v for v in speeds if f"{v:g}" not in cache]
    if todo:
        ref = ReferenceModel("default")

        def f(x):
            loads, _ = ref(paper_operating_point(ref.lowfi, x))
            return jnp.concatenate([loads.coefficients_ref, loads.power[None]])

        model = trim.TrimModel("reference", f, OUTPUTS, dict(trim.LOWFI_BOX, rpm_star=(
            4000.0, 10000.0), rpm_port=(4000.0, 10000.0)), ref.lowfi.aircraft)
        for v in todo:
            t0 = time.perf_counter()
            r = trim.solve_trim(model, v)
            cache[f"{v:g}"] = {"status": r.status, "power_W": r.power_W,
                               "inputs": [float(a) for a in r.inputs], "limit": r.limit,
                               "time_s": time.perf_counter() - t0}
            print(f"  reference trim at {v:g} m/s: {r.status}, {r.power_W:.0f} W "
                  f"({time.perf_counter() - t0:.0f} s)", flush=True)
            CACHE.parent.mkdir(exist_ok=True)
            CACHE.write_text(json.dumps(cache, indent=1))
    return cache


def _count(ver):
    pts = ver.points
    hold = sum(p.verdict == "holds" for p in pts)
    res = [p.worst for p in pts if math.isfinite(p.worst)]
    perr = [abs(p.power_error) for p in pts if math.isfinite(p.power_error)]
    return hold, max(res, default=math.nan), max(perr, default=math.nan)


def lhs_baseline(model, ds, oracle, speeds, sizes, seed, tol, ptol):
    """The issue's baseline: the same correction as refine's (vtol_aero.discrepancy, fitted the
    way trim.refine fits it), on Latin-hypercube rows over the dataset's box instead of the
    optimiser's points. Per size n: (n, usable rows, speeds that hold, worst residual)."""
    from scipy.stats import qmc

    from trim.refine import output_scales, speed_support_default
    from vtol_aero.discrepancy import Refined, fit_discrepancy
    from vtol_aero.paper import PAPER_INPUTS

    names = tuple(model.outputs)
    lo = np.array([ds.bounds[k][0] for k in PAPER_INPUTS])
    hi = np.array([ds.bounds[k][1] for k in PAPER_INPUTS])
    width = np.where(hi > lo, hi - lo, 1.0)
    y_scale = output_scales(ds, names)
    support = speed_support_default(speeds, width)
    out = []
    for n in sizes:
        x = lo + qmc.LatinHypercube(d=8, seed=1000 + seed).random(n) * (hi - lo)
        res = oracle(x)
        use = np.flatnonzero(res.ok)
        y = np.column_stack([res.outputs[:, list(res.output_names).index(k)]
                             for k in names])[use]
        base = np.asarray(jax.jit(jax.vmap(model.fun))(x[use]))
        disc, _ = fit_discrepancy(x[use], y - base, lo, width, y_scale, None, support)
        m = trim.TrimModel(f"lhs{n}", Refined(model.fun, disc, names), names, dict(model.box),
                           model.aircraft)
        ver = verify_trims(m, [trim.solve_trim(m, v) for v in speeds], oracle, tol, ptol)
        hold, worst, _ = _count(ver)
        out.append((n, int(len(use)), hold, worst))
    return out


def schedule_check(model, oracle, v_final, nodes=40):
    """A minimum-energy transition of ``model`` to ``v_final``, each node re-evaluated on the
    oracle: (status, worst node residual as a fraction of W and W c, worst power error, nodes
    answered, nodes within 2 %)."""
    sched = trim.transition(model, v_final=v_final, nodes=nodes, progress=False)
    if not len(np.asarray(sched.inputs)):
        return sched.status, math.nan, math.nan, 0, 0
    ver = verify_schedule(model, sched, oracle, tol=0.02, power_tol=0.05)
    ok = [p for p in ver.points if math.isfinite(p.worst)]  # nodes the oracle answered
    worst = max((p.worst for p in ok), default=math.nan)
    perr = max((abs(p.power_error) for p in ok), default=math.nan)
    return sched.status, worst, perr, len(ok), sum(p.worst <= 0.02 for p in ok)


def one(case, speeds, around, explore, lhs_sizes=(), v_transition=None, kind="piml-a",
        transition_nodes=20, check_nodes=40, max_rounds=None, slopes=0.0):
    """Train, verify, refine and verify again one (dataset, seed, budget), then the Latin-
    hypercube baseline at ``lhs_sizes`` x the budget (and at the rows refine used); a JSON line.
    With ``v_transition``, refine the transition to that speed too, and check a schedule node by
    node before and after."""
    name, seed, budget = case.split(",")
    seed, budget = int(seed), int(budget)
    oracle = ReferenceOracle(progress=False)
    tol, ptol = 0.01, 0.03
    ds = load_dataset(name)
    tr = ds.part("train")
    t0 = time.perf_counter()
    sur, _ = train(SurrogateConfig(kind=kind, outputs=ds.output_names), tr.inputs,
                   tr.columns(ds.output_names), tc=TrainConfig(seed=seed), progress=False)
    t_train = time.perf_counter() - t0
    model = trim.TrimModel.from_surrogate(sur, ds.bounds, name=kind)
    before = verify_trims(model, [trim.solve_trim(model, v) for v in speeds], oracle, tol, ptol)
    t0 = time.perf_counter()
    res = refine(model, oracle, speeds, dataset=ds, budget=budget, tol=tol, power_tol=ptol,
                 around=around, explore=explore, transition=v_transition, progress=False,
                 slopes=slopes,
                 transition_nodes=transition_nodes,
                 **({"max_rounds": max_rounds} if max_rounds else {}),
                 say=lambda m: print("  " + m, file=sys.stderr))
    t_ref = time.perf_counter() - t0
    after = verify_trims(res.model, [trim.solve_trim(res.model, v) for v in speeds], oracle,
                         tol, ptol)
    hb, rb, pb = _count(before)
    ha, ra, pa = _count(after)
    sched = []
    if v_transition is not None:
        t0 = time.perf_counter()
        sched = [schedule_check(m, oracle, v_transition, check_nodes)
                 for m in (model, res.model)]
        print(f"  transition checks: {time.perf_counter() - t0:.0f} s", file=sys.stderr)
    lhs = []
    if lhs_sizes:
        t0 = time.perf_counter()
        sizes = sorted({len(res.row_round), *(k * budget for k in lhs_sizes)} - {0})
        lhs = lhs_baseline(model, ds, oracle, speeds, sizes, seed, tol, ptol)
        print(f"  Latin hypercube baseline: {time.perf_counter() - t0:.0f} s", file=sys.stderr)
    print(json.dumps({"message": res.message, "t_refine": t_ref, "lhs": lhs, "sched": sched,
                      "states": sorted({t.state for t in res.tracks}),
                      "row": [name, len(tr), seed, budget, hb, rb, pb, len(res.row_round),
                              len(res.rounds), ha, ra, pa, res.status, t_train, t_ref],
                      "table": after.table(),
                      "after": [p.power_oracle_W for p in after.points]}))


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default="trim,paper")
    ap.add_argument("--seeds", type=int, default=1)
    ap.add_argument("--kind", default="piml-a", help="the surrogate refined (default PIML-A; "
                    "lowfi-gp has no seed: one case per dataset)")
    ap.add_argument("--speeds", default="0,5,10,15,20,25,30,35,40,45")
    ap.add_argument("--budget", type=int, default=None, help="override the per-dataset budget")
    ap.add_argument("--around", type=int, default=0)
    ap.add_argument("--no-explore", action="store_true")
    ap.add_argument("--truth", action="store_true")
    ap.add_argument("--table", action="store_true", help="print every point")
    ap.add_argument("--lhs", default="1,2,4", help="Latin-hypercube baseline sizes, multiples "
                    "of the budget ('' for none)")
    ap.add_argument("--transition", type=float, default=None, metavar="V",
                    help="refine the minimum-energy transition to V m/s too (the rows come "
                    "out of the same budget), and check a schedule node by node on the "
                    "reference model, before and after")
    ap.add_argument("--transition-nodes", type=int, default=20,
                    help="nodes of the schedule refine solves each round (default 20)")
    ap.add_argument("--check-nodes", type=int, default=40,
                    help="nodes of the schedule checked on the reference model (default 40)")
    ap.add_argument("--max-rounds", type=int, default=None, help="refine's rounds at most")
    ap.add_argument("--slopes", type=float, default=0.0, metavar="STEP",
                    help="refine(slopes=STEP): also ask at the verified trims' slopes")
    ap.add_argument("--one", default=None, help=argparse.SUPPRESS)
    args = ap.parse_args()
    speeds = [float(v) for v in args.speeds.split(",")]
    lhs_sizes = [int(v) for v in args.lhs.split(",") if v.strip()]
    if args.one:
        return one(args.one, speeds, args.around, not args.no_explore, lhs_sizes,
                   args.transition, args.kind, args.transition_nodes, args.check_nodes,
                   args.max_rounds, args.slopes)
    tol, ptol = 0.01, 0.03
    rows, tables, finals, lhs_rows = [], [], [], []
    for name in args.data.split(","):
        budget = args.budget or BUDGET.get(name, 40)
        for seed in range(args.seeds if args.kind != "lowfi-gp" else 1):
            # one process per case: every refine round compiles its corrected model (about
            # 1000 memory maps for PIML-A), and a process has at most vm.max_map_count (65530)
            cmd = [sys.executable, __file__, "--one", f"{name},{seed},{budget}", "--speeds",
                   args.speeds, "--around", str(args.around), "--lhs", args.lhs,
                   "--kind", args.kind, "--slopes", str(args.slopes)] + (
                       ["--no-explore"] if args.no_explore else []) + (
                       ["--transition", str(args.transition), "--transition-nodes",
                        str(args.transition_nodes), "--check-nodes", str(args.check_nodes)]
                       if args.transition else []) + (
                       ["--max-rounds", str(args.max_rounds)] if args.max_rounds else [])
            out = subprocess.run(cmd, capture_output=True, text=True)
            line = [ln for ln in out.stdout.splitlines() if ln.startswith("{")]
            if out.returncode or not line:
                print(f"{name} seed {seed}: failed\n{out.stderr[-2000:]}", flush=True)
                continue
            r = json.loads(line[-1])
            print(f"{name} seed {seed}: {r['message']} ({r['t_refine']:.0f} s; states "
                  f"{r['states']})", flush=True)
            rows.append(tuple(r["row"]))
            lhs_rows.append((name, seed, r["row"][7], r["row"][9], r["lhs"]))
            tables.append(f"{name}, seed {seed}, after refine\n" + r["table"])
            finals.append((name, seed, r["after"]))
            for label, (st, worst, perr, n_nodes, n_hold) in zip(("before", "after"),
                                                                 r["sched"]):
                print(f"  transition to {args.transition:g} m/s, {label} refine: {st}; worst node "
                      f"residual on the reference {100 * worst:.2f} % of W (W c), power error "
                      f"{100 * perr:.1f} %; {n_hold} of {n_nodes} nodes within 2 %", flush=True)
    n = len(speeds)
    print(f"\ntrims at {args.speeds} m/s on the reference model: hold = within {100 * tol:g} % "
          f"of W (and W c) and power within {100 * ptol:g} %; residual and power error are the "
          "worst over the speeds")
    print(f"{'data':6s} {'rows':>4s} {'seed':>4s} {'budget':>6s} | {'hold':>5s} {'resid':>7s} "
          f"{'P err':>6s} | {'used':>4s} {'rnds':>4s} {'hold':>5s} {'resid':>7s} {'P err':>6s} "
          f"{'status':>13s} {'train s':>7s} {'refine s':>8s}")
    print(f"{'':23s}|{'before':^21s}|{'after refine':^60s}")
    for r in rows:
        print(f"{r[0]:6s} {r[1]:4d} {r[2]:4d} {r[3]:6d} | {r[4]:2d}/{n:<2d} {100 * r[5]:6.2f}% "
              f"{100 * r[6]:5.1f}% | {r[7]:4d} {r[8]:4d} {r[9]:2d}/{n:<2d} {100 * r[10]:6.2f}% "
              f"{100 * r[11]:5.1f}% {r[12]:>13s} {r[13]:7.0f} {r[14]:8.0f}")
    if any(r[4] for r in lhs_rows):
        print("\nthe same correction on Latin-hypercube rows over the dataset's box instead "
              "(rows asked of the oracle: speeds that hold, worst residual)")
        for name, seed, used, held, lhs in lhs_rows:
            cells = "  ".join(f"{m}: {h}/{n} {100 * w:.2f}%" for m, _, h, w in lhs)
            need = [m for m, _, h, _ in lhs if h >= held]
            factor = (f"{need[0] / used:.1f}x the rows" if need else
                      f"more than {max(m for m, *_ in lhs) / used:.1f}x the rows")
            print(f"{name:6s} seed {seed}: refine {held}/{n} with {used} rows | LHS {cells} | "
                  f"LHS needs {factor} for as many")
    if args.table:
        print("\n" + "\n\n".join(tables))
    if args.truth:
        cache = reference_trims(speeds)
        print("\nrefined trims' power against the reference model's own least-power trim")
        print(f"{'data':6s} {'seed':>4s} " + " ".join(f"{v:>7g}" for v in speeds))
        print(f"{'ref W':11s} " + " ".join(
            f"{cache[f'{v:g}']['power_W']:7.0f}" if cache[f"{v:g}"]["status"] == "trimmed"
            else f"{'none':>7s}" for v in speeds))
        for name, seed, after in finals:
            if name != "trim":
                continue  # the paper box holds the hover rotors at 5000 RPM: another problem
            cells = []
            for v, p in zip(speeds, after):
                c = cache[f"{v:g}"]
                if c["status"] != "trimmed" or p is None or not math.isfinite(p):
                    cells.append(f"{'-':>7s}")
                else:
                    cells.append(f"{100 * (p / c['power_W'] - 1):+6.1f}%")
            print(f"{name:6s} {seed:4d} " + " ".join(cells))


if __name__ == "__main__":
    np.set_printoptions(precision=4)
    main()
