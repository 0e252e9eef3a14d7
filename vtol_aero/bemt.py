"""Blade-element momentum propeller solver in the QPROP formulation (Drela, 2006).

Every radial station has one unknown, the angle ``psi`` that places the local velocity triangle on
the circle of Kutta-Joukowski-consistent solutions::

    Wa = Ua/2 + U sin(psi)/2,   Wt = Ut/2 + U cos(psi)/2,   U = |(Ua, Ut)|

and the residual is the difference between the circulation implied by the induced swirl (with
Prandtl's tip loss) and the circulation of the section polar. Stations are independent, so the
root search is a vectorised bracketed scan followed by safeguarded Newton steps; the root is
differentiated implicitly (``d psi = -R_theta d theta / R_psi``) with a ``custom_jvp`` whose rule
is itself differentiable, so Jacobians, reverse mode and Hessians never unroll the iterations.

Units: SI and radians. ``omega`` is the rotor speed [rad/s], never negative.
"""

from __future__ import annotations

from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax.custom_derivatives import SymbolicZero

from .aircraft import Air, Rotor

__all__ = ["RotorParams", "RotorSolution", "build_rotor_params", "stack_rotor_params",
           "solve_rotor", "section_polar", "blade_element_loads", "inplane_force",
           "reverse_flow_floor", "N_AZIMUTH"]

_N_SCAN = 16  # bracket scan points per station (bracket ~ 0.1-0.3 rad)
# Safeguarded Newton steps in the bracket, at most: 5 converge every in-box row to 1e-14; the
# rest are for stopped rotors in strong axial flow, where some steps fall back to halving. The
# loop stops early once no station's angle moved by more than _PSI_TOL [rad] in a step (3 or 4
# steps at a typical point).
_N_NEWTON = 10
_PSI_TOL = 1e-13
_OMEGA_FLOOR = 60.0  # rad/s: below ~600 RPM the blade is solved at a floor speed, loads scaled


class RotorParams(eqx.Module):
    """Blade geometry and section data of one rotor, resampled on ``n`` stations (arrays (n,))."""

    r: jax.Array  # station radius [m]
    dr: jax.Array  # station width [m]
    chord: jax.Array  # [m]
    beta: jax.Array  # blade pitch angle [rad]
    radius: jax.Array  # tip radius R [m] (scalar)
    blades: jax.Array  # blade count B (scalar, float)
    cl0: jax.Array
    cl_alpha: jax.Array
    cl_min: jax.Array
    cl_max: jax.Array
    cd0: jax.Array
    cd2: jax.Array
    cl_cd0: jax.Array
    re_ref: jax.Array
    re_exp: jax.Array


class RotorSolution(NamedTuple):
    """One rotor's solution. Station arrays have shape (n,); the rest are scalars."""

    thrust: jax.Array  # [N] along the thrust axis
    torque: jax.Array  # [N m] absorbed by the rotor (positive when driven)
    power: jax.Array  # [W] shaft power Q * omega
    va: jax.Array  # axial induced velocity at the disk per station [m/s]
    vt: jax.Array  # tangential (swirl) induced velocity at the disk per station [m/s]
    va_mean: jax.Array  # area-weighted disk average [m/s]
    vt_mean: jax.Array  # area-weighted disk average [m/s]
    residual: jax.Array  # largest |residual| / (W c) over the stations (a convergence check)
    dT: jax.Array  # thrust of each station (all blades) [N]
    dQ: jax.Array  # torque of each station (all blades) [N m]


def build_rotor_params(rotor: Rotor, n_stations: int = 16) -> RotorParams:
    """Resample a rotor's blade tables on ``n_stations`` cosine-spaced stations.

    Station centres sit mid-interval, so no station lies exactly on the hub or the tip (where
    Prandtl's factor vanishes).
    """
    R = rotor.radius
    r_root = max(rotor.hub_radius, rotor.r_over_R[0] * R)
    edges = r_root + (R - r_root) * 0.5 * (1.0 - np.cos(np.linspace(0.0, np.pi, n_stations + 1)))
    r = 0.5 * (edges[1:] + edges[:-1])
    dr = np.diff(edges)
    chord = np.interp(r / R, rotor.r_over_R, rotor.chord_over_R) * R
    beta = np.interp(r / R, rotor.r_over_R, rotor.twist)
    s = rotor.section
    f = lambda x: jnp.asarray(float(x))  # noqa: E731
    return RotorParams(
        r=jnp.asarray(r), dr=jnp.asarray(dr), chord=jnp.asarray(chord), beta=jnp.asarray(beta),
        radius=f(R), blades=f(rotor.blades), cl0=f(s.cl0), cl_alpha=f(s.cl_alpha),
        cl_min=f(s.cl_min), cl_max=f(s.cl_max), cd0=f(s.cd0), cd2=f(s.cd2), cl_cd0=f(s.cl_cd0),
        re_ref=f(s.re_ref), re_exp=f(s.re_exp),
    )


