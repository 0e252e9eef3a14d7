"""The whole low-fidelity model: symmetry, gradients over the envelope, the default aircraft's
hover / cruise / stability conditions (issue 2, section 3), and input validation."""

import json
import os
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.optimize
from jax.test_util import check_grads
from scipy.stats import qmc

import vtol_aero
from vtol_aero.paper import PAPER_BOUNDS, PAPER_INPUTS, paper_function

G = 9.80665

# the paper's input box; rpm_hover spans 0..6000 here so stopped hover rotors are included
LO = np.array([PAPER_BOUNDS[k][0] for k in PAPER_INPUTS[:7]] + [0.0])
HI = np.array([PAPER_BOUNDS[k][1] for k in PAPER_INPUTS[:7]] + [6000.0])
SCALE = np.array([10.0, 10.0, 1000.0, 1000.0, 10.0, 10.0, 10.0, 1000.0])

POINTS = {  # speed, alpha, rpm_star, rpm_port, tilt_star, tilt_port, elevator, rpm_hover
    "hover": [0.0, 0.0, 6000.0, 6000.0, 90.0, 90.0, 0.0, 4500.0],
    "transition": [15.0, 4.0, 7000.0, 6500.0, 45.0, 50.0, 3.0, 3000.0],
    "cruise": [35.0, 1.5, 6500.0, 6500.0, 0.0, 0.0, 2.0, 0.0],
}


def test_symmetric_inputs_give_no_lateral_loads(default_model):
    loads = default_model.evaluate(speed=25.0, alpha_deg=4.0, rpm={"tilt": 7000, "hover": 3000},
                                   tilt_deg={"tilt": 30.0}, deflect_deg={"elevator": 5.0})
    cy, cl, cn = (float(loads.coefficients[i]) for i in (2, 3, 5))
    scale = float(loads.coefficients[0])
    assert max(abs(cy), abs(cl), abs(cn)) < 1e-12 * max(1.0, abs(scale))


