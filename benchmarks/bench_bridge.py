"""Cost of the CasADi bridge; prints a table.

    python benchmarks/bench_bridge.py [--points 200]

Rows:
- Per-call overhead of the bridged function against the raw jitted JAX call, for one point, for
  its Jacobian, and for a 200-point batch. The one-point rows are measured twice: called by
  CasADi (the callback mapped serially over 500 distinct points in one call, as IPOPT's calls
  come from C++) and called from Python (which adds CasADi's own Python call, about 25 us).
- One 200-point NLP solved three ways in the same run, all with IPOPT's L-BFGS Hessian (median
  of three solves after a first one that loads IPOPT; building the solver is not timed):
  - the batched callback (one Python round trip per evaluation);
  - ``Function.map`` of the single-point callback (one round trip per point);
  - the same ANN written natively in CasADi MX.

The NLP: for each point i, find x_i in R^3 closest to c_i with ann(x_i)[0] = t_i. The ANN has
3 inputs, 2 outputs and 2 tanh layers of 32, with random weights (seed 0).

Targets (issue 4): the batched callback solves at least 5x faster than the mapped one and no slower
than native MX.
"""

from __future__ import annotations

import argparse
import os
import platform
import time

import casadi as ca
import jax
import jax.numpy as jnp
import numpy as np
from _timing import print_table, timeit

import vtol_aero  # noqa: F401  (float64)
from trim.bridge import jax_function


def ann_params(seed=0, sizes=(3, 32, 32, 2)):
    rng = np.random.default_rng(seed)
    return [(rng.normal(size=(b, a)) / np.sqrt(a), rng.normal(size=b) * 0.1)
            for a, b in zip(sizes[:-1], sizes[1:])]


def ann_jax(params):
    ps = [(jnp.asarray(w), jnp.asarray(b)) for w, b in params]

    def f(x):
        for i, (w, b) in enumerate(ps):
            x = w @ x + b
            if i < len(ps) - 1:
                x = jnp.tanh(x)
        return x
    return f


def ann_mx(params, x):
    for i, (w, b) in enumerate(params):
        x = ca.mtimes(ca.DM(w), x) + ca.DM(b)
        if i < len(params) - 1:
            x = ca.tanh(x)
    return x


def solve(kind, params, n, c, t):
    X = ca.MX.sym("X", 3, n)
    if kind == "batched":
        fb = jax_function(ann_jax(params), 3, batch=n, name="ann_batched")
        y = ca.reshape(fb(ca.vec(X)), 2, n)
    elif kind == "map":
        f1 = jax_function(ann_jax(params), 3, name="ann_single")
        y = f1.map(n)(X)
    else:
        xs = ca.MX.sym("x", 3)
        y = ca.Function("ann_mx", [xs], [ann_mx(params, xs)]).map(n)(X)
    obj = ca.sumsqr(X - ca.DM(c))
    g = ca.vec(y[0, :]) - ca.DM(t)
    s = ca.nlpsol("s", "ipopt", {"x": ca.vec(X), "f": obj, "g": g},
                  {"ipopt.print_level": 0, "print_time": 0, "ipopt.sb": "yes",
                   "ipopt.hessian_approximation": "limited-memory", "ipopt.tol": 1e-8})
    s(x0=ca.vec(ca.DM(c)), lbg=0, ubg=0)  # first solve loads IPOPT and warms caches
    dts = []
    for _ in range(3):
        t0 = time.perf_counter()
        sol = s(x0=ca.vec(ca.DM(c)), lbg=0, ubg=0)
        dts.append(time.perf_counter() - t0)
    dt = float(np.median(dts))
    return dt, s.stats()["iter_count"], s.stats()["return_status"], float(sol["f"])