def stack_rotor_params(rotors, n_stations: int = 16) -> RotorParams | None:
    """Every rotor's :class:`RotorParams`, stacked along a leading rotor axis (None if none)."""
    if not rotors:
        return None
    params = [build_rotor_params(r, n_stations) for r in rotors]
    return jax.tree.map(lambda *x: jnp.stack(x), *params)


def softplus(x, w):
    """Smooth max(x, 0) with a corner of width w (w log(1 + e^(x/w))), for limits that keep
    gradients."""
    return w * jnp.logaddexp(0.0, x / w)


def _smooth_clip(x, lo, hi, w=0.02):
    """Clip ``x`` to [lo, hi] with rounded corners of width ``w`` (C-infinity)."""
    return lo + softplus(x - lo, w) - softplus(x - hi, w)


def section_polar(p: RotorParams, alpha, reynolds, mach):
    """QPROP-style section polar: linear lift with Prandtl-Glauert, smooth stall clip, Re-scaled
    parabolic drag plus a post-stall term. Returns (cl, cd)."""
    beta_pg = jnp.sqrt(1.0 - jnp.minimum(mach, 0.9) ** 2)
    cl_lin = (p.cl0 + p.cl_alpha * alpha) / beta_pg
    cl = _smooth_clip(cl_lin, p.cl_min, p.cl_max)
    re = jnp.sqrt(reynolds**2 + 1.0e6)  # floor near Re = 1000 keeps the power law finite
    cd = (p.cd0 + p.cd2 * (cl - p.cl_cd0) ** 2) * (re / p.re_ref) ** p.re_exp
    stall_angle = (cl_lin - cl) / p.cl_alpha  # how far past the clip, as an angle
    cd = cd + 2.0 * jnp.sin(stall_angle) ** 2
    return cl, cd


def _triangle(psi, Ua, Ut):
    U = jnp.sqrt(Ua**2 + Ut**2 + 1e-12)
    Wa = 0.5 * (Ua + U * jnp.sin(psi))
    Wt = 0.5 * (Ut + U * jnp.cos(psi))
    return Wa, Wt


def _station_forces(psi, Ua, Ut, p: RotorParams, air: tuple):
    """Velocities, circulations and section coefficients at the stations for a given psi."""
    rho, mu, a_sound = air
    Wa, Wt = _triangle(psi, Ua, Ut)
    va = Wa - Ua
    vt = Ut - Wt
    W = jnp.sqrt(Wa**2 + Wt**2 + 1e-12)
    phi = jnp.arctan2(Wa, Wt)
    cl, cd = section_polar(p, p.beta - phi, rho * W * p.chord / mu, W / a_sound)
    # Prandtl tip loss with the wake advance ratio; Wt and lambda_w are floored smoothly so a
    # section with reversed or vanishing swirl velocity keeps finite values and gradients.
    Wt_s = 0.5 * (Wt + jnp.sqrt(Wt**2 + 1e-4))
    lam_w = (p.r / p.radius) * Wa / Wt_s
    lam_abs = jnp.sqrt(lam_w**2 + 1e-6)
    f = 0.5 * p.blades * (1.0 - p.r / p.radius) / lam_abs
    F = (2.0 / jnp.pi) * jnp.arccos(jnp.clip(jnp.exp(-f), 0.0, 1.0 - 1e-12))
    gamma_wake = vt * (4.0 * jnp.pi * p.r / p.blades) * F * jnp.sqrt(
        1.0 + (4.0 * lam_w * p.radius / (jnp.pi * p.blades * p.r)) ** 2
    )
    gamma_blade = 0.5 * W * p.chord * cl
    return dict(Wa=Wa, Wt=Wt, W=W, va=va, vt=vt, cl=cl, cd=cd,
                residual=gamma_wake - gamma_blade)


