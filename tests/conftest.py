"""Strict test settings (after equinox's conftest): float64, warnings are errors (pyproject).

Compiled programs are shared through one JAX persistent compilation cache per test session, in a
fresh temporary folder: every test process (pytest-xdist workers and the CLI subprocesses that
tests start) inherits it through the environment, so the same model is compiled once, not once per
process. A cache given by the caller (``JAX_COMPILATION_CACHE_DIR``) is used as it is."""

import os
import shutil
import tempfile

# One core per xdist worker, when there are as many cores as workers: before jax starts its thread
# pool, so each worker's XLA runs on its own core instead of every worker's threads contending for
# all of them (the CLI runs and worker processes a test starts inherit the core)
_WORKER = os.environ.get("PYTEST_XDIST_WORKER", "")
if _WORKER.startswith("gw") and hasattr(os, "sched_setaffinity"):
    _cores = sorted(os.sched_getaffinity(0))
    if 1 < int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "0")) <= len(_cores):
        os.sched_setaffinity(0, {_cores[int(_WORKER[2:]) % len(_cores)]})

if "JAX_COMPILATION_CACHE_DIR" not in os.environ:  # before jax reads its configuration
    _CACHE = tempfile.mkdtemp(prefix="vtol-aero-tests-jax-")
    os.environ["JAX_COMPILATION_CACHE_DIR"] = _CACHE
    os.environ["VTOL_AERO_TESTS_OWN_CACHE"] = _CACHE  # the process that made it removes it
    os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0.5")

# The suite is compile-bound (XLA's compiles were 60 % of its time): its programs are compiled
# with LLVM's optimisations off, which cuts compile time by a third and the suite's time by a
# quarter (684 -> 514 s on 2 cores), while running the compiled code somewhat slower. The level
# changes how LLVM optimises the machine code, not the operations XLA asks for; a slow test in
# test_model.py checks that the model's values and Jacobians agree to round-off with a program
# compiled at XLA's default level, which the benchmarks and every user run. An XLA_FLAGS that
# already names a level is left as it is.
# Under xdist each process is pinned to one core (above), where splitting a module's code
# generation into parallel parts only adds work: one part (a trim's compile 10.6-11.1 -> 9.6 s).
# XLA's older loop emitters instead of its fusion emitters compile faster again (the model's
# value + Jacobian at -O0: 2.6-3.3 -> 1.5-1.7 s; the suite 659 -> 401 s on 2 cores, the same
# hour) and run at about the same speed; the same slow test covers them.
_FLAGS = {"xla_backend_optimization_level": "0", "xla_cpu_parallel_codegen_split_count": "1"}
for _flag, _value in _FLAGS.items():
    if _flag not in os.environ.get("XLA_FLAGS", ""):
        os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") + f" --{_flag}={_value}").strip()
# A flag this XLA does not know ends the process, and the emitters flag is younger than the
# oldest jaxlib pyproject.toml allows: it is tried once, in a subprocess, by the first process
# of the session (the xdist workers inherit the result through the environment).
_NEWER_FLAGS = {"xla_cpu_use_fusion_emitters": "false"}
if not os.environ.get("VTOL_AERO_TESTS_XLA_PROBED"):
    import subprocess
    import sys

    for _flag, _value in _NEWER_FLAGS.items():
        if _flag in os.environ.get("XLA_FLAGS", ""):
            continue
        _trial = (os.environ.get("XLA_FLAGS", "") + f" --{_flag}={_value}").strip()
        _probe = subprocess.run(
            [sys.executable, "-c", "import jax.numpy as j; j.zeros(1).block_until_ready()"],
            env={**os.environ, "XLA_FLAGS": _trial}, capture_output=True, timeout=300)
        if _probe.returncode == 0:
            os.environ["XLA_FLAGS"] = _trial
    os.environ["VTOL_AERO_TESTS_XLA_PROBED"] = "1"

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import pytest  # noqa: E402

jax.config.update("jax_enable_x64", True)
jax.config.update("jax_compilation_cache_dir", os.environ["JAX_COMPILATION_CACHE_DIR"])
jax.config.update("jax_persistent_cache_min_compile_time_secs",
                  float(os.environ.get("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0.5")))


