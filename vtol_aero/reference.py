"""A higher-fidelity reference model: the project's stand-in for the paper's CHARM data.

The paper's high-fidelity data came from a commercial comprehensive-rotorcraft solver that cannot be
shipped. This model adds, on physical grounds, what the low-fidelity model (``model.py``) leaves
out, so that surrogates trained on its output face the kind of gap the paper's surrogates faced.
``docs/reference_model.md`` gives the equations and their sources. In short:

* **Rotors in edgewise flow.** Blade elements are solved at ``n_azimuth`` azimuths with the
  in-plane freestream added to the blade's tangential velocity, ``Ut = Omega r + mu sin(psi)``, and
  the loads averaged over the azimuth. A tilted rotor therefore has an in-plane (H and side) force,
  hub moments from the lateral thrust asymmetry, and a thrust that changes with edgewise speed.
* **Slipstream.** Each tube follows the local flow: its centreline is skewed along the velocity at
  the disk (freestream plus induced, Glauert's wake skew), the axial increment carries the BEMT's
  radial distribution (mapped through the contraction) instead of the disk average, and the swirl
  the radial swirl distribution. The hover rotors' wakes therefore blow aft onto wing, tail, booms
  and fuselage as speed builds up (download).
* **Nonlinear strips.** A finer lattice is coupled to a viscous section polar by a decambering
  iteration (Mukherjee & Gopalarathnam 2006 style): each strip's incidence is shifted until the
  lattice's section lift equals the polar's lift at the strip's effective angle. The polar has the
  viscous lift-curve slope (0.9 x 2 pi, Abbott & von Doenhoff), a rounded stall at the surface's
  ``cl_max`` and the Viterna & Janetzke (1982) post-stall lift and drag up to 90 deg; strip
  forces follow from that polar on the effective flow direction.
* **Parasite drag.** ``[[body]]`` entries (fuselage, booms, nacelles) by Hoerner's body-drag
  formula for the axial part and cylinder cross-flow drag (Allen & Perkins) for the normal part, on
  the local velocity including slipstreams; stopped rotors' blades as flat plates.

It is not differentiated in training and is not tuned to favour any surrogate: its constants are
textbook values fixed here, before any surrogate was trained on it.
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .aircraft import Aircraft, load_aircraft
from .bemt import (
    RotorParams,
    omega_floor,
    reverse_flow_floor,
    softplus,
    solve_rotor,
    stack_rotor_params,
)
from .lattice import LatticeGeometry, build_lattice_geometry
from .model import Loads, LowFidelityModel, OperatingPoint, RotorState, evaluate_batched
from .slipstream import EDGE, contraction_ratio
from .vlm import (
    VortexLattice,
    build_vortex_lattice,
    panel_forces,
    rotated_normals,
    solve_lattice,
)

__all__ = ["ReferenceModel", "ReferenceDiagnostics", "section_polar_nonlinear",
           "reference_paper_function", "VISCOUS_SLOPE_FACTOR"]

VISCOUS_SLOPE_FACTOR = 0.9  # 2-D lift-curve slope / 2 pi for NACA 24xx at Re 3e5-1e6
_DECAMBER_ITER = 40
_DECAMBER_RELAX = 0.5
_DECAMBER_NEWTON = 8  # Newton steps after the relaxed ones (see _decamber)
_DECAMBER_MAX_STEP = 0.1  # rad: the largest shift of any strip in one Newton step
_DECAMBER_FRACTIONS = (1.0, 0.5, 0.25, 0.1)  # of a Newton step, tried at once (the best kept)
_GLAUERT_ITER = 4
_STOPPED_OMEGA = 30.0  # rad/s: below this a rotor counts as stopped for its blades' drag
_CF_TURBULENT = 0.074  # flat-plate skin friction 0.074 Re^-0.2 (Prandtl)
_CD_CROSSFLOW = 1.2  # circular cylinder, subcritical (Hoerner 1965, ch. 3)


class ReferenceDiagnostics(NamedTuple):
    bemt_residual: jax.Array  # (n_r,) largest normalised BEMT residual over azimuths and stations
    decamber_residual: jax.Array  # max |cl_polar - cl_lattice| over the strips at the last step
    rotor_inplane_force: jax.Array  # (n_r, 3) H + side force of each rotor, geometry axes [N]
    rotor_hub_moment: jax.Array  # (n_r, 3) hub moment from the thrust asymmetry [N m]
    body_force: jax.Array  # (3,) parasite drag of bodies and stopped rotors [N]
    alpha_effective: jax.Array  # (n_strip,) effective section angle [rad]


def section_polar_nonlinear(alpha, cl_max, cd0, cd2, aspect_ratio):
    """Section (cl, cd) at angle ``alpha`` [rad] from the zero-lift line.

    Linear with the viscous slope, rounded into stall at +-cl_max, then Viterna & Janetzke's
    post-stall model (NASA TM-82944, 1982) with cd_max = 1.11 + 0.018 AR, up to 90 deg; beyond 90
    deg (reversed flow) the mirrored curve at 0.7 times the lift. Odd in cl, even in cd.
    """
    a0 = VISCOUS_SLOPE_FACTOR * 2.0 * jnp.pi
    alpha_s = cl_max / a0  # stall angle
    x = jnp.abs(alpha)
    sgn = jnp.tanh(alpha / 1e-3)
    reversed_ = x > 0.5 * jnp.pi
    xr = jnp.where(reversed_, jnp.pi - x, x)
    cl_lin = a0 * xr
    cl_pre = cl_max - softplus(cl_max - cl_lin, 0.04)  # rounded maximum, = cl_lin well below
    cd_pre = cd0 + cd2 * cl_pre**2
    cd_max = 1.11 + 0.018 * jnp.minimum(aspect_ratio, 50.0)
    s_s, c_s = jnp.sin(alpha_s), jnp.cos(alpha_s)
    cd_s = cd0 + cd2 * cl_max**2
    a2 = (cl_max - cd_max * s_s * c_s) * s_s / c_s**2
    b2 = (cd_s - cd_max * s_s**2) / c_s
    xv = alpha_s + softplus(xr - alpha_s, 0.01)  # Viterna is evaluated past stall only
    cl_post = 0.5 * cd_max * jnp.sin(2 * xv) + a2 * jnp.cos(xv) ** 2 / jnp.sin(xv)
    cd_post = cd_max * jnp.sin(xv) ** 2 + b2 * jnp.cos(xv)
    w = jax.nn.sigmoid((xr - alpha_s - jnp.radians(2.0)) / jnp.radians(1.0))
    cl = (1 - w) * cl_pre + w * cl_post
    cd = (1 - w) * cd_pre + w * jnp.maximum(cd_post, cd_pre)
    cl = jnp.where(reversed_, -0.7 * cl, cl)
    return sgn * cl, cd


class _RotorLoads(NamedTuple):
    thrust: jax.Array
    torque: jax.Array
    inplane: jax.Array  # (3,)
    hub_moment: jax.Array  # (3,)
    r: jax.Array  # (n,) stations
    va: jax.Array  # (n,) azimuth-averaged axial induced velocity
    vt: jax.Array
    va_mean: jax.Array
    vt_mean: jax.Array
    residual: jax.Array


def _glauert_inflow(t_over_2rhoA, v_axial, mu, lo=-30.0, hi=80.0):
    """Mean induced velocity v with v |(mu, v_axial + v)| = T / (2 rho A), by bisection.

    The bisection's result is piecewise constant in the inputs, so its derivative is taken
    implicitly instead: ``dv = -df / (df/dv)`` at the root (one Newton step's tangent; the value
    stays the bisection's)."""
    target = t_over_2rhoA

    def f(v):
        return v * jnp.sqrt(mu**2 + (v_axial + v) ** 2 + 1e-6) - target

    def halve(_, ab):
        a, b = ab
        m = 0.5 * (a + b)
        pos = f(m) > 0.0
        return jnp.where(pos, a, m), jnp.where(pos, m, b)

    lo, hi = (jnp.broadcast_to(jnp.asarray(v, dtype=float), jnp.shape(target)) for v in (lo, hi))
    a, b = jax.lax.fori_loop(0, 40, halve, (lo, hi))
    v = jax.lax.stop_gradient(0.5 * (a + b))
    s = jax.lax.stop_gradient(jnp.sqrt(mu**2 + (v_axial + v) ** 2 + 1e-6))
    dfdv = s + v * (v_axial + v) / s  # > 0 where the balance rises with v, as bisection needs
    dfdv = jnp.where(jnp.abs(dfdv) > 1e-6, dfdv, 1e-6)
    corr = -f(v) / dfdv
    return v + corr - jax.lax.stop_gradient(corr)


def _rotor_edgewise(p: RotorParams, omega, axis, spin, u_inf, air, n_psi: int) -> _RotorLoads:
    """One rotor, blade elements at n_psi azimuths in the local (axial + edgewise) flow."""
    v_axial = -(axis @ u_inf)
    u_e = u_inf + v_axial * axis  # in-plane part of the air velocity
    mu = jnp.sqrt(u_e @ u_e + 1e-8)
    e1 = u_e / mu  # where the in-plane air goes
    omega_hat = -spin * axis
    e2 = jnp.cross(omega_hat, e1)
    psi = 2.0 * jnp.pi * (jnp.arange(n_psi) + 0.5) / n_psi
    # blade-relative tangential speed Omega r + mu sin(psi), floored in reverse flow
    omega_r = omega_floor(omega) * p.r
    ut_target = omega_r[None, :] + mu * jnp.sin(psi)[:, None]
    ut_blade = reverse_flow_floor(ut_target, omega_r[None, :])
    ut = omega_r[None, :] - ut_blade  # externally induced tangential velocity (QPROP's ut)
    solve = jax.vmap(lambda u_a, u_t: solve_rotor(p, omega, v_axial, air, u_a, u_t), (None, 0))
    # Glauert's momentum theory in edgewise flow: the disk acts on a mass flux rho A U' with
    # U' = |(mu, V + v)|, so for a given thrust the mean induced velocity v_G falls as mu grows.
    # An external axial inflow ua (QPROP's ua) is adjusted so that the blades' mean total inflow
    # ua + va equals v_G for the thrust they produce (a few fixed-point steps).
    area = jnp.pi * p.radius**2
    w = p.r * p.dr / jnp.sum(p.r * p.dr)

    def glauert_step(_, ua):
        sol = solve(ua, ut)
        thrust = jnp.mean(jnp.sum(sol.dT, axis=1))
        v_g = _glauert_inflow(thrust / (2.0 * air[0] * area), v_axial, mu)
        return v_g - jnp.sum(w * jnp.mean(sol.va, axis=0))

    # a loop, not unrolled: each blade-element solve is large, and unrolled the steps made the
    # model's program (and its tracing and compile) several times bigger and no faster
    ua = jax.lax.fori_loop(0, _GLAUERT_ITER, glauert_step, jnp.zeros_like(v_axial))
    sol = solve(ua, ut)
    thrust = jnp.mean(jnp.sum(sol.dT, axis=1))
    torque = jnp.mean(jnp.sum(sol.dQ, axis=1))
    f_t = jnp.sum(sol.dQ / p.r, axis=1)  # in-plane drag of the blades at each azimuth [N]
    # blade at azimuth psi: radial e_r = cos e1 + sin e2, motion e_t = cos e2 - sin e1
    inplane = jnp.mean(jnp.sin(psi) * f_t) * e1 - jnp.mean(jnp.cos(psi) * f_t) * e2
    m_t = jnp.sum(sol.dT * p.r, axis=1)
    hub_moment = (jnp.mean(jnp.cos(psi) * m_t) * jnp.cross(e1, axis)
                  + jnp.mean(jnp.sin(psi) * m_t) * jnp.cross(e2, axis))
    va = jnp.mean(sol.va, axis=0) + ua  # total axial induced velocity at the disk
    vt = jnp.mean(sol.vt, axis=0)
    return _RotorLoads(thrust, torque, inplane, hub_moment, p.r, va, vt, jnp.sum(w * va),
                       jnp.sum(w * vt), jnp.max(sol.residual))


def _skewed_slipstream(points, hub, axis, radius, u_inf, r_st, va_r, vt_r, va_mean, spin):
    """Velocity added at points (M, 3) by one rotor's skewed slipstream with radial profiles."""
    down = -axis
    v_axial = u_inf @ down
    wake = u_inf + va_mean * down + 1e-3 * down  # velocity at the disk: the tube's direction
    d = wake / jnp.sqrt(wake @ wake + 1e-12)
    rel = points - hub
    x = rel @ d
    radial = rel - x[:, None] * d
    rho = jnp.sqrt(jnp.sum(radial**2, axis=1) + (1e-3 * radius) ** 2)
    ratio = contraction_ratio(x, radius, v_axial, va_mean)
    rs = radius * ratio
    r_disk = rho / ratio  # the disk radius this streamline came from
    g = 1.0 + x / jnp.sqrt(x**2 + radius**2)
    width = EDGE * radius
    inside = jax.nn.sigmoid((rs - rho) / width)
    downstream = jax.nn.sigmoid(x / width)
    # inboard of the first blade station (hub, spinner) the wake carries no induced velocity: a
    # smooth factor takes both components to zero on the axis instead of holding the root value
    hub_f = r_disk**2 / (r_disk**2 + r_st[0] ** 2)
    va_here = jnp.interp(r_disk, r_st, va_r) * hub_f
    vt_here = jnp.interp(r_disk, r_st, vt_r) * hub_f
    # swirl: angular momentum kept along a streamline, so vt scales with r0 / r = 1 / ratio
    swirl_speed = vt_here * g * inside * downstream / ratio
    omega_hat = -spin * axis
    t_dir = jnp.cross(omega_hat, radial) / rho[:, None]
    return (va_here * g * inside)[:, None] * down + swirl_speed[:, None] * t_dir


def _refined(section, refine: int):
    """A section whose own strip count (AVL's section Nspan) is ``refine`` times finer."""
    if section.panels_span is None:
        return section
    return dataclasses.replace(section, panels_span=refine * section.panels_span)


class ReferenceModel(eqx.Module):
    """The reference ("high-fidelity" stand-in) model of an aircraft file.

    ``refine`` multiplies the lattice's panel counts (chordwise x 1.5, spanwise x refine); rotors
    use ``n_stations`` stations and ``n_azimuth`` azimuths.

    Examples
    --------
    >>> import vtol_aero
    >>> ref = vtol_aero.ReferenceModel("default")
    >>> loads, diag = ref.evaluate(speed=20.0, alpha_deg=4.0, rpm={"tilt": 7000.0},
    ...                            tilt_deg={"tilt": 45.0})
    >>> bool(abs(float(diag.rotor_inplane_force[-1, 0])) > 0.0)  # edgewise H force
    True
    """

    lowfi: LowFidelityModel  # geometry, rotor axes and the user-facing edge
    vlm: VortexLattice | None
    rotor_params: RotorParams | None
    blade_area: jax.Array  # (n_r,) planform area of all blades of each rotor [m^2]
    blade_pitch: jax.Array  # (n_r,) blade pitch at 0.75 R [rad]
    body_center: jax.Array  # (n_b, K, 3) segment centres of each body
    body_axis: jax.Array  # (n_b, 3)
    body_length: jax.Array  # (n_b,)
    body_diameter: jax.Array  # (n_b,)
    strip_span: jax.Array  # (S, 3) unit span direction of each strip
    strip_ar: jax.Array  # (S,) aspect ratio of the strip's surface (for cd_max)
    geometry: LatticeGeometry | None = eqx.field(static=True)
    n_azimuth: int = eqx.field(static=True)

    def __init__(self, aircraft: Aircraft | str = "default", refine: int = 2, n_stations: int = 24,
                 n_azimuth: int = 12, body_segments: int = 7):
        if not isinstance(aircraft, Aircraft):
            aircraft = load_aircraft(aircraft)
        self.lowfi = LowFidelityModel(aircraft)
        self.n_azimuth = int(n_azimuth)
        if aircraft.surfaces:
            fine = dataclasses.replace(aircraft, surfaces=tuple(
                dataclasses.replace(s, panels_chord=int(np.ceil(1.5 * s.panels_chord)),
                                    panels_span=refine * s.panels_span,
                                    sections=tuple(_refined(sec, refine) for sec in s.sections))
                for s in aircraft.surfaces))
            self.geometry = build_lattice_geometry(fine)
            self.vlm = build_vortex_lattice(self.geometry)
            g = self.geometry
            span = jax.ops.segment_sum(g.panel_weight[:, None] * g.span_dir, g.strip,
                                       num_segments=g.n_strips)
            self.strip_span = jnp.asarray(span / np.linalg.norm(span, axis=1, keepdims=True))
            ar = []
            for s in aircraft.surfaces:
                le = np.array([sec.le for sec in s.sections])
                ch = np.array([sec.chord for sec in s.sections])
                seg = np.linalg.norm(np.diff(le[:, 1:], axis=0), axis=1)
                semi_area = float(np.sum(seg * 0.5 * (ch[1:] + ch[:-1])))
                semi_span = float(np.sum(seg))
                factor = 2.0 if s.mirror else 1.0
                ar.append((factor * semi_span) ** 2 / (factor * semi_area))
            self.strip_ar = jnp.asarray(np.array(ar)[g.strip_surface])
        else:
            self.geometry = None
            self.vlm = None
            self.strip_span = jnp.zeros((0, 3))
            self.strip_ar = jnp.zeros((0,))
        rotors = aircraft.rotors
        self.rotor_params = stack_rotor_params(rotors, n_stations)
        area, pitch = [], []
        for r in rotors:
            x = np.linspace(r.r_over_R[0], 1.0, 50)
            c = np.interp(x, r.r_over_R, r.chord_over_R) * r.radius
            area.append(r.blades * float(np.sum(0.5 * (c[1:] + c[:-1]) * np.diff(x))) * r.radius)
            pitch.append(float(np.interp(0.75, r.r_over_R, r.twist)))
        self.blade_area = jnp.asarray(np.array(area, dtype=float))
        self.blade_pitch = jnp.asarray(np.array(pitch, dtype=float))
        bodies = aircraft.bodies
        k = body_segments
        s = (np.arange(k) + 0.5) / k - 0.5
        centers = [b.center[None, :] + s[:, None] * b.length * b.axis[None, :] for b in bodies]
        self.body_center = jnp.asarray(np.array(centers, dtype=float).reshape(len(bodies), k, 3))
        self.body_axis = jnp.asarray(np.array([b.axis for b in bodies], dtype=float).reshape(-1, 3))
        self.body_length = jnp.asarray(np.array([b.length for b in bodies], dtype=float))
        self.body_diameter = jnp.asarray(np.array([b.diameter for b in bodies], dtype=float))

    @property
    def aircraft(self) -> Aircraft:
        return self.lowfi.aircraft

    def operating_point(self, *args, **kwargs) -> OperatingPoint:
        """The same validated user-facing edge as :meth:`LowFidelityModel.operating_point`."""
        return self.lowfi.operating_point(*args, **kwargs)

    # ---------------------------------------------------------------- kernels
    def _slipstream(self, points, axes, u_inf, rl: _RotorLoads):
        lf = self.lowfi
        v = jax.vmap(_skewed_slipstream, in_axes=(None, 0, 0, 0, None, 0, 0, 0, 0, 0))(
            points, lf.hub, axes, lf.radius, u_inf, rl.r, rl.va, rl.vt, rl.va_mean, lf.spin)
        return jnp.sum(v, axis=0)

    def _bodies(self, op, axes, u_inf, rl):
        lf = self.lowfi
        rho, mu_air = lf.rho, lf.air[1]
        force = jnp.zeros(3)
        moment = jnp.zeros(3)
        ref = lf.ref_point
        if self.body_length.shape[0]:
            nb, k, _ = self.body_center.shape
            pts = self.body_center.reshape(-1, 3)
            v = u_inf + (self._slipstream(pts, axes, u_inf, rl) if lf.n_rotors else 0.0)
            v = v.reshape(nb, k, 3)
            e = self.body_axis[:, None, :]
            va = jnp.sum(v * e, axis=2, keepdims=True)
            vc = v - va * e
            speed = jnp.sqrt(jnp.sum(v**2, axis=2) + 1e-6)
            L, D = self.body_length, self.body_diameter
            re = rho * jnp.mean(speed, axis=1) * L / mu_air
            cf = _CF_TURBULENT * (re + 1e4) ** -0.2
            fr = D / L
            cd_front = cf * (3.0 / fr + 4.5 * jnp.sqrt(fr) + 21.0 * fr**2)  # Hoerner eq. 6-30
            s_front = 0.25 * jnp.pi * D**2
            f_axial = (0.5 * rho * (cd_front * s_front / k))[:, None, None] * speed[..., None] * (
                va * e)
            vc_mag = jnp.sqrt(jnp.sum(vc**2, axis=2) + 1e-6)
            f_cross = (0.5 * rho * _CD_CROSSFLOW * D * L / k)[:, None, None] * vc_mag[
                ..., None] * vc
            f = (f_axial + f_cross).reshape(-1, 3)
            force = force + jnp.sum(f, axis=0)
            moment = moment + jnp.sum(jnp.cross(pts - ref, f), axis=0)
        if lf.n_rotors:
            # stopped rotors' blades: flat plates, edge-on in the disk plane, broadside along it
            stopped = jnp.exp(-((op.omega / _STOPPED_OMEGA) ** 2))
            vmag = jnp.sqrt(u_inf @ u_inf + 1e-6)
            cos_ax = (axes @ u_inf) / vmag
            cd = 0.02 + 1.1 * (cos_ax**2 + 0.5 * (1 - cos_ax**2) * jnp.sin(self.blade_pitch) ** 2)
            f_r = (0.5 * rho * vmag * stopped * self.blade_area * cd)[:, None] * u_inf[None, :]
            force = force + jnp.sum(f_r, axis=0)
            moment = moment + jnp.sum(jnp.cross(lf.hub - ref, f_r), axis=0)
        return force, moment

    def _airframe(self, op, axes, u_inf, rl):
        lf = self.lowfi
        vl = self.vlm
        rho = lf.rho
        v_on = jnp.broadcast_to(u_inf, vl.center.shape)
        if lf.n_rotors:
            v_on = v_on + self._slipstream(vl.center, axes, u_inf, rl)
        theta = vl.theta0 + vl.control_gain @ op.deflection
        normals = rotated_normals(vl, theta)
        chords = jnp.cross(vl.hinge_axis, normals)
        vmag = jnp.sqrt(jnp.sum(v_on**2, axis=1) + 1e-9)
        vn = jnp.sum(v_on * normals, axis=1)
        vc = jnp.sum(v_on * chords, axis=1)
        seg = lambda x: jax.ops.segment_sum(vl.panel_weight * x, vl.strip,  # noqa: E731
                                            num_segments=vl.n_strips)
        alpha_full = seg(jnp.arctan2(vn, vc))
        alpha_lin = seg(vn / vmag)
        v_s = jax.ops.segment_sum(vl.panel_weight[:, None] * v_on, vl.strip,
                                  num_segments=vl.n_strips)
        n_s = vl.strip_normal
        t_s = jnp.cross(self.strip_span, n_s)
        vsn, vst = jnp.sum(v_s * n_s, axis=1), jnp.sum(v_s * t_s, axis=1)
        q_s = 0.5 * rho * (vsn**2 + vst**2 + 1e-6)
        area = vl.strip_chord * vl.strip_width

        def lattice(delta, state):
            v_on, theta, _, _, q_s = state
            gamma, v_ind = solve_lattice(vl, v_on, theta + delta[vl.strip])
            f_panel, _ = panel_forces(vl, gamma, v_on, rho, v_ind)
            f_strip = jax.ops.segment_sum(f_panel, vl.strip, num_segments=vl.n_strips)
            return jnp.sum(f_strip * n_s, axis=1) / (q_s * area), f_panel

        def effective(delta, cl_v, state):
            alpha_i = state[2] + delta - cl_v / (2 * jnp.pi)
            return state[3] - alpha_i, alpha_i

        def polar(alpha_e):
            return section_polar_nonlinear(alpha_e, vl.strip_cl_max, vl.strip_cd0, vl.strip_cd2,
                                           self.strip_ar)

        state = (v_on, theta, alpha_lin, alpha_full, q_s)
        delta, jac = _decamber(lattice, effective, polar, jax.lax.stop_gradient(state),
                               vl.n_strips)
        # its derivative, implicitly: delta solves r(delta, state) = 0, so d delta = -J^-1 dr,
        # with dr from the state's tangents; the value stays the solve's
        cl_v = lattice(delta, state)[0]
        r = polar(effective(delta, cl_v, state)[0])[0] - cl_v
        corr = -jnp.linalg.solve(jac, r)
        delta = delta + corr - jax.lax.stop_gradient(corr)
        cl_v, f_panel = lattice(delta, state)
        alpha_e, alpha_i = effective(delta, cl_v, state)
        cl, cd = polar(alpha_e)
        # residual in lift per unit span scaled to 1 m/s flow: strips in still air do not count
        q_small = 0.5 * rho
        resid = jnp.max(jnp.abs(cl - cl_v) * q_s / (q_s + q_small))
        flow = jnp.arctan2(vsn, vst) - alpha_i  # effective flow direction, planform frame
        e_d = jnp.cos(flow)[:, None] * t_s + jnp.sin(flow)[:, None] * n_s
        e_l = -jnp.sin(flow)[:, None] * t_s + jnp.cos(flow)[:, None] * n_s
        f = (q_s * area)[:, None] * (cl[:, None] * e_l + cd[:, None] * e_d)
        ref = lf.ref_point
        # The strip force acts at the quarter chord; the section's moment about it (camber, flap)
        # comes from the lattice's chordwise loading, scaled like the lift.
        arm = vl.mid - vl.strip_center[vl.strip]
        m_c4 = jax.ops.segment_sum(jnp.cross(arm, f_panel), vl.strip, num_segments=vl.n_strips)
        moment = (jnp.sum(jnp.cross(vl.strip_center - ref, f), axis=0) + jnp.sum(m_c4, axis=0))
        return jnp.sum(f, axis=0), moment, cl, alpha_e, resid, jnp.sqrt(2.0 * q_s / rho)

    def __call__(self, op: OperatingPoint) -> tuple[Loads, ReferenceDiagnostics]:
        lf = self.lowfi
        u_inf = lf.freestream(op)
        axes = lf.rotor_axes(op.tilt)
        ref = lf.ref_point
        n_r = lf.n_rotors
        if n_r:
            rl = jax.vmap(_rotor_edgewise, in_axes=(0, 0, 0, 0, None, None, None))(
                self.rotor_params, op.omega, axes, lf.spin, u_inf, lf.air, self.n_azimuth)
        else:
            z = jnp.zeros((0,))
            rl = _RotorLoads(z, z, jnp.zeros((0, 3)), jnp.zeros((0, 3)), jnp.zeros((0, 1)),
                             jnp.zeros((0, 1)), jnp.zeros((0, 1)), z, z, z)
        force = jnp.zeros(3)
        moment = jnp.zeros(3)
        strip_cl = strip_speed = jnp.zeros((0,))
        alpha_e = jnp.zeros((0,))
        resid = jnp.asarray(0.0)
        if self.vlm is not None:
            force, moment, strip_cl, alpha_e, resid, strip_speed = self._airframe(op, axes, u_inf,
                                                                                 rl)
        f_body, m_body = self._bodies(op, axes, u_inf, rl)
        force = force + f_body
        moment = moment + m_body
        airframe_force = force
        rotor_power = rl.torque * op.omega
        if n_r:
            f_rot = rl.thrust[:, None] * axes + rl.inplane
            m_rot = (jnp.cross(lf.hub - ref, f_rot) + (rl.torque * lf.spin)[:, None] * axes
                     + rl.hub_moment)
            force = force + jnp.sum(f_rot, axis=0)
            moment = moment + jnp.sum(m_rot, axis=0)
        f_wind, m_b, coeffs, coeffs_ref = lf.coefficients(op, force, moment)
        cl_ratio = (jax.nn.logsumexp(50.0 * jnp.abs(strip_cl) / self.vlm.strip_cl_max) / 50.0
                    if self.vlm is not None else jnp.asarray(0.0))
        loads = Loads(
            force_wind=f_wind, moment_body=m_b, coefficients=coeffs, coefficients_ref=coeffs_ref,
            power=jnp.sum(rotor_power), force_geom=force, moment_geom=moment,
            airframe_force_geom=airframe_force, rotor_power=rotor_power,
            rotors=RotorState(rl.thrust, rl.torque, rl.va_mean, rl.vt_mean), strip_cl=strip_cl,
            cl_max_ratio=cl_ratio, strip_speed=strip_speed)
        diag = ReferenceDiagnostics(
            bemt_residual=rl.residual, decamber_residual=resid, rotor_inplane_force=rl.inplane,
            rotor_hub_moment=rl.hub_moment, body_force=f_body, alpha_effective=alpha_e)
        return loads, diag

    def evaluate(self, speed, alpha_deg=0.0, beta_deg=0.0, rpm=None, tilt_deg=None,
                 deflect_deg=None) -> tuple[Loads, ReferenceDiagnostics]:
        """Validate user inputs and evaluate (batched if any input is an array)."""
        op = self.operating_point(speed, alpha_deg, beta_deg, rpm, tilt_deg, deflect_deg)
        return evaluate_batched(self, op, _ref_one, _ref_batch)


@eqx.filter_jit
def _ref_one(model: ReferenceModel, op: OperatingPoint):
    return model(op)


@eqx.filter_jit
def _ref_batch(model: ReferenceModel, op: OperatingPoint):
    return jax.vmap(model)(op)


def _decamber(lattice, effective, polar, state, n_strips):
    """The strips' incidence shifts ``delta`` (n_strips,) at which the lattice's section lift
    equals the polar's at each strip's effective angle, and the residual's Jacobian there.

    ``_DECAMBER_ITER`` relaxed fixed-point steps (each strip's shift moves by the lift mismatch
    over 2 pi) give the start. Past the stall the polar's slope turns negative and that iteration
    stalls or cycles, so Newton steps follow, on the Jacobian
    ``J = diag(polar slope) (C / 2 pi - I) - C`` with ``C`` the lattice's strip lift per unit
    shift (its Jacobian, taken once at the start: the lattice is nearly linear in ``delta``). Of
    the full step, a half, a quarter and a tenth, the one that lowers the largest mismatch most
    is kept, and none where none lowers it, so a case that had converged stays converged. Nothing
    here carries a derivative: the caller differentiates the root implicitly with the returned
    Jacobian."""

    def lift(delta):
        return lattice(delta, state)[0]

    def mismatch(delta):
        cl_v = lift(delta)
        alpha_e, _ = effective(delta, cl_v, state)
        cl_t, slope = jax.jvp(lambda a: polar(a)[0], (alpha_e,), (jnp.ones_like(alpha_e),))
        return cl_t - cl_v, slope

    def relax(_, delta):
        return delta + _DECAMBER_RELAX * mismatch(delta)[0] / (2 * jnp.pi)

    delta0 = jax.lax.fori_loop(0, _DECAMBER_ITER, relax, jnp.zeros(n_strips))
    c_v = jax.jacfwd(lift)(delta0)
    eye = jnp.eye(n_strips)

    def jacobian(slope):
        return slope[:, None] * (c_v / (2 * jnp.pi) - eye) - c_v

    def newton(_, carry):
        delta, r, slope = carry
        step = jnp.linalg.solve(jacobian(slope), -r)
        step = step * jnp.minimum(1.0, _DECAMBER_MAX_STEP / (jnp.max(jnp.abs(step)) + 1e-12))
        # the four trials at once (one traced lattice solve, not four); the first of the least
        # largest mismatch is kept, the current point where no trial lowers it
        trials = delta[None, :] + jnp.asarray(_DECAMBER_FRACTIONS)[:, None] * step[None, :]
        rt, st = jax.vmap(mismatch)(trials)
        every = [jnp.concatenate([a[None], b]) for a, b in zip((delta, r, slope),
                                                               (trials, rt, st))]
        worst = jnp.max(jnp.abs(every[1]), axis=1)
        k = jnp.argmin(jnp.where(jnp.isnan(worst), jnp.inf, worst))  # a NaN trial never wins
        return tuple(e[k] for e in every)

    delta, _, slope = jax.lax.fori_loop(0, _DECAMBER_NEWTON, newton,
                                        (delta0, *mismatch(delta0)))
    return delta, jacobian(slope)


_RUNS: dict = {}  # (aircraft file, its sha256) -> compiled batch evaluator
# rows per call of the compiled evaluator: the data generator and the oracle pad their batches
# to it, so that both are served by one compiled program (and one entry of the persistent
# compilation cache)
CHUNK = 8


def reference_paper_function(aircraft="default"):
    """Batch evaluator on the paper's 8 inputs: ``f(x (m, 8)) -> (outputs (m, 7), BEMT residual
    (m,), decambering residual (m,))`` with outputs ``CL CD CY Cl Cm Cn`` on q_ref and power [W]."""
    from .paper import paper_operating_point

    model = ReferenceModel(aircraft)
    ac = model.lowfi.aircraft
    # one compiled evaluator per aircraft file and process: an oracle or a generator made again
    # (each 'verify' and 'refine' of a session) does not pay the ~20 s compilation again
    key = (ac.source, ac.sha256) if ac.sha256 else None
    run = _RUNS.get(key) if key else None
    if run is None:

        @jax.jit
        def run(x):
            def one(xi):
                loads, diag = model(paper_operating_point(model.lowfi, xi))
                y = jnp.concatenate([loads.coefficients_ref, loads.power[None]])
                return y, jnp.max(diag.bemt_residual), diag.decamber_residual
            return jax.vmap(one)(x)

        if key:
            _RUNS[key] = run

    def f(x):
        y, b, d = run(jnp.asarray(x, dtype=float))
        return np.asarray(y), np.asarray(b), np.asarray(d)

    return f