def _residual(psi, theta):
    Ua, Ut, p, air = theta
    return _station_forces(psi, Ua, Ut, p, air)["residual"]


def _solve_psi_impl(theta):
    """Bracketed root of the residual per station (not differentiated: see ``_solve_psi``)."""
    Ua, Ut, p, air = theta
    psi0 = jnp.arctan2(Ua, Ut)  # zero induced velocity
    # Propeller roots lie in (psi0, pi/2); windmilling roots in (-|psi0|, psi0). The scan spans
    # both and takes the highest upward crossing, which is the physical branch in both regimes.
    lo = jnp.maximum(-jnp.abs(psi0) - 0.2, psi0 - jnp.pi + 0.05)
    hi = jnp.full_like(psi0, 0.5 * jnp.pi)
    s = jnp.linspace(0.0, 1.0, _N_SCAN)[:, None]
    grid = lo[None, :] + s * (hi - lo)[None, :]  # (K, n)
    res = jax.vmap(lambda g: _residual(g, theta))(grid)
    up = (res[:-1] < 0.0) & (res[1:] >= 0.0)
    k_idx = jnp.arange(_N_SCAN - 1)[:, None]
    k_up = jnp.max(jnp.where(up, k_idx, -1), axis=0)
    k_best = jnp.argmin(jnp.abs(res), axis=0)  # fallback when no bracket exists
    found = k_up >= 0
    k = jnp.where(found, k_up, jnp.minimum(k_best, _N_SCAN - 2))
    cols = jnp.arange(grid.shape[1])
    a = grid[k, cols]
    b = grid[k + 1, cols]
    ra = res[k, cols]
    rb = res[k + 1, cols]
    # Start at the chord of the bracket (regula falsi), then safeguarded Newton steps (Numerical
    # Recipes' rtsafe): each step shrinks the bracket to the residual's sign and falls back to the
    # bracket's midpoint when Newton would leave it. A step that moves less than 1e-12 rad is
    # kept even if round-off puts it an ulp outside: at a converged root, a midpoint step would
    # throw the solution back towards the bracket's far end. Against the previous 32-point scan
    # with 8 bisections and 3 Newton steps, this is the same root to round-off (1e-15 in the
    # coefficients on 3000 Latin-hypercube points and 400 stopped, windmilling and out-of-box
    # rows), for half the model's value time (jax 0.10, one core).
    t = jnp.clip(-ra / jnp.where(rb - ra > 0.0, rb - ra, 1.0), 0.0, 1.0)

    def safe_newton(_, state):
        psi, a, b = state
        r, dr = jax.jvp(lambda q: _residual(q, theta), (psi,), (jnp.ones_like(psi),))
        a = jnp.where(r < 0.0, psi, a)
        b = jnp.where(r >= 0.0, psi, b)
        step = psi - r / jnp.where(jnp.abs(dr) > 1e-12, dr, 1e-12)
        inside = ((step >= a) & (step <= b)) | (jnp.abs(step - psi) <= 1e-12)
        return jnp.where(inside, step, 0.5 * (a + b)), a, b

    def step(state):
        i, psi, a, b, _ = state
        new, a, b = safe_newton(i, (psi, a, b))
        return i + 1, new, a, b, jnp.max(jnp.abs(new - psi))

    def going(state):
        return (state[0] < _N_NEWTON) & (state[4] > _PSI_TOL)

    start = (0, a + t * (b - a), a, b, jnp.asarray(jnp.inf, dtype=a.dtype))
    psi = jax.lax.while_loop(going, step, start)[1]
    return jnp.where(found, psi, grid[k_best, cols])


@jax.custom_jvp
def _solve_psi(theta):
    return _solve_psi_impl(theta)


