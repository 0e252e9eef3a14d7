"""A geometry change, timed: the lattice rebuilt, factorised and solved; prints a table.

    python benchmarks/bench_geometry.py                 # vtol-aero alone
    python benchmarks/bench_geometry.py --peers         # also AeroSandbox and AVL (optvl)

The case is issue 15's: a flat rectangular wing, 10 chordwise x 40 spanwise panels (400), at
alpha 5 deg, its span changed before every solve. Rows:

- vtol-aero, ``LatticeBuilder`` jitted: sections -> panels -> influence matrix -> LU -> solve ->
  forces, one compiled program (``vtol_aero.lattice``; the wing is mirrored, so its system is
  solved as even and odd halves, ``vtol_aero.vlm.MirrorSystem``, and the trailing legs that
  adjacent strips share are summed once, ``vtol_aero.vlm.Wake``); then the same to the
  circulations only, and two baselines in this process: the full system (``mirror=False``) and
  OpenBLAS with its default of a thread a core (``import vtol_aero`` sets one,
  ``vtol_aero.threads``); then its gradient with respect to span, chord, twist, sweep and
  dihedral, forward (5 directions) and reverse;
- vtol-aero, the file path: a changed aircraft file parsed, its lattice built in numpy and
  assembled by the compiled kernel (what a model does when it is constructed);
- vtol-aero, fixed geometry: the stored inverse response, one solve (what each model evaluation
  does);
- with ``--peers``: AeroSandbox 4.2 (``VortexLatticeMethod.run()``, which rebuilds its mesh every
  run) and AVL 3 through optvl (a section's y changed with ``set_surface_param``, then
  ``execute_run``; and ``execute_run`` alone). Install them in the benchmark's own environment
  (``pip install aerosandbox optvl``); they are comparisons, not dependencies. AVL's CL at the
  same point is printed beside ours as a check that the work is the same.

Ratios are against runs in this process; times are medians after compilation.
"""

from __future__ import annotations

import argparse
import os
import tempfile
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from _timing import print_report, timeit
from bench_lowfi import asb_solve, rect_wing
from threadpoolctl import threadpool_limits

from vtol_aero.lattice import LatticeBuilder, build_lattice_geometry
from vtol_aero.vlm import build_vortex_lattice, panel_forces, solve_circulation

SPAN, CHORD, NC, NS = 10.0, 1.0, 10, 20  # 10 x 40 panels (NS per half)
ALPHA = np.radians(5.0)
Q_S = 0.5 * 1.225 * 10.0**2 * SPAN * CHORD


def lift(vl):
    v = 10.0 * jnp.array([jnp.cos(ALPHA), 0.0, jnp.sin(ALPHA)])
    vv = jnp.broadcast_to(v, vl.cp.shape)
    gamma = solve_circulation(vl, vv, vl.theta0)
    f, _ = panel_forces(vl, gamma, vv, 1.225)
    force = jnp.sum(f, axis=0)
    return -force[0] * jnp.sin(ALPHA) + force[2] * jnp.cos(ALPHA)


def block(x):
    return jax.block_until_ready(x)


