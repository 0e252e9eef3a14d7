"""Propeller solver against momentum theory, and its implicit derivatives."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.test_util import check_grads

from vtol_aero.aircraft import Air, Rotor, RotorSection
from vtol_aero.bemt import build_rotor_params, solve_rotor
from vtol_aero.slipstream import contraction_ratio

AIR = Air()
SECTION = RotorSection(cl0=0.5, cl_alpha=5.8, cl_min=-0.3, cl_max=1.2, cd0=0.028, cd2=0.05,
                       cl_cd0=0.5, re_ref=7e4, re_exp=-0.7)


def _rotor(blades=2, chord=(0.12, 0.16, 0.12, 0.06), twist=(30.0, 20.0, 13.0, 10.0), d=0.559,
           section=SECTION):
    return Rotor("r", "r", np.zeros(3), np.array([0.0, 0.0, 1.0]), None, (0.0, 0.0), 1.0, d,
                 0.02, blades, np.array([0.15, 0.4, 0.7, 1.0]), np.array(chord),
                 np.radians(np.array(twist)), section)


def test_hover_induced_velocity_matches_momentum_theory():
    # Lightly loaded, many-bladed rotor with ideal twist (pitch ~ 1/r gives uniform inflow), no
    # profile drag: the disk-averaged induced velocity is sqrt(T / (2 rho A)) (momentum theory).
    r = np.array([0.15, 0.4, 0.7, 1.0])
    twist = np.degrees(np.arctan(0.05 / r)) + 2.0
    ideal = RotorSection(cl0=0.0, cl_alpha=2 * np.pi, cl_min=-1.5, cl_max=1.5, cd0=0.0, cd2=0.0,
                         cl_cd0=0.0, re_ref=1e5, re_exp=0.0)
    rotor = _rotor(blades=12, chord=(0.03,) * 4, twist=tuple(twist), section=ideal)
    p = build_rotor_params(rotor, n_stations=40)
    s = solve_rotor(p, 400.0, 0.0, AIR)
    area = np.pi * (rotor.radius**2 - float(p.r[0] - 0.5 * p.dr[0]) ** 2)
    v_momentum = np.sqrt(float(s.thrust) / (2 * AIR.density * area))
    assert float(s.va_mean) == pytest.approx(v_momentum, rel=0.03)
    assert float(s.residual) < 1e-8


def test_stopped_rotor_gives_zero_loads_with_finite_gradients():
    p = build_rotor_params(_rotor())
    for v in (0.0, 30.0):
        s = solve_rotor(p, 0.0, v, AIR)
        assert float(s.thrust) == 0.0 and float(s.torque) == 0.0
        def f(x):
            sol = solve_rotor(p, x[0], x[1], AIR)
            return jnp.stack([sol.thrust, sol.torque, sol.va_mean, sol.vt_mean])

        g = jax.jit(jax.jacfwd(f))(jnp.array([0.0, v]))  # compiled: eagerly, op by op, 10x slower
        assert np.all(np.isfinite(g))


@pytest.mark.parametrize("omega, v_axial", [
    (520.0, 0.0),  # hover
    (520.0, 12.0),  # climb / edgewise component
    (420.0, 45.0),  # windmilling (negative thrust)
    (520.0, -8.0),  # reversed through-flow
    (20.0, 20.0),  # nearly stopped
])
def test_gradients_match_finite_differences(omega, v_axial):
    p = build_rotor_params(_rotor())

    @jax.jit  # compiled once: run eagerly, the solver is dispatched op by op
    def f(x):  # scaled inputs so that the finite-difference step suits both
        s = solve_rotor(p, 100.0 * x[0], 10.0 * x[1], AIR)
        return jnp.stack([s.thrust, s.torque, s.va_mean, s.vt_mean])

    x0 = jnp.array([omega / 100.0, v_axial / 10.0])
    check_grads(f, (x0,), order=1, modes=("fwd", "rev"), atol=1e-5, rtol=1e-4, eps=1e-5)
    # second derivatives (the Hessian the trim problems ask for) are finite differences too
    check_grads(lambda x: f(x)[0], (x0,), order=2, modes=("fwd",), atol=1e-4, rtol=1e-3, eps=1e-4)


def test_gradients_in_blade_parameters_match_finite_differences():
    # The root's implicit derivative skips the inputs that carry no tangent; here the blade's
    # chord and twist do carry one (a design derivative), as well as the rotor speed.
    p0 = build_rotor_params(_rotor())

    @jax.jit
    def f(x):
        p = eqx.tree_at(lambda q: (q.chord, q.beta), p0,
                        (p0.chord * x[0], p0.beta + 0.1 * x[1]))
        s = solve_rotor(p, 100.0 * x[2], 12.0, AIR)
        return jnp.stack([s.thrust, s.torque, s.va_mean, s.vt_mean])

    check_grads(f, (jnp.array([1.0, 0.0, 5.2]),), order=1, modes=("fwd", "rev"), atol=1e-5,
                rtol=1e-4, eps=1e-5)


def test_thrust_falls_with_advance_ratio_and_crosses_zero():
    # past the low-speed region (where a high-pitch blade's stalled inboard sections recover as
    # inflow grows, so thrust may rise slightly) thrust falls monotonically and turns negative
    p = build_rotor_params(_rotor(d=0.356, twist=(58.0, 35.0, 22.0, 16.0)))
    speeds = np.linspace(0.0, 60.0, 13)
    t = np.array([float(solve_rotor(p, 700.0, v, AIR).thrust) for v in speeds])
    assert np.all(np.diff(t[speeds >= 15.0]) < 0) and t[0] > 0 and t[-1] < 0


@pytest.mark.parametrize("x_over_r, expected", [
    # Veldhuis (2005) / de Vries (2019) contraction, hover limit (shared/REFERENCES.md)
    (0.5, 0.8313), (1.0, 0.7654), (2.0, 0.7265), (5.0, 0.7106), (1e6, 1 / np.sqrt(2)),
])
def test_slipstream_contraction_hover_limit(x_over_r, expected):
    r = contraction_ratio(x_over_r * 0.3, 0.3, 0.0, 12.0)
    assert float(r) == pytest.approx(expected, abs=1e-4)


def test_every_station_converges_from_hover_to_a_stopped_rotor_in_strong_flow():
    # The root satisfies the solver's own equation (wake circulation = blade circulation) at
    # every station, over rotor speeds from stopped (solved at the floor speed) to 1200 rad/s and
    # through-flows from reversed to a strong windmilling state.
    p = build_rotor_params(_rotor())
    omega, v = np.meshgrid([0.0, 5.0, 60.0, 300.0, 520.0, 1200.0],
                           [-10.0, 0.0, 20.0, 45.0, 60.0, 80.0])
    res = jax.jit(jax.vmap(lambda w, u: solve_rotor(p, w, u, AIR).residual))(
        jnp.asarray(omega.ravel()), jnp.asarray(v.ravel()))
    assert float(jnp.max(res)) < 1e-10
