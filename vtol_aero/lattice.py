"""Vortex-lattice geometry: panels, horseshoes, normals, strips and control mapping.

AVL style: the lattice lies on the surface's planform (chord along body x); incidence, camber and
control deflections rotate the panel normals only, so the influence matrix depends on the geometry
alone and is built and factorised once per aircraft (see :mod:`vtol_aero.vlm`).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import jax.numpy as jnp
import numpy as np

from .aircraft import Aircraft, Surface
from .airfoils import naca4_camber

__all__ = ["LatticeGeometry", "LatticeBuilder", "build_lattice_geometry", "naca4_camber",
           "section_fractions"]


@dataclass(frozen=True, eq=False)
class LatticeGeometry:
    """All panels of all surfaces (numpy, built once). N panels, S strips, C controls."""

    a: np.ndarray  # (N, 3) left end of the bound vortex (quarter chord)
    b: np.ndarray  # (N, 3) right end of the bound vortex
    cp: np.ndarray  # (N, 3) control point (three-quarter panel, or AVL's cosine grid)
    normal0: np.ndarray  # (N, 3) planform normal
    span_dir: np.ndarray  # (N, 3) unit vector a -> b
    hinge_axis: np.ndarray  # (N, 3) normal0 x body x: the axis normals rotate about
    theta0: np.ndarray  # (N,) incidence + twist - camber slope [rad]
    control_gain: np.ndarray  # (N, C) d theta / d deflection (gain, times mirror_sign if mirrored)
    strip: np.ndarray  # (N,) strip index of each panel
    panel_weight: np.ndarray  # (N,) the panel's fraction of its strip's chord (sums to 1)
    strip_chord: np.ndarray  # (S,)
    strip_width: np.ndarray  # (S,) the strip's width in the y-z plane (across the flow)
    strip_center: np.ndarray  # (S, 3) quarter-chord point at mid-strip
    strip_normal: np.ndarray  # (S, 3)
    strip_cd0: np.ndarray  # (S,)
    strip_cd2: np.ndarray  # (S,)
    strip_cl_max: np.ndarray  # (S,)
    strip_surface: np.ndarray  # (S,) surface index
    component: np.ndarray  # (N,) component index of each panel (surfaces that share one)
    surface_names: tuple[str, ...]
    control_names: tuple[str, ...]
    corners: np.ndarray  # (N, 4, 3) panel corners, for plotting
    # (N,) bool, or None where every surface sheds a wake: True on the last chordwise panel of
    # each strip of a surface with ``wake = false``, whose equation is the strip's zero total
    # circulation instead of flow tangency (AVL's NOWAKE)
    zero_sum: np.ndarray | None = None

    @property
    def n_panels(self) -> int:
        return self.a.shape[0]

    @property
    def n_strips(self) -> int:
        return self.strip_chord.shape[0]


_NAMED_SPACING = {"uniform": 0.0, "cosine": 1.0, "sine": 2.0, "-sine": -2.0}


def _spacing_weights(kind) -> tuple[float, tuple[float, float, float]]:
    """AVL's spacing number p (a name or the number) and its blend of the pure spacings, the
    weights of (uniform, cosine, sine): |p| in [0, 1] uniform to cosine, [1, 2] cosine to sine,
    [2, 3] sine to uniform (AVL's SPACER and CSPACER)."""
    p = float(_NAMED_SPACING.get(kind, kind))
    a = abs(p)
    if a <= 1.0:
        return p, (1.0 - a, a, 0.0)
    if a <= 2.0:
        return p, (0.0, 2.0 - a, a - 1.0)
    return p, (a - 2.0, 0.0, 3.0 - a)


def _spaced(u, kind) -> np.ndarray:
    """The spacing function: parameter u in [0, 1] to the fraction of the length.

    ``kind``: "cosine", "uniform", "sine" (bunched at u = 0), "-sine" (at u = 1), or AVL's
    spacing number p in [-3, 3], which blends the neighbouring pure ones as AVL's SPACER does
    (Drela & Youngren, AVL's sgutil.f): |p| in [0, 1] uniform to cosine, [1, 2] cosine to sine,
    [2, 3] sine to uniform, the sine reversed where p < 0."""
    u = np.asarray(u, dtype=float)
    if kind == "cosine":
        return 0.5 * (1.0 - np.cos(np.pi * u))
    if kind == "uniform":
        return u
    p, (w_equal, w_cos, w_sin) = _spacing_weights(kind)
    sine = 1.0 - np.cos(0.5 * np.pi * u) if p >= 0 else np.sin(0.5 * np.pi * u)
    return w_equal * u + w_cos * 0.5 * (1.0 - np.cos(np.pi * u)) + w_sin * sine


def _spacing(n: int, kind) -> np.ndarray:
    return _spaced(np.linspace(0.0, 1.0, n + 1), kind)


def lofted(tq, t_sec, chords, values, chord_q, axis=None, xp=np):
    """An angle (incidence, mean-line slope) between sections, as the straight-line loft of the
    two section shapes gives it: heights scale with chord, so the angle is chord-weighted,
    (c0 v0 (1 - f) + c1 v1 f) / c. Interpolating the angle itself understates a tapered wing's
    washout: AVL gives 2.6 times our zero-alpha CL on a 2:1 tapered wing twisted +2 to -2 deg
    when the angle is interpolated (docs/avl.md). ``axis=0``: ``values`` (n_sec, m) holds m
    angles per section, one result column each. ``xp``: numpy, or jax.numpy to trace it."""
    cv = xp.asarray(chords) * xp.asarray(values)
    if axis is None:
        return xp.interp(tq, t_sec, cv) / chord_q
    return xp.stack([xp.interp(tq[..., 0], t_sec, cv[:, i]) for i in range(cv.shape[1])],
                    axis=-1) / chord_q


def _chordwise(surface: Surface):
    """Panel edges, and each panel's bound vortex and control point, as chord fractions.

    Uniform: the vortex and the control point at a quarter and three quarters of each panel.
    Otherwise AVL's chordwise spacer (Drela & Youngren, AVL's sgutil.f CSPACER), whose cosine
    and sine spacings place edges, vortices and control points on one finer grid of angles
    (cosine: steps of pi / (4 n + 2); panel i's edge at step 4 i - 3, the first forced to 0, its
    vortex one step aft and its control point three), blended for AVL's intermediate numbers as
    its spanwise spacer is. Until 2026-12-22 a cosine chord put them at a quarter and three
    quarters of cosine-spaced panels: on AVL's Supra wing (7 panels) Cm 17 % and Cm per degree of
    flap 9.8 % from AVL's (docs/avl.md). Placing them at those fractions of the spacing
    *parameter* instead, as along the span, moved Cm_alpha of a cosine-spaced wing 9 % away."""
    n, kind = surface.panels_chord, surface.spacing_chord
    if kind == "uniform":
        x = _spacing(n, "uniform")
        return x, x[:-1] + 0.25 * np.diff(x), x[:-1] + 0.75 * np.diff(x)
    p, (w_equal, w_cos, w_sin) = _spacing_weights(kind)
    i = np.arange(1, n + 1, dtype=float)
    step_cos, step_sin = np.pi / (4 * n + 2), 0.5 * np.pi / (4 * n + 1)

    def blend(k):  # the point k steps aft of each panel's edge (0 edge, 1 vortex, 3 control)
        equal = (4 * i - 4 + k) / (4 * n)
        cos = 0.5 * (1.0 - np.cos((4 * i - 3 + k) * step_cos))
        sin = (1.0 - np.cos((4 * i - 3 + k) * step_sin) if p >= 0
               else np.sin((4 * i - 4 + k) * step_sin))
        return w_equal * equal + w_cos * cos + w_sin * sin

    edges = np.concatenate([blend(0), [1.0]])
    edges[0] = 0.0
    return edges, blend(1), blend(3)


def _section_slopes(surface: Surface, x_vortex: np.ndarray, x_cp: np.ndarray) -> np.ndarray:
    """(n_sections, n_chord) mean-line slope at each panel's control point, at each section
    (sampled there, not averaged over the panel: the lumped-vortex element then reproduces
    thin-airfoil theory's zero-lift angle; a panel average loses about 1/n_chord of it). The
    control point is the one the section's CLAF moves (as the lattice moves it, and as AVL
    samples the camber): at the unmoved point, a cambered NACA 4412 wing with CLAF 1.15 had a
    zero-alpha CL 3.6 % below AVL's, against 1.0 % with CLAF 1 (2026-12-22)."""
    def at(claf):  # CLAF 1 (nearly every section) takes the control points themselves
        return x_cp if claf == 1.0 else x_vortex + claf * (x_cp - x_vortex)

    return np.asarray([surface.section_airfoil(i).slope(at(sec.claf))
                       for i, sec in enumerate(surface.sections)])


def section_fractions(le: np.ndarray) -> np.ndarray:
    """Each section's fraction of the semispan, from the sections' leading edges ``(n, 3)``: the
    arc length in the y-z plane (what control spans and strip stations are measured in)."""
    le = np.asarray(le, dtype=float)
    seg = np.linalg.norm(np.diff(le[:, 1:], axis=0), axis=1)
    if np.any(seg < 1e-9):  # sections stacked in x only: fall back to the 3-D length
        seg = np.linalg.norm(np.diff(le, axis=0), axis=1)
    return np.concatenate([[0.0], np.cumsum(seg)]) / np.sum(seg)


def _snapped(t: np.ndarray, targets, locked=()) -> np.ndarray:
    """Node fractions ``t`` with the nearest inner node moved onto each target in (0, 1); a target
    whose nearest node is taken already, or would leave a strip of no width, is skipped. Nodes
    ``locked`` (indices) stay where they are and are not chosen."""
    t = t.copy()
    moved: set[int] = set()
    free = np.ones(t.shape[0] - 2, dtype=bool)
    free[[j - 1 for j in locked if 0 < j < t.shape[0] - 1]] = False
    for x in sorted({float(v) for v in targets if 1e-9 < v < 1.0 - 1e-9}):
        on = np.flatnonzero(np.abs(t - x) < 1e-12)
        if on.size:  # on a node already: it stays there
            moved.update(on.tolist())
            continue
        if not free.any():
            break
        j = int(np.argmin(np.where(free, np.abs(t[1:-1] - x), np.inf))) + 1
        if j in moved or abs(t[j] - x) < 1e-12:
            moved.add(j)
            continue
        if t[j - 1] < x < t[j + 1]:
            t[j] = x
            moved.add(j)
    return t


def _strip_spacing(n: int, kind) -> tuple[np.ndarray, np.ndarray]:
    """``n`` strips spaced by ``kind``: their edges as fractions (n + 1,) and where each strip's
    control station sits within it (n,), at the middle of the spacing parameter."""
    edges = _spacing(n, kind)
    return edges, (_spaced((np.arange(n) + 0.5) / n, kind) - edges[:-1]) / np.diff(edges)


def _section_nodes(t0: np.ndarray, t_sec: np.ndarray, surface: str) -> list[int]:
    """The strip edge (node index into ``t0``) that each section takes, as AVL's MAKESURF picks
    it: the nearest to the section's fraction, in order along the span and one per section."""
    n, inner = t0.shape[0] - 1, t_sec[1:-1]
    if inner.shape[0] > n - 1:
        raise ValueError(f"surface '{surface}': {n} strips cannot give each of its "
                         f"{inner.shape[0]} inner sections an edge of its own. Fix: raise its "
                         f"panels_span to at least {inner.shape[0] + 1}.")
    loc = [0]
    for k, x in enumerate(inner):
        lo, hi = loc[-1] + 1, n - (inner.shape[0] - k)  # leave a node for each one after
        loc.append(lo + int(np.argmin(np.abs(t0[lo:hi + 1] - x))))
    return loc + [n]


def _edge_plan(local: list[np.ndarray], t_sec: np.ndarray, ends) -> tuple[np.ndarray, np.ndarray]:
    """Strip edges between sections: ``local[k]`` holds the fractions of the interval from
    section ``k`` to ``k + 1`` (the first 0) at which its edges sit, so each edge is a fixed
    blend of the two sections' positions and moves with both. AVL lays out a surface's own
    spacing so (MAKESURF: the nearest edge to each section is put on it and the edges between
    two sections are stretched linearly to fit), and an interval's own spacing (section
    Nspan Sspace) so directly. A control's span end inside an interval then takes the nearest
    edge there that is not a section's. Returns ``t_fixed`` and ``t_select`` as
    :class:`_SurfacePlan` keeps them."""
    n = sum(f.shape[0] for f in local)
    t_select = np.zeros((n + 1, t_sec.shape[0]))
    on_section, row = [0], 0
    for k, f in enumerate(local):
        t_select[row:row + f.shape[0], k] = 1.0 - f
        t_select[row:row + f.shape[0], k + 1] = f
        row += f.shape[0]
        on_section.append(row)
    t_select[n, -1] = 1.0
    t = t_select @ t_sec
    # the end sections sit at 0 and 1 whatever the geometry: their share is a constant, so a
    # surface of two sections has fixed edge fractions (and a rebuilt lattice no traced ones)
    t_fixed = t_select[:, -1].copy()
    t_select[:, [0, -1]] = 0.0
    moved = _snapped(t, ends, locked=on_section)
    for j in np.flatnonzero(np.abs(moved - t) > 1e-12):
        t_fixed[j], t_select[j] = moved[j], 0.0  # a control's end: a fixed fraction
    return t_fixed, t_select


@dataclass(frozen=True, eq=False)
class _SurfacePlan:
    """What stays fixed while a surface's sections move: panel counts and spacing, which strip
    edges sit on sections or control ends, mean-line slopes at the control points, which strips
    each control covers, and where the surface's panels go in the lattice. Built in numpy from the
    file; the numbers that move (leading edges, chords, twists) are the builder's parameters."""

    name: str
    index: int
    component: int
    mirror: bool
    n_span: int
    n_chord: int
    # strip-edge fractions of the semispan: t_fixed + t_select @ (section fractions), so an edge
    # snapped onto an inner section moves with it (t_select: (n + 1, n_sec), one 1 per such edge)
    t_fixed: np.ndarray  # (n + 1,)
    t_select: np.ndarray  # (n + 1, n_sec)
    w: np.ndarray  # (n,) where the control station sits within its strip
    yz_arc: bool  # section fractions from the y-z arc length (else the 3-D one)
    xi: np.ndarray  # (n_chord + 1,) chordwise panel edges
    x_vortex: np.ndarray  # (n_chord,)
    x_control: np.ndarray  # (n_chord,)
    slope_sec: np.ndarray  # (n_sec, n_chord) mean-line slope at the control points
    claf_sec: np.ndarray  # (n_sec,)
    shift_sec: np.ndarray  # (n_sec,) incidence shift [rad] (a computed zero-lift angle)
    polar_sec: np.ndarray  # (n_sec, 3) cd0, cd2, cl_max
    # per control of this surface: (aircraft control index, hinge, hinge_end or None, span,
    # gain, mirror_sign, mask (n,) of the strips it covers)
    controls: tuple


def _fractions(le, yz_arc: bool, xp):
    """:func:`section_fractions` with the arc chosen in advance (differentiable in JAX)."""
    d = xp.diff(le, axis=0)
    d = d[:, 1:] if yz_arc else d
    seg = xp.sqrt(xp.sum(d * d, axis=1))
    return xp.concatenate([xp.zeros(1), xp.cumsum(seg)]) / xp.sum(seg)


def _surface_plan(aircraft: Aircraft, isurf: int, comps: list) -> _SurfacePlan:
    surf = aircraft.surfaces[isurf]
    xi, x_vortex, x_control = _chordwise(surf)
    le = np.array([sec.le for sec in surf.sections], dtype=float)
    seg = np.linalg.norm(np.diff(le[:, 1:], axis=0), axis=1)
    yz_arc = not np.any(seg < 1e-9)
    t_sec = section_fractions(le)
    ends = [e for c in surf.controls for e in c.span]
    if surf.interval_spacing is None:
        t0, w = _strip_spacing(surf.panels_span, surf.spacing_span)
        stations = t_sec if surf.spacing_stations is None else np.asarray(
            surf.spacing_stations)
        loc = _section_nodes(t0, stations, surf.name)
        local = [(t0[i:j] - t0[i]) / (t0[j] - t0[i]) for i, j in zip(loc[:-1], loc[1:])]
    else:
        per = [_strip_spacing(m, kind) for m, kind in surf.interval_spacing]
        local = [edges[:-1] for edges, _ in per]
        w = np.concatenate([w_k for _, w_k in per])
    n = w.shape[0]
    t_fixed, t_select = _edge_plan(local, t_sec, ends)
    t = t_fixed + t_select @ t_sec
    t_cp = t[:-1] + w * np.diff(t)
    controls = []
    for ctl in surf.controls:
        mask = (ctl.span[0] <= t_cp) & (t_cp <= ctl.span[1])
        controls.append((aircraft.control_names.index(ctl.name), ctl.hinge, ctl.hinge_end,
                         tuple(ctl.span), ctl.gain, ctl.mirror_sign, mask))
    return _SurfacePlan(
        name=surf.name, index=isurf, component=comps.index(surf.component or surf.name),
        mirror=surf.mirror, n_span=n, n_chord=surf.panels_chord, t_fixed=t_fixed,
        t_select=t_select, w=w, yz_arc=yz_arc, xi=xi,
        x_vortex=x_vortex, x_control=x_control,
        slope_sec=_section_slopes(surf, x_vortex, x_control),
        claf_sec=np.array([sec.claf for sec in surf.sections], dtype=float),
        shift_sec=np.array([sec.incidence_shift for sec in surf.sections], dtype=float),
        polar_sec=np.array([surf.section_polar(i) for i in range(len(surf.sections))],
                           dtype=float),
        controls=tuple(controls))


def _half(plan: _SurfacePlan, le, chord, twist, t_sec, mirror: bool, xp):
    """Strips of one side: node leading edges and chords, and per strip its control station
    ``t_cp`` with the leading edge, chord and twist there.

    As in AVL's spacing routine, a strip's control station sits at the midpoint of the spacing
    *parameter*, not of the length: with cosine spacing it is nearer the end where strips are
    narrower, which is what makes the discrete load converge fast (Drela, AVL 3 user guide,
    "Vortex Lattice Spacing Distributions"). Also as there, the strip edge nearest each inner
    section is put on it and the edges between two sections are stretched to fit
    (:func:`_edge_plan`), and the edge nearest a control's span end is moved onto it, so a break
    or a control edge never cuts a strip."""
    t = xp.asarray(plan.t_fixed)  # the edges' fractions; those blended from inner sections move
    if plan.t_select.any():
        t = t + xp.asarray(plan.t_select) @ t_sec

    def at(tq):
        c = xp.interp(tq, t_sec, chord)
        pos = xp.stack([xp.interp(tq, t_sec, le[:, k]) for k in range(3)], axis=-1)
        return pos, c, lofted(tq, t_sec, chord, twist, c, xp=xp)

    le_t, c_t, _ = at(t)
    # the control station keeps its place within its strip when the strip's edges move
    t_cp = t[:-1] + plan.w * xp.diff(t)
    le_cp, c_cp, tw_cp = at(t_cp)
    if mirror:
        flip = xp.asarray([1.0, -1.0, 1.0])
        # keep each bound vortex running left -> right so normals point the same way
        return (le_t[::-1] * flip, c_t[::-1], t[::-1], t_cp[::-1], le_cp[::-1] * flip,
                c_cp[::-1], tw_cp[::-1])
    return le_t, c_t, t, t_cp, le_cp, c_cp, tw_cp


def _unit(v, xp):
    return v / xp.sqrt(xp.sum(v * v, axis=-1, keepdims=True))


def _surface_arrays(plan: _SurfacePlan, n_controls: int, le, chord, twist, mirrored: bool,
                    xp):
    """Panels (n strips x n_chord, in strip-major order) and strips of one side of a surface."""
    x_hat = xp.asarray([1.0, 0.0, 0.0])
    t_sec = _fractions(le, plan.yz_arc, xp)
    le_t, c_t, t_node, t_mid, le_cp, c_cp, tw_mid = _half(plan, le, chord, twist, t_sec,
                                                         mirrored, xp)
    n, m = plan.n_span, plan.n_chord
    p0, p1 = le_t[:-1], le_t[1:]  # (n, 3)
    c0, c1 = c_t[:-1, None], c_t[1:, None]  # (n, 1)
    sdir = _unit(p1 - p0, xp)
    n0 = _unit(xp.cross(x_hat, sdir), xp)
    hinge = xp.cross(n0, x_hat)
    cmid = 0.5 * (c_t[:-1] + c_t[1:])
    slope = lofted(t_mid[:, None], t_sec, chord[:, None], plan.slope_sec, c_cp[:, None],
                   axis=0, xp=xp)  # (n, m)
    # AVL's CLAF: the control point moves aft of the bound vortex by claf / 2 panels
    claf = xp.interp(t_mid, t_sec, plan.claf_sec)[:, None]
    shift = xp.interp(t_mid, t_sec, plan.shift_sec)[:, None]
    polar = xp.stack([xp.interp(t_mid, t_sec, plan.polar_sec[:, k]) for k in range(3)], axis=1)
    q = xp.asarray(plan.x_vortex)[None, :]  # (1, m)
    xa, xb = plan.xi[:-1], plan.xi[1:]
    a = p0[:, None, :] + (c0 * q)[..., None] * x_hat
    b = p1[:, None, :] + (c1 * q)[..., None] * x_hat
    xc = q + claf * (xp.asarray(plan.x_control)[None, :] - q)
    cpt = le_cp[:, None, :] + (c_cp[:, None] * xc)[..., None] * x_hat
    gain = [xp.zeros((n, m)) for _ in range(n_controls)]
    for ic, h, h_end, span, g, sign, mask in plan.controls:
        mask = mask[::-1] if mirrored else mask

        def hinge_at(f, h=h, h_end=h_end, span=span):
            if h_end is None:
                return xp.full_like(f, h)
            return h + (h_end - h) * (f - span[0]) / (span[1] - span[0])

        # the part of the panel aft of the hinge turns with the control
        aft = xp.clip((xb[None, :] - hinge_at(t_mid)[:, None]) / (xb - xa)[None, :], 0.0, 1.0)
        # the surface turns about its hinge line (AVL's XYZhvec = 0): on a swept hinge, the
        # normal's streamwise tilt is cos(sweep) smaller
        h0 = p0 + (c0[:, 0] * hinge_at(t_node[:-1]))[:, None] * x_hat
        h1 = p1 + (c1[:, 0] * hinge_at(t_node[1:]))[:, None] * x_hat
        along = xp.sum(hinge * _unit(h1 - h0, xp), axis=1)
        col = aft * (along * g * (sign if mirrored else 1.0) * mask)[:, None]
        gain[ic] = gain[ic] + col
    corners = xp.stack([p0[:, None, :] + (c0 * xa)[..., None] * x_hat,
                         p1[:, None, :] + (c1 * xa)[..., None] * x_hat,
                         p1[:, None, :] + (c1 * xb)[..., None] * x_hat,
                         p0[:, None, :] + (c0 * xb)[..., None] * x_hat], axis=2)
    gain = xp.stack(gain, axis=-1) if n_controls else xp.zeros((n, m, 0))
    rep = lambda v: xp.broadcast_to(v[:, None, :], (n, m, 3)).reshape(-1, 3)  # noqa: E731
    panels = {"a": a.reshape(-1, 3), "b": b.reshape(-1, 3), "cp": cpt.reshape(-1, 3),
              "normal0": rep(n0), "span_dir": rep(sdir), "hinge_axis": rep(hinge),
              "theta0": (tw_mid[:, None] + shift - xp.arctan(slope)).reshape(-1),
              "control_gain": gain.reshape(n * m, n_controls),
              "panel_weight": xp.broadcast_to(xp.asarray(xb - xa), (n, m)).reshape(-1),
              "corners": corners.reshape(-1, 4, 3)}
    # the width across the flow, in the y-z plane (AVL's WSTRIP): strip area = chord x width. The
    # leading edge's 3-D length (used until 2026-12-22) counts its sweep too, and overstated a
    # swept strip's area by 1 / cos(sweep): its profile drag that much high, its cl low
    width = xp.sqrt(xp.sum((p1 - p0)[:, 1:] ** 2, axis=1))
    strips = {"strip_chord": cmid, "strip_width": width,
              "strip_center": 0.5 * (p0 + p1) + (0.25 * cmid)[:, None] * x_hat,
              "strip_normal": n0, "strip_cd0": polar[:, 0], "strip_cd2": polar[:, 1],
              "strip_cl_max": polar[:, 2]}
    return panels, strips


class LatticeBuilder:
    """The lattice of an aircraft as a pure JAX function of its surfaces' sections.

    ``builder.params`` is the file's geometry, ``{surface name: {"le": (n_sec, 3) [m],
    "chord": (n_sec,) [m], "twist": (n_sec,) [rad]}}``; :meth:`arrays` maps any such pytree to
    the lattice's arrays, and :meth:`lattice` to a factorised
    :class:`vtol_aero.vlm.VortexLattice`. Both can be jitted and differentiated, so a geometry
    change is a compiled rebuild and its derivatives come from JAX (:meth:`planform` maps span,
    chord, sweep, dihedral and twist changes onto the sections). What stays fixed is the
    topology: panel counts, spacing, and which strip edges sit on sections and control ends (a
    change that moves a section past a strip edge keeps the edge assignment of the file).
    :attr:`mirror` holds the panels' images in y = 0 where the aircraft is mirror-symmetric
    (``(pair, image, centre)`` index arrays), else None; :meth:`lattice` then solves the even
    and odd halves.

    >>> b = LatticeBuilder(load_aircraft("default"))                    # doctest: +SKIP
    >>> vl = jax.jit(b.lattice)(b.planform("wing", span_scale=1.1))    # doctest: +SKIP
    """

    def __init__(self, aircraft: Aircraft):
        if not aircraft.surfaces:
            raise ValueError(f"LatticeBuilder: aircraft '{aircraft.name}' has no surfaces, so "
                             "no lattice. Fix: add a [[surface]] to its file.")
        comps = list(dict.fromkeys(s.component or s.name for s in aircraft.surfaces))
        self.aircraft = aircraft
        self.plans = tuple(_surface_plan(aircraft, i, comps) for i in range(len(aircraft.surfaces)))
        self.params = {s.name: {"le": np.array([sec.le for sec in s.sections], dtype=float),
                                "chord": np.array([sec.chord for sec in s.sections], dtype=float),
                                "twist": np.array([sec.twist for sec in s.sections], dtype=float)}
                       for s in aircraft.surfaces}
        halves = [(p, m) for p in self.plans for m in ((False, True) if p.mirror else (False,))]
        self._halves = tuple(halves)
        self.strip = np.repeat(np.arange(sum(p.n_span for p, _ in halves)),
                               [p.n_chord for p, _ in halves for _ in range(p.n_span)]
                               ).astype(np.int32)
        self.component = np.concatenate(
            [np.full(p.n_span * p.n_chord, p.component) for p, _ in halves]).astype(np.int32)
        self.strip_surface = np.concatenate(
            [np.full(p.n_span, p.index) for p, _ in halves]).astype(np.int32)
        self.mirror = self._mirror_map(halves)
        no_wake = ~np.array([s.wake for s in aircraft.surfaces], dtype=bool)
        last = np.r_[self.strip[1:] != self.strip[:-1], True]  # a strip's trailing panel
        zero_sum = last & no_wake[self.strip_surface[self.strip]]
        self.zero_sum = zero_sum if zero_sum.any() else None

    @functools.cached_property
    def nodes(self):
        """``(a_node, b_node, node_src)``: each panel's two bound-leg ends as node ids, and each
        node as an index into ``concat([a, b])``. Within a half, strip s's ``b`` ends are strip
        s + 1's ``a`` ends (the same expression of the same edge, :func:`_surface_arrays`), so
        a half of n strips and m chordwise panels has (n + 1) m nodes; the trailing legs from a
        node are one vortex (:class:`vtol_aero.vlm.Wake`). Checked on the file's geometry."""
        total = int(self.strip.shape[0])
        a_node, b_node, src = [], [], []
        start = node = 0
        for plan, _ in self._halves:
            n, m = plan.n_span, plan.n_chord
            grid = node + np.arange((n + 1) * m).reshape(n + 1, m)
            a_node.append(grid[:-1].reshape(-1))
            b_node.append(grid[1:].reshape(-1))
            panel = start + np.arange(n * m).reshape(n, m)
            src.append(np.concatenate([panel.reshape(-1), total + panel[-1]]))
            start, node = start + n * m, node + (n + 1) * m
        nodes = tuple(np.concatenate(x).astype(np.int32) for x in (a_node, b_node, src))
        arr = self.arrays(xp=np)
        xyz = np.concatenate([arr["a"], arr["b"]])[nodes[2]]
        if not (np.array_equal(xyz[nodes[0]], arr["a"])
                and np.array_equal(xyz[nodes[1]], arr["b"])):
            raise AssertionError("LatticeBuilder: adjacent strips do not share their corners "
                                 "(a vtol_aero.lattice bug).")
        return nodes

    def _mirror_map(self, halves):
        """``(pair, image, centre)`` panel indices if the lattice is mirror-symmetric in y = 0
        (every surface mirrored, or with all its sections in the plane, as a fin), else None: a
        mirrored half's strip k is its original's strip n - 1 - k (:func:`_half`)."""
        pair, image, centre = [], [], []
        start = 0
        for plan, mirrored in halves:
            n, m = plan.n_span, plan.n_chord
            idx = start + np.arange(n * m).reshape(n, m)
            if mirrored:
                pair.append(idx[::-1] - n * m)  # its original half comes just before it
                image.append(idx)
            elif not plan.mirror:
                if np.any(np.abs(self.params[plan.name]["le"][:, 1]) > 1e-12):
                    return None  # a surface off the plane with no mirror: no symmetry
                centre.append(idx)
            start += n * m
        if not pair:
            return None
        flat = [np.concatenate([x.reshape(-1) for x in g]).astype(np.int32) if g
                else np.zeros(0, np.int32) for g in (pair, image, centre)]
        return tuple(flat)

    @property
    def n_strips(self) -> int:
        return int(self.strip_surface.shape[0])

    def arrays(self, params=None, xp=jnp) -> dict:
        """The lattice's arrays (the fields of :class:`LatticeGeometry` that are arrays) at
        ``params`` (default: the file's): pure JAX with ``xp=jax.numpy`` (the default), numpy
        with ``xp=numpy`` (the same numbers without tracing or compiling anything)."""
        params = self.params if params is None else params
        nc = len(self.aircraft.control_names)

        def get(name, key):
            return xp.asarray(params[name][key], dtype=float)

        parts = [_surface_arrays(plan, nc, get(plan.name, "le"), get(plan.name, "chord"),
                                 get(plan.name, "twist"), mirrored, xp)
                 for plan, mirrored in self._halves]
        out = {k: xp.concatenate([p[0][k] for p in parts]) for k in parts[0][0]}
        out.update({k: xp.concatenate([p[1][k] for p in parts]) for k in parts[0][1]})
        return out

    def geometry(self, params=None) -> LatticeGeometry:
        """:meth:`arrays` in numpy as a :class:`LatticeGeometry` (what the model, its plots and
        reports read)."""
        if params is not None:
            params = {k: {f: np.asarray(v) for f, v in d.items()} for k, d in params.items()}
        arr = self.arrays(params, xp=np)
        return LatticeGeometry(
            **arr, strip=self.strip, strip_surface=self.strip_surface,
            component=self.component, surface_names=tuple(s.name for s in self.aircraft.surfaces),
            control_names=self.aircraft.control_names, zero_sum=self.zero_sum)

    def planform(self, surface: str, params=None, span_scale=1.0, chord_scale=1.0,
                 twist_offset=0.0, sweep=0.0, dihedral=0.0) -> dict:
        """``params`` (default: the file's) with one surface changed, in pure JAX, so each
        change is differentiable. ``span_scale``, ``chord_scale`` and ``twist_offset`` [rad] are
        those of :mod:`vtol_aero.variants` (``surface.NAME.span_scale`` stretches y, about
        y = 0 when mirrored, else about the root; z for a fin; chords and x positions stay);
        ``sweep`` and ``dihedral`` [rad] move each section's leading edge back and up by their
        tangent times its distance from the root section in the y-z plane."""
        params = self.params if params is None else params
        if surface not in params:
            raise KeyError(f"planform: no surface {surface!r}; the lattice has "
                           f"{sorted(params)}.")
        plan = next(pl for pl in self.plans if pl.name == surface)
        p = {k: dict(v) for k, v in params.items()}
        d = p[surface]
        le = jnp.asarray(d["le"], dtype=float)
        file_le = np.asarray(self.params[surface]["le"])
        axis = 1 if np.ptp(file_le[:, 1]) > 1e-12 else 2
        origin = 0.0 if (axis == 1 and plan.mirror) else le[0, axis]
        le = le.at[:, axis].set(origin + (le[:, axis] - origin) * span_scale)
        r2 = jnp.sum((le - le[0])[:, 1:] ** 2, axis=1)
        r = jnp.where(r2 > 0, jnp.sqrt(jnp.where(r2 > 0, r2, 1.0)), 0.0)  # finite at the root
        le = le + jnp.stack([jnp.tan(sweep) * r, jnp.zeros_like(r), jnp.tan(dihedral) * r],
                            axis=1)
        d.update(le=le, chord=jnp.asarray(d["chord"], dtype=float) * chord_scale,
                 twist=jnp.asarray(d["twist"], dtype=float) + twist_offset)
        return p

    def lattice(self, params=None, core=None, mirror: bool = True):
        """The factorised :class:`vtol_aero.vlm.VortexLattice` at ``params``. Pure JAX.

        On a mirror-symmetric aircraft (:attr:`mirror` is not None) the system is solved as its
        even and odd halves (:class:`vtol_aero.vlm.MirrorSystem`, the same solution for any
        flow in half the time at 400 panels); ``mirror=False`` solves the full system. A surface
        in the plane of symmetry must stay there in ``params`` (:meth:`planform` keeps it).

        Such a lattice is made for a rebuild per solve (a geometry derivative): it keeps no
        inverse, and each solve sums its induced velocities from the horseshoes. Evaluated many
        times at one geometry it is slower than a model built from the changed aircraft file
        (the default aircraft, one point's coefficients: 0.83 ms against 0.49 ms with the fixed
        lattice's stored response; 0.92 ms before the shared trailing legs of vlm.Wake)."""
        from .vlm import assemble_vortex_lattice

        arrays = self.arrays(params)
        if self.zero_sum is not None:
            arrays["zero_sum"] = self.zero_sum
        return assemble_vortex_lattice(arrays, self.strip, self.component,
                                       self.n_strips, core=core,
                                       mirror=self.mirror if mirror else None, nodes=self.nodes)


def build_lattice_geometry(aircraft: Aircraft) -> LatticeGeometry:
    """The lattice of the aircraft file (numpy arrays; :class:`LatticeBuilder` in JAX)."""
    return LatticeBuilder(aircraft).geometry()
