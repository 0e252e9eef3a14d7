"""Do default surrogates' trims hold on the reference model? (issue 10's targets)

    python benchmarks/bench_verify.py                      # PIML-A, defaults, trim data, seed 0
    python benchmarks/bench_verify.py --seeds 3 --kinds piml-a,ann,lowfi
    python benchmarks/bench_verify.py --width 64 --depth 3 --weight-decay 1e-2 --penalty 0.1

Trains each model on the dataset's train rows (the settings given, else the defaults a user gets
from ``vtol-aero train``), trims it at 0, 5, ..., 45 m/s, re-evaluates every trim on the
reference model (``vtol_aero.oracle.ReferenceOracle``) and prints, per model and seed: how many
trims hold within the tolerance (2 % of W for forces, 2 % of W c for the pitching moment, power
within 5 %), the worst residual, the worst power error, the training time and the held-out /
training loss ratio at the selected step. The per-speed table follows.

``--at-truth`` also evaluates each model at the reference model's own least-power trims (the
reference trimmed through the CasADi bridge, cached by ``bench_refine.reference_trims``) and
prints the model's residuals of the trim equations there, as fractions of W (and W c), and its
power error: how far the model is from the truth where the truth's optimum lies, whatever the
optimiser does with it.
"""

from __future__ import annotations

import argparse
import time
from dataclasses import replace

import numpy as np

import trim
from trim.verify import verify_trims
from vtol_aero.data import load_dataset
from vtol_aero.oracle import ReferenceOracle
from vtol_aero.surrogates import SurrogateConfig
from vtol_aero.training import TrainConfig, train


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default="trim")
    ap.add_argument("--kinds", default="piml-a")
    ap.add_argument("--seeds", type=int, default=1)
    ap.add_argument("--speeds", default="0,5,10,15,20,25,30,35,40,45")
    ap.add_argument("--width", type=int, default=None)
    ap.add_argument("--depth", type=int, default=None)
    ap.add_argument("--steps", type=int, default=None)
    ap.add_argument("--weight-decay", type=float, default=None)
    ap.add_argument("--penalty", type=float, default=None)
    ap.add_argument("--anchors", type=int, default=None)
    ap.add_argument("--no-gate", action="store_true")
    ap.add_argument("--table", action="store_true", help="print every point")
    ap.add_argument("--at-truth", action="store_true",
                    help="the models' residuals at the reference model's own trims")
    args = ap.parse_args()
    ds = load_dataset(args.data)
    tr = ds.part("train")
    outputs = ds.output_names
    speeds = [float(v) for v in args.speeds.split(",")]
    oracle = ReferenceOracle(progress=False)
    over = {k: v for k, v in (("steps", args.steps), ("weight_decay", args.weight_decay),
                              ("correction_penalty", args.penalty),
                              ("anchor_points", args.anchors)) if v is not None}
    if args.no_gate:
        over["physics_gate"] = False
    print(f"{ds.source}: {len(tr)} train rows; settings {over or 'defaults'}; "
          f"width {args.width or 'default'}, depth {args.depth or 'default'}")
    print(f"{'model':8s} {'seed':>4s} {'hold':>6s} {'worst res':>10s} {'worst P err':>11s} "
          f"{'median res':>10s} {'train s':>8s} {'ratio':>6s}  gate")
    tables, truth = [], []
    cache = None
    if args.at_truth:
        from bench_refine import reference_trims

        cache = reference_trims(speeds)
    for kind in args.kinds.split(","):
        for seed in range(args.seeds if kind not in ("lowfi", "lowfi-gp") else 1):
            t0 = time.perf_counter()
            if kind == "lowfi":
                model, ratio, gate = trim.TrimModel.lowfi(), float("nan"), ""
            else:
                cfg = SurrogateConfig(kind=kind, outputs=outputs, width=args.width,
                                      depth=args.depth)
                tc = replace(TrainConfig(seed=seed), **over)
                sur, hist = train(cfg, tr.inputs, tr.columns(outputs), tc=tc, progress=False)
                ratio = (hist.best_stop_loss / hist.train_loss_at_best
                         if hist.train_loss_at_best else float("nan"))
                gate = "".join(str(int(g)) for g in hist.gate)
                model = trim.TrimModel.from_surrogate(sur, ds.bounds, name=kind)
            t_train = time.perf_counter() - t0
            results = [trim.solve_trim(model, v) for v in speeds]
            ver = verify_trims(model, results, oracle)
            pts = ver.points
            hold = sum(p.verdict == "holds" for p in pts)
            res = [p.worst for p in pts if np.isfinite(p.worst)]
            perr = [abs(p.power_error) for p in pts if np.isfinite(p.power_error)]
            print(f"{kind:8s} {seed:4d} {hold:3d}/{len(pts):<2d} {max(res, default=np.nan):10.3f} "
                  f"{max(perr, default=np.nan):11.3f} {np.median(res) if res else np.nan:10.3f} "
                  f"{t_train:8.1f} {ratio:6.2f}  {gate}", flush=True)
            tables.append(f"{kind} seed {seed}\n" + ver.table())
            if cache is not None:
                truth.append((f"{kind} {seed}" if kind != "lowfi" else kind,
                              at_truth(model, cache, speeds)))
    if args.table:
        print("\n" + "\n\n".join(tables))
    if truth:
        print("\nat the reference model's own least-power trims: the model's residuals of the "
              "trim equations (fractions of W; pitch of W c) and its power error")
        print(f"{'model':12s} {'V m/s':>5s} {'lift':>7s} {'drag':>7s} {'pitch':>7s} {'P err':>7s}")
        for name, rows in truth:
            for v, r in rows:
                print(f"{name:12s} {v:5g} {r[0]:+7.3f} {r[1]:+7.3f} {r[2]:+7.3f} {r[3]:+7.1%}")
            worst = [max(map(abs, r[:3])) for _, r in rows]
            print(f"{name:12s} worst {max(worst):.3f}, median {np.median(worst):.3f}")

def at_truth(model, cache, speeds):
    """(speed, (lift, drag, pitch, power error)) of ``model`` at each reference trim."""
    from trim.trim_point import mass_properties, trim_residuals
    from trim.verify import force_residuals

    mp = mass_properties(model.aircraft)
    out = []
    for v in speeds:
        c = cache[f"{v:g}"]
        if c["status"] != "trimmed":
            continue
        o = model.outputs_at(np.array(c["inputs"]))
        r = force_residuals(trim_residuals(model.aircraft, o, c["inputs"], 0.0, mp))
        out.append((v, (r["lift"], r["drag"], r["pitch"], o["power"] / c["power_W"] - 1)))
    return out


if __name__ == "__main__":
    main()