def main():
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--points", type=int, default=200)
    args = ap.parse_args()
    n = args.points
    params = ann_params()
    f = ann_jax(params)
    rows = []

    rng_j = np.random.default_rng(9)
    jitter = rng_j.random  # a new point each call: no cache hit

    # per-call overhead. From Python, a CasADi call itself costs about 25 us before the callback
    # runs; IPOPT calls from C++, so the overhead it sees is measured by mapping the callback
    # serially over K distinct points in one CasADi call (as an NLP's Function.map does)
    fj = jax.jit(f)
    jj = jax.jit(jax.jacfwd(f))
    x1 = np.array([0.1, -0.2, 0.3])
    cb = jax_function(f, 3, name="ann_overhead")
    xm = ca.MX.sym("x", 3)
    cb_jac = ca.Function("j", [xm], [ca.jacobian(cb(xm), xm)])
    t_raw = timeit(lambda: np.asarray(fj(x1)))  # numpy in, as the bridge passes it (a
    # jnp.asarray first would add about 55 us)
    t_rawj = timeit(lambda: np.asarray(jj(x1)))
    t_cb = timeit(lambda: cb(x1 + jitter() * 1e-9))
    t_cbj = timeit(lambda: cb_jac(x1 + jitter() * 1e-9))
    K = 500
    val_map = ca.Function("v", [xm], [cb(xm)]).map(K, "serial")
    # the Jacobian callback alone (an MX expression's jacobian() also evaluates the value first)
    jac_map = cb.jacobian().map(K, "serial")
    xs = x1[:, None] + 1e-3 * np.random.default_rng(2).random((3, K))  # a new point each call
    t_mv = timeit(lambda: val_map(xs), repeat=5) / K
    t_mj = timeit(lambda: jac_map(xs, np.zeros((2, K))), repeat=5) / K
    rows.append(("one point: raw JAX", f"{t_raw * 1e6:.1f} us", "jitted call, numpy in and out"))
    rows.append(("one point: bridged, called by CasADi", f"{t_mv * 1e6:.1f} us",
                 f"overhead {(t_mv - t_raw) * 1e6:.1f} us (target <= 20)"))
    rows.append(("one point: bridged, called from Python", f"{t_cb * 1e6:.1f} us",
                 f"overhead {(t_cb - t_raw) * 1e6:.1f} us"))
    rows.append(("Jacobian: raw JAX", f"{t_rawj * 1e6:.1f} us", ""))
    rows.append(("Jacobian: bridged, called by CasADi", f"{t_mj * 1e6:.1f} us",
                 f"overhead {(t_mj - t_rawj) * 1e6:.1f} us (target <= 60)"))
    rows.append(("Jacobian: bridged, called from Python", f"{t_cbj * 1e6:.1f} us",
                 f"overhead {(t_cbj - t_rawj) * 1e6:.1f} us"))
    xb = np.random.default_rng(1).normal(size=(n, 3))
    fbj = jax.jit(jax.vmap(f))
    fbc = jax_function(f, 3, batch=n, name="ann_batch_overhead")
    t_rawb = timeit(lambda: np.asarray(fbj(xb)))
    t_cbb = timeit(lambda: fbc(xb.ravel() + jitter() * 1e-9))
    rows.append((f"{n} points: raw JAX (vmap)", f"{t_rawb * 1e6:.1f} us", ""))
    rows.append((f"{n} points: bridged batch", f"{t_cbb * 1e6:.1f} us",
                 f"overhead {(t_cbb - t_rawb) * 1e6:.1f} us"))

    rng = np.random.default_rng(3)
    c = rng.normal(size=(3, n))
    y_c = np.asarray(jax.vmap(f)(jnp.asarray(c.T)))[:, 0]
    t = y_c + 0.1 * rng.normal(size=n)
    res = {k: solve(k, params, n, c, t) for k in ("batched", "map", "native MX")}
    for k, (dt, it, status, obj) in res.items():
        rows.append((f"NLP {n} points: {k}", f"{dt:.3f} s", f"{it} iterations, {status}, "
                     f"objective {obj:.6g}"))
    rb, rm, rn = res["batched"][0], res["map"][0], res["native MX"][0]
    rows.append(("batched vs map", f"{rm / rb:.1f}x", "target >= 5x faster"))
    rows.append(("batched vs native MX", f"{rn / rb:.2f}x", "target >= 1 (no slower)"))

    print(f"\nvtol-aero bridge benchmark - {platform.processor() or platform.machine()}, "
          f"{os.cpu_count()} CPUs, jax {jax.__version__}, casadi {ca.__version__}\n")
    print_table(rows, 12, 50)


if __name__ == "__main__":
    main()
