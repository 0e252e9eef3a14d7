"""Vortex-lattice geometry: panels, horseshoes, normals, strips and control mapping.

AVL style: the lattice lies on the surface's planform (chord along body x); incidence, camber and
control deflections rotate the panel normals only, so the influence matrix depends on the geometry
alone and is built and factorised once per aircraft (see :mod:`vtol_aero.vlm`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .aircraft import Aircraft, Surface
from .airfoils import naca4_camber

__all__ = ["LatticeGeometry", "build_lattice_geometry", "naca4_camber", "section_fractions"]


@dataclass(frozen=True, eq=False)
class LatticeGeometry:
    """All panels of all surfaces (numpy, built once). N panels, S strips, C controls."""

    a: np.ndarray  # (N, 3) left end of the bound vortex (quarter chord)
    b: np.ndarray  # (N, 3) right end of the bound vortex
    cp: np.ndarray  # (N, 3) control point (three-quarter chord, strip centre)
    normal0: np.ndarray  # (N, 3) planform normal
    span_dir: np.ndarray  # (N, 3) unit vector a -> b
    hinge_axis: np.ndarray  # (N, 3) normal0 x body x: the axis normals rotate about
    theta0: np.ndarray  # (N,) incidence + twist - camber slope [rad]
    control_gain: np.ndarray  # (N, C) d theta / d deflection (gain, times mirror_sign if mirrored)
    strip: np.ndarray  # (N,) strip index of each panel
    panel_weight: np.ndarray  # (N,) the panel's fraction of its strip's chord (sums to 1)
    strip_chord: np.ndarray  # (S,)
    strip_width: np.ndarray  # (S,) length of the strip's leading-edge segment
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

    @property
    def n_panels(self) -> int:
        return self.a.shape[0]

    @property
    def n_strips(self) -> int:
        return self.strip_chord.shape[0]


def _spaced(u, kind: str) -> np.ndarray:
    """The spacing function: parameter u in [0, 1] to the fraction of the length."""
    u = np.asarray(u, dtype=float)
    return 0.5 * (1.0 - np.cos(np.pi * u)) if kind == "cosine" else u


def _spacing(n: int, kind: str) -> np.ndarray:
    return _spaced(np.linspace(0.0, 1.0, n + 1), kind)


def lofted(tq, t_sec, chords, values, chord_q):
    """An angle (incidence, mean-line slope) between sections, as the straight-line loft of the
    two section shapes gives it: heights scale with chord, so the angle is chord-weighted,
    (c0 v0 (1 - f) + c1 v1 f) / c. Interpolating the angle itself understates a tapered wing's
    washout: AVL gives 2.6 times our zero-alpha CL on a 2:1 tapered wing twisted +2 to -2 deg
    when the angle is interpolated (docs/avl.md)."""
    return np.interp(tq, t_sec, np.asarray(chords) * np.asarray(values)) / chord_q


def _chordwise(surface: Surface):
    """Panel edges, and the bound vortex and control point of each panel at a quarter and three
    quarters of its chord. (Placing them at those fractions of the spacing *parameter*, as done
    along the span, moves Cm_alpha of a cosine-spaced wing 9 % away from AVL's; see
    docs/avl.md.)"""
    x = _spacing(surface.panels_chord, surface.spacing_chord)
    return x, x[:-1] + 0.25 * np.diff(x), x[:-1] + 0.75 * np.diff(x)


def _section_slopes(surface: Surface, x_cp: np.ndarray) -> np.ndarray:
    """(n_sections, n_chord) mean-line slope at each panel's control point, at each section
    (sampled there, not averaged over the panel: the lumped-vortex element then reproduces
    thin-airfoil theory's zero-lift angle; a panel average loses about 1/n_chord of it)."""
    return np.asarray([surface.section_airfoil(i).slope(x_cp)
                       for i in range(len(surface.sections))])


def section_fractions(le: np.ndarray) -> np.ndarray:
    """Each section's fraction of the semispan, from the sections' leading edges ``(n, 3)``: the
    arc length in the y-z plane (what control spans and strip stations are measured in)."""
    le = np.asarray(le, dtype=float)
    seg = np.linalg.norm(np.diff(le[:, 1:], axis=0), axis=1)
    if np.any(seg < 1e-9):  # sections stacked in x only: fall back to the 3-D length
        seg = np.linalg.norm(np.diff(le, axis=0), axis=1)
    return np.concatenate([[0.0], np.cumsum(seg)]) / np.sum(seg)


def _section_t(surface: Surface) -> np.ndarray:
    return section_fractions([s.le for s in surface.sections])


def _snapped(t: np.ndarray, targets) -> np.ndarray:
    """Node fractions ``t`` with the nearest inner node moved onto each target in (0, 1); a target
    whose nearest node is taken already, or would leave a strip of no width, is skipped."""
    t = t.copy()
    moved: set[int] = set()
    for x in sorted({float(v) for v in targets if 1e-9 < v < 1.0 - 1e-9}):
        j = int(np.argmin(np.abs(t[1:-1] - x))) + 1
        if j in moved or abs(t[j] - x) < 1e-12:
            moved.add(j)
            continue
        if t[j - 1] < x < t[j + 1]:
            t[j] = x
            moved.add(j)
    return t


def _half(surface: Surface, mirror: bool):
    """Strips of one side: node leading edges and chords, and per strip its control station
    ``t_cp`` with the leading edge, chord and twist there.

    As in AVL's spacing routine, a strip's control station sits at the midpoint of the spacing
    *parameter*, not of the length: with cosine spacing it is nearer the end where strips are
    narrower, which is what makes the discrete load converge fast (Drela, AVL 3 user guide,
    "Vortex Lattice Spacing Distributions"). Also as there, the strip edge nearest each inner
    section and each control's span end is moved onto it, so a break or a control edge never
    cuts a strip."""
    le = np.array([s.le for s in surface.sections])
    ch = np.array([s.chord for s in surface.sections])
    tw = np.array([s.twist for s in surface.sections])
    t_sec = _section_t(surface)
    n = surface.panels_span
    t0 = _spacing(n, surface.spacing_span)
    t = _snapped(t0, [*t_sec[1:-1], *(e for c in surface.controls for e in c.span)])

    def at(tq):
        c = np.interp(tq, t_sec, ch)
        return (np.array([np.interp(tq, t_sec, le[:, k]) for k in range(3)]).T, c,
                lofted(tq, t_sec, ch, tw, c))

    le_t, c_t, _ = at(t)
    # the control station keeps its place within its strip when the strip's edges move
    w = (_spaced((np.arange(n) + 0.5) / n, surface.spacing_span) - t0[:-1]) / np.diff(t0)
    t_cp = t[:-1] + w * np.diff(t)
    le_cp, c_cp, tw_cp = at(t_cp)
    if mirror:
        flip = np.array([1.0, -1.0, 1.0])
        # keep each bound vortex running left -> right so normals point the same way
        return (le_t[::-1] * flip, c_t[::-1], t[::-1], t_cp[::-1], le_cp[::-1] * flip,
                c_cp[::-1], tw_cp[::-1])
    return le_t, c_t, t, t_cp, le_cp, c_cp, tw_cp


def build_lattice_geometry(aircraft: Aircraft) -> LatticeGeometry:
    controls = aircraft.control_names
    out: dict[str, list] = {k: [] for k in (
        "a", "b", "cp", "n0", "sd", "ha", "th", "comp", "gain", "strip", "corners", "weight")}
    strips: dict[str, list] = {k: [] for k in (
        "chord", "width", "center", "normal", "cd0", "cd2", "clmax", "surf")}
    x_hat = np.array([1.0, 0.0, 0.0])
    n_strip = 0
    comps = list(dict.fromkeys(s.component or s.name for s in aircraft.surfaces))
    for isurf, surf in enumerate(aircraft.surfaces):
        xi, x_vortex, x_control = _chordwise(surf)
        t_sec = _section_t(surf)
        slope_sec = _section_slopes(surf, x_control)
        claf_sec = np.array([s.claf for s in surf.sections])
        ch_sec = np.array([s.chord for s in surf.sections])
        polar_sec = np.array([surf.section_polar(i) for i in range(len(surf.sections))])
        for mirrored in (False, True) if surf.mirror else (False,):
            le_t, c_t, t_node, t_mid, le_cp, c_cp, tw_mid = _half(surf, mirrored)
            for k in range(len(t_mid)):
                p0, p1 = le_t[k], le_t[k + 1]
                c0, c1 = c_t[k], c_t[k + 1]
                sdir = (p1 - p0) / np.linalg.norm(p1 - p0)
                n0 = np.cross(x_hat, sdir)
                nn = np.linalg.norm(n0)
                if nn < 1e-9:
                    raise ValueError(f"surface '{surf.name}': a strip runs along x; sections must "
                                     "advance in y or z")
                n0 = n0 / nn
                hinge = np.cross(n0, x_hat)  # unit: n0 is perpendicular to x
                cmid = 0.5 * (c0 + c1)
                frac = t_mid[k]
                slope = np.array([lofted(frac, t_sec, ch_sec, col, c_cp[k])
                                  for col in slope_sec.T])
                # AVL's CLAF: the control point moves aft of the bound vortex by claf / 2 panels
                claf = float(np.interp(frac, t_sec, claf_sec))
                polar = [float(np.interp(frac, t_sec, col)) for col in polar_sec.T]
                for i in range(surf.panels_chord):
                    xa, xb = xi[i], xi[i + 1]
                    q = x_vortex[i]
                    a = p0 + x_hat * c0 * q
                    b = p1 + x_hat * c1 * q
                    xc = q + claf * (x_control[i] - q)
                    cpt = le_cp[k] + x_hat * c_cp[k] * xc
                    gain = np.zeros(len(controls))
                    for ctl in surf.controls:
                        if ctl.span[0] <= frac <= ctl.span[1]:
                            # the part of the panel aft of the hinge turns with the control
                            aft = np.clip((xb - ctl.hinge_at(frac)) / (xb - xa), 0.0, 1.0)
                            # the surface turns about its hinge line (AVL's XYZhvec = 0): on a
                            # swept hinge, the normal's streamwise tilt is cos(sweep) smaller
                            h0 = p0 + x_hat * c0 * ctl.hinge_at(t_node[k])
                            h1 = p1 + x_hat * c1 * ctl.hinge_at(t_node[k + 1])
                            along = float(hinge @ (h1 - h0)) / float(np.linalg.norm(h1 - h0))
                            gain[controls.index(ctl.name)] = aft * along * ctl.gain * (
                                ctl.mirror_sign if mirrored else 1.0)
                    out["a"].append(a)
                    out["b"].append(b)
                    out["cp"].append(cpt)
                    out["n0"].append(n0)
                    out["sd"].append(sdir)
                    out["ha"].append(hinge)
                    out["comp"].append(comps.index(surf.component or surf.name))
                    out["th"].append(tw_mid[k] - np.arctan(slope[i]))
                    out["gain"].append(gain)
                    out["strip"].append(n_strip)
                    out["weight"].append(xb - xa)
                    out["corners"].append([p0 + x_hat * c0 * xa, p1 + x_hat * c1 * xa,
                                           p1 + x_hat * c1 * xb, p0 + x_hat * c0 * xb])
                strips["chord"].append(cmid)
                strips["width"].append(np.linalg.norm(p1 - p0))
                strips["center"].append(0.5 * (p0 + p1) + x_hat * 0.25 * cmid)
                strips["normal"].append(n0)
                strips["cd0"].append(polar[0])
                strips["cd2"].append(polar[1])
                strips["clmax"].append(polar[2])
                strips["surf"].append(isurf)
                n_strip += 1
    arr = lambda v: np.asarray(v, dtype=float)  # noqa: E731
    return LatticeGeometry(
        a=arr(out["a"]).reshape(-1, 3), b=arr(out["b"]).reshape(-1, 3),
        cp=arr(out["cp"]).reshape(-1, 3), normal0=arr(out["n0"]).reshape(-1, 3),
        span_dir=arr(out["sd"]).reshape(-1, 3), hinge_axis=arr(out["ha"]).reshape(-1, 3),
        theta0=arr(out["th"]),
        control_gain=arr(out["gain"]).reshape(len(out["a"]), len(controls)),
        strip=np.asarray(out["strip"], dtype=np.int32), panel_weight=arr(out["weight"]),
        strip_chord=arr(strips["chord"]), strip_width=arr(strips["width"]),
        strip_center=arr(strips["center"]).reshape(-1, 3),
        strip_normal=arr(strips["normal"]).reshape(-1, 3),
        strip_cd0=arr(strips["cd0"]), strip_cd2=arr(strips["cd2"]),
        strip_cl_max=arr(strips["clmax"]), strip_surface=np.asarray(strips["surf"], np.int32),
        component=np.asarray(out["comp"], dtype=np.int32),
        surface_names=tuple(s.name for s in aircraft.surfaces), control_names=controls,
        corners=arr(out["corners"]).reshape(-1, 4, 3),
    )
