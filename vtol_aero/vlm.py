"""Vortex-lattice kernels (Drela, *Flight Vehicle Aerodynamics*, 2014, ch. 6): horseshoe vortices
with bound legs on the panels' quarter chords, control points at three-quarter chords and trailing
legs along body +x.

The normal-wash influence matrix uses the planform normals, so it depends on the geometry alone;
its LU factors and the bound-leg velocity influences are computed once in
:func:`build_vortex_lattice` and reused for every evaluation. Incidence, camber and deflections
enter the right-hand side through rotated normals (AVL's small-angle treatment).

Singularities are guarded with a vortex core of radius ``core`` [m] applied to the perpendicular
distance, so a point on a filament gets a finite, smooth velocity; as in AVL, the core is tiny
within one component and two strip widths between components (:func:`build_vortex_lattice`).
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .lattice import LatticeGeometry

__all__ = [
    "VortexLattice",
    "build_vortex_lattice",
    "segment_velocity",
    "horseshoe_velocity",
    "rotated_normals",
    "solve_circulation",
    "panel_forces",
    "trefftz_plane",
]


def segment_velocity(p, x1, x2, core):
    """Velocity at ``p`` induced by a unit-strength straight filament from ``x1`` to ``x2``.

    Biot-Savart with a core on the perpendicular distance h: the 1/h^2 factor becomes
    1/sqrt(h^4 + core^4), the R^4 variant of the Scully (Burnham-Hallock) core that AVL uses
    (Leishman, *Principles of Helicopter Aerodynamics*, 2006, sec. 10.6). Shapes broadcast over
    leading axes; the last axis has size 3.
    """
    r1 = p - x1
    r2 = p - x2
    r0 = x2 - x1
    cr = jnp.cross(r1, r2)
    cr2 = jnp.sum(cr * cr, axis=-1)
    r0_2 = jnp.sum(r0 * r0, axis=-1)
    n1 = jnp.sqrt(jnp.sum(r1 * r1, axis=-1) + 1e-30)
    n2 = jnp.sqrt(jnp.sum(r2 * r2, axis=-1) + 1e-30)
    proj = jnp.sum(r0 * (r1 / n1[..., None] - r2 / n2[..., None]), axis=-1)
    k = proj / (4.0 * jnp.pi * jnp.sqrt(cr2**2 + core**4 * r0_2**2))
    return cr * k[..., None]


def horseshoe_velocity(p, a, b, far, core):
    """Velocity at ``p`` of a unit horseshoe: from +x infinity to ``a``, ``a`` -> ``b``, ``b`` to +x
    infinity (trailing legs of length ``far``; their truncation error is O((h / far)^2))."""
    x_far = jnp.array([far, 0.0, 0.0])
    return (segment_velocity(p, a + x_far, a, core) + segment_velocity(p, a, b, core)
            + segment_velocity(p, b, b + x_far, core))


class VortexLattice(eqx.Module):
    """The lattice's arrays and its geometry-only precomputations (JAX arrays)."""

    a: jax.Array  # (N, 3)
    b: jax.Array  # (N, 3)
    mid: jax.Array  # (N, 3) bound-leg midpoints
    cp: jax.Array  # (N, 3)
    normal0: jax.Array  # (N, 3)
    span_dir: jax.Array  # (N, 3)
    hinge_axis: jax.Array  # (N, 3) the axis incidence, camber and deflections rotate normals about
    theta0: jax.Array  # (N,)
    control_gain: jax.Array  # (N, C)
    strip: jax.Array  # (N,) int
    center: jax.Array  # (N, 3) panel centroids (where the slipstream is sampled)
    panel_weight: jax.Array  # (N,) chord fraction of each panel within its strip
    strip_chord: jax.Array  # (S,)
    strip_width: jax.Array  # (S,)
    strip_center: jax.Array  # (S, 3)
    strip_normal: jax.Array  # (S, 3)
    strip_cd0: jax.Array
    strip_cd2: jax.Array
    strip_cl_max: jax.Array
    aic_lu: jax.Array  # (N, N) LU factors of the normal-wash influence matrix
    aic_piv: jax.Array  # (N,)
    w_mid: jax.Array  # (3N, N): row 3i+k = velocity component k at bound midpoint i per unit
    # circulation j (a plain matrix, so an evaluation is one matrix-vector product)
    n_strips: int = eqx.field(static=True)


# AVL's inter-component vortex core (its VRCOREW default): a vortex of one component seen from
# another's control point has a core of this many of the sending strip's widths, so a trailing leg
# that passes next to another surface's control point (a tail in the wing's plane, a fin root on a
# tail plane) does not give that surface a near-singular, mesh-dependent load
COMPONENT_CORE_WIDTHS = 2.0


