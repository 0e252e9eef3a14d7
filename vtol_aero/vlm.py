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
velocities from the horseshoes (:func:`induced_at_mid`), each trailing leg that two adjacent strips
share summed once (:class:`Wake`). Incidence, camber and deflections enter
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
    "Wake",
    "wake_normal_influence",
    "wake_velocity",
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


class WakeGroup(eqx.Module):
    """The rows of one component in a :class:`Wake` (index arrays; see there)."""

    comp: int = eqx.field(static=True)
    rows: jax.Array  # (M_g,) positions in the wake's rows of this component's points
    nodes: jax.Array  # (P_g,) the component's trailing-leg origins (node ids)
    other: jax.Array  # (O_g,) the panels of the other components
    # (N_cols,) each column's two trailing legs as positions in the group's legs: its
    # component's nodes, then the other panels' ``a`` ends, then their ``b`` ends
    a_leg: jax.Array
    b_leg: jax.Array
    own: jax.Array  # (M_g, 1) each row's own panel as a column (-1 if it is not one)


class Wake(eqx.Module):
    """How a rebuilt lattice sums its trailing legs: each shared leg once, per component.

    Within a surface's half, the horseshoe of strip s and the one of strip s + 1 at the same
    chordwise position leave their common corner with two coincident trailing legs of opposite
    sense, so the two legs are one vortex of the difference of the circulations: the velocity at
    a point of the same component (the same vortex core, :func:`assemble_vortex_lattice`) comes
    from N bound legs and about N trailing legs, where separate horseshoes have 2N. Between
    components each horseshoe keeps its own legs, as their cores differ (the sending strip's
    width). ``node_src`` places each trailing-leg origin (a node) as an index into
    ``concat([a, b])``; ``cols`` are the panels summed, in the order of the influence matrix's
    columns; ``order`` puts the groups' rows back in the order the wake was made for."""

    node_src: jax.Array  # (P,) int
    cols: jax.Array  # (N_cols,) int
    groups: tuple[WakeGroup, ...]
    order: jax.Array  # (M,) int

    @staticmethod
    def plan(component, nodes, rows, cols) -> Wake:
        """The wake of the panels ``cols`` seen at the panels ``rows`` (static integer arrays);
        ``nodes`` = (a_node, b_node, node_src) of :attr:`vtol_aero.lattice.LatticeBuilder.nodes`
        (each panel's two nodes), or None for a node of each horseshoe corner (no merging)."""
        component = np.asarray(component)
        n = component.shape[0]
        if nodes is None:
            nodes = (np.arange(n), n + np.arange(n), np.arange(2 * n))
        a_node, b_node, node_src = (np.asarray(x, dtype=np.int32) for x in nodes)
        rows, cols = np.asarray(rows, dtype=np.int32), np.asarray(cols, dtype=np.int32)
        where = np.full(n, -1, np.int32)
        where[cols] = np.arange(cols.shape[0])
        groups, placed = [], []
        for comp in np.unique(component[rows]):
            r = np.flatnonzero(component[rows] == comp).astype(np.int32)
            same = component[cols] == comp
            ids = np.unique(np.concatenate([a_node[cols[same]], b_node[cols[same]]]))
            other = np.flatnonzero(component != comp).astype(np.int32)
            slot = np.full(n, -1, np.int32)
            slot[other] = np.arange(other.shape[0])
            p_g, o_g = ids.shape[0], other.shape[0]
            a_leg = np.where(same, np.searchsorted(ids, a_node[cols]), p_g + slot[cols])
            b_leg = np.where(same, np.searchsorted(ids, b_node[cols]), p_g + o_g + slot[cols])
            j = jnp.asarray
            groups.append(WakeGroup(
                comp=int(comp), rows=j(r), nodes=j(ids), other=j(other),
                a_leg=j(a_leg.astype(np.int32)), b_leg=j(b_leg.astype(np.int32)),
                own=j(where[rows[r]][:, None])))
            placed.append(r)
        order = np.empty(rows.shape[0], np.int32)
        order[np.concatenate(placed)] = np.arange(rows.shape[0])
        return Wake(node_src=jnp.asarray(node_src), cols=jnp.asarray(cols),
                    groups=tuple(groups), order=jnp.asarray(order))

    def legs(self, g: WakeGroup, a, b, own4, other4):
        """Group ``g``'s trailing-leg origins (L, 3) and their cores^4 (1, L)."""
        nodes_xyz = jnp.concatenate([a, b])[self.node_src][g.nodes]
        xyz = jnp.concatenate([nodes_xyz, a[g.other], b[g.other]])
        c_other = other4[g.other]
        core4 = jnp.concatenate([jnp.broadcast_to(own4, g.nodes.shape), c_other, c_other])
        return xyz, core4[None, :]


