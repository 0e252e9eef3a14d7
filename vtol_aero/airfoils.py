"""Section mean lines: NACA 4-digit, parabolic, or taken from airfoil coordinates.

The vortex lattice needs one thing from a section's shape: the slope of its mean (camber) line
relative to the chord line, at each chordwise control point. This module gives it for the three
kinds of section an aircraft file can name (``docs/aircraft_format.md``):

* ``{ naca = "2412" }``: the NACA 4-digit mean line (Abbott & von Doenhoff, *Theory of Wing
  Sections*, 1959, sec. 6.4), with its analytic slope;
* ``{ camber = m }``: the parabola z/c = 4 m x (1 - x) of maximum camber m;
* ``{ file = "ag40d.dat" }`` or ``{ coordinates = [[x, y], ...] }``: surface coordinates in Selig
  order (trailing edge, upper surface, leading edge, lower surface, trailing edge) or Lednicer
  order (a line of point counts, then the upper and the lower surface, each from the leading
  edge). The mean line is the average of the two surfaces at equal chord fractions, measured from
  the chord line (leading edge = the point farthest from the trailing edge, trailing edge = the
  mean of the two end points).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

__all__ = ["Airfoil", "AirfoilError", "naca4_camber", "naca4_slope", "read_coordinates",
           "mean_line"]

_LINE_POINTS = 81  # cosine-spaced samples of a mean line taken from coordinates


class AirfoilError(ValueError):
    """Coordinates that do not describe an airfoil; the message names the source and the fix."""


def naca4_camber(code: str, x: np.ndarray) -> np.ndarray:
    """Mean-line height z/c of a NACA 4-digit section at chord fractions ``x``."""
    m, p = int(code[0]) / 100.0, int(code[1]) / 10.0
    x = np.asarray(x, dtype=float)
    if m == 0.0:
        return np.zeros_like(x)
    fore = m / p**2 * (2 * p * x - x**2)
    aft = m / (1 - p) ** 2 * ((1 - 2 * p) + 2 * p * x - x**2)
    return np.where(x < p, fore, aft)


def naca4_slope(code: str, x: np.ndarray) -> np.ndarray:
    """dz/dx of the NACA 4-digit mean line at chord fractions ``x``."""
    m, p = int(code[0]) / 100.0, int(code[1]) / 10.0
    x = np.asarray(x, dtype=float)
    if m == 0.0:
        return np.zeros_like(x)
    return np.where(x < p, 2 * m / p**2 * (p - x), 2 * m / (1 - p) ** 2 * (p - x))


def read_coordinates(path: str | Path) -> np.ndarray:
    """Airfoil surface points ``(n, 2)`` from a coordinate file (Selig or Lednicer order).

    A first line that is not two numbers is the airfoil's name and is skipped; blank lines and
    lines starting with ``#`` are skipped. Raises :class:`AirfoilError` naming the file and line.
    """
    p = Path(path)
    if not p.is_file():
        raise AirfoilError(f"{p}: no such airfoil file. Fix: give the path of a coordinate file "
                           "(relative paths are taken from the aircraft file's folder).")
    rows: list[tuple[float, float]] = []
    first = True
    for n, line in enumerate(p.read_text(errors="replace").splitlines(), start=1):
        text = line.strip()
        if not text or text.startswith("#"):
            continue
        is_first, first = first, False
        parts = text.replace(",", " ").split()
        try:
            vals = [float(v) for v in parts[:2]]
            ok = len(parts) >= 2 and all(math.isfinite(v) for v in vals)
        except ValueError:
            ok = False
        if not ok:
            if is_first:
                continue  # the name line
            raise AirfoilError(f"{p}, line {n}: got {text!r}, expected two numbers 'x y'. Fix: "
                               "an airfoil file holds a name line, then one point per line.")
        rows.append((vals[0], vals[1]))
    return _ordered(np.asarray(rows, dtype=float), str(p))


def _ordered(xy: np.ndarray, source: str) -> np.ndarray:
    """Lednicer (counts line, upper LE->TE, lower LE->TE) turned into Selig order."""
    if xy.ndim != 2 or xy.shape[0] < 5 or xy.shape[1] != 2:
        raise AirfoilError(f"{source}: {len(xy)} points; expected at least 5 (x, y) points around "
                           "the airfoil. Fix: give the full outline.")
    nu, nl = xy[0]
    if nu > 1.5 and nl > 1.5 and float(nu).is_integer() and float(nl).is_integer():
        nu, nl = int(nu), int(nl)
        if nu + nl != len(xy) - 1:
            raise AirfoilError(f"{source}: the counts line says {nu} + {nl} points, the file has "
                               f"{len(xy) - 1}. Fix: correct the counts (Lednicer format).")
        upper, lower = xy[1:1 + nu], xy[1 + nu:]
        return np.concatenate([upper[::-1], lower[1:] if np.allclose(lower[0], upper[0])
                               else lower])
    return xy


def mean_line(xy: np.ndarray, source: str = "<coordinates>") -> tuple[np.ndarray, np.ndarray]:
    """The mean line ``(x, z)`` (chord fractions, height / chord from the chord line) of an
    outline in Selig order, sampled at cosine-spaced chord fractions."""
    xy = _ordered(np.asarray(xy, dtype=float), source)
    if not np.all(np.isfinite(xy)):
        raise AirfoilError(f"{source}: coordinates that are not finite numbers. Fix: check the "
                           "file.")
    te = 0.5 * (xy[0] + xy[-1])
    # the leading edge: the point farthest from the trailing edge (XFOIL's definition); the point
    # of least x would tilt the chord line of a cambered section by its nose radius
    i_le = int(np.argmax(np.sum((xy - te) ** 2, axis=1)))
    le = xy[i_le]
    chord = te - le
    c = float(np.hypot(*chord))
    if c <= 0 or i_le in (0, len(xy) - 1):
        raise AirfoilError(f"{source}: no leading edge between the two trailing-edge ends. Fix: "
                           "order the points around the airfoil (Selig: trailing edge, upper "
                           "surface, leading edge, lower surface, trailing edge).")
    ex = chord / c
    ez = np.array([-ex[1], ex[0]])
    local = np.stack([(xy - le) @ ex / c, (xy - le) @ ez / c], axis=1)
    first, second = local[:i_le + 1][::-1], local[i_le:]  # both from the leading edge aft
    sides = []
    for side in (first, second):
        order = np.argsort(side[:, 0], kind="stable")
        xs, zs = side[order, 0], side[order, 1]
        keep = np.concatenate([[True], np.diff(xs) > 1e-12])
        if keep.sum() < 2:
            raise AirfoilError(f"{source}: one surface has fewer than two distinct points. Fix: "
                               "give both surfaces.")
        sides.append((xs[keep], zs[keep]))
    x = 0.5 * (1.0 - np.cos(np.linspace(0.0, np.pi, _LINE_POINTS)))
    z = 0.5 * (np.interp(x, *sides[0]) + np.interp(x, *sides[1]))
    return x, z - (z[0] + (z[-1] - z[0]) * x)  # exactly zero at both ends of the chord


def _pchip(x, z):
    # imported here, not with the module: importing scipy.interpolate starts OpenBLAS's threads,
    # and a corridor or sweep worker that unpickles an Aircraft before pinning itself to a core
    # would keep those threads free on every core (sched_setaffinity pins one thread only); two
    # such workers ran their rows 5-7x slower
    from scipy.interpolate import PchipInterpolator

    return PchipInterpolator(x, z)


@dataclass(frozen=True, eq=False)
class Airfoil:
    """A section's mean line. ``label`` says where it came from (for messages and ``view``)."""

    label: str
    naca: str | None = None
    camber: float = 0.0
    line_x: np.ndarray | None = None  # chord fractions of a tabulated mean line
    line_z: np.ndarray | None = None  # its height / chord
    coordinates: np.ndarray | None = None  # the outline as given (Selig order), if any

    @classmethod
    def from_coordinates(cls, xy, label: str) -> Airfoil:
        xy = _ordered(np.asarray(xy, dtype=float), label)
        x, z = mean_line(xy, label)
        return cls(label=label, line_x=x, line_z=z, coordinates=xy)

    @property
    def is_flat(self) -> bool:
        if self.naca is not None:
            return self.naca[0] == "0"
        if self.line_z is not None:
            return bool(np.all(np.abs(self.line_z) < 1e-12))
        return self.camber == 0.0

    def height(self, x) -> np.ndarray:
        """Mean-line height z/c at chord fractions ``x``."""
        x = np.asarray(x, dtype=float)
        if self.naca is not None:
            return naca4_camber(self.naca, x)
        if self.line_z is not None:
            return _pchip(self.line_x, self.line_z)(x)
        return 4.0 * self.camber * x * (1.0 - x)

    def slope(self, x) -> np.ndarray:
        """Mean-line slope dz/dx at chord fractions ``x``."""
        x = np.asarray(x, dtype=float)
        if self.naca is not None:
            return naca4_slope(self.naca, x)
        if self.line_z is not None:
            return _pchip(self.line_x, self.line_z).derivative()(x)
        return 4.0 * self.camber * (1.0 - 2.0 * x)