def build_vortex_lattice(geom: LatticeGeometry, core: float | None = None) -> VortexLattice:
    """Assemble and factorise the influence matrix once for a lattice geometry.

    ``core`` [m], if given, is one core radius for every pair of panels. By default a panel sees
    the vortices of its own component with a core of 1 % of the shortest bound leg, and those of
    another component with :data:`COMPONENT_CORE_WIDTHS` times the sending strip's width in the
    y-z plane (AVL's rule, ``avl_doc.txt``: "AVL relaxes this requirement by employing a finite
    core size for each vortex on a surface which is influencing a control point in another
    surface")."""
    a = jnp.asarray(geom.a)
    b = jnp.asarray(geom.b)
    cp = jnp.asarray(geom.cp)
    mid = 0.5 * (a + b)
    pts = np.concatenate([geom.a, geom.b])
    far = 1.0e3 * float(np.max(np.ptp(pts, axis=0)))
    if core is None:
        own = 0.01 * float(np.min(np.linalg.norm(geom.b - geom.a, axis=1)))
        width = np.linalg.norm((geom.b - geom.a)[:, 1:], axis=1)
        other = np.maximum(COMPONENT_CORE_WIDTHS * width, own)
        same = geom.component[:, None] == geom.component[None, :]
        core = jnp.asarray(np.where(same, own, other[None, :]))

    def influence(points):  # (M, 3) -> (M, N, 3)
        return horseshoe_velocity(points[:, None, :], a[None], b[None], far, core)

    n0 = jnp.asarray(geom.normal0)
    aic = jnp.einsum("ijk,ik->ij", influence(cp), n0)
    lu, piv = jax.scipy.linalg.lu_factor(aic)
    j = jnp.asarray
    return VortexLattice(
        a=a, b=b, mid=mid, cp=cp, normal0=n0, span_dir=j(geom.span_dir),
        hinge_axis=j(geom.hinge_axis), theta0=j(geom.theta0),
        control_gain=j(geom.control_gain), strip=j(geom.strip),
        center=j(geom.corners.mean(axis=1)), panel_weight=j(geom.panel_weight),
        strip_chord=j(geom.strip_chord), strip_width=j(geom.strip_width),
        strip_center=j(geom.strip_center), strip_normal=j(geom.strip_normal),
        strip_cd0=j(geom.strip_cd0), strip_cd2=j(geom.strip_cd2),
        strip_cl_max=j(geom.strip_cl_max), aic_lu=lu, aic_piv=piv,
        w_mid=jnp.transpose(influence(mid), (0, 2, 1)).reshape(-1, a.shape[0]),
        n_strips=geom.n_strips,
    )


def rotated_normals(vl: VortexLattice, theta):
    """Panel normals rotated by ``theta`` (N,) [rad] about the hinge axis: the direction in the
    panel's plane perpendicular to body x (positive = leading edge up / trailing edge down for a
    surface whose span runs along +y). On a swept panel this is not the swept bound vortex: an
    incidence turns the section in the x-z plane, as in AVL, so its full angle meets the
    freestream."""
    n0 = vl.normal0
    return n0 * jnp.cos(theta)[:, None] + jnp.cross(vl.hinge_axis, n0) * jnp.sin(theta)[:, None]


def solve_circulation(vl: VortexLattice, v_cp, theta):
    """Circulations (N,) that cancel the normal flow at the control points.

    ``v_cp`` (N, 3): onset velocity at the control points (freestream + slipstream) [m/s].
    """
    rhs = -jnp.sum(v_cp * rotated_normals(vl, theta), axis=-1)
    return jax.scipy.linalg.lu_solve((vl.aic_lu, vl.aic_piv), rhs)


def panel_forces(vl: VortexLattice, gamma, v_mid_onset, rho):
    """Kutta-Joukowski force on each bound leg with the local velocity (onset + induced).

    Returns (forces (N, 3) [N], local velocity at the bound midpoints (N, 3) [m/s]).
    """
    v_local = v_mid_onset + (vl.w_mid @ gamma).reshape(-1, 3)
    return rho * gamma[:, None] * jnp.cross(v_local, vl.b - vl.a), v_local


def trefftz_plane(vl: VortexLattice, gamma, rho, speed):
    """Far-field lift and induced drag in the Trefftz plane (planar wake along x).

    Each strip sheds its total circulation from its two edges; the normal wash at each strip's
    centre follows from 2-D Biot-Savart. Returns (lift [N], induced drag [N]).
    """
    n_s = vl.n_strips
    g = jax.ops.segment_sum(gamma, vl.strip, num_segments=n_s)
    first = jax.ops.segment_min(jnp.arange(gamma.shape[0]), vl.strip, num_segments=n_s)
    ya = vl.a[first][:, 1:]  # strip edges in the (y, z) plane
    yb = vl.b[first][:, 1:]
    yc = 0.5 * (ya + yb)
    ds = yb - ya
    width = jnp.linalg.norm(ds, axis=1)
    nrm = jnp.stack([-ds[:, 1], ds[:, 0]], axis=1) / width[:, None]  # x_hat cross span

    def vel(q, p):  # 2-D velocity at q of a unit vortex along +x at p
        d = q - p
        r2 = jnp.sum(d * d, axis=-1)
        return jnp.stack([-d[..., 1], d[..., 0]], axis=-1) / (2 * jnp.pi * r2[..., None])

    v = jnp.einsum("j,ijk->ik", g, vel(yc[:, None], yb[None]) - vel(yc[:, None], ya[None]))
    wn = jnp.sum(v * nrm, axis=1)
    lift = rho * speed * jnp.sum(g * width * nrm[:, 1])
    drag = -0.5 * rho * jnp.sum(g * wn * width)
    return lift, drag
