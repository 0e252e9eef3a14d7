"""How the default regularisation of PIML-A (and the ANN) was chosen: k-fold cross-validation on
the training rows only, then a check on a fresh Latin-hypercube test set of the reference model.

    python benchmarks/select_regularisation.py                 # 3-fold CV on the trim data
    python benchmarks/select_regularisation.py --data paper --folds 5
    python benchmarks/select_regularisation.py --test fresh.csv   # + RMSE on a fresh test set

Prints one row per setting: the cross-validated loss (mean squared error of the normalised
outputs over the held-out folds), the held-out / training loss ratio at the selected step, the
training time, and with --test the RMSE per output on the test rows, the bare low-fidelity model
alongside. The selection never sees the dataset's validation rows or the test set.
"""

from __future__ import annotations

import argparse
import itertools
import time
from dataclasses import replace

import numpy as np

from vtol_aero.data import load_dataset
from vtol_aero.surrogates import SurrogateConfig, build
from vtol_aero.training import TrainConfig, rmse, train

GRID = {
    "width": [64, 200],
    "weight_decay": [1e-4, 1e-2],
    "correction_penalty": [1e-2, 1e-1],
}


def cv_loss(kind, x, y, outputs, settings, folds, seed, steps):
    width = settings["width"]
    depth = 3 if width <= 64 else 6
    cfg = SurrogateConfig(kind=kind, outputs=outputs, width=width, depth=depth)
    tc = TrainConfig(steps=steps, patience=max(200, steps // 3), seed=seed,
                     weight_decay=settings["weight_decay"],
                     correction_penalty=settings["correction_penalty"])
    idx = np.array_split(np.random.default_rng(seed).permutation(len(x)), folds)
    losses, ratios, times = [], [], []
    for k in range(folds):
        fit = np.setdiff1d(np.arange(len(x)), idx[k])
        t0 = time.perf_counter()
        sur, hist = train(cfg, x[fit], y[fit], tc=tc, progress=False)
        times.append(time.perf_counter() - t0)
        z = (np.asarray(sur.batch(x[idx[k]])) - y[idx[k]]) / sur.y_norm.std
        losses.append(float(np.mean(np.asarray(z) ** 2)))
        if hist.train_loss_at_best:
            ratios.append(hist.best_stop_loss / hist.train_loss_at_best)
    return float(np.mean(losses)), float(np.median(ratios)) if ratios else np.nan, \
        float(np.mean(times))


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default="trim")
    ap.add_argument("--kind", default="piml-a")
    ap.add_argument("--folds", type=int, default=3)
    ap.add_argument("--steps", type=int, default=1000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--test", default=None, help="fresh test CSV (e.g. from data generate)")
    ap.add_argument("--only", default=None, help="width,weight_decay,correction_penalty")
    args = ap.parse_args()
    ds = load_dataset(args.data)
    tr = ds.part("train")
    outputs = ds.output_names
    x, y = tr.inputs, tr.columns(outputs)
    keys = list(GRID)
    combos = [dict(zip(keys, v)) for v in itertools.product(*GRID.values())]
    if args.only:
        vals = [float(v) for v in args.only.split(",")]
        combos = [{"width": int(vals[0]), "weight_decay": vals[1],
                   "correction_penalty": vals[2]}]
    if args.kind == "ann":
        combos = [c for c in combos if c["correction_penalty"] == 0.0]
    print(f"{args.kind} on {ds.source}: {len(x)} training rows, {args.folds}-fold CV, "
          f"{args.steps} steps")
    print(f"{'width':>6s} {'decay':>8s} {'penalty':>8s} {'cv loss':>9s} {'ratio':>7s} "
          f"{'time s':>7s}")
    rows = []
    for c in combos:
        loss, ratio, t = cv_loss(args.kind, x, y, outputs, c, args.folds, args.seed,
                                 args.steps)
        rows.append((c, loss))
        print(f"{c['width']:6d} {c['weight_decay']:8.0e} {c['correction_penalty']:8.0e} "
              f"{loss:9.4f} {ratio:7.2f} {t:7.1f}", flush=True)
    best = min(rows, key=lambda r: r[1])[0]
    print(f"selected: {best}")
    if args.test:
        test = load_dataset(args.test).usable
        xt, yt = test.inputs, test.columns(outputs)
        width = best["width"]
        cfg = SurrogateConfig(kind=args.kind, outputs=outputs, width=width,
                              depth=3 if width <= 64 else 6)
        tc = replace(TrainConfig(steps=args.steps, seed=args.seed),
                     weight_decay=best["weight_decay"],
                     correction_penalty=best["correction_penalty"])
        sur, hist = train(cfg, x, y, tc=tc, progress=False)
        low = build(SurrogateConfig(kind="lowfi", outputs=outputs), x, y)
        print(f"\nRMSE on {len(xt)} rows of {args.test}; gate {hist.gate}")
        print(f"{'model':8s}" + "".join(f"{o:>10s}" for o in outputs))
        for name, m in (("lowfi", low), (args.kind, sur)):
            print(f"{name:8s}" + "".join(f"{v:10.4g}" for v in rmse(m, xt, yt)))


if __name__ == "__main__":
    main()
