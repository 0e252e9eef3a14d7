"""Speed of the low-fidelity model; prints a table.

    python benchmarks/bench_lowfi.py            # the model and the lattice alone
    python benchmarks/bench_lowfi.py --asb      # also AeroSandbox's VortexLatticeMethod

Rows: compile time, one point (value; value + Jacobian of all outputs with respect to the 8 paper
inputs), a batch of 1000 points, and the lattice alone (build once, then one solve with forces)
against panel count. With ``--asb`` the same 10 x 40 rectangular wing is solved by AeroSandbox in
the same process and the ratio is printed; install AeroSandbox (4.2) in the benchmark's own
environment, it is a comparison, not a dependency. Timings are the median of repeated runs after
compilation, on whatever CPU runs this.
"""

from __future__ import annotations

import argparse
import time

import jax
import jax.numpy as jnp
from _timing import print_report, timeit

import vtol_aero
from vtol_aero.lattice import build_lattice_geometry
from vtol_aero.paper import paper_function
from vtol_aero.vlm import build_vortex_lattice, panel_forces, solve_circulation


def block(x):
    return jax.block_until_ready(x)


def rect_wing(span=10.0, chord=1.0, nc=10, ns=20):
    return vtol_aero.parse_aircraft({
        "reference": {"area": span * chord, "chord": chord, "span": span,
                      "point": [0.25, 0, 0], "speed": 10.0},
        "mass": {"mass": 1.0, "cg": [0, 0, 0], "inertia": [1, 1, 1]},
        "surface": [{"name": "wing", "mirror": True, "panels_chord": nc, "panels_span": ns,
                     "spacing_span": "cosine",
                     "section": [{"le": [0, 0, 0], "chord": chord},
                                 {"le": [0, span / 2, 0], "chord": chord}]}],
    })


def lattice_solver(ac):
    geom = build_lattice_geometry(ac)

    @jax.jit
    def solve(vl, alpha):
        v = 10.0 * jnp.array([jnp.cos(alpha), 0.0, jnp.sin(alpha)])
        vv = jnp.broadcast_to(v, vl.cp.shape)
        gamma = solve_circulation(vl, vv, vl.theta0)
        f, _ = panel_forces(vl, gamma, vv, 1.225)
        return jnp.sum(f, axis=0)

    return geom, solve


def asb_solve(span=10.0, chord=1.0, nc=10, ns=20):
    import aerosandbox as asb

    af = asb.Airfoil("naca0012")
    wing = asb.Wing(name="w", symmetric=True, xsecs=[
        asb.WingXSec(xyz_le=[0, 0, 0], chord=chord, airfoil=af),
        asb.WingXSec(xyz_le=[0, span / 2, 0], chord=chord, airfoil=af)])
    plane = asb.Airplane(wings=[wing], s_ref=span * chord, c_ref=chord, b_ref=span)

    def run():
        vlm = asb.VortexLatticeMethod(
            airplane=plane, op_point=asb.OperatingPoint(velocity=10.0, alpha=5.0),
            spanwise_resolution=ns, chordwise_resolution=nc, verbose=False)
        return vlm.run()

    return run


def main():
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--asb", action="store_true", help="compare with AeroSandbox's VLM")
    args = ap.parse_args()
    rows = []

    model = vtol_aero.LowFidelityModel("default")
    f = paper_function(model)
    x = jnp.array([15.0, 4.0, 7000.0, 6500.0, 45.0, 50.0, 3.0, 3000.0])
    value = jax.jit(f)

    def f_aux(z):  # one pass gives the value (aux) and the Jacobian
        y = f(z)
        return y, y

    value_jac = jax.jit(jax.jacfwd(f_aux, has_aux=True))
    value_jrev = jax.jit(jax.jacrev(f_aux, has_aux=True))
    t0 = time.perf_counter()
    block(value(x))
    t_compile_v = time.perf_counter() - t0
    t0 = time.perf_counter()
    block(value_jac(x))
    t_compile_j = time.perf_counter() - t0
    n_p = model.geometry.n_panels
    rows.append(("compile: value", f"{t_compile_v:.2f} s", f"default aircraft, {n_p} panels"))
    rows.append(("compile: value + Jacobian", f"{t_compile_j:.2f} s", "8 inputs x 7 outputs"))
    t_v = timeit(lambda: block(value(x)))
    t_j = timeit(lambda: block(value_jac(x)))
    rows.append(("one point: value", f"{t_v * 1e3:.3f} ms", "paper reports 338 ms (BLOFI)"))
    t_r = timeit(lambda: block(value_jrev(x)))
    rows.append(("one point: value + Jacobian (fwd)", f"{t_j * 1e3:.3f} ms", "target <= 0.5 ms"))
    rows.append(("one point: value + Jacobian (rev)", f"{t_r * 1e3:.3f} ms", "target <= 0.5 ms"))
    xb = x + jnp.linspace(-1, 1, 1000)[:, None] * jnp.array([10, 4, 2000, 2000, 40, 40, 5, 2000])
    vb = jax.jit(jax.vmap(f))
    jb = jax.jit(jax.vmap(jax.jacfwd(f_aux, has_aux=True)))
    block(vb(xb))
    block(jb(xb))
    t_b = timeit(lambda: block(vb(xb)), repeat=3, min_time=0.0)
    t_bj = timeit(lambda: block(jb(xb)), repeat=3, min_time=0.0)
    rows.append(("1000 points: value", f"{t_b:.3f} s", f"{t_b:.3g} ms/point"))
    rows.append(("1000 points: value + Jacobian", f"{t_bj:.3f} s", f"{t_bj:.3g} ms/point"))

    for nc, ns in ((4, 10), (6, 16), (10, 20), (12, 40), (16, 50)):
        ac = rect_wing(nc=nc, ns=ns)
        t0 = time.perf_counter()
        geom, solve = lattice_solver(ac)
        vl = build_vortex_lattice(geom)
        block(vl.aic_lu)
        t_build = time.perf_counter() - t0
        block(solve(vl, 0.05))
        t_s = timeit(lambda vl=vl, solve=solve: block(solve(vl, 0.05)))
        rows.append((f"VLM {nc} x {2 * ns} ({geom.n_panels} panels)", f"{t_s * 1e3:.3f} ms",
                     f"build + factorise once: {t_build:.2f} s"))

    if args.asb:
        ac = rect_wing(nc=10, ns=20)
        geom, solve = lattice_solver(ac)
        vl = build_vortex_lattice(geom)

        def ours():  # same work as AeroSandbox's run(): build, factorise, solve, forces
            vl2 = build_vortex_lattice(geom)
            return block(solve(vl2, 0.05))

        t_ours_full = timeit(ours, repeat=5)
        t_ours = timeit(lambda: block(solve(vl, 0.05)))
        try:
            run = asb_solve(nc=10, ns=20)
            t_asb = timeit(run, repeat=5)
            rows.append(("AeroSandbox 4.2 VLM, 10 x 40", f"{t_asb * 1e3:.1f} ms", "one run()"))
            rows.append(("vtol-aero, 10 x 40, rebuild each time", f"{t_ours_full * 1e3:.1f} ms",
                         f"{t_asb / t_ours_full:.1f}x faster than AeroSandbox"))
            rows.append(("vtol-aero, 10 x 40, factorised once", f"{t_ours * 1e3:.3f} ms",
                         f"{t_asb / t_ours:.0f}x faster than AeroSandbox"))
        except ImportError:
            rows.append(("AeroSandbox", "not installed", "pip install aerosandbox==4.2.10"))

    print_report("low-fidelity benchmark", rows)


if __name__ == "__main__":
    main()