def test_mirrored_inputs_flip_lateral_loads(default_model):
    # The default aircraft is mirror-symmetric with mirrored spins: swapping port and starboard
    # inputs and the sign of sideslip mirrors the flow, so CY, Cl, Cn flip and CL, CD, Cm stay.
    kw = dict(speed=20.0, alpha_deg=3.0, deflect_deg={"elevator": 2.0})
    a = default_model.evaluate(beta_deg=4.0, rpm={"star": 8000, "port": 6000, "hover": 2000},
                               tilt_deg={"star": 40.0, "port": 70.0}, **kw)
    b = default_model.evaluate(beta_deg=-4.0, rpm={"port": 8000, "star": 6000, "hover": 2000},
                               tilt_deg={"port": 40.0, "star": 70.0}, **kw)
    ca, cb = np.asarray(a.coefficients), np.asarray(b.coefficients)
    assert abs(ca[3]) > 1e-3  # the case really is asymmetric
    np.testing.assert_allclose(cb[[0, 1, 4]], ca[[0, 1, 4]], rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(cb[[2, 3, 5]], -ca[[2, 3, 5]], rtol=1e-9, atol=1e-12)


_SCALED = {}


def _check_gradients(model, where):
    """JAX's forward and reverse derivatives of every output against central differences
    (jax.test_util.check_grads) at the point ``where``. The point is an argument of the compiled
    function, so every point shares its programs (in this process, and through the persistent
    compilation cache in the others)."""
    if id(model) not in _SCALED:
        f = paper_function(model)  # CL CD CY Cl Cm Cn (on q_ref) and power
        _SCALED[id(model)] = jax.jit(
            lambda z, x0: f(x0 + SCALE * z) * jnp.array([1, 10, 1, 1, 1, 1, 1e-3]))
    g, x0 = _SCALED[id(model)], jnp.asarray(POINTS[where])
    check_grads(lambda z: g(z, x0), (jnp.zeros(8),), order=1, modes=("fwd", "rev"), atol=2e-5,
                rtol=2e-4, eps=1e-5)


def test_gradients_of_every_output_match_finite_differences_in_transition(default_model):
    _check_gradients(default_model, "transition")


@pytest.mark.slow
def test_gradients_of_every_output_match_finite_differences_in_hover_and_cruise(default_model):
    for where in ("hover", "cruise"):
        _check_gradients(default_model, where)


def _value_and_jacobian(f, x):
    """Outputs (k, 7) and Jacobians (k, 7, 8) at points x (k, 8), from one forward pass."""
    pair = jax.jit(jax.vmap(jax.jacfwd(lambda z: (f(z), f(z)), has_aux=True)))
    j, y = pair(np.asarray(x, dtype=float))
    return np.asarray(y), np.asarray(j)


# a process at XLA's default level: this module's function on a model of its own
_AT_POINTS = """
import json, os, sys
sys.path.insert(0, sys.argv[2])
import vtol_aero
from vtol_aero.paper import paper_function
from test_model import _value_and_jacobian
y, j = _value_and_jacobian(paper_function(vtol_aero.LowFidelityModel("default")),
                           json.loads(sys.argv[1]))
print(json.dumps({"y": y.tolist(), "jac": j.tolist(), "flags": os.environ.get("XLA_FLAGS", "")}))
"""


@pytest.mark.slow
def test_the_suites_unoptimised_compiles_give_the_default_compiles_numbers(default_model):
    # conftest.py compiles this suite's programs with LLVM's optimisations off; users and the
    # benchmarks run XLA's default level. The model's values and Jacobians at three points, from
    # this process and from one at the default level, agree to round-off.
    assert "xla_backend_optimization_level=0" in os.environ["XLA_FLAGS"]
    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
    child = json.loads(subprocess.run(
        [sys.executable, "-c", _AT_POINTS, json.dumps(list(POINTS.values())),
         os.path.dirname(__file__)], env=env, check=True, capture_output=True, text=True,
        timeout=300).stdout)
    assert not child["flags"]
    y, jac = _value_and_jacobian(paper_function(default_model), list(POINTS.values()))
    for a, b in ((y, child["y"]), (jac, child["jac"])):
        b = np.array(b)
        assert np.all(np.isfinite(a))
        np.testing.assert_allclose(a, b, rtol=1e-10, atol=1e-12 * np.max(np.abs(b)))


@pytest.mark.slow
def test_latin_hypercube_envelope_is_finite(default_model):
    f = paper_function(default_model)
    x = LO + qmc.LatinHypercube(d=8, seed=2023).random(1000) * (HI - LO)

    def residual(z):  # every BEMT solve's normalised residual (see RotorSolution.residual)
        return default_model.propeller(vtol_aero.paper.paper_operating_point(default_model, z))[1]

    # value, Jacobian and residual from one compiled forward pass per point (value and residual
    # ride along as aux)
    value_jac = jax.jit(jax.vmap(jax.jacfwd(lambda z: (f(z), (f(z), residual(z))),
                                            has_aux=True)))
    jac, (y, res) = value_jac(jnp.asarray(x))
    assert np.all(np.isfinite(y)) and np.all(np.isfinite(jac))
    assert float(jnp.max(res)) < 1e-8  # every BEMT solve converged


# ------------------------------------------------------------------ default aircraft (issue 2 §3)
def test_default_hovers_on_hover_rotors_alone_below_5000_rpm(default_model):
    weight = default_model.aircraft.mass.mass * G

    def lift(rpm):
        return float(default_model.evaluate(speed=0.0, rpm={"hover": rpm}).force_wind[0])

    assert lift(5000.0) > weight
    rpm_hover = scipy.optimize.brentq(lambda r: lift(r) - weight, 1000.0, 5000.0)
    assert rpm_hover < 5000.0
    # the quad is centred on the cg: hovering needs no pitch or roll moment
    m = default_model.evaluate(speed=0.0, rpm={"hover": rpm_hover}).moment_body
    assert float(jnp.max(jnp.abs(m))) < 1e-9


@pytest.mark.parametrize("speed", [30.0, 37.5, 45.0])
def test_default_trims_in_level_cruise_on_tilt_rotors(default_model, speed):
    weight = default_model.aircraft.mass.mass * G

    def residual(x):
        alpha, krpm, elevator = x
        loads = default_model.evaluate(speed=speed, alpha_deg=alpha, rpm={"tilt": 1000 * krpm},
                                       tilt_deg={"tilt": 0.0},
                                       deflect_deg={"elevator": elevator})
        lift, drag, _ = np.asarray(loads.force_wind)
        return [(lift - weight) / weight, drag / weight,
                float(loads.moment_body[1]) / (weight * 0.3)]

    sol = scipy.optimize.root(residual, [2.0, 7.0, 0.0])
    assert sol.success
    alpha, krpm, elevator = sol.x
    assert np.max(np.abs(residual(sol.x))) < 1e-8  # recomputed outside the solver
    assert -2.0 <= alpha <= 8.0
    assert 4.0 <= krpm <= 10.0
    assert -15.0 <= elevator <= 15.0


def test_default_static_margin(default_model):
    # static margin = -dCm/dCL with rotors stopped, moments about the cg
    def coeffs(alpha):
        op = default_model.operating_point(speed=30.0)._replace(alpha=alpha)
        c = default_model(op).coefficients
        return jnp.stack([c[0], c[4]])

    d_cl, d_cm = jax.jit(jax.jacfwd(coeffs))(0.03)
    margin = float(-d_cm / d_cl)
    assert 0.05 <= margin <= 0.20


# ------------------------------------------------------------------ input validation
@pytest.mark.parametrize("kwargs, words", [
    (dict(speed=float("nan")), ["speed", "not finite"]),
    (dict(speed=10.0, rpm={"tilt": float("inf")}), ["rpm[tilt]", "not finite"]),
    (dict(speed=10.0, rpm={"hover": -100.0}), ["negative"]),
    (dict(speed=10.0, tilt_deg={"star": 120.0}), ["outside", "[0, 110]"]),
    (dict(speed=10.0, rpm={"rudder": 100.0}), ["unknown rotor", "hover"]),
    (dict(speed=10.0, deflect_deg={"aileron": 1.0}), ["unknown control", "elevator"]),
    (dict(speed=-1.0), ["negative"]),
])
def test_bad_operating_points_are_refused(default_model, kwargs, words):
    with pytest.raises(vtol_aero.InputError) as err:
        default_model.operating_point(**kwargs)
    for w in words:
        assert w in str(err.value)


def test_zero_speed_coefficients_are_undefined_but_reference_ones_finite(default_model):
    loads = default_model.evaluate(speed=0.0, rpm={"hover": 4000})
    assert np.all(np.isnan(loads.coefficients))
    q_ref = 0.5 * 1.225 * 30.0**2
    lift = float(loads.force_wind[0])
    assert float(loads.coefficients_ref[0]) == pytest.approx(lift / (q_ref * 0.9), rel=1e-12)


def test_batch_evaluation_matches_single_points(default_model):
    speeds = np.array([0.0, 10.0, 40.0])
    batch = default_model.evaluate(speed=speeds, alpha_deg=2.0, rpm={"tilt": 6000.0})
    for i, v in enumerate(speeds):
        one = default_model.evaluate(speed=v, alpha_deg=2.0, rpm={"tilt": 6000.0})
        np.testing.assert_allclose(batch.force_wind[i], one.force_wind, rtol=1e-10, atol=1e-10)
