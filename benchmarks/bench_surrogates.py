"""Speed of the surrogates: prediction (one point, one point + Jacobian, 1000 points) and training
time on the bundled paper-protocol training rows; prints a table.

    python benchmarks/bench_surrogates.py

Training uses the default TrainConfig (2000 steps, early stopping; PIML-A includes its transfer
warm start) and is timed end to end, compilation included. "step ms" is the core of one training
step after compilation: the training loss and its gradient in the trainable parameters, on all
the training rows (the optimiser's update, a few microseconds, left out). Paper (Table 3, their
hardware): PIML-A 0.32 s per prediction and 23.5 min to train; ANN 0.0002 s and 0.04 min.
Targets here: PIML-A trains in under 3 min and predicts a point with its Jacobian in under 3 ms.
"""

from __future__ import annotations

import os
import platform
import time

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from _timing import timeit

import vtol_aero
from vtol_aero.data import bundled
from vtol_aero.training import TrainConfig, _aux, _loss_fn, train


def main():
    ds = bundled("paper")
    tr = ds.part("train")
    outs = ds.output_names
    model = vtol_aero.LowFidelityModel("default")
    x1 = jnp.asarray(tr.inputs[0])
    xb = jnp.asarray(np.resize(ds.usable.inputs, (1000, 8)))
    rows = []
    for kind in ("lowfi", "ann", "piml-b", "piml-a"):
        t0 = time.perf_counter()
        sur, hist = train(kind, tr.inputs, tr.columns(outs), model=model, tc=TrainConfig(),
                          progress=False)
        t_train = time.perf_counter() - t0

        def aux(x, sur=sur):
            y = sur(x)
            return y, y

        f = jax.jit(lambda x, sur=sur: sur(x))
        fj = jax.jit(jax.jacfwd(aux, has_aux=True))
        fb = jax.jit(jax.vmap(sur))
        jax.block_until_ready(fb(xb))
        t1 = timeit(lambda f=f: jax.block_until_ready(f(x1)))
        tj = timeit(lambda fj=fj: jax.block_until_ready(fj(x1)))
        tb = timeit(lambda fb=fb: jax.block_until_ready(fb(xb)), repeat=3, min_time=0.0)
        t_step = float("nan")
        if kind != "lowfi":
            xf, yf = jnp.asarray(tr.inputs), jnp.asarray(tr.columns(outs))
            aux_f = _aux(sur, xf)
            params, static = eqx.partition(sur, sur.trainable())

            @eqx.filter_jit
            def grad(p, static=static, xf=xf, yf=yf, aux_f=aux_f):
                return eqx.filter_value_and_grad(
                    lambda q: _loss_fn(eqx.combine(q, static), xf, yf, aux_f))(p)

            jax.block_until_ready(grad(params))
            t_step = timeit(lambda g=grad, p=params: jax.block_until_ready(g(p)))
        rows.append((kind, t1 * 1e3, tj * 1e3, tb, t_step * 1e3, t_train, hist.stopped))
    print(f"\nvtol-aero {vtol_aero.__version__} surrogate benchmark - "
          f"{platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, jax "
          f"{jax.__version__}; {len(tr)} training rows\n")
    print(f"{'model':8s} {'point ms':>9s} {'pt+Jac ms':>10s} {'1000 pts s':>11s} "
          f"{'step ms':>8s} {'train s':>8s}  training")
    print("-" * 89)
    for kind, t1, tj, tb, ts, tt, stop in rows:
        print(f"{kind:8s} {t1:9.3f} {tj:10.3f} {tb:11.3f} {ts:8.2f} {tt:8.1f}  {stop}")
    print("\npaper (Table 3): PIML-A 320 ms/prediction, 23.5 min training; ANN 0.2 ms, 2.4 s."
          "\ntargets: PIML-A training < 180 s, point + Jacobian < 3 ms.")


if __name__ == "__main__":
    main()
