"""Vortex lattice against lifting-surface references (AVL) and lifting-line theory."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import wing_dict

import vtol_aero
from vtol_aero.lattice import build_lattice_geometry
from vtol_aero.vlm import (
    build_vortex_lattice,
    horseshoe_component,
    horseshoe_normal_influence,
    horseshoe_velocity,
    segment_velocity,
    solve_circulation,
    solve_lattice,
    trefftz_plane,
)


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
    # An elliptic planform carries an elliptic load: Trefftz-plane e = 1 (AVL on this lattice,
    # exported: 1.000789, as here; with the normal wash taken at the strips' middles instead of
    # their control points, as before 2026-12-22, 1.013 here)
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
    assert float(e) == pytest.approx(1.0, abs=0.005)


def test_strip_areas_sum_to_the_surface_area_of_a_swept_wing():
    # a trapezoid of chords c_r, c_t whose leading edge runs a length L across the flow (y-z)
    # has area (c_r + c_t) / 2 * L per side however far its tip is swept back; the strips' areas
    # (chord x width) must add up to it. Until 2026-12-22 a strip's width was its leading edge's
    # 3-D length, 1 / cos(sweep) too much (here 35 deg: +22 %), and with it its profile drag
    from vtol_aero.lattice import build_lattice_geometry

    semi, sweep, dihedral = 2.0, np.radians(35.0), np.radians(6.0)
    tip = [semi * np.tan(sweep), semi, semi * np.tan(dihedral)]
    ac = vtol_aero.parse_aircraft(wing_dict(span=2 * semi, panels_span=9, sections=[
        {"le": [0.0, 0.0, 0.0], "chord": 1.0}, {"le": tip, "chord": 0.4}]))
    g = build_lattice_geometry(ac)
    area = 2 * 0.5 * (1.0 + 0.4) * np.hypot(semi, tip[2])
    assert float(np.sum(g.strip_chord * g.strip_width)) == pytest.approx(area, rel=1e-12)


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


def test_influence_matrices_match_the_horseshoe_velocity_point_by_point():
    # the assembled matrices (one expression per matrix) against the vector form of each
    # horseshoe's velocity at each point, a separate code path; a point on a bound leg included
    rng = np.random.default_rng(3)
    a = rng.normal(size=(5, 3))
    b = a + rng.normal(size=(5, 3)) * 0.3
    pts = np.vstack([rng.normal(size=(6, 3)), 0.5 * (a[:1] + b[:1])])
    nrm = rng.normal(size=(len(pts), 3))
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    far, core = 50.0, 0.01
    want = np.array([[np.asarray(horseshoe_velocity(jnp.asarray(p), jnp.asarray(ai),
                                                    jnp.asarray(bi), far, core))
                      for ai, bi in zip(a, b, strict=True)] for p in pts])  # (M, N, 3)
    args = (jnp.asarray(pts), jnp.asarray(a), jnp.asarray(b), far, core**4)
    for axis in range(3):
        got = np.asarray(horseshoe_component(*args, axis))
        np.testing.assert_allclose(got, want[..., axis], rtol=1e-12, atol=1e-13)
    got_n = np.asarray(horseshoe_normal_influence(args[0], jnp.asarray(nrm), *args[1:]))
    np.testing.assert_allclose(got_n, np.einsum("mnk,mk->mn", want, nrm), rtol=1e-12,
                               atol=1e-13)


def test_symmetric_section_gives_no_lift_at_zero_alpha():
    m = _model(wing_dict(span=6.0))
    loads = m.evaluate(speed=20.0, alpha_deg=0.0)
    assert abs(float(loads.coefficients[0])) < 1e-12


# ------------------------------------------------------------------ the lattice built in JAX
def test_a_rebuilt_lattice_equals_the_one_built_from_the_changed_file():
    """LatticeBuilder.planform (JAX, from the file's plan) against the lattice of the aircraft
    file with the same change made by vtol_aero.variants and parsed afresh: the same panels."""
    from vtol_aero.lattice import LatticeBuilder
    from vtol_aero.variants import aircraft_variant

    b = LatticeBuilder(vtol_aero.load_aircraft("default"))
    cases = [({"surface.wing.span_scale": 1.15}, ("wing", {"span_scale": 1.15})),
             ({"surface.htail.chord_scale": 0.9}, ("htail", {"chord_scale": 0.9})),
             ({"surface.wing.twist_offset_deg": 2.0}, ("wing", {"twist_offset": np.radians(2)})),
             ({"surface.fin.span_scale": 1.2}, ("fin", {"span_scale": 1.2}))]
    for change, (name, kw) in cases:
        want = build_lattice_geometry(aircraft_variant("default", change))
        got = b.geometry(b.planform(name, **kw))
        for field in ("a", "b", "cp", "normal0", "theta0", "control_gain", "strip_chord",
                      "strip_width", "strip_center", "corners"):
            np.testing.assert_allclose(getattr(got, field), getattr(want, field), atol=1e-12,
                                       err_msg=f"{change}: {field}")


@pytest.mark.parametrize("layout", ["surface", "sections"])
def test_a_rebuilt_lattice_moves_its_strips_with_an_inner_section(layout):
    """A wing of three sections, laid out by the surface's spacing (stretched between sections,
    as AVL's MAKESURF does) or by each section's own strip count (AVL's section Nspan): moving the
    middle section gives, rebuilt in JAX, the panels of the file with that section moved."""
    from vtol_aero.lattice import LatticeBuilder

    def wing(y_mid):
        d = wing_dict(span=6.0, panels_chord=3, panels_span=9, sections=[
            {"le": [0.0, 0.0, 0.0], "chord": 1.0}, {"le": [0.1, y_mid, 0.05], "chord": 0.8},
            {"le": [0.3, 3.0, 0.2], "chord": 0.5}])
        if layout == "sections":
            del d["surface"][0]["panels_span"]
            d["surface"][0]["section"][0].update(panels_span=4, spacing_span=-2.0)
            d["surface"][0]["section"][1].update(panels_span=5, spacing_span="cosine")
        return vtol_aero.parse_aircraft(d)

    b = LatticeBuilder(wing(1.2))
    p = b.planform("wing")
    p["wing"] = dict(p["wing"], le=jnp.asarray(p["wing"]["le"]).at[1, 1].add(0.07))
    got, want = b.geometry(p), build_lattice_geometry(wing(1.27))
    for field in ("a", "b", "cp", "strip_chord", "strip_width", "corners"):
        np.testing.assert_allclose(getattr(got, field), getattr(want, field), atol=1e-12,
                                   err_msg=field)


def test_geometry_derivatives_of_the_loads_match_finite_differences():
    """d(CL, Cl, Cm)/d(span, chord, twist, sweep, dihedral of the wing; x of the tail's tip
    section) through the rebuilt lattice, solve and loads, against central differences: a
    tapered wing with a break, dihedral, washout, NACA camber and ailerons (a tapered hinge),
    and a tail with an elevator, both deflected, in sideslip."""
    from vtol_aero.lattice import LatticeBuilder

    d = wing_dict(span=6.0, panels_chord=4, panels_span=6, sections=[
        {"le": [0.0, 0.0, 0.0], "chord": 1.0, "twist_deg": 2.0},
        {"le": [0.1, 1.5, 0.1], "chord": 0.8, "twist_deg": 1.0},
        {"le": [0.3, 3.0, 0.3], "chord": 0.5, "twist_deg": -1.0}])
    d["surface"][0]["airfoil"] = {"naca": "2412"}
    d["surface"][0]["control"] = [{"name": "aileron", "hinge": [0.7, 0.8], "span": [0.5, 1.0],
                                   "mirror_sign": -1}]
    d["surface"].append({"name": "tail", "mirror": True, "panels_chord": 3, "panels_span": 4,
                         "section": [{"le": [3.0, 0.0, 0.2], "chord": 0.5},
                                     {"le": [3.2, 1.0, 0.2], "chord": 0.35}],
                         "control": [{"name": "elevator", "hinge": 0.7}]})
    ac = vtol_aero.parse_aircraft(d)
    model = vtol_aero.LowFidelityModel(ac)
    b = LatticeBuilder(ac)
    op = model.operating_point(speed=20.0, alpha_deg=3.0, beta_deg=2.0,
                               deflect_deg={"aileron": 2.0, "elevator": -3.0})

    def coeffs(z):
        p = b.planform("wing", span_scale=z[0], chord_scale=z[1], twist_offset=z[2],
                     sweep=z[3], dihedral=z[4])
        p["tail"] = dict(p["tail"], le=jnp.asarray(p["tail"]["le"]).at[-1, 0].add(z[5]))
        c = model.with_lattice(b.lattice(p))(op).coefficients
        return c[jnp.array([0, 3, 4])]  # CL, Cl, Cm

    # one compiled program gives the Jacobian and (as aux) the value the differences need
    value_jac = jax.jit(jax.jacfwd(lambda z: (coeffs(z), coeffs(z)), has_aux=True))

    def value(z):
        return np.asarray(value_jac(z)[1])

    z0 = jnp.array([1.0, 1.0, 0.0, 0.0, 0.0, 0.0])
    jac = np.asarray(value_jac(z0)[0])
    h = 1e-5
    fd = np.stack([(value(z0.at[k].add(h)) - value(z0.at[k].add(-h))) / (2 * h)
                   for k in range(6)], axis=1)
    assert np.all(np.abs(fd).max(axis=0) > 1e-4)  # every parameter moves something
    np.testing.assert_allclose(jac, fd, rtol=1e-5, atol=1e-7)
    # reverse mode goes through the transposed solves (the adjoint of the mirrored system)
    grad_cl = np.asarray(jax.jit(jax.grad(lambda z: coeffs(z)[0]))(z0))
    np.testing.assert_allclose(grad_cl, fd[0], rtol=1e-5, atol=1e-7)


def _same_solution(vl, reference, seed, onset):
    """Both lattices solve one random onset flow and incidence (each panel its own): the same
    circulations and induced velocities to 1e-10. Returns (onset, incidence, circulations)."""
    rng = np.random.default_rng(seed)
    v = jnp.asarray(rng.normal(size=vl.cp.shape) + np.array(onset))
    theta = vl.theta0 + 0.05 * jnp.asarray(rng.normal(size=vl.theta0.shape))
    g1, w1 = jax.jit(solve_lattice)(vl, v, theta)
    g2, w2 = jax.jit(solve_lattice)(reference, v, theta)
    assert float(jnp.max(jnp.abs(g1 - g2))) < 1e-10 * float(jnp.max(jnp.abs(g2)))
    assert float(jnp.max(jnp.abs(w1 - w2))) < 1e-10 * float(jnp.max(jnp.abs(w2)))
    return v, theta, g2


def test_fixed_lattice_response_matches_the_lu_solve():
    # A fixed lattice solves with its stored inverse (one product for the circulations and the
    # induced velocities); the LU factors solve the same system independently.
    import equinox as eqx

    m = vtol_aero.LowFidelityModel("default")
    vl = m.vlm
    assert vl.response is not None
    lu_only = eqx.tree_at(lambda v: v.response, vl, None, is_leaf=lambda x: x is None)
    v, theta, g2 = _same_solution(vl, lu_only, seed=0, onset=[20.0, 0.0, 2.0])
    scale = float(jnp.max(jnp.abs(g2)))
    assert float(jnp.max(jnp.abs(solve_circulation(vl, v, theta) - g2))) < 1e-10 * scale


def test_the_influence_matrix_commutes_with_the_mirror_reflection():
    """The property the mirrored solve rests on, checked on the full matrix of the default
    aircraft (wing and tail mirrored, fin in the plane): A[m(i), m(j)] = s_i s_j A[i, j], with
    s = -1 on the fin's panels (a horseshoe in the plane reflects onto itself reversed)."""
    from vtol_aero.lattice import LatticeBuilder

    b = LatticeBuilder(vtol_aero.load_aircraft("default"))
    pair, image, centre = b.mirror
    assert len(pair) == len(image) > 0 and len(centre) > 0
    vl = build_vortex_lattice(b.geometry())  # its own, full factorisation
    n = vl.cp.shape[0]
    assert sorted(np.concatenate([pair, image, centre]).tolist()) == list(range(n))
    # the influence matrix itself, from the factors' product (P A = L U)
    lu = np.asarray(vl.aic_lu)
    low, up = np.tril(lu, -1) + np.eye(n), np.triu(lu)
    perm = np.asarray(jax.lax.linalg.lu_pivots_to_permutation(vl.aic_piv, n))
    a = np.empty((n, n))
    a[perm] = low @ up
    m = np.arange(n)
    m[pair], m[image] = image, pair
    s = np.ones(n)
    s[centre] = -1.0
    np.testing.assert_allclose(a[np.ix_(m, m)], s[:, None] * s[None, :] * a,
                               atol=1e-9 * np.abs(a).max())


def test_a_mirrored_lattice_solves_the_full_system_for_any_flow():
    """The rebuilt lattice's even and odd halves (MirrorSystem) against the fixed lattice's full
    LU solve, for an onset flow and incidences with no symmetry (each panel its own random
    velocity and angle): the circulations and the induced velocities at the bound legs."""
    import equinox as eqx

    from vtol_aero.lattice import LatticeBuilder
    from vtol_aero.vlm import MirrorSystem

    b = LatticeBuilder(vtol_aero.load_aircraft("default"))
    rebuilt = jax.jit(b.lattice)(b.params)
    assert isinstance(rebuilt.system, MirrorSystem)
    fixed = build_vortex_lattice(b.geometry())
    lu_only = eqx.tree_at(lambda v: v.response, fixed, None, is_leaf=lambda x: x is None)
    _same_solution(rebuilt, lu_only, seed=1, onset=[20.0, 3.0, 2.0])


def test_a_surface_off_the_plane_with_no_mirror_leaves_the_lattice_unsplit():
    from vtol_aero.lattice import LatticeBuilder

    d = wing_dict(span=6.0, panels_chord=2, panels_span=4)
    d["surface"].append({"name": "winglet", "mirror": False, "panels_chord": 2,
                         "panels_span": 2,
                         "section": [{"le": [0.2, 3.0, 0.0], "chord": 0.4},
                                     {"le": [0.4, 3.0, 0.6], "chord": 0.3}]})
    b = LatticeBuilder(vtol_aero.parse_aircraft(d))
    assert b.mirror is None
    rebuilt = jax.jit(b.lattice)(b.params)
    assert rebuilt.system.__class__.__name__ == "LinearSystem"
    # its trailing legs shared between adjacent strips (vtol_aero.vlm.Wake) against the fixed
    # lattice's separate horseshoes, wing and winglet two components with different cores
    import equinox as eqx

    fixed = build_vortex_lattice(b.geometry())
    lu_only = eqx.tree_at(lambda v: v.response, fixed, None, is_leaf=lambda x: x is None)
    _same_solution(rebuilt, lu_only, seed=2, onset=[15.0, -2.0, 1.0])


def test_a_component_of_two_surfaces_and_one_given_core_solve_as_the_fixed_lattice():
    """Trailing legs shared within each surface's half (vtol_aero.vlm.Wake) where a component
    spans two surfaces (a wing and its winglets, AVL's COMPONENT) beside a tail of its own, with
    the default cores and with one core for every pair: the rebuilt lattice against the fixed
    lattice's separate horseshoes."""
    import equinox as eqx

    from vtol_aero.lattice import LatticeBuilder

    d = wing_dict(span=6.0, panels_chord=3, panels_span=5)
    d["surface"][0]["component"] = "main"
    d["surface"] += [
        {"name": "winglet", "mirror": True, "panels_chord": 2, "panels_span": 1,
         "component": "main", "section": [{"le": [0.2, 3.0, 0.0], "chord": 0.4},
                                          {"le": [0.4, 3.0, 0.6], "chord": 0.3}]},
        {"name": "tail", "mirror": True, "panels_chord": 2, "panels_span": 3,
         "section": [{"le": [3.0, 0.0, 0.0], "chord": 0.5}, {"le": [3.1, 1.0, 0.0], "chord": 0.4}]}]
    b = LatticeBuilder(vtol_aero.parse_aircraft(d))
    assert b.mirror is not None and len(np.unique(b.component)) == 2
    for core in (None, 0.01):
        rebuilt = jax.jit(lambda p, core=core: b.lattice(p, core=core))(b.params)
        fixed = build_vortex_lattice(b.geometry(), core=core)
        lu_only = eqx.tree_at(lambda v: v.response, fixed, None, is_leaf=lambda x: x is None)
        _same_solution(rebuilt, lu_only, seed=5, onset=[15.0, 2.0, 1.0])


def test_a_surface_without_a_wake_solves_as_the_fixed_lattice_and_carries_no_net_circulation():
    """AVL's NOWAKE (`wake = false`): each strip's circulations sum to zero, in place of its
    last panel's flow tangency, so no trailing vortex leaves the strip. The rebuilt, mirrored
    lattice (its even and odd systems) and the fixed lattice's stored response and its LU
    factors solve the same system; the constraint holds to rounding. (Against AVL itself:
    tests/test_avl.py, the 737 sample.)"""
    import equinox as eqx

    from vtol_aero.lattice import LatticeBuilder

    d = wing_dict(span=6.0, panels_chord=3, panels_span=5)
    d["surface"] += [  # a flat fuselage side in the plane of symmetry, and one mirrored
        {"name": "side", "panels_chord": 4, "panels_span": 2, "wake": False,
         "section": [{"le": [-1.0, 0.0, -0.3], "chord": 4.0},
                     {"le": [-1.0, 0.0, 0.3], "chord": 4.0}]},
        {"name": "flat", "mirror": True, "panels_chord": 4, "panels_span": 2, "wake": False,
         "section": [{"le": [-1.0, 0.0, 0.0], "chord": 4.0},
                     {"le": [-0.8, 0.4, 0.0], "chord": 3.6}]}]
    b = LatticeBuilder(vtol_aero.parse_aircraft(d))
    assert b.mirror is not None and int(b.zero_sum.sum()) == 2 + 2 * 2
    rebuilt = jax.jit(b.lattice)(b.params)
    fixed = build_vortex_lattice(b.geometry())
    lu_only = eqx.tree_at(lambda v: v.response, fixed, None, is_leaf=lambda x: x is None)
    for ref in (fixed, lu_only):
        v, theta, g = _same_solution(rebuilt, ref, seed=7, onset=[15.0, 3.0, 1.5])
    sums = jax.ops.segment_sum(g, fixed.strip, num_segments=fixed.n_strips)
    no_wake = np.isin(b.strip_surface, [1, 2])
    assert float(jnp.max(jnp.abs(sums[no_wake]))) < 1e-12 * float(jnp.max(jnp.abs(g)))
    assert float(jnp.min(jnp.abs(sums[~no_wake]))) > 1e-3 * float(jnp.max(jnp.abs(g)))
