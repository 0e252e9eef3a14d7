"""The paper's comparison on the bundled paper-protocol dataset; writes docs/results.md.

    python benchmarks/paper_comparison.py                 # validation split, seeds, extrapolation
    python benchmarks/paper_comparison.py --cv            # also 5-fold cross-validation x 3 seeds
    python benchmarks/paper_comparison.py --steps 2000    # PIML training steps (default 1000)

Everything is trained on the dataset's train rows only (early stopping on a slice of them) and
scored on its validation rows, which no model sees before scoring.
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

import vtol_aero
from vtol_aero.data import bundled
from vtol_aero.training import Ensemble, TrainConfig, kfold, rmse, train

KINDS = ("lowfi", "ann", "piml-b", "piml-a", "lowfi-gp")
NETS = ("ann", "piml-b", "piml-a")  # the kinds with a seed (spread and ensemble coverage)
ONCE = ("lowfi", "lowfi-gp")  # no seed: one fit
KEEP_MARKER = "<!-- sections below are written by other benchmarks and kept -->"
CV_HEADING = "## 5-fold cross-validation"


def main():
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--steps", type=int, default=1000, help="training steps for PIML-A / PIML-B")
    ap.add_argument("--ann-steps", type=int, default=4000)
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--cv", action="store_true", help="5-fold cross-validation x seeds too")
    ap.add_argument("--out", default=str(Path(__file__).resolve().parents[1] / "docs" /
                                         "results.md"))
    args = ap.parse_args()
    if not Path(args.out).parent.is_dir():  # before minutes of training, not after
        ap.error(f"--out {args.out}: its folder does not exist. Fix: give a path in an existing "
                 "folder (the default is the repository's docs/results.md).")
    t_start = time.perf_counter()
    ds = bundled("paper")
    outs = ds.output_names
    tr, va = ds.part("train"), ds.part("validation")
    model = vtol_aero.LowFidelityModel("default")
    seeds = list(range(args.seeds))

    def tc(kind, seed):
        steps = args.ann_steps if kind == "ann" else args.steps
        return TrainConfig(steps=steps, seed=seed, patience=max(300, steps // 4))

    res, ens, times = {}, {}, {}
    for kind in KINDS:
        members, errs, tt = [], [], []
        for seed in seeds if kind not in ONCE else [0]:
            t0 = time.perf_counter()
            sur, _ = train(kind, tr.inputs, tr.columns(outs), model=model, tc=tc(kind, seed))
            tt.append(time.perf_counter() - t0)
            members.append(sur)
            errs.append(rmse(sur, va.inputs, va.columns(outs)))
        res[kind] = np.array(errs)
        times[kind] = float(np.mean(tt))
        if kind in NETS:
            ens[kind] = Ensemble(members)
        print(kind, res[kind].mean(axis=0), file=sys.stderr)

    # extrapolation: train on speed <= 30 m/s, test above (usable rows)
    u = ds.usable
    lo, hi = u.select(u.inputs[:, 0] <= 30.0), u.select(u.inputs[:, 0] > 30.0)
    extra = {}
    for kind in ("lowfi", "ann", "piml-a", "lowfi-gp"):
        sur, _ = train(kind, lo.inputs, lo.columns(outs), model=model, tc=tc(kind, 0))
        extra[kind] = rmse(sur, hi.inputs, hi.columns(outs))

    cv = {}
    if args.cv:
        for kind in KINDS:
            cv[kind] = kfold(ds, kind, k=5, seeds=seeds if kind not in ONCE else [0],
                             tc=tc(kind, 0), model=model)

    std = va.columns(outs).std(axis=0)
    lines = [
        "# Results: the paper's comparison on the bundled paper-protocol dataset", "",
        "Regenerate: `python benchmarks/paper_comparison.py" + (" --cv" if args.cv else "")
        + f" --steps {args.steps}`", "",
        f"Machine: {platform.machine()}, {platform.python_version()}, vtol-aero "
        f"{vtol_aero.__version__}; total run {time.perf_counter() - t_start:.0f} s.", "",
        f"Data: `vtol_aero/data/paper_protocol.csv`, SYNTHETIC (the project's reference model, "
        f"not CHARM): {ds.header.get('usable', '')}; {len(tr)} train / {len(va)} validation "
        "rows. Coefficients on q_ref; power in W.", "",
        f"Training: PIML-A / PIML-B {args.steps} AdamW steps, ANN {args.ann_steps}, early "
        "stopping on 15 % of the train rows, seeds " + ", ".join(map(str, seeds)) + "; the "
        "default regularisation and physics gate (docs/surrogates.md).", "",
        "## RMSE on the validation rows (mean over seeds)", "",
        "| output | validation std | " + " | ".join(KINDS) + " | best |",
        "|---|---:|" + "---:|" * len(KINDS) + "---|",
    ]
    for j, o in enumerate(outs):
        vals = [res[k][:, j].mean() for k in KINDS]
        best = KINDS[int(np.argmin(vals))]
        lines.append(f"| {o} | {std[j]:.4g} | " + " | ".join(f"{v:.4g}" for v in vals)
                     + f" | {best} |")
    lines += ["", "(lowfi-gp, the physics plus a Gaussian-process discrepancy, has no seed: one "
              "fit.) Spread over seeds (standard deviation of the RMSE):", "",
              "| output | " + " | ".join(NETS) + " |", "|---|" + "---:|" * len(NETS)]
    for j, o in enumerate(outs):
        lines.append(f"| {o} | " + " | ".join(f"{res[k][:, j].std():.3g}" for k in NETS)
                     + " |")
    lines += ["", "Ensemble of the seeds: fraction of validation values inside mean +- 2 spread:",
              "", "| output | " + " | ".join(NETS) + " |", "|---|" + "---:|" * len(NETS)]
    cov = {k: ens[k].coverage(va.inputs, va.columns(outs)) for k in NETS}
    for j, o in enumerate(outs):
        lines.append(f"| {o} | " + " | ".join(f"{cov[k][j]:.2f}" for k in NETS) + " |")
    lines += ["", "Mean training time per model: " + ", ".join(
        f"{k} {times[k]:.0f} s" for k in KINDS[1:]) + " (2-core CPU, including compilation).",
        "", f"## Extrapolation: trained on speed <= 30 m/s ({len(lo)} rows), tested above "
        f"({len(hi)} rows)", "", "| output | lowfi | ann | piml-a | lowfi-gp | piml-a / ann |",
        "|---|---:|---:|---:|---:|---:|"]
    for j, o in enumerate(outs):
        lines.append(f"| {o} | {extra['lowfi'][j]:.4g} | {extra['ann'][j]:.4g} | "
                     f"{extra['piml-a'][j]:.4g} | {extra['lowfi-gp'][j]:.4g} | "
                     f"{extra['piml-a'][j] / extra['ann'][j]:.2f} |")
    if cv:
        lines += ["", "## 5-fold cross-validation x seeds: RMSE mean (spread)", "",
                  "| output | " + " | ".join(KINDS) + " |", "|---|" + "---:|" * len(KINDS)]
        for j, o in enumerate(outs):
            lines.append(f"| {o} | " + " | ".join(
                f"{cv[k][..., j].mean():.4g} ({cv[k][..., j].std():.2g})" for k in KINDS) + " |")
    out = Path(args.out)
    old = out.read_text(encoding="utf-8") if out.is_file() else ""
    if not args.cv:
        # an earlier run's cross-validation (it states its own date) stays until --cv redoes it
        head = old.split(KEEP_MARKER, 1)[0]
        if CV_HEADING in head:
            lines += ["", CV_HEADING + head.split(CV_HEADING, 1)[1].rstrip()]
        else:
            lines += ["", CV_HEADING, "", "Not run in this report (pass `--cv`; about 45 "
                      "trainings)."]
    # sections other benchmarks keep below the marker (benchmarks/bench_verify.py) survive
    kept = old.split(KEEP_MARKER, 1)[1] if KEEP_MARKER in old else ""
    tmp = out.with_name(out.name + ".tmp")  # written whole, then renamed over the old file
    tmp.write_text("\n".join(lines) + "\n" + (KEEP_MARKER + kept if kept else ""),
                   encoding="utf-8")
    os.replace(tmp, out)
    print("\n".join(lines))


if __name__ == "__main__":
    main()
