"""How the default regularisation of PIML-A was chosen: k-fold cross-validation on the training
rows only (``vtol_aero.training.select_regularisation``, what ``vtol-aero train --cv K`` runs),
then a check on a fresh Latin-hypercube test set of the reference model.

    python benchmarks/select_regularisation.py                  # 3-fold CV on the trim data
    python benchmarks/select_regularisation.py --data paper --folds 5
    python benchmarks/select_regularisation.py --test fresh.csv    # + RMSE on a fresh test set

Prints one row per setting: width and depth of the transfer network, AdamW weight decay, the
correction / transfer penalty and the cross-validated loss (mean squared error of the normalised
outputs over the held-out folds). The selection never sees the dataset's validation rows or the
test set. Measured 2026-12-14 (trim data, 282 rows, 3 folds, 600 steps, no anchor points yet):
width 64 / decay 1e-4 / penalty 0.1 was selected (0.1545; 200 x 6 at best 0.1707).
"""

from __future__ import annotations

import argparse
import itertools
from dataclasses import replace

from vtol_aero.data import load_dataset
from vtol_aero.surrogates import SurrogateConfig, build
from vtol_aero.training import TrainConfig, rmse, select_regularisation, train

GRID = {"arch": [(64, 3), (200, 6)], "weight_decay": [1e-4, 1e-2],
        "correction_penalty": [1e-2, 1e-1]}


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default="trim")
    ap.add_argument("--kind", default="piml-a")
    ap.add_argument("--folds", type=int, default=3)
    ap.add_argument("--steps", type=int, default=600)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--test", default=None, help="fresh test CSV (e.g. from data generate)")
    args = ap.parse_args()
    ds = load_dataset(args.data)
    tr = ds.part("train")
    outputs = ds.output_names
    x, y = tr.inputs, tr.columns(outputs)
    grid = [{"width": w, "depth": d, "weight_decay": wd, "correction_penalty": p}
            for (w, d), wd, p in itertools.product(*GRID.values())]
    cfg = SurrogateConfig(kind=args.kind, outputs=outputs)
    tc = TrainConfig(steps=args.steps, patience=max(200, args.steps // 3), seed=args.seed)
    cfg_best, tc_best, rec = select_regularisation(cfg, x, y, k=args.folds, grid=grid, tc=tc)
    print(f"{args.kind} on {ds.source}: {len(x)} training rows, {args.folds}-fold CV, "
          f"{args.steps} steps")
    print(f"{'width':>6s} {'depth':>6s} {'decay':>8s} {'penalty':>8s} {'cv loss':>9s}")
    for r in rec["table"]:
        print(f"{r['width']:6d} {r['depth']:6d} {r['weight_decay']:8.0e} "
              f"{r['correction_penalty']:8.0e} {r['cv_loss']:9.4f}")
    print(f"selected: {rec['selected']}")
    if args.test:
        test = load_dataset(args.test).usable
        xt, yt = test.inputs, test.columns(outputs)
        sur, hist = train(cfg_best, x, y, tc=replace(tc_best, steps=args.steps), progress=False)
        low = build(SurrogateConfig(kind="lowfi", outputs=outputs), x, y)
        print(f"\nRMSE on {len(xt)} rows of {args.test}; gate {hist.gate}")
        print(f"{'model':8s}" + "".join(f"{o:>10s}" for o in outputs))
        for name, m in (("lowfi", low), (args.kind, sur)):
            print(f"{name:8s}" + "".join(f"{v:10.4g}" for v in rmse(m, xt, yt)))


if __name__ == "__main__":
    main()