def main():
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--peers", action="store_true", help="also AeroSandbox and AVL (optvl)")
    args = ap.parse_args()
    ac = rect_wing(span=SPAN, chord=CHORD, nc=NC, ns=NS)
    b = LatticeBuilder(ac)
    n_panels = int(b.strip.shape[0])

    def planform(z):  # z: span scale, chord scale, twist offset, sweep, dihedral
        return b.planform("wing", span_scale=z[0], chord_scale=z[1], twist_offset=z[2],
                          sweep=z[3], dihedral=z[4])

    def rebuilt(z, mirror=True):
        return lift(b.lattice(planform(z), mirror=mirror)) / Q_S

    def circulation(z):
        vl = b.lattice(planform(z))
        v = 10.0 * jnp.array([jnp.cos(ALPHA), 0.0, jnp.sin(ALPHA)])
        return solve_circulation(vl, jnp.broadcast_to(v, vl.cp.shape), vl.theta0)

    z = jnp.array([1.0, 1.0, 0.0, 0.0, 0.0])
    scales = iter(np.tile(np.linspace(0.9, 1.1, 11), 10000))

    def timed(fn, **kw):
        fn = jax.jit(fn)
        block(fn(z))
        return timeit(lambda: block(fn(z.at[0].set(next(scales)))), **kw)

    cl0 = float(block(jax.jit(rebuilt)(z)))
    t_jax = timed(rebuilt)
    t_circ = timed(circulation)
    t_full = timed(lambda z: rebuilt(z, mirror=False))
    # the same program with OpenBLAS's own threads (vtol_aero.threads sets one on import)
    with threadpool_limits(limits=os.cpu_count(), user_api="blas"):
        t_threads = timed(rebuilt)
    t_grad = timed(jax.jacfwd(rebuilt), repeat=5)
    t_rev = timed(jax.grad(rebuilt), repeat=5)

    solve = jax.jit(lift)

    def file_path():
        d = rect_wing(span=SPAN * next(scales), chord=CHORD, nc=NC, ns=NS)
        vl = build_vortex_lattice(build_lattice_geometry(d))
        return block(solve(vl))

    t_file = timeit(file_path, repeat=5)
    vl0 = build_vortex_lattice(build_lattice_geometry(ac))
    block(solve(vl0))
    t_fixed = timeit(lambda: block(solve(vl0)))
    rows = [
        (f"vtol-aero: rebuild + factor + solve + forces, jitted ({n_panels} panels)",
         f"{t_jax * 1e3:.2f} ms", "target <= 2.5 ms; mirrored halves, one BLAS thread"),
        ("vtol-aero: the same to the circulations (no forces)", f"{t_circ * 1e3:.2f} ms",
         "no induced velocities at the bound legs"),
        ("vtol-aero: the same + forces, the full system (mirror=False)",
         f"{t_full * 1e3:.2f} ms", f"mirrored halves {t_full / t_jax:.2f}x faster"),
        ("vtol-aero: the same, mirrored, OpenBLAS's default threads",
         f"{t_threads * 1e3:.2f} ms", f"one thread {t_threads / t_jax:.2f}x faster"),
        ("vtol-aero: the same + d(CL)/d(span, chord, twist, sweep, dihedral)",
         f"{t_grad * 1e3:.2f} ms", "forward mode, 5 directions"),
        ("vtol-aero: the same, reverse mode", f"{t_rev * 1e3:.2f} ms", "one gradient"),
        ("vtol-aero: changed file -> numpy lattice -> compiled assembly -> solve",
         f"{t_file * 1e3:.1f} ms", "what a model does when it is built"),
        ("vtol-aero: fixed geometry, stored response, one solve", f"{t_fixed * 1e3:.3f} ms",
         "each model evaluation"),
    ]
    notes = [f"vtol-aero CL at alpha 5 deg: {cl0:.5f}"]
    if args.peers:
        try:
            run = asb_solve(span=SPAN, chord=CHORD, nc=NC, ns=NS)
            t_asb = timeit(run, repeat=5)
            cl_asb = float(run()["CL"])
            rows.append(("AeroSandbox 4.2 VortexLatticeMethod.run() (rebuilds its mesh)",
                         f"{t_asb * 1e3:.1f} ms",
                         f"ours jitted {t_asb / t_jax:.1f}x faster (target >= 20x)"))
            notes.append(f"AeroSandbox CL: {cl_asb:.5f}")
        except ImportError:
            rows.append(("AeroSandbox", "not installed", "pip install aerosandbox"))
        try:
            import optvl

            from vtol_aero.avl import write_avl

            with tempfile.TemporaryDirectory() as tmp:
                path = Path(tmp) / "wing.avl"
                write_avl(ac, path)
                cwd = os.getcwd()
                os.chdir(tmp)  # optvl unpacks a copy of its library into the working folder
                try:
                    s = optvl.OVLSolver(geo_file=str(path), debug=False)
                finally:
                    os.chdir(cwd)
                s.set_constraint("alpha", "alpha", 5.0)
                y0 = np.asarray(s.get_surface_params()["wing"]["yles"], dtype=float)

                def avl_change():
                    s.set_surface_param("wing", "yles", y0 * next(scales))
                    s.execute_run()
                    return s.get_total_forces()["CL"]

                def avl_run():
                    s.execute_run()
                    return s.get_total_forces()["CL"]

                t_avl_geo = timeit(avl_change, repeat=10)
                s.set_surface_param("wing", "yles", y0)
                t_avl = timeit(avl_run, repeat=10)
                cl_avl = float(avl_run())
            rows.append(("AVL 3 (optvl): section y changed, then execute_run",
                         f"{t_avl_geo * 1e3:.1f} ms",
                         f"ours jitted {t_avl_geo / t_jax:.1f}x faster (target >= 10x)"))
            rows.append(("AVL 3 (optvl): execute_run alone", f"{t_avl * 1e3:.1f} ms", ""))
            notes.append(f"AVL CL: {cl_avl:.5f}")
        except ImportError:
            rows.append(("AVL (optvl)", "not installed", "pip install optvl"))
    print_report("geometry-change benchmark", rows)
    print("\n" + "; ".join(notes))


if __name__ == "__main__":
    main()
