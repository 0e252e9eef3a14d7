"""The low-fidelity aerodynamic model (the paper's BLOFI): propeller stage + airframe stage.

    operating point --propeller (BEMT)--> RotorState --airframe (VLM + slipstream)--> Loads

The two stages are public: the surrogates replace or correct exactly the :class:`RotorState` that
passes between them. Everything here is a pure, jittable JAX function of arrays; conversions from
degrees and RPM happen only in :meth:`LowFidelityModel.operating_point`.

Conventions (also in ``docs/conventions.md``): geometry axes x aft, y right, z up (AVL). The air
velocity relative to the aircraft is ``V (cos a cos b, -sin b, sin a cos b)``. Forces are reported
in wind axes (lift up, drag along the air velocity, side = lift x drag, i.e. to the right at zero
sideslip); moments about the reference point in body axes (roll right-wing-down, pitch nose-up,
yaw nose-right positive), i.e. (-Mx, My, -Mz) of geometry axes.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .aircraft import Aircraft, load_aircraft
from .bemt import RotorParams, inplane_force, solve_rotor, stack_rotor_params
from .lattice import LatticeGeometry, build_lattice_geometry
from .slipstream import slipstream_velocity
from .vlm import (
    VortexLattice,
    build_vortex_lattice,
    horseshoe_influence,
    panel_forces,
    solve_lattice,
)

__all__ = ["OperatingPoint", "RotorState", "Loads", "LowFidelityModel", "COEFFICIENTS",
           "InputError", "PrecisionError", "require_float64", "validity_notes", "MAX_MACH"]

COEFFICIENTS = ("CL", "CD", "CY", "Cl", "Cm", "Cn")
RPM_TO_RAD_S = 2.0 * np.pi / 60.0
# [m/s]: the in-plane speed at which a rotor's in-plane force is evaluated is
# sqrt(mu^2 + MU_SMOOTH^2), so its gain (force over speed) is smooth through mu = 0
MU_SMOOTH = 0.1


class InputError(ValueError):
    """An operating point that the model refuses: what was given, what is expected, the fix."""


class PrecisionError(RuntimeError):
    """JAX was switched to 32-bit floats after ``import vtol_aero`` turned 64-bit on."""


def require_float64(where: str) -> None:
    """Refuse to compute in float32: the BEMT root and the lattice solve need float64 (in float32
    the BEMT converges to 3e-6 instead of 1e-12). ``import vtol_aero`` turns 64-bit on for the
    whole process; this catches code that turned it off again."""
    if not jax.config.jax_enable_x64:
        raise PrecisionError(f"{where}: JAX is set to 32-bit floats (jax_enable_x64 is False); "
                             "vtol-aero computes in float64 only. Fix: remove "
                             "jax.config.update('jax_enable_x64', False), or call "
                             "jax.config.update('jax_enable_x64', True) before using vtol-aero.")


# flight Mach number above which the model is refused: the lattice is incompressible (the rotor
# sections carry Prandtl-Glauert only), so transonic and faster flight is outside what it models
MAX_MACH = 0.6
TIP_MACH_NOTE = 0.85  # helical tip Mach above which rotor results are flagged (drag rise)
ALPHA_NOTE_DEG = 25.0  # beyond this the low-fidelity lattice has no post-stall model


def _numeric(name, v):
    """A user value as a float array; strings, booleans and objects are refused."""
    if isinstance(v, (str, bytes, bool)) or (
            np.ndim(v) > 0 and np.asarray(v).dtype.kind not in "iuf"):
        raise InputError(f"operating point: {name} = {v!r} is not a number. Fix: give an int or "
                         "float (or an array of them), e.g. 6000.0, not '6000'.")
    try:
        return np.asarray(v, dtype=float)
    except (TypeError, ValueError):
        raise InputError(f"operating point: {name} = {v!r} is not a number. Fix: give an int or "
                         "float (or an array of them).") from None


def validity_notes(model, op, loads) -> list[str]:
    """Plain-language flags where a result is outside what the model represents well (one
    operating point of ``model``): strips past cl_max, angles beyond the attached-flow range,
    rotor tips near sonic speed."""
    aircraft = model.aircraft
    notes = []
    if np.size(loads.strip_cl) and model.vlm is not None:
        ratio = np.abs(np.asarray(loads.strip_cl)) / np.asarray(model.vlm.strip_cl_max)
        n = int(np.sum(ratio > 1.0))
        if n:
            notes.append(f"stall: {n} of {ratio.size} lattice strips past their section cl_max "
                         f"(largest cl / cl_max {float(ratio.max()):.2f}); the low-fidelity "
                         "lattice has no stall, so lift is overestimated here")
    alpha = abs(float(np.degrees(op.alpha)))
    if alpha > ALPHA_NOTE_DEG:
        notes.append(f"alpha {alpha:.1f} deg is beyond the {ALPHA_NOTE_DEG:g} deg attached-flow "
                     "range of the lattice; forces are not physical there")
    thrust = np.asarray(loads.rotors.thrust)
    a = aircraft.air.speed_of_sound
    for i, (r, w) in enumerate(zip(aircraft.rotors, np.asarray(op.omega))):
        if w > 1.0 and thrust[i] < 0.0:
            j = float(op.speed) / (w / (2 * np.pi) * r.diameter)
            notes.append(f"rotor {r.name}: windmilling (thrust {thrust[i]:.1f} N at advance "
                         f"ratio {j:.2f}); the BEMT's windmilling branch is approximate")
        tip = math.hypot(float(w) * r.radius, float(op.speed)) / a
        if tip > TIP_MACH_NOTE:
            notes.append(f"rotor {r.name}: helical tip Mach {tip:.2f} > {TIP_MACH_NOTE:g} "
                         "(compressibility drag rise not modelled)")
    return notes


class OperatingPoint(NamedTuple):
    """SI units and radians. Arrays may carry leading batch axes."""

    speed: jax.Array  # airspeed [m/s]
    alpha: jax.Array  # angle of attack [rad]
    beta: jax.Array  # sideslip [rad]
    omega: jax.Array  # (n_rotor,) rotor speed [rad/s]
    tilt: jax.Array  # (n_rotor,) tilt angle [rad] (ignored for fixed rotors)
    deflection: jax.Array  # (n_control,) control deflections [rad], trailing edge down positive


class RotorState(NamedTuple):
    """What passes from the propeller stage to the airframe stage (one entry per rotor)."""

    thrust: jax.Array  # (n_rotor,) [N] along the thrust axis
    torque: jax.Array  # (n_rotor,) [N m]
    va: jax.Array  # (n_rotor,) disk-averaged axial induced velocity [m/s]
    vt: jax.Array  # (n_rotor,) disk-averaged tangential induced velocity [m/s]
    # (n_rotor,) in-plane force per unit in-plane air speed at the disk [N s/m] (the secant at
    # the freestream's in-plane speed); the airframe stage applies it to the in-plane air
    # velocity at the hub, the wing's upwash included. None: no in-plane force
    inplane_gain: jax.Array | None = None


class Loads(NamedTuple):
    force_wind: jax.Array  # (3,) lift, drag, side [N]
    moment_body: jax.Array  # (3,) roll, pitch, yaw [N m]
    coefficients: jax.Array  # (6,) CL CD CY Cl Cm Cn on the freestream q (NaN at V = 0)
    coefficients_ref: jax.Array  # (6,) the same on q_ref = 1/2 rho speed_ref^2
    power: jax.Array  # total shaft power [W]
    force_geom: jax.Array  # (3,) total force in geometry axes [N]
    moment_geom: jax.Array  # (3,) total moment about the reference point, geometry axes [N m]
    airframe_force_geom: jax.Array  # (3,) the lattice's share of force_geom [N]
    rotor_power: jax.Array  # (n_rotor,) [W]
    rotors: RotorState
    strip_cl: jax.Array  # (n_strip,) section normal-force coefficient on the local q
    cl_max_ratio: jax.Array  # smooth max over strips of strip_cl / cl_max (> 1: a strip stalls)
    strip_speed: jax.Array | None = None  # (n_strip,) local onset speed [m/s], slipstream in


def _wind_axes(alpha, beta):
    ca, sa, cb, sb = jnp.cos(alpha), jnp.sin(alpha), jnp.cos(beta), jnp.sin(beta)
    drag_dir = jnp.stack([ca * cb, -sb, sa * cb])
    lift_dir = jnp.stack([-sa, jnp.zeros_like(sa), ca])
    side_dir = jnp.cross(lift_dir, drag_dir)
    return drag_dir, lift_dir, side_dir


class LowFidelityModel(eqx.Module):
    """BEMT propellers + blown-wing vortex lattice for one aircraft.

    The influence matrix and its LU factors are built once here and reused by every call.
    ``inplane_force=True`` adds each rotor's in-plane (normal) force in edgewise flow, with the
    wing's upwash at the disk (``docs/theory.md``, "Edgewise flow"); it is off by default, as in
    the paper's low-fidelity model, because the low-fidelity transition NLP does not yet
    converge with it (``docs/blown_wing.md``).

    Examples
    --------
    >>> import vtol_aero
    >>> model = vtol_aero.LowFidelityModel(vtol_aero.load_aircraft("default"))
    >>> loads = model.evaluate(speed=30.0, alpha_deg=3.0, rpm={"tilt": 7000.0})
    >>> float(loads.force_wind[0]) > 0.0
    True
    """

    vlm: VortexLattice | None
    rotor_params: RotorParams | None
    hub: jax.Array  # (n_r, 3)
    axis0: jax.Array  # (n_r, 3)
    tilt_axis: jax.Array  # (n_r, 3), zeros for fixed rotors
    spin: jax.Array  # (n_r,)
    radius: jax.Array  # (n_r,)
    ref_point: jax.Array  # (3,)
    aircraft: Aircraft = eqx.field(static=True)
    geometry: LatticeGeometry | None = eqx.field(static=True)
    rho: float = eqx.field(static=True)
    air: tuple = eqx.field(static=True)
    # the rotors' in-plane (normal) force, with the wing's upwash at the disk: off by default
    # (docs/blown_wing.md: on, the low-fidelity transition NLP stops converging)
    inplane: bool = eqx.field(static=True)

    def __init__(self, aircraft: Aircraft | str = "default", n_stations: int = 16,
                 inplane_force: bool = False):
        require_float64("LowFidelityModel")
        self.inplane = bool(inplane_force)
        if not isinstance(aircraft, Aircraft):
            aircraft = load_aircraft(aircraft)
        self.aircraft = aircraft
        a = aircraft.air
        self.air = (a.density, a.viscosity, a.speed_of_sound)
        self.rho = a.density
        if aircraft.surfaces:
            self.geometry = build_lattice_geometry(aircraft)
            self.vlm = build_vortex_lattice(self.geometry)
        else:
            self.geometry = None
            self.vlm = None
        rotors = aircraft.rotors
        self.rotor_params = stack_rotor_params(rotors, n_stations)
        n = len(rotors)
        self.hub = jnp.asarray(np.array([r.hub for r in rotors]).reshape(n, 3))
        self.axis0 = jnp.asarray(np.array([r.axis for r in rotors]).reshape(n, 3))
        self.tilt_axis = jnp.asarray(np.array(
            [r.tilt_axis if r.tilts else np.zeros(3) for r in rotors]).reshape(n, 3))
        self.spin = jnp.asarray(np.array([r.spin for r in rotors], dtype=float).reshape(n))
        self.radius = jnp.asarray(np.array([r.radius for r in rotors], dtype=float).reshape(n))
        self.ref_point = jnp.asarray(aircraft.reference.point)

    # ---------------------------------------------------------------- sizes and names
    @property
    def n_rotors(self) -> int:
        return len(self.aircraft.rotors)

    @property
    def n_controls(self) -> int:
        return len(self.aircraft.control_names)

    @property
    def q_ref(self) -> float:
        return 0.5 * self.rho * self.aircraft.reference.speed**2

    # ---------------------------------------------------------------- kernels (pure JAX)
    def rotor_axes(self, tilt):
        """Thrust directions (n_r, 3) at tilt angles (n_r,) [rad] (Rodrigues' rotation)."""
        k = self.tilt_axis
        v = self.axis0
        c = jnp.cos(tilt)[:, None]
        s = jnp.sin(tilt)[:, None]
        kv = jnp.sum(k * v, axis=1, keepdims=True)
        rotated = v * c + jnp.cross(k, v) * s + k * kv * (1.0 - c)
        tilting = jnp.sum(k * k, axis=1, keepdims=True) > 0.5
        return jnp.where(tilting, rotated, v)

    def freestream(self, op: OperatingPoint):
        """Air velocity relative to the aircraft, geometry axes (3,) [m/s]."""
        drag_dir, _, _ = _wind_axes(op.alpha, op.beta)
        return op.speed * drag_dir

    def propeller(self, op: OperatingPoint) -> tuple[RotorState, jax.Array]:
        """Propeller stage: each rotor's thrust, torque and disk-averaged induced velocities.

        The BEMT is solved on the freestream component along each rotor's axis, as in the paper's
        low-fidelity model. With ``inplane_force=True`` the edgewise component also gives each
        rotor an in-plane force (:func:`vtol_aero.bemt.inplane_force`, at the solve's frozen
        inflow), passed on as a gain that the airframe stage applies with the wing's upwash at
        the disk. Returns (RotorState, BEMT residual (n_r,)).
        """
        if self.rotor_params is None:
            z = jnp.zeros((0,))
            return RotorState(z, z, z, z, z if self.inplane else None), z
        axes = self.rotor_axes(op.tilt)
        u_inf = self.freestream(op)
        v_axial = -axes @ u_inf
        sol = jax.vmap(solve_rotor, in_axes=(0, 0, 0, None))(
            self.rotor_params, op.omega, v_axial, self.air)
        gain = self.inplane_gain(op, axes, v_axial, sol.va, sol.vt) if self.inplane else None
        return (RotorState(sol.thrust, sol.torque, sol.va_mean, sol.vt_mean, gain),
                sol.residual)

    def inplane_gain(self, op: OperatingPoint, axes, v_axial, va, vt):
        """Each rotor's in-plane force over the freestream's in-plane speed at its disk [N s/m]
        (smooth at zero edgewise speed, where it is the force's slope), for induced velocities
        ``va``, ``vt`` (n_r, n_stations) or disk means (n_r,)."""
        u_inf = self.freestream(op)
        u_e = u_inf[None, :] + v_axial[:, None] * axes
        mu = jnp.sqrt(jnp.sum(u_e**2, axis=1) + MU_SMOOTH**2)
        n_st = self.rotor_params.r.shape[1]
        va = jnp.broadcast_to(jnp.reshape(va, (va.shape[0], -1)), (va.shape[0], n_st))
        vt = jnp.broadcast_to(jnp.reshape(vt, (vt.shape[0], -1)), (vt.shape[0], n_st))
        h = jax.vmap(inplane_force, in_axes=(0, 0, 0, 0, 0, 0, None))(
            self.rotor_params, op.omega, v_axial, va, vt, mu, self.air)
        return h / mu

    def airframe(self, op: OperatingPoint, rotors: RotorState) -> Loads:
        """Airframe stage: lattice loads in the rotors' slipstreams plus the rotors' own loads."""
        rho = self.rho
        u_inf = self.freestream(op)
        axes = self.rotor_axes(op.tilt)
        ref = self.ref_point

        force = jnp.zeros(3)
        moment = jnp.zeros(3)
        strip_cl = jnp.zeros((0,))
        strip_speed = jnp.zeros((0,))
        cl_ratio = jnp.asarray(0.0)
        if self.vlm is not None:
            vl = self.vlm
            # the slipstream is sampled once per panel, at its centroid, and serves both the
            # control point and the bound leg; a strip's onset velocity is its chord-weighted mean
            v_on = jnp.broadcast_to(u_inf, vl.center.shape)
            if self.n_rotors:
                v_axial = -axes @ u_inf
                v_on = v_on + self._slipstreams(vl.center, axes, v_axial, rotors)
            v_cp = v_mid = v_on
            v_strip = jax.ops.segment_sum(vl.panel_weight[:, None] * v_on, vl.strip,
                                          num_segments=vl.n_strips)
            theta = vl.theta0 + vl.control_gain @ op.deflection
            gamma, v_ind = solve_lattice(vl, v_cp, theta)
            f_panel, _ = panel_forces(vl, gamma, v_mid, rho, v_ind)
            # profile drag strip by strip, on the local onset velocity (freestream + slipstream)
            f_strip = jax.ops.segment_sum(f_panel, vl.strip, num_segments=vl.n_strips)
            v2 = jnp.sum(v_strip**2, axis=1) + 1e-6
            strip_speed = jnp.sqrt(v2)
            area = vl.strip_chord * vl.strip_width
            strip_cl = 2.0 * jnp.sum(f_strip * vl.strip_normal, axis=1) / (rho * v2 * area)
            cd = vl.strip_cd0 + vl.strip_cd2 * strip_cl**2
            d_strip = (0.5 * rho * area * cd * jnp.sqrt(v2))[:, None] * v_strip
            force = jnp.sum(f_panel, axis=0) + jnp.sum(d_strip, axis=0)
            moment = (jnp.sum(jnp.cross(vl.mid - ref, f_panel), axis=0)
                      + jnp.sum(jnp.cross(vl.strip_center - ref, d_strip), axis=0))
            # smooth maximum (log-sum-exp, sharpness 50) of |cl| / cl_max over the strips
            ratio = jnp.abs(strip_cl) / vl.strip_cl_max
            cl_ratio = jax.nn.logsumexp(50.0 * ratio) / 50.0
        airframe_force = force
        rotor_power = rotors.torque * op.omega
        if self.n_rotors:
            f_rot = rotors.thrust[:, None] * axes
            if rotors.inplane_gain is not None:
                # the in-plane force acts along the in-plane air velocity at the hub: the
                # freestream's and the lattice's own (a wing's upwash ahead of it)
                u_hub = jnp.broadcast_to(u_inf, self.hub.shape)
                if self.vlm is not None:
                    u_hub = u_hub + self._lattice_velocity(gamma, self.hub)
                u_ip = u_hub - jnp.sum(u_hub * axes, axis=1, keepdims=True) * axes
                f_rot = f_rot + rotors.inplane_gain[:, None] * u_ip
            m_rot = jnp.cross(self.hub - ref, f_rot) + (rotors.torque * self.spin)[:, None] * axes
            force = force + jnp.sum(f_rot, axis=0)
            moment = moment + jnp.sum(m_rot, axis=0)

        f_wind, m_body, coeffs, coeffs_ref = self.coefficients(op, force, moment)
        return Loads(
            force_wind=f_wind, moment_body=m_body, coefficients=coeffs,
            coefficients_ref=coeffs_ref, power=jnp.sum(rotor_power),
            force_geom=force, moment_geom=moment, airframe_force_geom=airframe_force,
            rotor_power=rotor_power, rotors=rotors, strip_cl=strip_cl, cl_max_ratio=cl_ratio,
            strip_speed=strip_speed,
        )

    def _slipstreams(self, points, axes, v_axial, rotors: RotorState):
        """The rotors' slipstream velocities at ``points``, summed. Rotors that do not tilt are
        given their fixed axes (constants), so a derivative carries no tangent through their
        tubes' geometry (distances along and across the axis, contraction): JAX drops the
        derivatives of constants. The same values as one call over every rotor."""
        tilts = np.array([r.tilts for r in self.aircraft.rotors], dtype=bool)
        groups = [(np.flatnonzero(tilts), axes), (np.flatnonzero(~tilts), self.axis0)]
        v = 0.0
        for idx, ax in groups:
            if idx.size:
                v = v + slipstream_velocity(points, self.hub[idx], ax[idx], self.radius[idx],
                                            v_axial[idx], rotors.va[idx], rotors.vt[idx],
                                            self.spin[idx])
        return v

    def _lattice_velocity(self, gamma, points):
        """Velocity (M, 3) the lattice's horseshoes of strength ``gamma`` induce at ``points``
        (M, 3), with a core of 0.2 rotor radii (a hub may sit near a trailing leg)."""
        vl = self.vlm
        far = 1.0e3 * jax.lax.stop_gradient(jnp.max(jnp.ptp(vl.cp, axis=0)) + 1.0)
        core4 = (0.2 * self.radius[:, None]) ** 4
        vx, vy, vz = horseshoe_influence(points, vl.a, vl.b, far, core4)
        return jnp.stack([vx @ gamma, vy @ gamma, vz @ gamma], axis=1)

    def coefficients(self, op: OperatingPoint, force, moment):
        """Total force and moment (geometry axes, about the reference point) -> wind-axis forces,
        body-axis moments, coefficients on the freestream q (NaN at V = 0) and on q_ref."""
        drag_dir, lift_dir, side_dir = _wind_axes(op.alpha, op.beta)
        f_wind = jnp.stack([force @ lift_dir, force @ drag_dir, force @ side_dir])
        m_body = jnp.stack([-moment[0], moment[1], -moment[2]])
        r = self.aircraft.reference
        scale = jnp.array([r.area, r.area, r.area, r.area * r.span, r.area * r.chord,
                           r.area * r.span])
        raw = jnp.concatenate([f_wind, m_body])
        q = 0.5 * self.rho * op.speed**2
        q_safe = jnp.where(q > 0.0, q, 1.0)
        coeffs = jnp.where(q > 0.0, raw / (q_safe * scale), jnp.nan)
        return f_wind, m_body, coeffs, raw / (self.q_ref * scale)

    def with_lattice(self, vlm: VortexLattice) -> LowFidelityModel:
        """This model with another lattice of the same panel count: the way to a geometry
        derivative. ``vlm`` from :meth:`vtol_aero.lattice.LatticeBuilder.lattice` is a pure JAX
        function of the sections, so ``jax.grad(lambda p: m.with_lattice(b.lattice(p))(op)...)``
        differentiates loads with respect to span, chord, sweep, dihedral, twist or any section
        position. (``geometry``, for plots and reports, stays the file's.)"""
        if self.vlm is None or vlm.a.shape != self.vlm.a.shape:
            raise InputError(f"with_lattice: a lattice of {vlm.a.shape[0]} panels for a model "
                             f"of {0 if self.vlm is None else self.vlm.a.shape[0]}. Fix: build "
                             "it with LatticeBuilder(model.aircraft).")
        return eqx.tree_at(lambda m: m.vlm, self, vlm)

    def __call__(self, op: OperatingPoint) -> Loads:
        """Both stages for one operating point (``jax.vmap`` it for a batch)."""
        rotors, _ = self.propeller(op)
        return self.airframe(op, rotors)

    # ---------------------------------------------------------------- user-facing edge
    def operating_point(self, speed, alpha_deg=0.0, beta_deg=0.0, rpm=None, tilt_deg=None,
                        deflect_deg=None) -> OperatingPoint:
        """Build a validated :class:`OperatingPoint` from user units.

        Parameters
        ----------
        speed : airspeed [m/s], >= 0 (scalar or array; arrays broadcast to a batch)
        alpha_deg, beta_deg : angle of attack and sideslip [deg]
        rpm : {rotor name or group: RPM}; rotors not named are stopped (0 RPM)
        tilt_deg : {tilting rotor name or group: deg}; unnamed tilting rotors sit at the low end
            of their range
        deflect_deg : {control name: deg}, trailing edge down positive; unnamed controls are 0

        Raises
        ------
        InputError
            For unknown names, NaN or infinite values, negative RPM or speed, a tilt outside its
            range.
        """
        ac = self.aircraft
        rpm = dict(rpm or {})
        tilt_deg = dict(tilt_deg or {})
        deflect_deg = dict(deflect_deg or {})
        require_float64("operating point")
        named = {"speed": speed, "alpha_deg": alpha_deg, "beta_deg": beta_deg,
                 **{f"rpm[{k}]": v for k, v in rpm.items()},
                 **{f"tilt_deg[{k}]": v for k, v in tilt_deg.items()},
                 **{f"deflect_deg[{k}]": v for k, v in deflect_deg.items()}}
        values = {k: _numeric(k, v) for k, v in named.items()}
        # scalars, or arrays of one batch shape: (2,) and (3, 1) would broadcast to (3, 2) rows
        # nobody asked for, so arrays must agree exactly
        shapes = {k: v.shape for k, v in values.items() if v.ndim}
        if len(set(shapes.values())) > 1:
            raise InputError(f"operating point: the inputs' shapes differ ({shapes}). Fix: give "
                             "scalars, or arrays of one batch shape.")
        shape = next(iter(shapes.values()), ())

        def arr(name, v):
            a = np.broadcast_to(_numeric(name, v), shape)
            if not np.all(np.isfinite(a)):
                raise InputError(f"operating point: {name} = {v!r} is not finite. Fix: give a "
                                 "finite number.")
            return a

        speed_a = arr("speed", speed)
        if np.any(speed_a < 0):
            raise InputError(f"operating point: speed = {speed!r} m/s is negative. Fix: give the "
                             "airspeed magnitude (>= 0) and set the direction with alpha/beta.")
        v_max = MAX_MACH * ac.air.speed_of_sound
        if np.any(speed_a > v_max):
            raise InputError(f"operating point: speed = {float(np.max(speed_a)):g} m/s is Mach "
                             f"{float(np.max(speed_a)) / ac.air.speed_of_sound:.2f}; the model "
                             f"is incompressible and valid up to Mach {MAX_MACH:g} ({v_max:.0f} "
                             "m/s). Fix: give a lower speed.")
        alpha_a = arr("alpha_deg", alpha_deg)
        beta_a = arr("beta_deg", beta_deg)
        for nm, a in (("alpha_deg", alpha_a), ("beta_deg", beta_a)):
            if np.any(np.abs(a) > 90.0):
                raise InputError(f"operating point: {nm} = {a.flat[0]!r} lies outside "
                                 "[-90, 90] deg. Fix: give an angle in degrees within range.")
        groups = ac.groups
        names = ac.rotor_names

        def expand(key, what, allowed):
            if key in allowed:
                return (key,)
            if key in groups and any(n in allowed for n in groups[key]):
                return tuple(n for n in groups[key] if n in allowed)
            choices = sorted(set(allowed) | {g for g, m in groups.items()
                                             if any(n in allowed for n in m)})
            raise InputError(f"operating point: unknown {what} '{key}'. Expected one of "
                             f"{choices}. Fix: use a name or group from the aircraft file.")

        omega = np.zeros(shape + (len(names),))
        for key, v in rpm.items():
            a = arr(f"rpm[{key}]", v)
            if np.any(a < 0):
                raise InputError(f"operating point: rpm[{key}] = {v!r} is negative. Fix: give a "
                                 "rotor speed >= 0 RPM (0 is a stopped rotor); reverse spin is "
                                 "set by 'spin' in the aircraft file.")
            for n in expand(key, "rotor", names):
                omega[..., names.index(n)] = a * RPM_TO_RAD_S
        tilt = np.zeros(shape + (len(names),))
        tilting = ac.tilt_rotor_names
        for i, r in enumerate(ac.rotors):
            if r.tilts:
                tilt[..., i] = r.tilt_range[0]
        for key, v in tilt_deg.items():
            a = arr(f"tilt_deg[{key}]", v)
            for n in expand(key, "tilting rotor", tilting):
                r = ac.rotors[names.index(n)]
                lo, hi = np.degrees(r.tilt_range)
                if np.any(a < lo - 1e-9) or np.any(a > hi + 1e-9):
                    raise InputError(f"operating point: tilt_deg[{key}] = {v!r} lies outside "
                                     f"rotor '{n}''s range [{lo:g}, {hi:g}] deg. Fix: give a "
                                     "tilt within tilt_range_deg of the aircraft file.")
                tilt[..., names.index(n)] = np.radians(a)
        controls = ac.control_names
        defl = np.zeros(shape + (len(controls),))
        for key, v in deflect_deg.items():
            a = arr(f"deflect_deg[{key}]", v)
            if key not in controls:
                raise InputError(f"operating point: unknown control '{key}'. Expected one of "
                                 f"{list(controls)}. Fix: use a control name from the aircraft "
                                 "file.")
            if np.any(np.abs(a) > 45.0):
                raise InputError(f"operating point: deflect_deg[{key}] = {v!r} exceeds 45 deg, "
                                 "beyond the small-angle lattice model. Fix: keep |deflection| "
                                 "<= 45 deg.")
            defl[..., controls.index(key)] = np.radians(a)
        j = jnp.asarray
        return OperatingPoint(j(speed_a), j(np.radians(alpha_a)), j(np.radians(beta_a)), j(omega),
                              j(tilt), j(defl))

    def evaluate(self, speed, alpha_deg=0.0, beta_deg=0.0, rpm=None, tilt_deg=None,
                 deflect_deg=None) -> Loads:
        """Validate user inputs and evaluate (batched if any input is an array)."""
        op = self.operating_point(speed, alpha_deg, beta_deg, rpm, tilt_deg, deflect_deg)
        return evaluate_batched(self, op, _evaluate_one, _evaluate_batch)

    def bemt_residual(self, op: OperatingPoint) -> jax.Array:
        """Largest normalised BEMT residual per rotor (a convergence check; ~1e-12 when solved)."""
        return _residual_one(self, op)


def evaluate_batched(model, op: OperatingPoint, one, batch):
    """``one(model, op)`` for a scalar operating point, else ``batch`` over its flattened batch
    axes, reshaped back (shared by the low-fidelity and the reference model)."""
    if op.speed.ndim == 0:
        return one(model, op)
    n = math.prod(op.speed.shape)  # explicit: -1 is ambiguous for (batch, 0) rotor arrays
    flat = jax.tree.map(lambda x: x.reshape((n,) + x.shape[op.speed.ndim:]), op)
    out = batch(model, flat)
    return jax.tree.map(lambda x: x.reshape(op.speed.shape + x.shape[1:]), out)


@eqx.filter_jit
def _evaluate_one(model: LowFidelityModel, op: OperatingPoint) -> Loads:
    return model(op)


@eqx.filter_jit
def _evaluate_batch(model: LowFidelityModel, op: OperatingPoint) -> Loads:
    return jax.vmap(model)(op)


@eqx.filter_jit
def _residual_one(model: LowFidelityModel, op: OperatingPoint) -> jax.Array:
    return model.propeller(op)[1]