def _solve_psi_jvp(primals, tangents):
    (theta,), (dtheta,) = primals, tangents
    psi = _solve_psi(theta)
    r_psi = jax.jvp(lambda q: _residual(q, theta), (psi,), (jnp.ones_like(psi),))[1]
    # R_theta dtheta over the perturbed inputs only. The rule is given symbolic zeros for the
    # rest (the blade's parameters and the air, in a derivative with respect to the operating
    # point): XLA cannot drop x * 0 in floating point, so instantiated zeros would carry a
    # derivative through every parameter of the polar and the tip loss (0.2 ms of the model's
    # 8-direction Jacobian).
    leaves, tree = jax.tree.flatten(theta)
    d_leaves = jax.tree.leaves(dtheta, is_leaf=lambda t: isinstance(t, SymbolicZero))
    moved = [i for i, t in enumerate(d_leaves) if not isinstance(t, SymbolicZero)]

    def residual_of(*x):
        full = list(leaves)
        for i, xi in zip(moved, x):
            full[i] = xi
        return _residual(psi, jax.tree.unflatten(tree, full))

    if moved:
        r_theta = jax.jvp(residual_of, tuple(leaves[i] for i in moved),
                          tuple(d_leaves[i] for i in moved))[1]
    else:
        r_theta = jnp.zeros_like(psi)
    # Implicit function theorem, station by station. R_psi > 0 at a bracketed root; the guard only
    # matters at a fallback point (no bracket), where it keeps the tangent finite.
    r_psi = jnp.where(jnp.abs(r_psi) > 1e-9, r_psi, jnp.where(r_psi >= 0, 1e-9, -1e-9))
    return psi, -r_theta / r_psi


_solve_psi.defjvp(_solve_psi_jvp, symbolic_zeros=True)


def omega_floor(omega):
    """Smooth, monotone map with omega_eff(0) = floor and omega_eff = omega for omega >> floor."""
    x = omega / _OMEGA_FLOOR
    return omega + _OMEGA_FLOOR * jnp.exp(-(x**2))


def solve_rotor(p: RotorParams, omega, v_axial, air: Air | tuple, ua=0.0, ut=0.0) -> RotorSolution:
    """Solve one rotor.

    Parameters
    ----------
    p : RotorParams
    omega : rotor speed [rad/s] (>= 0; 0 is a stopped rotor and gives zero loads)
    v_axial : freestream component through the disk along the thrust axis, positive for a
        propeller advancing into the flow [m/s]
    air : :class:`~vtol_aero.aircraft.Air` or (density, viscosity, speed of sound)
    ua, ut : externally induced axial and tangential velocity at the stations [m/s]

    Returns
    -------
    RotorSolution
    """
    air = (air.density, air.viscosity, air.speed_of_sound) if isinstance(air, Air) else air
    # A stopped or very slow rotor is solved at a floor speed and its loads scaled by
    # (omega/omega_eff)^2 (velocities by omega/omega_eff): exact in the limit of thrust ~ omega^2,
    # zero at omega = 0, and smooth with finite gradients there.
    omega_eff = omega_floor(omega)
    scale = omega / omega_eff
    Ua = v_axial + ua + jnp.zeros_like(p.r)
    Ut = omega_eff * p.r - ut
    theta = (Ua, Ut, p, air)
    psi = _solve_psi(theta)
    st = _station_forces(psi, Ua, Ut, p, air)
    rho = air[0]
    q_c = 0.5 * rho * st["W"] * p.chord * p.blades
    dT = q_c * (st["cl"] * st["Wt"] - st["cd"] * st["Wa"]) * p.dr
    dQ = q_c * (st["cl"] * st["Wa"] + st["cd"] * st["Wt"]) * p.r * p.dr
    thrust = scale**2 * jnp.sum(dT)
    torque = scale**2 * jnp.sum(dQ)
    area_w = p.r * p.dr / jnp.sum(p.r * p.dr)
    va = scale * st["va"]
    vt = scale * st["vt"]
    return RotorSolution(
        thrust=thrust,
        torque=torque,
        power=torque * omega,
        va=va,
        vt=vt,
        va_mean=jnp.sum(area_w * va),
        vt_mean=jnp.sum(area_w * vt),
        residual=jnp.max(jnp.abs(st["residual"]) / (st["W"] * p.chord)),
        dT=scale**2 * dT,
        dQ=scale**2 * dQ,
    )


