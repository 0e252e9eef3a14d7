"""Vortex-lattice kernels (Drela, *Flight Vehicle Aerodynamics*, 2014, ch. 6): horseshoe vortices
with bound legs on the panels' quarter chords, control points at three-quarter chords and trailing
legs along body +x.

The normal-wash influence matrix uses the planform normals, so it depends on the geometry alone;
its LU factors, the bound-leg velocity influences and, for a fixed lattice, the inverse stacked
with those velocities per unit normal wash are computed once in :func:`build_vortex_lattice` and
reused for every evaluation (:func:`solve_lattice`: one matrix-vector product). A lattice
rebuilt inside a geometry derivative (:meth:`vtol_aero.lattice.LatticeBuilder.lattice`) inverts
nothing: it solves through :class:`LinearSystem` (differentiated through the matrix), split into
even and odd halves on a mirror-symmetric aircraft (:class:`MirrorSystem`), and sums its induced
velocities from the horseshoes (:func:`induced_at_mid`). Incidence, camber and deflections enter
the right-hand side through rotated normals (AVL's small-angle treatment).

Singularities are guarded with a vortex core of radius ``core`` [m] applied to the perpendicular
distance, so a point on a filament gets a finite, smooth velocity; as in AVL, the core is tiny
within one component and two strip widths between components (:func:`build_vortex_lattice`).
"""

from __future__ import annotations

import dataclasses

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .exported import call_kept
from .lattice import LatticeGeometry