def _row(v):
    return tuple(v[:, k][None, :] for k in range(3))


def _trailing(x, far):
    """A trailing leg's two ends as component rows: from ``x`` (K, 3) to ``far`` downstream."""
    x1 = _row(x)
    return x1, (x1[0] + far, x1[1], x1[2])


def wake_normal_influence(wake: Wake, points, normals, a, b, far, own4, other4, component):
    """The normal-wash influence matrix (M, N_cols) of :class:`Wake` ``wake``: at ``points`` and
    ``normals`` (M, 3), the wake's rows, of the horseshoes ``a`` -> ``b`` (N, 3) in the order of
    its columns; ``own4`` the core^4 within a component, ``other4`` (N,) each panel's core^4
    seen from another, ``component`` (N,) each panel's. :func:`horseshoe_normal_influence` with
    the shared trailing legs summed once."""
    ac, bc = _row(a[wake.cols]), _row(b[wake.cols])
    blocks = []
    for g in wake.groups:
        p = tuple(points[g.rows, k][:, None] for k in range(3))
        nrm = tuple(normals[g.rows, k][:, None] for k in range(3))

        def proj(x1, x2, core4, p=p, nrm=nrm):
            cx, cy, cz, k = _segment_parts(p, x1, x2, core4)
            return (cx * nrm[0] + cy * nrm[1] + cz * nrm[2]) * k

        core_b = jnp.where(component[wake.cols] == g.comp, own4, other4[wake.cols])
        xyz, core_t = wake.legs(g, a, b, own4, other4)
        t = proj(*_trailing(xyz, far), core_t)
        blocks.append(proj(ac, bc, core_b[None, :]) + t[:, g.b_leg] - t[:, g.a_leg])
    return jnp.concatenate(blocks)[wake.order]