def blade_element_loads(p: RotorParams, omega, v_axial, va, vt, air: Air | tuple):
    """Thrust and torque [N, N m] of one rotor from blade-element theory at a *given* inflow.

    No iteration: the disk-averaged induced velocities ``va`` (axial, uniform over the disk) and
    ``vt`` (swirl, distributed as a free vortex ~ 1/r with the same area-weighted mean) are
    prescribed, and each station's loads follow from the section polar at the resulting angle.
    This is how PIML-A turns its predicted induced velocities into rotor loads. Stopped rotors
    scale as in :func:`solve_rotor`.
    """
    air = (air.density, air.viscosity, air.speed_of_sound) if isinstance(air, Air) else air
    rho, mu, a_sound = air
    omega_eff = omega_floor(omega)
    scale = omega / omega_eff
    w = p.r * p.dr / jnp.sum(p.r * p.dr)
    shape = (1.0 / p.r) / jnp.sum(w / p.r)  # free-vortex swirl with area-weighted mean 1
    Wa = v_axial + va
    Wt = omega_eff * p.r - vt * shape
    W = jnp.sqrt(Wa**2 + Wt**2 + 1e-12)
    phi = jnp.arctan2(Wa, Wt)
    cl, cd = section_polar(p, p.beta - phi, rho * W * p.chord / mu, W / a_sound)
    q_c = 0.5 * rho * W * p.chord * p.blades
    thrust = scale**2 * jnp.sum(q_c * (cl * Wt - cd * Wa) * p.dr)
    torque = scale**2 * jnp.sum(q_c * (cl * Wa + cd * Wt) * p.r * p.dr)
    return thrust, torque


def reverse_flow_floor(ut, omega_r):
    """A blade's tangential speed ``ut`` floored smoothly at 10 % of ``omega_r`` (the reverse-flow
    region of a retreating blade in edgewise flow: the QPROP triangle needs Ut > 0, and the few
    reverse-flow stations carry little load)."""
    floor = 0.1 * omega_r
    return floor + softplus(ut - floor, 0.05 * omega_r)


N_AZIMUTH = 8  # blade azimuths of the in-plane force's average (a periodic trapezoid rule)


def inplane_force(p: RotorParams, omega, v_axial, va, vt, mu, air: Air | tuple):
    """In-plane ("normal" or H) force [N] of one rotor in edgewise flow of speed ``mu`` [m/s],
    along the in-plane air velocity, at a *frozen* inflow.

    Each station keeps the axial and swirl induced velocities ``va``, ``vt`` (n,) of the axial
    solve; a blade at azimuth ``psi`` sees ``Ut = Omega r - vt + mu sin(psi)`` (advancing at
    ``psi = 90 deg``), floored smoothly at 10 % of ``Omega r`` on the retreating side as in the
    reference model. The blades' force in their plane of rotation, ``dQ / r`` per station,
    opposes their motion; averaged over :data:`N_AZIMUTH` azimuths, the advancing blade's larger
    drag leaves a net force along the in-plane flow: the propeller normal force of a propeller
    at an angle of attack (Ribner 1945, NACA WR L-217; de Young 1965). To first order in ``mu`` it
    is ``(B/2) mu d(dQ/r)/dUt``. The thrust's own change with azimuth (and its hub moments) is
    left out. Stopped rotors scale as in :func:`solve_rotor`."""
    air = (air.density, air.viscosity, air.speed_of_sound) if isinstance(air, Air) else air
    rho, mu_air, a_sound = air
    omega_eff = omega_floor(omega)
    scale = omega / omega_eff
    s = jnp.sin(2.0 * jnp.pi * jnp.arange(N_AZIMUTH) / N_AZIMUTH)[:, None]  # (k, 1)
    omega_r = omega_eff * p.r
    ut = reverse_flow_floor(omega_r - vt + mu * s, omega_r)  # (k, n)
    wa = jnp.broadcast_to(v_axial + va, ut.shape)
    w = jnp.sqrt(wa**2 + ut**2 + 1e-12)
    cl, cd = section_polar(p, p.beta - jnp.arctan2(wa, ut), rho * w * p.chord / mu_air,
                           w / a_sound)
    f_t = 0.5 * rho * w * p.chord * p.blades * (cl * wa + cd * ut) * p.dr  # (k, n) all blades
    return scale**2 * jnp.mean(jnp.sum(f_t, axis=1) * s[:, 0])
