"""The reference model differs from the low-fidelity one where the physics says it should, and
meets the analytic limits of what it adds (issue 3, section 1)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import vtol_aero
from tests.conftest import wing_dict
from vtol_aero.reference import (
    VISCOUS_SLOPE_FACTOR,
    ReferenceModel,
    _glauert_inflow,
    section_polar_nonlinear,
)


@pytest.fixture(scope="module")
def ref():
    return ReferenceModel("default")


def test_viterna_polar_limits():
    # Viterna & Janetzke (NASA TM-82944, 1982): cl(90 deg) = 0 and cd(90 deg) = cd_max =
    # 1.11 + 0.018 AR; below stall the lift slope is the viscous 2-D slope.
    ar = 10.0
    cl90, cd90 = section_polar_nonlinear(jnp.pi / 2, 1.35, 0.011, 0.009, ar)
    assert abs(float(cl90)) < 1e-3
    assert float(cd90) == pytest.approx(1.11 + 0.018 * ar, rel=1e-3)
    a = 0.02
    cl, _ = section_polar_nonlinear(a, 1.35, 0.011, 0.009, ar)
    assert float(cl) / a == pytest.approx(VISCOUS_SLOPE_FACTOR * 2 * np.pi, rel=1e-3)
    # odd in lift, even in drag, and past stall the lift falls below cl_max
    clp, cdp = section_polar_nonlinear(0.5, 1.35, 0.011, 0.009, ar)
    cln, cdn = section_polar_nonlinear(-0.5, 1.35, 0.011, 0.009, ar)
    assert float(clp) == pytest.approx(-float(cln)) and float(cdp) == pytest.approx(float(cdn))
    assert float(clp) < 1.35


def test_glauert_inflow_limits():
    # Hover (mu = 0, V = 0): v = sqrt(T / (2 rho A)); fast edgewise flight: v -> T/(2 rho A mu)
    # (Glauert; Leishman, Principles of Helicopter Aerodynamics, ch. 2).
    t = 60.0
    assert float(_glauert_inflow(t, 0.0, 0.0)) == pytest.approx(np.sqrt(t), rel=1e-6)
    v = float(_glauert_inflow(t, 0.0, 40.0))
    assert v == pytest.approx(t / 40.0, rel=0.01)
    # its derivative (a bisection's result, differentiated implicitly): in hover
    # dv/dT' = 1 / (2 sqrt T') analytically, and elsewhere the central difference
    assert float(jax.grad(_glauert_inflow)(t, 0.0, 0.0)) == pytest.approx(0.5 / np.sqrt(t),
                                                                           rel=1e-6)
    args, h = (t, 5.0, 10.0), 1e-5
    for i, g in enumerate(jax.grad(_glauert_inflow, argnums=(0, 1, 2))(*args)):
        up, dn = ([a + d * h * (j == i) for j, a in enumerate(args)] for d in (1, -1))
        fd = (float(_glauert_inflow(*up)) - float(_glauert_inflow(*dn))) / (2 * h)
        assert float(g) == pytest.approx(fd, rel=1e-5), i


def test_plain_wing_lift_follows_lifting_line_with_viscous_slope():
    # A flat AR 10 wing in the linear range: the reference's sections have slope 0.9 x 2 pi, so
    # by lifting-line theory (Anderson, Fundamentals of Aerodynamics, eq. 5.69) its CL is the
    # low-fidelity CL times 0.9 (1 + 2/AR) / (1 + 0.9 * 2/AR) = 0.915.
    ac = vtol_aero.parse_aircraft(wing_dict(10.0, panels_chord=6, panels_span=20))
    lf = vtol_aero.LowFidelityModel(ac)
    rf = ReferenceModel(ac)
    cl_lf = float(lf.evaluate(speed=10.0, alpha_deg=4.0).coefficients[0])
    loads, diag = rf.evaluate(speed=10.0, alpha_deg=4.0)
    expected = 0.9 * (1 + 0.2) / (1 + 0.18)
    assert float(loads.coefficients[0]) / cl_lf == pytest.approx(expected, abs=0.015)
    assert float(diag.decamber_residual) < 1e-6


@pytest.mark.slow  # the fast tier keeps a cheaper check of the same module
def test_edgewise_flow_gives_inplane_force_and_hub_moment(ref, default_model):
    kw = dict(speed=20.0, alpha_deg=4.0, rpm={"tilt": 7000.0}, tilt_deg={"tilt": 45.0})
    loads, diag = ref.evaluate(**kw)
    lf = default_model.evaluate(**kw)
    star = ref.aircraft.rotor_names.index("star")
    # the low-fidelity rotor force is thrust along the axis only: no in-plane (H) part
    axes = np.asarray(default_model.rotor_axes(default_model.operating_point(**kw).tilt))
    f_lf = np.asarray(lf.rotors.thrust)[star] * axes[star]
    assert np.linalg.norm(np.cross(f_lf, axes[star])) < 1e-9
    h = np.asarray(diag.rotor_inplane_force[star])
    assert np.linalg.norm(h) > 0.2  # N
    assert abs(h @ axes[star]) < 1e-9 * np.linalg.norm(h)  # in the disk plane
    assert np.linalg.norm(np.asarray(diag.rotor_hub_moment[star])) > 1e-3


@pytest.mark.slow  # the fast tier keeps a cheaper check of the same module
def test_edgewise_speed_raises_thrust_at_fixed_rpm(ref):
    # Translational lift: at constant RPM and collective, thrust grows with edgewise speed at
    # moderate advance ratio (Leishman, ch. 2-3): the reference shows it, the low-fidelity
    # model (axial component only) cannot.
    t = []
    for v in (0.0, 10.0, 20.0):
        loads, _ = ref.evaluate(speed=v, alpha_deg=0.0, rpm={"hover": 4500.0})
        t.append(float(loads.rotors.thrust[0]))
    assert t[1] > t[0] * 1.02 and t[2] > t[1]


@pytest.mark.slow  # the fast tier keeps a cheaper check of the same module
def test_hover_rotor_wake_gives_download_on_booms(ref):
    loads, diag = ref.evaluate(speed=0.0, rpm={"hover": 4500.0})
    assert float(diag.body_force[2]) < -1.0  # N, downward on the booms under the rotors


@pytest.mark.slow  # the fast tier keeps a cheaper check of the same module
def test_reference_differs_from_lowfi_in_cruise_by_paper_sized_amounts(ref, default_model):
    # cruise at the low-fidelity trim point (docs/default_aircraft.md): the paper reports BLOFI
    # within 5-10 % of its reference away from stall
    kw = dict(speed=30.0, alpha_deg=2.38, rpm={"tilt": 5447.0}, deflect_deg={"elevator": 2.47})
    loads, diag = ref.evaluate(**kw)
    cl_ref = float(loads.coefficients[0])
    cl_lf = float(default_model.evaluate(**kw).coefficients[0])
    assert 0.02 < abs(cl_ref - cl_lf) / cl_lf < 0.15
    assert float(diag.decamber_residual) < 1e-6


# States whose 40 relaxed decambering steps alone (the coupling's only iteration before
# 2026-12-15) left a strip-lift mismatch of 0.08-0.11, above the 0.05 a dataset row may keep:
# wings at 13-15 deg, partly stalled, in the tilt rotors' slipstreams
STALLED = [[20.4, 14.8, 5855.0, 5855.0, 3.5, 3.5, -0.3, 830.7],
           [23.1, 13.4, 8047.6, 8047.6, 38.7, 38.7, -8.3, 197.1]]


@pytest.mark.slow
def test_decambering_converges_on_stalled_wings_and_its_derivative_is_the_implicit_one(ref):
    from vtol_aero.paper import paper_operating_point

    def outputs(x):  # CL, CD, Cm on q_ref, and the largest strip-lift mismatch
        loads, diag = ref(paper_operating_point(ref.lowfi, x))
        return loads.coefficients_ref[jnp.array([0, 1, 4])], diag.decamber_residual

    # one direction through alpha, the rotors' RPM and tilt and the elevator
    t = jnp.array([0.0, 1.0, 100.0, 100.0, 1.0, 1.0, 1.0, 100.0])
    # one compiled program: values (the primal) and the derivative along t
    both = jax.jit(lambda x: jax.jvp(outputs, (x,), (t,)))
    h = 1e-4
    for x in map(jnp.array, STALLED):
        (_, mismatch), (slope, _) = both(x)
        assert float(mismatch) < 1e-8  # the coupling's equations hold at every strip
        fd = (both(x + h * t)[0][0] - both(x - h * t)[0][0]) / (2 * h)  # central difference
        np.testing.assert_allclose(slope, fd, rtol=2e-2, atol=1e-4 * float(jnp.abs(fd).max()))