__all__ = [
    "VortexLattice",
    "build_vortex_lattice",
    "assemble_vortex_lattice",
    "segment_velocity",
    "horseshoe_velocity",
    "horseshoe_influence",
    "horseshoe_normal_influence",
    "horseshoe_component",
    "rotated_normals",
    "solve_circulation",
    "solve_lattice",
    "induced_at_mid",
    "LinearSystem",
    "MirrorSystem",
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
    def split(v):
        return tuple(v[..., k] for k in range(3))

    return jnp.stack(_segment_components(split(p), split(x1), split(x2), core**4), axis=-1)


def horseshoe_velocity(p, a, b, far, core):
    """Velocity at ``p`` of a unit horseshoe: from +x infinity to ``a``, ``a`` -> ``b``, ``b`` to +x
    infinity (trailing legs of length ``far``; their truncation error is O((h / far)^2))."""
    x_far = jnp.array([far, 0.0, 0.0])
    return (segment_velocity(p, a + x_far, a, core) + segment_velocity(p, a, b, core)
            + segment_velocity(p, b, b + x_far, core))


def _segment_components(p, x1, x2, core4):
    """:func:`segment_velocity` on components: ``p``, ``x1``, ``x2`` are triples of arrays that
    broadcast against each other, ``core4`` the core radius to the fourth power."""
    cx, cy, cz, k = _segment_parts(p, x1, x2, core4)
    return cx * k, cy * k, cz * k


def _segment_parts(p, x1, x2, core4):
    """:func:`_segment_components` as the cross product (cx, cy, cz) of the two arms and the
    factor k that scales it to the velocity. Every operation
    is elementwise on arrays of the broadcast shape, so XLA fuses the whole influence matrix into
    one loop (7x faster than the (M, N, 3) form at 400 panels)."""
    r1x, r1y, r1z = p[0] - x1[0], p[1] - x1[1], p[2] - x1[2]
    r2x, r2y, r2z = p[0] - x2[0], p[1] - x2[1], p[2] - x2[2]
    r0x, r0y, r0z = x2[0] - x1[0], x2[1] - x1[1], x2[2] - x1[2]
    cx = r1y * r2z - r1z * r2y
    cy = r1z * r2x - r1x * r2z
    cz = r1x * r2y - r1y * r2x
    cr2 = cx * cx + cy * cy + cz * cz
    r02 = r0x * r0x + r0y * r0y + r0z * r0z
    n1 = jnp.sqrt(r1x * r1x + r1y * r1y + r1z * r1z + 1e-30)
    n2 = jnp.sqrt(r2x * r2x + r2y * r2y + r2z * r2z + 1e-30)
    proj = r0x * (r1x / n1 - r2x / n2) + r0y * (r1y / n1 - r2y / n2) + r0z * (r1z / n1 - r2z / n2)
    k = proj / (4.0 * jnp.pi * jnp.sqrt(cr2 * cr2 + core4 * r02 * r02))
    return cx, cy, cz, k


def horseshoe_influence(points, a, b, far, core4):
    """Velocity components (vx, vy, vz), each (M, N), at ``points`` (M, 3) of the N unit
    horseshoes ``a`` -> ``b`` (N, 3) (as :func:`horseshoe_velocity`); ``core4`` is a scalar or an
    (M, N) array of core radii to the fourth power."""
    p, legs = _horseshoe_legs(points, a, b, far)
    parts = [_segment_components(p, x1, x2, core4) for x1, x2 in legs]
    return tuple(parts[0][k] + parts[1][k] + parts[2][k] for k in range(3))


def _horseshoe_legs(points, a, b, far):
    """``points`` as x, y, z columns (M, 1), and each horseshoe's three legs (from far
    downstream to ``a``, ``a`` to ``b``, ``b`` to far downstream) as pairs of x, y, z rows
    (1, N)."""
    p = tuple(points[:, k][:, None] for k in range(3))
    a_ = tuple(a[:, k][None, :] for k in range(3))
    b_ = tuple(b[:, k][None, :] for k in range(3))
    a_far = (a_[0] + far, a_[1], a_[2])
    b_far = (b_[0] + far, b_[1], b_[2])
    return p, ((a_far, a_), (a_, b_), (b_, b_far))


def _horseshoe_sum(points, a, b, far, core4, project):
    """``project((cx, cy, cz)) * k`` summed over each horseshoe's three legs: (M, N)."""
    p, legs = _horseshoe_legs(points, a, b, far)
    total = 0.0
    for x1, x2 in legs:
        cx, cy, cz, k = _segment_parts(p, x1, x2, core4)
        total = total + project((cx, cy, cz)) * k
    return total


def horseshoe_normal_influence(points, normals, a, b, far, core4):
    """The component (M, N) along ``normals`` (M, 3) at ``points`` (M, 3) of the velocity of the
    N unit horseshoes (:func:`horseshoe_influence` dotted with the normals), written as one
    expression: XLA computes it in one loop over the matrix. Summed from the legs' separate
    components instead, it kept an (M, N) array per leg and component, about 23 MB a call at 400
    panels, whose fresh pages cost more than the arithmetic (benchmarks/bench_geometry.py)."""
    n = tuple(normals[:, k][:, None] for k in range(3))
    return _horseshoe_sum(points, a, b, far, core4,
                          lambda c: c[0] * n[0] + c[1] * n[1] + c[2] * n[2])


def horseshoe_component(points, a, b, far, core4, axis: int):
    """One velocity component (M, N) (``axis`` 0, 1, 2: x, y, z) of :func:`horseshoe_influence`,
    written as one expression (see :func:`horseshoe_normal_influence`)."""
    return _horseshoe_sum(points, a, b, far, core4, lambda c: c[axis])


class LinearSystem(eqx.Module):
    """A square linear system solved with LU factors of its matrix, differentiated through the
    matrix itself: the factors are of ``stop_gradient(matrix)`` and the solve is a
    ``jax.lax.custom_linear_solve``, so a derivative of the solution costs a product with the
    matrix's derivative and one more solve with the same factors (O(N^2) a direction), where
    differentiating the factorisation costs O(N^3) a direction (as ``jnp.linalg.solve`` does)."""

    matrix: jax.Array  # (n, n)
    # (n, n) packed L (unit diagonal) and U of matrix.T[perm]: the transpose is factorised, as
    # LAPACK wants its matrix in column-major order and the matrix is computed row-major; asked
    # for the matrix itself, XLA computed it column-major, which split its derivative's fused
    # loop in two dozen pieces (a geometry derivative 2-3 times slower)
    lu: jax.Array
    perm: jax.Array  # (n,) int

    @staticmethod
    def of(matrix) -> LinearSystem:
        lu, _, perm = jax.lax.linalg.lu(jax.lax.stop_gradient(matrix).T)
        return LinearSystem(matrix=matrix, lu=lu, perm=perm)

    def _lu_solve(self, rhs, transpose: bool):
        """``matrix @ x = rhs`` (or ``matrix.T @ x = rhs``) with the factors of B = matrix.T,
        B[perm] = L U."""
        tri = jax.lax.linalg.triangular_solve
        b = rhs[:, None]
        if transpose:  # B x = b: L U x = b[perm]
            y = tri(self.lu, b[self.perm], left_side=True, lower=True, unit_diagonal=True)
            return tri(self.lu, y, left_side=True, lower=False)[:, 0]
        # B^T = U^T L^T P: U^T z = b, L^T w = z, x[perm] = w
        z = tri(self.lu, b, left_side=True, lower=False, transpose_a=True)
        w = tri(self.lu, z, left_side=True, lower=True, transpose_a=True, unit_diagonal=True)
        return jnp.zeros_like(rhs).at[self.perm].set(w[:, 0])

    def solve(self, rhs):
        """The solution of ``matrix @ x = rhs`` for one right-hand side (n,) (``jax.vmap`` it
        for several)."""
        return jax.lax.custom_linear_solve(
            lambda x: self.matrix @ x, rhs, solve=lambda _, b: self._lu_solve(b, False),
            transpose_solve=lambda _, b: self._lu_solve(b, True))


class MirrorSystem(eqx.Module):
    """The lattice of a mirror-symmetric aircraft (every surface mirrored, or in the plane of
    symmetry, as a fin) split into its even and odd parts: two systems of about half the size,
    so a quarter of the factorisation and half of the influence matrix to build.

    Reflected in y = 0, panel ``pair[p]`` is panel ``image[p]`` with its bound leg reversed, and
    a ``centre`` panel (in the plane) is itself; the influence matrix commutes with that signed
    permutation (A[m(i), m(j)] = s_i s_j A[i, j], s = -1 on the centre panels, whose horseshoes
    reflect onto themselves with the opposite sense). An even circulation (equal on a pair, zero
    in the plane) answers the even part of the normal wash, an odd one (opposite on a pair,
    free in the plane) the odd part; their sum solves the full system exactly, for any onset
    flow (sideslip, roll rate, differential deflections)."""

    pair: jax.Array  # (K,) int
    image: jax.Array  # (K,) int
    centre: jax.Array  # (F,) int
    even: LinearSystem  # (K, K)
    odd: LinearSystem  # (K + F, K + F)

    def solve(self, rhs):
        k = self.pair.shape[0]
        r_p, r_i = rhs[self.pair], rhs[self.image]
        g_even = self.even.solve(0.5 * (r_p + r_i))
        g_odd = self.odd.solve(jnp.concatenate([0.5 * (r_p - r_i), rhs[self.centre]]))
        return (jnp.zeros_like(rhs).at[self.pair].set(g_even + g_odd[:k])
                .at[self.image].set(g_even - g_odd[:k]).at[self.centre].set(g_odd[k:]))

    @property
    def rows(self):
        """The panels whose equations and velocities are computed (the rest are reflections)."""
        return jnp.concatenate([self.pair, self.centre])

    def reflected(self, gamma):
        """The circulation whose velocity at a point is the reflection of ``gamma``'s at the
        point's image: pairs swapped, the plane's panels reversed."""
        return (gamma.at[self.pair].set(gamma[self.image]).at[self.image].set(gamma[self.pair])
                .at[self.centre].set(-gamma[self.centre]))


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
    # (N, N) LU factors of the normal-wash influence matrix and their pivots: None on a lattice
    # rebuilt in a derivative, which solves with ``system`` instead
    aic_lu: jax.Array | None
    aic_piv: jax.Array | None
    # (3N, N): row k N + i = velocity component k at bound midpoint i per unit circulation j (a
    # plain matrix, so an evaluation is one matrix-vector product); None on a rebuilt lattice,
    # whose induced velocities are summed from the horseshoes at each solve (one pass over the
    # panels instead of three matrices to build for one product)
    w_mid: jax.Array | None
    n_strips: int = eqx.field(static=True)
    # (4N, N), for a lattice whose geometry stays fixed (None for one rebuilt in a derivative):
    # rows 0..N-1 the influence matrix's inverse (circulation per unit normal wash), rows N..4N-1
    # w_mid times it (velocity at the bound midpoints, x y z blocks). A solve is then one
    # matrix-vector product instead of two triangular solves and a second product, and jax's
    # lu_solve, which turns the pivots into a permutation with an N-step loop at every call, is
    # not run (a third of the model's value + Jacobian time, benchmarks/bench_lowfi.py)
    response: jax.Array | None = None
    # a rebuilt lattice's system (:class:`LinearSystem`, or :class:`MirrorSystem` for a
    # mirror-symmetric aircraft) and what the induced velocities are summed with
    system: LinearSystem | MirrorSystem | None = None
    far: jax.Array | None = None  # trailing-leg length [m]
    core_own: jax.Array | None = None  # core radius [m] between panels of one component
    core_other: jax.Array | None = None  # (N,) core radius of each sending panel seen elsewhere
    component: jax.Array | None = None  # (N,) int


# AVL's inter-component vortex core (its VRCOREW default): a vortex of one component seen from
# another's control point has a core of this many of the sending strip's widths, so a trailing leg
# that passes next to another surface's control point (a tail in the wing's plane, a fin root on a
# tail plane) does not give that surface a near-singular, mesh-dependent load
COMPONENT_CORE_WIDTHS = 2.0


def build_vortex_lattice(geom: LatticeGeometry, core: float | None = None) -> VortexLattice:
    """Assemble and factorise the influence matrix once for a lattice geometry, and keep its
    inverse for the evaluations that follow (see :func:`assemble_vortex_lattice`)."""
    arrays = {k: np.asarray(getattr(geom, k)) for k in _ARRAY_FIELDS}
    if arrays["strip_chord"].shape[0] != geom.n_strips:  # _assemble_parts reads it off the shape
        raise ValueError(f"lattice geometry: {arrays['strip_chord'].shape[0]} strip chords for "
                         f"{geom.n_strips} strips; expected one a strip (a LatticeGeometry bug).")
    # compiled once per panel count (run eagerly, its many small operations cost more), and its
    # traced program kept between runs where vtol_aero.exported is on (its trace and lowering
    # were about 0.45 s of a low-fidelity model's 0.73 s construction, with the program cached)
    parts = call_kept(_assemble_parts, f"vtol_aero.vlm lattice {geom.n_strips} {core is None}",
                      arrays, np.asarray(geom.strip), np.asarray(geom.component),
                      *(() if core is None else (np.asarray(core, dtype=float),)))
    return VortexLattice(**dict(zip(_LATTICE_FIELDS, parts)), n_strips=int(geom.n_strips))


# the array fields of LatticeGeometry that assemble_vortex_lattice reads
_ARRAY_FIELDS = ("a", "b", "cp", "normal0", "span_dir", "hinge_axis", "theta0", "control_gain",
                 "panel_weight", "corners", "strip_chord", "strip_width", "strip_center",
                 "strip_normal", "strip_cd0", "strip_cd2", "strip_cl_max")


def assemble_vortex_lattice(arrays: dict, strip, component, n_strips: int,
                            core=None, inverse: bool = False, mirror=None) -> VortexLattice:
    """Assemble and factorise the influence matrix of a lattice's arrays (pure JAX in the arrays:
    jit it, differentiate it; ``strip`` and ``component`` (N,) are fixed integer arrays).

    ``core`` [m], if given, is one core radius for every pair of panels. By default a panel sees
    the vortices of its own component with a core of 1 % of the shortest bound leg, and those of
    another component with :data:`COMPONENT_CORE_WIDTHS` times the sending strip's width in the
    y-z plane (AVL's rule, ``avl_doc.txt``: "AVL relaxes this requirement by employing a finite
    core size for each vortex on a surface which is influencing a control point in another
    surface").

    ``inverse=True`` also keeps the influence matrix's inverse and the bound-midpoint velocities
    per unit normal wash (:attr:`VortexLattice.response`), for a lattice that many solves will
    share. Without it (a lattice rebuilt for each solve, in a derivative), nothing is inverted:
    the influence matrix is factorised once, solved through :class:`LinearSystem` (derivatives
    O(N^2) a direction), and the induced velocities are summed from the horseshoes when a solve
    asks for them. ``mirror``, ``(pair, image, centre)`` index arrays of a mirror-symmetric
    lattice (:attr:`vtol_aero.lattice.LatticeBuilder.mirror`), then splits that system in two
    (:class:`MirrorSystem`); the arrays must keep the symmetry (the builder's do)."""
    j = jnp.asarray
    a, b, cp = j(arrays["a"]), j(arrays["b"]), j(arrays["cp"])
    mid = 0.5 * (a + b)
    pts = jnp.concatenate([a, b])
    # trailing legs 1000 lattice sizes long (a constant of the derivatives)
    far = 1.0e3 * jax.lax.stop_gradient(jnp.max(jnp.ptp(pts, axis=0)))
    if core is None:
        leg = b - a
        own = 0.01 * jnp.min(jnp.sqrt(jnp.sum(leg * leg, axis=1)))
        width = jnp.sqrt(jnp.sum(leg[:, 1:] ** 2, axis=1))
        other = jnp.maximum(COMPONENT_CORE_WIDTHS * width, own)
        component = jnp.asarray(component)
        same = component[:, None] == component[None, :]
        core4 = jnp.where(same, own**4, other[None, :] ** 4)
    else:
        own = jnp.asarray(core, dtype=float)
        other = jnp.full(a.shape[0], own)
        core4 = own**4

    n0 = j(arrays["normal0"])
    lu = piv = w_mid = response = system = None
    if inverse:
        aic = horseshoe_normal_influence(cp, n0, a, b, far, core4)
        lu, piv = jax.scipy.linalg.lu_factor(aic)
        # (3N, N), x y z blocks
        w_mid = jnp.concatenate([horseshoe_component(mid, a, b, far, core4, c)
                                 for c in range(3)])
        inv = jax.scipy.linalg.lu_solve((lu, piv), jnp.eye(aic.shape[0]))
        response = jnp.concatenate([inv, w_mid @ inv])
    elif mirror is None:
        system = LinearSystem.of(horseshoe_normal_influence(cp, n0, a, b, far, core4))
    else:
        pair, image, centre = (np.asarray(m, dtype=np.int32) for m in mirror)
        rows = np.concatenate([pair, centre])
        cols = np.concatenate([pair, image, centre])
        k = pair.shape[0]
        comp = jnp.asarray(component)
        c4 = (core4 if core is not None else
              jnp.where(comp[rows][:, None] == comp[cols][None, :], own**4,
                        other[cols][None, :] ** 4))
        m = horseshoe_normal_influence(cp[rows], n0[rows], a[cols], b[cols], far, c4)
        system = MirrorSystem(
            pair=jnp.asarray(pair), image=jnp.asarray(image), centre=jnp.asarray(centre),
            even=LinearSystem.of(m[:k, :k] + m[:k, k:2 * k]),
            odd=LinearSystem.of(jnp.concatenate([m[:, :k] - m[:, k:2 * k], m[:, 2 * k:]],
                                                axis=1)))
    return VortexLattice(
        a=a, b=b, mid=mid, cp=cp, normal0=n0, span_dir=j(arrays["span_dir"]),
        hinge_axis=j(arrays["hinge_axis"]), theta0=j(arrays["theta0"]),
        control_gain=j(arrays["control_gain"]), strip=j(strip),
        center=j(arrays["corners"]).mean(axis=1), panel_weight=j(arrays["panel_weight"]),
        strip_chord=j(arrays["strip_chord"]), strip_width=j(arrays["strip_width"]),
        strip_center=j(arrays["strip_center"]), strip_normal=j(arrays["strip_normal"]),
        strip_cd0=j(arrays["strip_cd0"]), strip_cd2=j(arrays["strip_cd2"]),
        strip_cl_max=j(arrays["strip_cl_max"]), aic_lu=lu, aic_piv=piv,
        w_mid=w_mid,
        n_strips=int(n_strips),
        response=response,
        system=system, far=far, core_own=own, core_other=other,
        component=jnp.asarray(component, dtype=jnp.int32),
    )


# a fixed lattice's fields as a tuple (what a kept traced program returns; n_strips is static)
# (and the system, which only a lattice rebuilt in a derivative has)
_LATTICE_FIELDS = tuple(f.name for f in dataclasses.fields(VortexLattice)
                        if f.name not in ("n_strips", "system"))


@jax.jit
def _assemble_parts(arrays, strip, component, core=None):
    n_strips = arrays["strip_chord"].shape[0]  # a static shape (geom.n_strips: the strip count)
    vl = assemble_vortex_lattice(arrays, strip, component, n_strips, core=core, inverse=True)
    return tuple(getattr(vl, k) for k in _LATTICE_FIELDS)


def rotated_normals(vl: VortexLattice, theta):
    """Panel normals rotated by ``theta`` (N,) [rad] about the hinge axis: the direction in the
    panel's plane perpendicular to body x (positive = leading edge up / trailing edge down for a
    surface whose span runs along +y). On a swept panel this is not the swept bound vortex: an
    incidence turns the section in the x-z plane, as in AVL, so its full angle meets the
    freestream."""
    n0 = vl.normal0
    return n0 * jnp.cos(theta)[:, None] + jnp.cross(vl.hinge_axis, n0) * jnp.sin(theta)[:, None]


def _normal_wash(vl: VortexLattice, v_cp, theta):
    n = rotated_normals(vl, theta)
    # the dot product written out: as a sum over the last axis, XLA made it a separate
    # contraction that took an eighth of the model's value + Jacobian time
    return -(v_cp[..., 0] * n[..., 0] + v_cp[..., 1] * n[..., 1] + v_cp[..., 2] * n[..., 2])


def _circulation(vl: VortexLattice, rhs):
    if vl.response is not None:
        return vl.response[: rhs.shape[-1]] @ rhs
    if vl.system is not None:
        return vl.system.solve(rhs)
    return jax.scipy.linalg.lu_solve((vl.aic_lu, vl.aic_piv), rhs)


def solve_circulation(vl: VortexLattice, v_cp, theta):
    """Circulations (N,) that cancel the normal flow at the control points.

    ``v_cp`` (N, 3): onset velocity at the control points (freestream + slipstream) [m/s].
    """
    return _circulation(vl, _normal_wash(vl, v_cp, theta))


def induced_at_mid(vl: VortexLattice, gamma):
    """Velocity (N, 3) that circulations ``gamma`` (N,) induce at the bound-leg midpoints [m/s]:
    the stored matrix of a fixed lattice, or, on a rebuilt one, summed from the horseshoes in one
    pass (on a mirrored lattice only at the rows of :class:`MirrorSystem`, the images reflected).
    """
    if vl.w_mid is not None:
        return (vl.w_mid @ gamma).reshape(3, -1).T
    n = gamma.shape[0]
    mirror = vl.system if isinstance(vl.system, MirrorSystem) else None
    rows = jnp.arange(n) if mirror is None else mirror.rows
    weights = (gamma[:, None] if mirror is None
               else jnp.stack([gamma, mirror.reflected(gamma)], axis=1))
    same = vl.component[rows][:, None] == vl.component[None, :]
    core4 = jnp.where(same, vl.core_own**4, vl.core_other[None, :] ** 4)
    v = _horseshoe_sums(vl.mid[rows], vl.a, vl.b, vl.far, core4, weights)  # (M, 3, k)
    if mirror is None:
        return v[:, :, 0]
    k = mirror.pair.shape[0]
    flip = jnp.array([1.0, -1.0, 1.0])
    return (jnp.zeros((n, 3), v.dtype).at[rows].set(v[:, :, 0])
            .at[mirror.image].set(v[:k, :, 1] * flip))


def _horseshoe_sums(points, a, b, far, core4, weights):
    """Velocities (M, 3, k) at ``points`` (M, 3) of the N horseshoes weighted by each column of
    ``weights`` (N, k): the three components share each leg's cross product and factor."""
    p, legs = _horseshoe_legs(points, a, b, far)
    tx = ty = tz = 0.0
    for x1, x2 in legs:
        cx, cy, cz, k = _segment_parts(p, x1, x2, core4)
        tx, ty, tz = tx + cx * k, ty + cy * k, tz + cz * k
    return jnp.stack([tx @ weights, ty @ weights, tz @ weights], axis=1)


def solve_lattice(vl: VortexLattice, v_cp, theta):
    """Circulations (N,) as :func:`solve_circulation`, and the velocity (N, 3) they induce at the
    bound-leg midpoints [m/s] (what :func:`panel_forces` adds to the onset velocity). With a
    fixed lattice's :attr:`VortexLattice.response`, both come from one matrix-vector product."""
    rhs = _normal_wash(vl, v_cp, theta)
    n = rhs.shape[-1]
    if vl.response is not None:
        out = vl.response @ rhs
        return out[:n], out[n:].reshape(3, n).T
    gamma = _circulation(vl, rhs)
    return gamma, induced_at_mid(vl, gamma)


def panel_forces(vl: VortexLattice, gamma, v_mid_onset, rho, v_induced=None):
    """Kutta-Joukowski force on each bound leg with the local velocity (onset + induced).

    ``v_induced`` (N, 3): the lattice's own velocity at the bound midpoints, if already known
    (:func:`solve_lattice`); by default it is computed from ``gamma``.
    Returns (forces (N, 3) [N], local velocity at the bound midpoints (N, 3) [m/s]).
    """
    if v_induced is None:
        v_induced = induced_at_mid(vl, gamma)
    v_local = v_mid_onset + v_induced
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
