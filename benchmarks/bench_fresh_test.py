"""Surrogates trained with default settings, scored on a fresh Latin-hypercube test set of the
reference model drawn with a seed the project never used for anything else (issue 10).

    python benchmarks/bench_fresh_test.py                       # paper-protocol data, 3 seeds
    python benchmarks/bench_fresh_test.py --data trim --samples 200 --test-seed 5551212
    python benchmarks/bench_fresh_test.py --test fresh.csv      # a test set made beforehand

Prints the RMSE per output (coefficients on q_ref, power in W), the mean over the training seeds,
for the bare low-fidelity model, the ANN, PIML-B and PIML-A (and, asked for, the Gaussian-process
discrepancy ``lowfi-gp``, which has no seed: one fit), and marks the best per output; then the
spread of each over the seeds. The test rows are never seen in training or in any
selection.
"""

from __future__ import annotations

import argparse

import numpy as np

from vtol_aero.data import PAPER_BOUNDS, TRIM_BOUNDS, generate, load_dataset
from vtol_aero.surrogates import SurrogateConfig, build
from vtol_aero.training import TrainConfig, rmse, train

TEST_SEED = 20261214  # drawn for this benchmark only


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default="paper")
    ap.add_argument("--kinds", default="ann,piml-b,piml-a")
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--test", default=None, help="a test CSV; default: draw one")
    ap.add_argument("--test-seed", type=int, default=TEST_SEED)
    ap.add_argument("--samples", type=int, default=100)
    args = ap.parse_args()
    ds = load_dataset(args.data)
    tr = ds.part("train")
    if args.test:
        test = load_dataset(args.test).usable
    else:
        bounds = TRIM_BOUNDS if args.data == "trim" else PAPER_BOUNDS
        test = generate(args.samples, bounds=bounds, seed=args.test_seed, progress=False,
                        workers=2).usable
    outputs = tuple(o for o in ds.output_names if o != "CY")
    x, y = tr.inputs, tr.columns(outputs)
    xt, yt = test.inputs, test.columns(outputs)
    table = {"lowfi": rmse(build(SurrogateConfig(kind="lowfi", outputs=outputs), x, y), xt, yt)}
    spread = {}
    for kind in args.kinds.split(","):
        runs = []
        for seed in range(args.seeds if kind != "lowfi-gp" else 1):  # a GP has no seed
            sur, hist = train(SurrogateConfig(kind=kind, outputs=outputs), x, y,
                              tc=TrainConfig(seed=seed), progress=False)
            runs.append(rmse(sur, xt, yt))
            print(f"  {kind} seed {seed}: {hist.stopped}, {hist.time_s:.0f} s, gate "
                  f"{hist.gate}", flush=True)
        table[kind] = np.mean(runs, axis=0)
        spread[kind] = np.std(runs, axis=0)
    best = np.argmin(np.array(list(table.values())), axis=0)
    print(f"\nRMSE on {len(xt)} fresh reference rows (seed {args.test_seed}), trained on "
          f"{len(x)} train rows of {ds.source}, mean of {args.seeds} seeds")
    print("| model | " + " | ".join(outputs) + " |")
    print("|---|" + "---:|" * len(outputs))
    for i, (name, r) in enumerate(table.items()):
        cells = [f"**{v:.4g}**" if best[j] == i else f"{v:.4g}" for j, v in enumerate(r)]
        print(f"| {name} | " + " | ".join(cells) + " |")
    print("\nSpread over the training seeds (standard deviation of the RMSE):")
    print("| model | " + " | ".join(outputs) + " |")
    print("|---|" + "---:|" * len(outputs))
    for name, r in spread.items():
        print(f"| {name} | " + " | ".join(f"{v:.3g}" for v in r) + " |")


if __name__ == "__main__":
    main()
