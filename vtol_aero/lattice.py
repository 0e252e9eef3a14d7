"""Vortex-lattice geometry: panels, horseshoes, normals, strips and control mapping.

AVL style: the lattice lies on the surface's planform (chord along body x); incidence, camber and
control deflections rotate the panel normals only, so the influence matrix depends on the geometry
alone and is built and factorised once per aircraft (see :mod:`vtol_aero.vlm`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .aircraft import Aircraft, Surface

__all__ = ["LatticeGeometry", "build_lattice_geometry", "naca4_camber"]


@dataclass(frozen=True, eq=False)
class LatticeGeometry:
    """All panels of all surfaces (numpy, built once). N panels, S strips, C controls."""

    a: np.ndarray  # (N, 3) left end of the bound vortex (quarter chord)
    b: np.ndarray  # (N, 3) right end of the bound vortex
    cp: np.ndarray  # (N, 3) control point (three-quarter chord, strip centre)
    normal0: np.ndarray  # (N, 3) planform normal
    span_dir: np.ndarray  # (N, 3) unit vector a -> b (the axis normals rotate about)
    theta0: np.ndarray  # (N,) incidence + twist - camber slope [rad]
    control_gain: np.ndarray  # (N, C) d theta / d deflection (0, +1, or mirror_sign)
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
    surface_names: tuple[str, ...]
    control_names: tuple[str, ...]
    corners: np.ndarray  # (N, 4, 3) panel corners, for plotting

    @property
    def n_panels(self) -> int:
        return self.a.shape[0]

    @property
    def n_strips(self) -> int:
        return self.strip_chord.shape[0]


def naca4_camber(code: str, x: np.ndarray) -> np.ndarray:
    """Mean-line height z/c of a NACA 4-digit section at chord fractions ``x``."""
    m = int(code[0]) / 100.0
    p = int(code[1]) / 10.0
    if m == 0.0:
        return np.zeros_like(x)
    fore = m / p**2 * (2 * p * x - x**2)
    aft = m / (1 - p) ** 2 * ((1 - 2 * p) + 2 * p * x - x**2)
    return np.where(x < p, fore, aft)


def _spacing(n: int, kind: str) -> np.ndarray:
    s = np.linspace(0.0, 1.0, n + 1)
    return 0.5 * (1.0 - np.cos(np.pi * s)) if kind == "cosine" else s


def _camber(surface: Surface, x: np.ndarray) -> np.ndarray:
    if surface.naca is not None:
        return naca4_camber(surface.naca, x)
    return 4.0 * surface.camber * x * (1.0 - x)


def _half(surface: Surface, mirror: bool):
    """Panels of one side. Yields per strip: (le0, le1, c0, c1, tw, t_mid)."""
    le = np.array([s.le for s in surface.sections])
    ch = np.array([s.chord for s in surface.sections])
    tw = np.array([s.twist for s in surface.sections])
    seg = np.linalg.norm(np.diff(le[:, 1:], axis=0), axis=1)  # length in the y-z plane
    if np.any(seg < 1e-9):  # sections stacked in x only: fall back to the 3-D length
        seg = np.linalg.norm(np.diff(le, axis=0), axis=1)
    t_sec = np.concatenate([[0.0], np.cumsum(seg)]) / np.sum(seg)
    t = _spacing(surface.panels_span, surface.spacing_span)

    def at(tq):
        return (np.array([np.interp(tq, t_sec, le[:, k]) for k in range(3)]).T,
                np.interp(tq, t_sec, ch), np.interp(tq, t_sec, tw))

    le_t, c_t, tw_t = at(t)
    t_mid = 0.5 * (t[1:] + t[:-1])
    _, _, tw_mid = at(t_mid)
    if mirror:
        le_t = le_t * np.array([1.0, -1.0, 1.0])
        # keep each bound vortex running left -> right so normals point the same way
        return le_t[::-1], c_t[::-1], tw_mid[::-1], t_mid[::-1]
    return le_t, c_t, tw_mid, t_mid


def build_lattice_geometry(aircraft: Aircraft) -> LatticeGeometry:
    controls = aircraft.control_names
    out: dict[str, list] = {k: [] for k in (
        "a", "b", "cp", "n0", "sd", "th", "gain", "strip", "corners", "weight")}
    strips: dict[str, list] = {k: [] for k in (
        "chord", "width", "center", "normal", "cd0", "cd2", "clmax", "surf")}
    x_hat = np.array([1.0, 0.0, 0.0])
    n_strip = 0
    for isurf, surf in enumerate(aircraft.surfaces):
        xi = _spacing(surf.panels_chord, surf.spacing_chord)
        z = _camber(surf, xi)
        slope = np.diff(z) / np.diff(xi)  # mean camber slope of each chordwise panel
        for mirrored in (False, True) if surf.mirror else (False,):
            le_t, c_t, tw_mid, t_mid = _half(surf, mirrored)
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
                cmid = 0.5 * (c0 + c1)
                frac = t_mid[k]
                for i in range(surf.panels_chord):
                    xa, xb = xi[i], xi[i + 1]
                    q = xa + 0.25 * (xb - xa)
                    a = p0 + x_hat * c0 * q
                    b = p1 + x_hat * c1 * q
                    cpt = 0.5 * (p0 + p1) + x_hat * cmid * (xa + 0.75 * (xb - xa))
                    gain = np.zeros(len(controls))
                    xc = 0.5 * (xa + xb)
                    for ctl in surf.controls:
                        if xc > ctl.hinge and ctl.span[0] <= frac <= ctl.span[1]:
                            gain[controls.index(ctl.name)] = ctl.mirror_sign if mirrored else 1.0
                    out["a"].append(a)
                    out["b"].append(b)
                    out["cp"].append(cpt)
                    out["n0"].append(n0)
                    out["sd"].append(sdir)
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
                strips["cd0"].append(surf.cd0)
                strips["cd2"].append(surf.cd2)
                strips["clmax"].append(surf.cl_max)
                strips["surf"].append(isurf)
                n_strip += 1
    arr = lambda v: np.asarray(v, dtype=float)  # noqa: E731
    return LatticeGeometry(
        a=arr(out["a"]).reshape(-1, 3), b=arr(out["b"]).reshape(-1, 3),
        cp=arr(out["cp"]).reshape(-1, 3), normal0=arr(out["n0"]).reshape(-1, 3),
        span_dir=arr(out["sd"]).reshape(-1, 3), theta0=arr(out["th"]),
        control_gain=arr(out["gain"]).reshape(len(out["a"]), len(controls)),
        strip=np.asarray(out["strip"], dtype=np.int32), panel_weight=arr(out["weight"]),
        strip_chord=arr(strips["chord"]), strip_width=arr(strips["width"]),
        strip_center=arr(strips["center"]).reshape(-1, 3),
        strip_normal=arr(strips["normal"]).reshape(-1, 3),
        strip_cd0=arr(strips["cd0"]), strip_cd2=arr(strips["cd2"]),
        strip_cl_max=arr(strips["clmax"]), strip_surface=np.asarray(strips["surf"], np.int32),
        surface_names=tuple(s.name for s in aircraft.surfaces), control_names=controls,
        corners=arr(out["corners"]).reshape(-1, 4, 3),
    )