def wake_velocity(wake: Wake, mid, a, b, far, own4, other4, component, weights):
    """Velocities (M, 3, k) at ``mid`` (M, 3), the bound-leg midpoints of the wake's rows, of
    its horseshoes weighted by each column of ``weights`` (N_cols, k); a row's own bound leg,
    which passes through its midpoint, gives it nothing.

    Each leg's velocity is its factor k times the cross product of its arms, which is linear in
    the point: (p - x1) x (p - x2) = x1 x x2 - p x (x2 - x1), and for a trailing leg along +x
    of length far from x, far (0, -(p_z - x_z), p_y - x_y). So the sums over the legs are
    matrix products of the factors alone (an (M, legs) array; the legs' cross products are not
    kept) with a few weighted columns of the legs' ends."""
    kw = weights.shape[1]
    ac, bc = a[wake.cols], b[wake.cols]
    bound_rhs = jnp.concatenate([jnp.cross(ac, bc)[:, :, None] * weights[:, None, :],
                                 (bc - ac)[:, :, None] * weights[:, None, :]], axis=1)
    bound_rhs = bound_rhs.reshape(ac.shape[0], 6 * kw)
    cols = jnp.arange(ac.shape[0])[None, :]
    out = []
    for g in wake.groups:
        pts = mid[g.rows]
        p = tuple(pts[:, k][:, None] for k in range(3))
        core_b = jnp.where(component[wake.cols] == g.comp, own4, other4[wake.cols])
        k_bound = _segment_parts(p, _row(ac), _row(bc), core_b[None, :])[3]
        # a point on a bound leg (its own, at the midpoint) gets nothing from it: the cross
        # product is zero there, but its expansion leaves a rounding error of |a| |b| eps, which
        # the core's large factor would make 1e-9 of the velocities
        k_bound = jnp.where(cols == g.own, 0.0, k_bound)
        s = (k_bound @ bound_rhs).reshape(-1, 2, 3, kw)
        v = s[:, 0] - jnp.cross(pts[:, :, None], s[:, 1], axisa=1, axisb=1, axisc=1)
        # trailing legs, each with its net circulation: a node of the group's component
        # gathers its two horseshoes', the other components' legs are their own
        xyz, core_t = wake.legs(g, a, b, own4, other4)
        sigma = (jnp.zeros((xyz.shape[0], kw), weights.dtype)
                 .at[g.b_leg].add(weights).at[g.a_leg].add(-weights))
        rhs = jnp.concatenate([sigma, sigma * xyz[:, 1:2], sigma * xyz[:, 2:3]], axis=1)
        t = (_segment_parts(p, *_trailing(xyz, far), core_t)[3] @ rhs).reshape(-1, 3, kw)
        vy = -far * (p[2] * t[:, 0] - t[:, 2])
        vz = far * (p[1] * t[:, 0] - t[:, 1])
        out.append(v + jnp.stack([jnp.zeros_like(vy), vy, vz], axis=1))
    return jnp.concatenate(out)[wake.order]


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
    # whose induced velocities are summed from the horseshoes at each solve (``wake``:
    # wake_velocity, instead of three matrices to build for one product)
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
    wake: Wake | None = None  # a rebuilt lattice's trailing legs, as its induced velocities sum
    # (N,) bool where a surface sheds no wake (AVL's NOWAKE): the rows whose equation is a
    # strip's zero total circulation, so their right-hand side is zero (None: every row is flow
    # tangency)
    zero_sum: jax.Array | None = None


# AVL's inter-component vortex core (its VRCOREW default): a vortex of one component seen from
# another's control point has a core of this many of the sending strip's widths, so a trailing leg
# that passes next to another surface's control point (a tail in the wing's plane, a fin root on a
# tail plane) does not give that surface a near-singular, mesh-dependent load
COMPONENT_CORE_WIDTHS = 2.0


def build_vortex_lattice(geom: LatticeGeometry, core: float | None = None) -> VortexLattice:
    """Assemble and factorise the influence matrix once for a lattice geometry, and keep its
    inverse for the evaluations that follow (see :func:`assemble_vortex_lattice`)."""
    arrays = {k: np.asarray(getattr(geom, k)) for k in _ARRAY_FIELDS}
    if geom.zero_sum is not None:  # a surface with no wake (AVL's NOWAKE)
        arrays["zero_sum"] = np.asarray(geom.zero_sum, dtype=bool)
    if arrays["strip_chord"].shape[0] != geom.n_strips:  # _assemble_parts reads it off the shape
        raise ValueError(f"lattice geometry: {arrays['strip_chord'].shape[0]} strip chords for "
                         f"{geom.n_strips} strips; expected one a strip (a LatticeGeometry bug).")
    # compiled once per panel count (run eagerly, its many small operations cost more), and its
    # traced program kept between runs where vtol_aero.exported is on (its trace and lowering
    # were about 0.45 s of a low-fidelity model's 0.73 s construction, with the program cached)
    parts = call_kept(_assemble_parts, f"vtol_aero.vlm lattice {geom.n_strips} {core is None}",
                      arrays, np.asarray(geom.strip), np.asarray(geom.component),
                      *(() if core is None else (np.asarray(core, dtype=float),)))
    zero_sum = arrays.get("zero_sum")
    return VortexLattice(**dict(zip(_LATTICE_FIELDS, parts)), n_strips=int(geom.n_strips),
                         zero_sum=None if zero_sum is None else jnp.asarray(zero_sum))