def pytest_xdist_auto_num_workers(config):
    """'-n auto': the cores this process may use (its affinity mask, and a cgroup CPU quota where
    one is set, as in a container), at most 4: the suite's tests are few and long."""
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    try:
        quota, period = open("/sys/fs/cgroup/cpu.max").read().split()[:2]
        if quota != "max":
            cores = min(cores, max(1, int(int(quota) / int(period))))
    except (OSError, ValueError):
        pass
    return max(1, min(4, cores or 1))


def pytest_unconfigure(config):
    own = os.environ.get("VTOL_AERO_TESTS_OWN_CACHE")
    if own and not hasattr(config, "workerinput"):  # the controller, not an xdist worker
        shutil.rmtree(own, ignore_errors=True)

def pytest_collection_modifyitems(config, items):
    """The slow tier first, each in its collected order: the xdist workers start on the long
    tests and share out the short ones at the end, instead of one worker finishing a long test
    alone while the other idles (longest first is the classic rule for the shortest makespan)."""
    items.sort(key=lambda item: item.get_closest_marker("slow") is None)


import vtol_aero  # noqa: E402


@pytest.fixture(scope="session")
def default_model():
    return vtol_aero.LowFidelityModel("default")


def wing_dict(span, chord=1.0, panels_chord=12, panels_span=20, spacing="cosine", sections=None,
              area=None):
    """A flat wing (both halves) as an aircraft-file dict."""
    sections = sections or [{"le": [0.0, 0.0, 0.0], "chord": chord},
                            {"le": [0.0, span / 2, 0.0], "chord": chord}]
    return {
        "reference": {"area": area or span * chord, "chord": chord, "span": span,
                      "point": [0.25 * chord, 0.0, 0.0], "speed": 10.0},
        "mass": {"mass": 1.0, "cg": [0.0, 0.0, 0.0], "inertia": [1.0, 1.0, 1.0]},
        "surface": [{"name": "wing", "mirror": True, "panels_chord": panels_chord,
                     "panels_span": panels_span, "spacing_span": spacing,
                     "airfoil": {"camber": 0.0}, "section": sections}],
    }


# an analytic point-mass aircraft as a trim model's function (tests/test_refine.py says more)
OUT = ("CL", "CD", "Cm", "power")
BOX = {"speed": (0.0, 45.0), "alpha_deg": (-15.0, 15.0), "rpm_star": (4000.0, 10000.0),
       "rpm_port": (4000.0, 10000.0), "tilt_star_deg": (0.0, 110.0),
       "tilt_port_deg": (0.0, 110.0), "elevator_deg": (-15.0, 15.0),
       "rpm_hover": (0.0, 6000.0)}


def toy(slope, a0, cd0, cm0, power):
    """Outputs (CL, CD, Cm on q_ref = 551.25 Pa, S = 0.9 m^2, c = 0.3 m; power [W])."""
    qs_ref = 0.5 * 1.225 * 30.0**2 * 0.9

    def f(x):
        v, a = x[0], jnp.deg2rad(x[1])
        n_t, tau = 0.5 * (x[2] + x[3]) / 1000, jnp.deg2rad(0.5 * (x[4] + x[5]))
        d, n_h = jnp.deg2rad(x[6]), x[7] / 1000
        qs = 0.5 * 1.225 * v**2 * 0.9
        t, h = 2 * 1.2 * n_t**2, 4 * 1.5 * n_h**2  # [N]
        clw = slope * (a + a0)
        lift = qs * clw + t * jnp.sin(a + tau) + h * jnp.cos(a)
        drag = qs * (cd0 + 0.05 * clw**2) - t * jnp.cos(a + tau) + h * jnp.sin(a)
        cm = qs * (cm0 - 0.6 * a + 1.2 * d) / qs_ref
        p = power * 5.0 * (2 * n_t**3 + 4 * n_h**3)
        return jnp.stack([lift / qs_ref, drag / qs_ref, cm, p])

    return f
