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
    tables = []
    for kind in args.kinds.split(","):
        for seed in range(args.seeds if kind != "lowfi" else 1):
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
    if args.table:
        print("\n" + "\n\n".join(tables))


if __name__ == "__main__":
    main()