# the array fields of LatticeGeometry that assemble_vortex_lattice reads
_ARRAY_FIELDS = ("a", "b", "cp", "normal0", "span_dir", "hinge_axis", "theta0", "control_gain",
                 "panel_weight", "corners", "strip_chord", "strip_width", "strip_center",
                 "strip_normal", "strip_cd0", "strip_cd2", "strip_cl_max")


def assemble_vortex_lattice(arrays: dict, strip, component, n_strips: int,
                            core=None, inverse: bool = False, mirror=None,
                            nodes=None) -> VortexLattice:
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
    (:class:`MirrorSystem`); the arrays must keep the symmetry (the builder's do). ``nodes``,
    ``(a_node, b_node, node_src)`` of :attr:`vtol_aero.lattice.LatticeBuilder.nodes`, lets a
    rebuilt lattice sum each trailing leg that adjacent strips share once (:class:`Wake`; the
    same velocities to rounding, about half the trailing legs); ``component`` must then be a
    concrete (numpy) array, as the builder's is.

    ``arrays["zero_sum"]`` (N,) bool, where given, marks the rows whose equation is their
    strip's zero total circulation instead of flow tangency (a surface that sheds no wake,
    AVL's NOWAKE: its strips carry no net circulation, so no trailing vortex leaves them, and
    the strip's last panel gives up its tangency condition for it). Checked against AVL on its
    737 sample (docs/avl.md)."""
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
    else:
        own = jnp.asarray(core, dtype=float)
        other = jnp.full(a.shape[0], own)

    n0 = j(arrays["normal0"])
    lu = piv = w_mid = response = system = wake = None
    zero_sum = arrays.get("zero_sum")
    if zero_sum is not None:
        zero_sum = jnp.asarray(zero_sum, dtype=bool)
        strip_j = jnp.asarray(strip)
        same_strip = strip_j[:, None] == strip_j[None, :]
    if inverse:
        comp = jnp.asarray(component)
        core4 = (jnp.where(comp[:, None] == comp[None, :], own**4, other[None, :] ** 4)
                 if core is None else own**4)
        aic = horseshoe_normal_influence(cp, n0, a, b, far, core4)
        if zero_sum is not None:
            aic = jnp.where(zero_sum[:, None], same_strip.astype(aic.dtype), aic)
        lu, piv = jax.scipy.linalg.lu_factor(aic)
        # (3N, N), x y z blocks
        w_mid = jnp.concatenate([horseshoe_component(mid, a, b, far, core4, c)
                                 for c in range(3)])
        inv = jax.scipy.linalg.lu_solve((lu, piv), jnp.eye(aic.shape[0]))
        response = jnp.concatenate([inv, w_mid @ inv])
    else:
        comp = np.asarray(component)
        n = comp.shape[0]
        if mirror is None:
            rows = cols = np.arange(n)
        else:
            pair, image, centre = (np.asarray(m, dtype=np.int32) for m in mirror)
            rows = np.concatenate([pair, centre])
            cols = np.concatenate([pair, image, centre])
        m = wake_normal_influence(Wake.plan(comp, nodes, rows, cols), cp[rows], n0[rows],
                                  a, b, far, own**4, other**4, jnp.asarray(comp))
        if zero_sum is not None:
            m = jnp.where(zero_sum[rows][:, None], same_strip[rows][:, cols].astype(m.dtype), m)
        wake = Wake.plan(comp, nodes, rows, np.arange(n))
    if mirror is None and not inverse:
        system = LinearSystem.of(m)
    elif not inverse:
        k = pair.shape[0]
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
        component=jnp.asarray(component, dtype=jnp.int32), wake=wake,
        zero_sum=zero_sum,
    )


# a fixed lattice's fields as a tuple (what a kept traced program returns; n_strips is static)
# (and the system, which only a lattice rebuilt in a derivative has; zero_sum, a constant of the
# geometry that build_vortex_lattice passes itself, is None on most aircraft, which an exported
# program cannot return)
_LATTICE_FIELDS = tuple(f.name for f in dataclasses.fields(VortexLattice)
                        if f.name not in ("n_strips", "system", "zero_sum"))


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
    rhs = -(v_cp[..., 0] * n[..., 0] + v_cp[..., 1] * n[..., 1] + v_cp[..., 2] * n[..., 2])
    if vl.zero_sum is not None:  # the zero-circulation rows of a surface with no wake
        rhs = jnp.where(vl.zero_sum, 0.0, rhs)
    return rhs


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
    the stored matrix of a fixed lattice, or, on a rebuilt one, summed from the horseshoes
    (:func:`wake_velocity`; on a mirrored lattice only at the rows of :class:`MirrorSystem`, the
    images reflected)."""
    if vl.w_mid is not None:
        return (vl.w_mid @ gamma).reshape(3, -1).T
    n = gamma.shape[0]
    mirror = vl.system if isinstance(vl.system, MirrorSystem) else None
    rows = jnp.arange(n) if mirror is None else mirror.rows
    weights = (gamma[:, None] if mirror is None
               else jnp.stack([gamma, mirror.reflected(gamma)], axis=1))
    v = wake_velocity(vl.wake, vl.mid[rows], vl.a, vl.b, vl.far, vl.core_own**4,
                      vl.core_other**4, vl.component, weights)  # (M, 3, k)
    if mirror is None:
        return v[:, :, 0]
    k = mirror.pair.shape[0]
    flip = jnp.array([1.0, -1.0, 1.0])
    return (jnp.zeros((n, 3), v.dtype).at[rows].set(v[:, :, 0])
            .at[mirror.image].set(v[:k, :, 1] * flip))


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

    Each strip sheds its total circulation from the two ends of its last (aftmost) bound leg;
    the normal wash is taken at the strip's control point (its spanwise station, which on a
    non-uniform spacing is not the strip's middle) from 2-D Biot-Savart. As in AVL's
    ``TPFORC``, a trailing vortex of another component is seen through a core of
    :data:`COMPONENT_CORE_WIDTHS` of its strip's width in the (y, z) plane (the R^4 kernel), and
    one of the same component through none: a tail whose wake lies on the wing's (a tail plane in
    the wing's plane) then does not meet the wing's trailing vortices at a near-singular
    distance. Returns (lift [N], induced drag [N]).
    """
    n_s = vl.n_strips
    g = jax.ops.segment_sum(gamma, vl.strip, num_segments=n_s)
    last = jax.ops.segment_max(jnp.arange(gamma.shape[0]), vl.strip, num_segments=n_s)
    ya = vl.a[last][:, 1:]  # strip edges in the (y, z) plane
    yb = vl.b[last][:, 1:]
    yc = vl.cp[last][:, 1:]
    ds = yb - ya
    width = jnp.linalg.norm(ds, axis=1)
    nrm = jnp.stack([-ds[:, 1], ds[:, 0]], axis=1) / width[:, None]  # x_hat cross span
    if vl.component is None:
        core4 = jnp.zeros((n_s, n_s))
    else:
        comp = vl.component[last]
        core4 = jnp.where(comp[:, None] == comp[None, :], 0.0,
                          (COMPONENT_CORE_WIDTHS * width[None, :]) ** 4)

    def vel(q, p):  # 2-D velocity at q of a unit vortex along +x at p
        d = q - p
        r2 = jnp.sum(d * d, axis=-1)
        return (jnp.stack([-d[..., 1], d[..., 0]], axis=-1)
                / (2 * jnp.pi * jnp.sqrt(r2 * r2 + core4)[..., None]))

    v = jnp.einsum("j,ijk->ik", g, vel(yc[:, None], yb[None]) - vel(yc[:, None], ya[None]))
    wn = jnp.sum(v * nrm, axis=1)
    lift = rho * speed * jnp.sum(g * width * nrm[:, 1])
    drag = -0.5 * rho * jnp.sum(g * wn * width)
    return lift, drag
