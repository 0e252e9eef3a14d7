"""Vortex lattice against lifting-surface references (AVL) and lifting-line theory."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import wing_dict

import vtol_aero
from vtol_aero.lattice import build_lattice_geometry
from vtol_aero.vlm import build_vortex_lattice, segment_velocity, solve_circulation, trefftz_plane


def _model(d):
    return vtol_aero.LowFidelityModel(vtol_aero.parse_aircraft(d))


def _cl_alpha(model):
    def cl(alpha):
        op = model.operating_point(speed=10.0)._replace(alpha=alpha)
        return model(op).coefficients[0]

    return float(jax.jit(jax.grad(cl))(0.0))  # compiled: eagerly, op by op, it is slower


@pytest.mark.parametrize(
    "aspect, avl",
    # AVL, flat rectangular wings, 12 chordwise x 40 spanwise panels (shared/REFERENCES.md)
    [(6.0, 4.209), (10.0, 4.833)],
)
def test_rectangular_wing_lift_slope_matches_avl(aspect, avl):
    a = _cl_alpha(_model(wing_dict(span=aspect)))
    assert a == pytest.approx(avl, rel=0.01)
    # Helmbold's lifting-line formula (a0 = 2 pi) is an upper bound for lifting-surface theory
    a0 = 2 * np.pi
    k = a0 / (np.pi * aspect)
    assert a < a0 / (np.sqrt(1 + k**2) + k)


@pytest.mark.slow  # the fast tier keeps a cheaper check of the same module
def test_lift_slope_converges_with_mesh():
    # successive refinements must change CL_alpha by shrinking amounts (a convergent method)
    values = [_cl_alpha(_model(wing_dict(span=6.0, panels_chord=n, panels_span=2 * n)))
              for n in (2, 4, 8, 16)]
    steps = np.abs(np.diff(values))
    assert steps[2] < steps[1] < steps[0]
    assert values[-1] == pytest.approx(4.209, rel=0.03)


def test_elliptic_wing_span_efficiency():
    # An elliptic planform carries an elliptic load: Trefftz-plane e = 1 (AVL's lattice: 1.014)
    c0, b = 1.0, 8.0
    th = np.linspace(0, np.pi / 2, 31)
    chords = np.maximum(c0 * np.cos(th), 1e-3)
    secs = [{"le": [0.25 * c0 - 0.25 * c, b / 2 * np.sin(t), 0.0], "chord": c}
            for t, c in zip(th, chords)]
    area = np.pi * b * c0 / 4
    ac = vtol_aero.parse_aircraft(wing_dict(span=b, sections=secs, panels_chord=8,
                                            panels_span=40, area=area))
    vl = build_vortex_lattice(build_lattice_geometry(ac))
    v = 10.0 * jnp.array([np.cos(0.1), 0.0, np.sin(0.1)])
    gamma = solve_circulation(vl, jnp.broadcast_to(v, vl.cp.shape), vl.theta0)
    lift, drag = trefftz_plane(vl, gamma, 1.225, 10.0)
    q = 0.5 * 1.225 * 100.0
    cl, cdi = lift / (q * area), drag / (q * area)
    e = cl**2 / (np.pi * (b**2 / area) * cdi)
    assert float(e) == pytest.approx(1.0, abs=0.03)


def test_biot_savart_infinite_line_limit():
    # a long straight filament at distance h induces Gamma / (2 pi h) (Biot-Savart)
    h = 0.3
    v = segment_velocity(jnp.array([0.0, 0.0, h]), jnp.array([-1e4, 0.0, 0.0]),
                         jnp.array([1e4, 0.0, 0.0]), 1e-6)
    assert float(jnp.linalg.norm(v)) == pytest.approx(1 / (2 * np.pi * h), rel=1e-6)
    # on the filament itself the core keeps it finite, with finite gradients
    g = jax.jacfwd(lambda p: segment_velocity(p, jnp.zeros(3), jnp.array([1.0, 0, 0]), 1e-3))(
        jnp.array([0.5, 0.0, 0.0]))
    assert np.all(np.isfinite(g))


def test_symmetric_section_gives_no_lift_at_zero_alpha():
    m = _model(wing_dict(span=6.0))
    loads = m.evaluate(speed=20.0, alpha_deg=0.0)
    assert abs(float(loads.coefficients[0])) < 1e-12
