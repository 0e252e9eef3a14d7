"""Aircraft description: the TOML file format, its validation and the parsed description.

Body ("geometry") axes follow AVL: x aft, y right (starboard), z up; lengths in metres. Angles are
in degrees in the file and in radians in everything this module returns. The format is documented
in ``docs/aircraft_format.md``; every error names the file, the key and how to fix it.
"""

from __future__ import annotations

import dataclasses
import hashlib
import math
import tomllib
import warnings
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from .airfoils import Airfoil, AirfoilError, read_coordinates

__all__ = [
    "Airfoil",
    "Body",
    "AircraftFileError",
    "Air",
    "Reference",
    "Mass",
    "Section",
    "Control",
    "Surface",
    "RotorSection",
    "Rotor",
    "Aircraft",
    "load_aircraft",
    "read_aircraft_toml",
    "parse_aircraft",
    "DEFAULT_AIRCRAFT",
]

DEFAULT_AIRCRAFT = "default"


class AircraftFileError(ValueError):
    """An aircraft file that cannot be used, with the file, the key and the fix in the message."""


class AvlImportNote(UserWarning):
    """A keyword of an AVL file that was skipped or approximated (one line each)."""


class GeometryWarning(UserWarning):
    """A geometry that is valid but probably not what was meant (a rotor hub inside a wing)."""


# every surface's panels together (mirrored halves counted): the lattice holds about three dense
# n x n float64 matrices (influence, LU factors, a temporary; 63 GB were asked for 51200 panels),
# and the reference model refines the mesh 3x, so 4000 panels here need about 3.5 GB there
MAX_PANELS = 4000
LATTICE_BYTES_PER_PANEL2 = 24


# --------------------------------------------------------------------------------------------
# Parsed description (plain frozen dataclasses of floats and numpy arrays; SI units, radians)
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Air:
    density: float = 1.225  # kg/m^3 (ISA sea level)
    viscosity: float = 1.81e-5  # Pa s
    speed_of_sound: float = 340.3  # m/s


@dataclass(frozen=True)
class Reference:
    area: float  # m^2
    chord: float  # m
    span: float  # m
    point: np.ndarray  # (3,) m
    speed: float  # m/s, for the fixed q_ref used in hover


@dataclass(frozen=True)
class Mass:
    mass: float  # kg
    cg: np.ndarray  # (3,) m
    inertia: np.ndarray  # (3, 3) kg m^2


@dataclass(frozen=True)
class Section:
    le: np.ndarray  # (3,) m
    chord: float  # m
    twist: float  # rad, positive leading edge up
    airfoil: Airfoil | None = None  # None: the surface's
    claf: float = 1.0  # lift-slope factor: dcl/dalpha = 2 pi claf (AVL's CLAF)
    cd0: float | None = None  # profile polar; None: the surface's
    cd2: float | None = None
    cl_max: float | None = None
    # a section polar computed from the shape (vtol_aero.polars): its numbers, for view
    polar: Any = None
    # incidence added to the twist [rad]: the computed zero-lift angle minus thin-airfoil
    # theory's for the mean line (0 unless the polar is computed)
    incidence_shift: float = 0.0
    # the strips from this section to the next and their spacing (AVL's section Nspan Sspace);
    # None: the surface's panels_span and spacing_span cover the whole surface
    panels_span: int | None = None
    spacing_span: str | float | None = None


@dataclass(frozen=True)
class Control:
    name: str
    hinge: float  # chord fraction of the hinge line at the start of ``span``
    span: tuple[float, float]  # fraction of the semispan covered
    mirror_sign: float  # +1 symmetric, -1 antisymmetric on the mirrored half (AVL's SgnDup)
    gain: float = 1.0  # degrees of deflection per degree of the control variable
    hinge_end: float | None = None  # the hinge at the end of ``span`` (None: the same)

    def hinge_at(self, frac: float) -> float:
        """The hinge chord fraction at spanwise fraction ``frac`` (linear between the ends)."""
        if self.hinge_end is None:
            return self.hinge
        s0, s1 = self.span
        return self.hinge + (self.hinge_end - self.hinge) * (frac - s0) / (s1 - s0)


@dataclass(frozen=True)
class Surface:
    name: str
    mirror: bool
    panels_chord: int
    panels_span: int
    # "cosine", "uniform", "sine", "-sine", or AVL's spacing number in [-3, 3] (a blend)
    spacing_span: str | float
    spacing_chord: str | float
    airfoil: Airfoil  # the sections' mean line unless a section names its own
    cd0: float  # the sections' polar unless a section gives its own
    cd2: float
    cl_max: float
    sections: tuple[Section, ...]
    controls: tuple[Control, ...]
    component: str = ""  # surfaces of one component see each other's vortices without a core
    polar_from: str = ""  # "neuralfoil": section polars computed from the shapes; "": given
    # False: the surface sheds no wake (AVL's NOWAKE, for a fuselage's flat surfaces): each
    # strip's circulations sum to zero, which replaces its last panel's flow tangency
    wake: bool = True
    # the sections' stations (0 ... 1) that the surface's spanwise spacing is laid over, to pick
    # the strip edge each section takes; None: their arc length in y-z. AVL lays it over the arc
    # of the coordinates before SCALE, which the import keeps here when SCALE stretches y and z
    # differently (AVL's 737 sample: its Cm moves 16 % between the two)
    spacing_stations: tuple[float, ...] | None = None

    @property
    def naca(self) -> str | None:
        return self.airfoil.naca

    @property
    def interval_spacing(self) -> tuple[tuple[int, str | float], ...] | None:
        """(strips, spacing) of each interval between sections where the sections give them
        (AVL's section Nspan Sspace); None where the surface's cover it whole."""
        if self.sections[0].panels_span is None:
            return None
        return tuple((sec.panels_span, sec.spacing_span) for sec in self.sections[:-1])

    def section_airfoil(self, i: int) -> Airfoil:
        return self.sections[i].airfoil or self.airfoil

    def section_polar(self, i: int) -> tuple[float, float, float]:
        """``(cd0, cd2, cl_max)`` of section ``i``."""
        s = self.sections[i]
        return (self.cd0 if s.cd0 is None else s.cd0, self.cd2 if s.cd2 is None else s.cd2,
                self.cl_max if s.cl_max is None else s.cl_max)


@dataclass(frozen=True)
class RotorSection:
    cl0: float
    cl_alpha: float  # 1/rad
    cl_min: float
    cl_max: float
    cd0: float
    cd2: float
    cl_cd0: float
    re_ref: float
    re_exp: float


@dataclass(frozen=True)
class Rotor:
    name: str
    group: str
    hub: np.ndarray  # (3,) m
    axis: np.ndarray  # (3,) unit thrust direction at tilt 0
    tilt_axis: np.ndarray | None  # (3,) unit vector, None for a fixed rotor
    tilt_range: tuple[float, float]  # rad
    spin: float  # +1 ccw, -1 cw (seen from behind the disk, looking along the thrust)
    diameter: float  # m
    hub_radius: float  # m
    blades: int
    r_over_R: np.ndarray
    chord_over_R: np.ndarray
    twist: np.ndarray  # rad
    section: RotorSection

    @property
    def radius(self) -> float:
        return 0.5 * self.diameter

    @property
    def tilts(self) -> bool:
        return self.tilt_axis is not None


@dataclass(frozen=True)
class Body:
    """A slender body (fuselage, boom, nacelle) for parasite drag; the low-fidelity model ignores
    bodies, the reference model (``vtol_aero.reference``) adds their drag."""

    name: str
    center: np.ndarray  # (3,) m
    axis: np.ndarray  # (3,) unit vector along the body
    length: float  # m
    diameter: float  # m (maximum)


@dataclass(frozen=True, eq=False)  # hashed by identity: JAX treats it as static
class Aircraft:
    name: str
    source: str  # file path, or "default"
    sha256: str  # hash of the file's bytes (saved models record it)
    reference: Reference
    mass: Mass
    air: Air
    surfaces: tuple[Surface, ...]
    rotors: tuple[Rotor, ...]
    bodies: tuple[Body, ...] = ()
    extra: dict = field(default_factory=dict, compare=False)

    @property
    def rotor_names(self) -> tuple[str, ...]:
        return tuple(r.name for r in self.rotors)

    @property
    def tilt_rotor_names(self) -> tuple[str, ...]:
        return tuple(r.name for r in self.rotors if r.tilts)

    @property
    def groups(self) -> dict[str, tuple[str, ...]]:
        out: dict[str, list[str]] = {}
        for r in self.rotors:
            out.setdefault(r.group, []).append(r.name)
        return {k: tuple(v) for k, v in out.items()}

    @property
    def control_names(self) -> tuple[str, ...]:
        names: list[str] = []
        for s in self.surfaces:
            for c in s.controls:
                if c.name not in names:
                    names.append(c.name)
        return tuple(names)

    @property
    def weight(self) -> float:
        return self.mass.mass * 9.80665


# --------------------------------------------------------------------------------------------
# Validation helpers
# --------------------------------------------------------------------------------------------
class _Ctx:
    """Where in which file a value sits, for error messages."""

    def __init__(self, source: str, where: str = ""):
        self.source = source
        self.where = where

    def sub(self, where: str) -> _Ctx:
        return _Ctx(self.source, f"{self.where}.{where}" if self.where else where)

    def fail(self, key: str, got: Any, expected: str, fix: str) -> AircraftFileError:
        loc = f"{self.where}.{key}" if self.where else key
        return AircraftFileError(
            f"{self.source}: key '{loc}': got {got!r}, expected {expected}. Fix: {fix}"
        )


def _check_keys(table: dict, ctx: _Ctx, required: set[str], optional: set[str]) -> None:
    if not isinstance(table, dict):
        raise AircraftFileError(
            f"{ctx.source}: '{ctx.where}' must be a table, got {type(table).__name__}"
        )
    unknown = sorted(set(table) - required - optional)
    if unknown:
        allowed = ", ".join(sorted(required | optional))
        raise AircraftFileError(
            f"{ctx.source}: unknown key '{ctx.where + '.' if ctx.where else ''}{unknown[0]}'. "
            f"Allowed keys here: {allowed}. Fix: remove it or correct its spelling."
        )
    missing = sorted(required - set(table))
    if missing:
        raise AircraftFileError(
            f"{ctx.source}: missing key '{ctx.where + '.' if ctx.where else ''}{missing[0]}'. "
            f"Fix: add it (see docs/aircraft_format.md)."
        )


def _number(t: dict, key: str, ctx: _Ctx, *, positive=False, nonneg=False, default=None,
            lo=None, hi=None, unit="") -> float:
    if key not in t:
        if default is None:
            raise ctx.fail(key, "nothing", f"a number{unit}", "add the key")
        return float(default)
    v = t[key]
    if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
        raise ctx.fail(key, v, f"a finite number{unit}", "write a plain number")
    v = float(v)
    if positive and v <= 0:
        raise ctx.fail(key, v, f"a positive number{unit}", "use a value > 0")
    if nonneg and v < 0:
        raise ctx.fail(key, v, f"a non-negative number{unit}", "use a value >= 0")
    if lo is not None and v < lo or hi is not None and v > hi:
        raise ctx.fail(key, v, f"a number in [{lo}, {hi}]{unit}", "bring it into range")
    return v


def _integer(t: dict, key: str, ctx: _Ctx, *, lo=1, hi=10_000, default=None) -> int:
    if key not in t:
        if default is None:
            raise ctx.fail(key, "nothing", "an integer", "add the key")
        return int(default)
    v = t[key]
    if isinstance(v, bool) or not isinstance(v, int) or not lo <= v <= hi:
        raise ctx.fail(key, v, f"an integer in [{lo}, {hi}]", "write a whole number in range")
    return int(v)


def _vector(t: dict, key: str, ctx: _Ctx, n: int = 3, *, unit=False, default=None) -> np.ndarray:
    if key not in t:
        if default is None:
            raise ctx.fail(key, "nothing", f"a list of {n} numbers", "add the key")
        return np.asarray(default, dtype=float)
    v = t[key]
    ok = isinstance(v, list) and len(v) == n and all(
        isinstance(x, int | float) and not isinstance(x, bool) and math.isfinite(x) for x in v
    )
    if not ok:
        raise ctx.fail(key, v, f"a list of {n} finite numbers", f"write e.g. {[0.0] * n}")
    a = np.asarray(v, dtype=float)
    if unit:
        norm = float(np.linalg.norm(a))
        if norm < 1e-9:
            raise ctx.fail(key, v, "a non-zero direction vector", "give a vector of length > 0")
        a = a / norm
    return a


def _array(t: dict, key: str, ctx: _Ctx) -> np.ndarray:
    v = t.get(key)
    ok = isinstance(v, list) and len(v) >= 2 and all(
        isinstance(x, int | float) and not isinstance(x, bool) and math.isfinite(x) for x in v
    )
    if not ok:
        raise ctx.fail(key, v, "a list of at least 2 finite numbers", "write e.g. [0.2, 1.0]")
    return np.asarray(v, dtype=float)


def _string(t: dict, key: str, ctx: _Ctx, *, choices=None, default=None) -> str:
    if key not in t:
        if default is None:
            raise ctx.fail(key, "nothing", "a string", "add the key")
        return default
    v = t[key]
    if not isinstance(v, str) or not v:
        raise ctx.fail(key, v, "a non-empty string", 'write e.g. "name"')
    if choices is not None and v not in choices:
        raise ctx.fail(key, v, f"one of {sorted(choices)}", f"use one of {sorted(choices)}")
    return v


SPACINGS = ("cosine", "uniform", "sine", "-sine")


def _spacing(t: dict, key: str, ctx: _Ctx, default: str) -> str | float:
    """``spacing_span`` or ``spacing_chord``: a name, or AVL's spacing number (Sspace, Cspace:
    0 uniform, 1 cosine, 2 sine bunched at the first section or the leading edge, -2 at the
    last or the trailing edge, 3 uniform; between them a blend, as AVL's spacers)."""
    v = t.get(key, default)
    if isinstance(v, str) and v in SPACINGS:
        return v
    if isinstance(v, int | float) and not isinstance(v, bool) and -3.0 <= v <= 3.0:
        return float(v)
    raise ctx.fail(key, v, f"one of {list(SPACINGS)} or AVL's spacing number in [-3, 3]",
                   f'write e.g. {key} = "cosine" (or -2.0: sine, bunched at the far end)')


def _bool(t: dict, key: str, ctx: _Ctx, default: bool) -> bool:
    v = t.get(key, default)
    if not isinstance(v, bool):
        raise ctx.fail(key, v, "true or false", "write true or false (lower case)")
    return v


# --------------------------------------------------------------------------------------------
# Tables
# --------------------------------------------------------------------------------------------
def _parse_reference(t: dict, ctx: _Ctx) -> Reference:
    _check_keys(t, ctx, {"area", "chord", "span", "point", "speed"}, set())
    return Reference(
        area=_number(t, "area", ctx, positive=True, unit=" [m^2]"),
        chord=_number(t, "chord", ctx, positive=True, unit=" [m]"),
        span=_number(t, "span", ctx, positive=True, unit=" [m]"),
        point=_vector(t, "point", ctx),
        speed=_number(t, "speed", ctx, positive=True, unit=" [m/s]"),
    )


def _parse_mass(t: dict, ctx: _Ctx) -> Mass:
    _check_keys(t, ctx, {"mass", "cg", "inertia"}, {"products"})
    ixx, iyy, izz = _vector(t, "inertia", ctx)
    if min(ixx, iyy, izz) <= 0:
        raise ctx.fail("inertia", t["inertia"], "positive moments of inertia [kg m^2]",
                       "use values > 0")
    ixy, ixz, iyz = _vector(t, "products", ctx, default=[0.0, 0.0, 0.0])
    inertia = np.array([[ixx, -ixy, -ixz], [-ixy, iyy, -iyz], [-ixz, -iyz, izz]])
    return Mass(mass=_number(t, "mass", ctx, positive=True, unit=" [kg]"),
                cg=_vector(t, "cg", ctx), inertia=inertia)


def _parse_air(t: dict, ctx: _Ctx) -> Air:
    _check_keys(t, ctx, set(), {"density", "viscosity", "speed_of_sound"})
    d = Air()
    return Air(
        density=_number(t, "density", ctx, positive=True, default=d.density),
        viscosity=_number(t, "viscosity", ctx, positive=True, default=d.viscosity),
        speed_of_sound=_number(t, "speed_of_sound", ctx, positive=True,
                               default=d.speed_of_sound),
    )


def _parse_airfoil(airfoil: dict, actx: _Ctx, base: Path) -> Airfoil:
    kinds = ("naca", "camber", "file", "coordinates")
    _check_keys(airfoil, actx, set(), set(kinds))
    given = [k for k in kinds if k in airfoil]
    if len(given) != 1:
        raise actx.fail("naca", airfoil, "exactly one of naca, camber, file or coordinates",
                        'write airfoil = { naca = "2412" }, { camber = 0.02 }, '
                        '{ file = "ag40d.dat" } or { coordinates = [[1.0, 0.0], ...] }')
    kind = given[0]
    if kind == "naca":
        naca = airfoil["naca"]
        if not (isinstance(naca, str) and len(naca) == 4 and naca.isdigit()):
            raise actx.fail("naca", naca, "a 4-digit NACA code as a string", 'write naca = "0012"')
        if naca[0] != "0" and naca[1] == "0":
            raise actx.fail("naca", naca, "a camber position digit 1-9 when camber is non-zero",
                            'write e.g. "2412"')
        return Airfoil(label=f"NACA {naca}", naca=naca)
    if kind == "camber":
        m = _number(airfoil, "camber", actx, lo=-0.15, hi=0.15)
        return Airfoil(label=f"parabolic camber {m:g}", camber=m)
    try:
        if kind == "file":
            name = _string(airfoil, "file", actx)
            path = Path(name) if Path(name).is_absolute() else base / name
            return Airfoil.from_coordinates(read_coordinates(path), label=name)
        pts = airfoil["coordinates"]
        ok = isinstance(pts, list) and all(
            isinstance(q, list) and len(q) == 2 and all(
                isinstance(v, int | float) and not isinstance(v, bool) for v in q) for q in pts)
        if not ok:
            raise actx.fail("coordinates", pts, "a list of [x, y] pairs around the airfoil",
                            "write coordinates = [[1.0, 0.0], [0.5, 0.06], [0.0, 0.0], ...]")
        return Airfoil.from_coordinates(pts, label=f"{len(pts)} coordinates")
    except AirfoilError as exc:
        raise AircraftFileError(f"{actx.source}: key '{actx.where}': {exc}") from None


def _parse_polar(polar: dict, pctx: _Ctx, default: tuple | None, surface: bool = False):
    _check_keys(polar, pctx, set(), {"cd0", "cd2", "cl_max"} | (
        {"from", "speed"} if surface else set()))
    d = default or (0.0, 0.0, 1.4)
    return (_number(polar, "cd0", pctx, nonneg=True, default=d[0]),
            _number(polar, "cd2", pctx, nonneg=True, default=d[1]),
            _number(polar, "cl_max", pctx, positive=True, default=d[2]))


def _base_dir(source: str) -> Path:
    return Path(source).parent if source not in (DEFAULT_AIRCRAFT, "<memory>") else Path.cwd()


def _polar_source(polar: dict, pctx: _Ctx, reference: Reference) -> tuple[str, float]:
    """The surface polar's ``from`` ("" or "neuralfoil") and ``speed`` [m/s] for its Reynolds
    numbers (default: the reference speed)."""
    src = polar.get("from", "")
    if src not in ("", "neuralfoil"):
        raise pctx.fail("from", src, '"neuralfoil" (section polars computed from the shapes), '
                        "or no key (polar numbers given)", 'write from = "neuralfoil"')
    if "speed" in polar and not src:
        raise pctx.fail("speed", polar["speed"], 'a speed only with from = "neuralfoil"',
                        'add from = "neuralfoil" or remove speed')
    speed = _number(polar, "speed", pctx, positive=True, unit=" [m/s]",
                    default=reference.speed)
    return src, speed


def _computed_section(s_raw: dict, sec: Section, surf_given: dict, airfoil: Airfoil,
                      reynolds: float, where: str) -> Section:
    """``sec`` with the numbers the file leaves out computed from its shape (NeuralFoil); what
    the file gives (on the section, else on the surface) wins."""
    from .polars import PolarError, section_polar, thin_airfoil_zero_lift

    try:
        p = section_polar(airfoil, reynolds, where)
    except PolarError as exc:
        raise AircraftFileError(str(exc)) from None
    given = dict(s_raw.get("polar", {}))
    pick = {k: given.get(k, surf_given.get(k, getattr(p, k))) for k in ("cd0", "cd2", "cl_max")}
    return dataclasses.replace(
        sec, cd0=float(pick["cd0"]), cd2=float(pick["cd2"]), cl_max=float(pick["cl_max"]),
        claf=sec.claf if "claf" in s_raw else p.cl_alpha / (2.0 * math.pi), polar=p,
        incidence_shift=thin_airfoil_zero_lift(airfoil) - p.alpha0)


def _parse_surface(t: dict, ctx: _Ctx, reference: Reference, air: Air) -> Surface:
    _check_keys(
        t, ctx, {"name", "section"},
        {"mirror", "panels_chord", "panels_span", "spacing_span", "spacing_chord", "airfoil",
         "polar", "control", "component", "wake", "spacing_stations"},
    )
    name = _string(t, "name", ctx)
    ctx = _Ctx(ctx.source, f"surface '{name}'")
    component = t.get("component", name)
    if isinstance(component, bool) or not isinstance(component, str | int) or component == "":
        raise ctx.fail("component", component, "a name or number shared by surfaces that are "
                       "one component", 'write e.g. component = "wing"')
    base = _base_dir(ctx.source)
    airfoil = _parse_airfoil(t.get("airfoil", {"camber": 0.0}), ctx.sub("airfoil"), base)
    polar_t = t.get("polar", {})
    cd0, cd2, cl_max = _parse_polar(polar_t, ctx.sub("polar"), None, surface=True)
    polar_from, polar_speed = _polar_source(polar_t, ctx.sub("polar"), reference)
    sections_raw = t["section"]
    if not isinstance(sections_raw, list) or len(sections_raw) < 2:
        raise ctx.fail("section", sections_raw, "at least two [[surface.section]] tables",
                       "add a root and a tip section")
    sections = []
    for i, s in enumerate(sections_raw):
        sctx = ctx.sub(f"section[{i}]")
        _check_keys(s, sctx, {"le", "chord"}, {"twist_deg", "airfoil", "claf", "polar",
                                                "panels_span", "spacing_span"})
        polar = (None, None, None)
        if "polar" in s:
            polar = _parse_polar(s["polar"], sctx.sub("polar"), (cd0, cd2, cl_max))
        sections.append(Section(
            le=_vector(s, "le", sctx),
            chord=_number(s, "chord", sctx, positive=True, unit=" [m]"),
            twist=math.radians(_number(s, "twist_deg", sctx, default=0.0, lo=-45, hi=45)),
            airfoil=(_parse_airfoil(s["airfoil"], sctx.sub("airfoil"), base)
                     if "airfoil" in s else None),
            claf=_number(s, "claf", sctx, default=1.0, lo=0.5, hi=2.0),
            cd0=polar[0], cd2=polar[1], cl_max=polar[2],
            panels_span=(_integer(s, "panels_span", sctx, hi=400, default=1)
                         if "panels_span" in s else None),
            spacing_span=(_spacing(s, "spacing_span", sctx, "cosine")
                          if "spacing_span" in s else None),
        ))
        if polar_from:
            reynolds = air.density * polar_speed * sections[-1].chord / air.viscosity
            sections[-1] = _computed_section(
                s, sections[-1], polar_t, sections[-1].airfoil or airfoil, reynolds,
                f"{ctx.source}: surface '{name}' section[{i}]")
    for i, (a, b) in enumerate(zip(sections, sections[1:], strict=False)):
        if np.linalg.norm(b.le - a.le) < 1e-9:
            raise ctx.fail("section", "two sections at the same leading edge",
                           "sections at distinct spanwise positions", "move or remove one")
        if np.hypot(*(b.le - a.le)[1:]) < 1e-9:
            raise ctx.fail(f"section[{i + 1}].le", list(b.le), "a leading edge that moves in y or "
                           f"z from section[{i}] ({list(a.le)}); sections that differ only in x "
                           "span nothing", "give the sections distinct spanwise (y) or, for a "
                           "fin, vertical (z) positions")
    sections, panels_span = _interval_spacing(t, sections, ctx)
    stations = _stations(t, sections, ctx)
    controls = []
    for i, c in enumerate(t.get("control", [])):
        cctx = ctx.sub(f"control[{i}]")
        _check_keys(c, cctx, {"name"}, {"hinge", "span", "mirror_sign", "gain"})
        span = _vector(c, "span", cctx, n=2, default=[0.0, 1.0])
        if not 0.0 <= span[0] < span[1] <= 1.0:
            raise cctx.fail("span", list(span), "two fractions 0 <= start < end <= 1",
                            "write e.g. span = [0.0, 1.0]")
        sign = _number(c, "mirror_sign", cctx, default=1.0, lo=-10.0, hi=10.0)
        if sign == 0.0:
            raise cctx.fail("mirror_sign", sign, "a non-zero factor (+1 symmetric, -1 "
                            "antisymmetric)", "use 1 (elevator) or -1 (aileron)")
        hinge = c.get("hinge", 0.75)
        if isinstance(hinge, list):
            h0, h1 = _vector(c, "hinge", cctx, n=2)
            hinge_end = h1
        else:
            h0, hinge_end = hinge, None
        for h in (h0, hinge_end):
            if h is not None and (isinstance(h, bool) or not isinstance(h, int | float)
                                  or not 0.0 <= h <= 0.99):
                raise cctx.fail("hinge", hinge, "a chord fraction in [0, 0.99], or [start, end] "
                                "along the control's span", "write e.g. hinge = 0.75")
        controls.append(Control(
            name=_string(c, "name", cctx),
            hinge=float(h0),
            span=(float(span[0]), float(span[1])),
            mirror_sign=sign,
            gain=_number(c, "gain", cctx, default=1.0, lo=-10.0, hi=10.0),
            hinge_end=None if hinge_end is None else float(hinge_end),
        ))
    return Surface(
        name=name,
        mirror=_bool(t, "mirror", ctx, False),
        panels_chord=_integer(t, "panels_chord", ctx, hi=64, default=6),
        panels_span=panels_span,
        spacing_span=_spacing(t, "spacing_span", ctx, "cosine"),
        spacing_chord=_spacing(t, "spacing_chord", ctx, "uniform"),
        airfoil=airfoil,
        cd0=cd0,
        cd2=cd2,
        cl_max=cl_max,
        sections=tuple(sections),
        controls=tuple(controls),
        component=str(component),
        polar_from=polar_from,
        wake=_bool(t, "wake", ctx, True),
        spacing_stations=stations,
    )


def _stations(t: dict, sections: list[Section], ctx: _Ctx) -> tuple[float, ...] | None:
    """``spacing_stations``: one number per section, from 0 to 1, increasing."""
    if "spacing_stations" not in t:
        return None
    v = t["spacing_stations"]
    ok = (isinstance(v, list) and len(v) == len(sections)
          and all(isinstance(x, int | float) and not isinstance(x, bool) for x in v))
    if ok:
        x = np.asarray(v, dtype=float)
        ok = x[0] == 0.0 and x[-1] == 1.0 and bool(np.all(np.diff(x) > 0))
    if not ok:
        raise ctx.fail("spacing_stations", v, f"{len(sections)} numbers (one per section) "
                       "rising from 0 to 1", "give each section's station, or leave the key "
                       "out (the sections' arc length)")
    if any(sec.panels_span is not None for sec in sections):
        raise ctx.fail("spacing_stations", v, "stations for the surface's own panels_span",
                       "leave them out: each section's panels_span lays out its own interval")
    return tuple(float(x) for x in v)


def _interval_spacing(t: dict, sections: list[Section], ctx: _Ctx):
    """The surface's strips: its own ``panels_span`` over the whole surface, or each section's
    ``panels_span`` (and ``spacing_span``) for the interval to the next one, as AVL's section
    Nspan Sspace (then the surface's is their sum). Returns the sections, each interval's spacing
    filled in, and the surface's strip count."""
    given = [i for i, sec in enumerate(sections) if sec.panels_span is not None]
    spaced = [i for i, sec in enumerate(sections) if sec.spacing_span is not None]
    for i in spaced:
        if sections[i].panels_span is None:
            raise ctx.fail(f"section[{i}].spacing_span", sections[i].spacing_span,
                           "a spacing beside the section's own panels_span",
                           f"give section[{i}] a panels_span too, or set spacing_span on the "
                           "surface")
    if not given:
        return sections, _integer(t, "panels_span", ctx, hi=400, default=12)
    last = len(sections) - 1
    if last in given:
        raise ctx.fail(f"section[{last}].panels_span", sections[last].panels_span,
                       "no strip count on the last section (a section's panels_span covers the "
                       "interval to the next section)", "remove it from the last section")
    if "panels_span" in t:
        raise ctx.fail("panels_span", t["panels_span"], "the strips given once: on the surface "
                       "(spaced over all of it) or on each section (its interval)",
                       "remove the surface's panels_span, or the sections'")
    missing = [i for i in range(last) if i not in given]
    if missing:
        raise ctx.fail(f"section[{missing[0]}].panels_span", "nothing", "a strip count on every "
                       "section but the last, once one section gives one",
                       f"give section[{missing[0]}] a panels_span")
    kind = _spacing(t, "spacing_span", ctx, "cosine")
    sections = [s if s.spacing_span is not None or i == last
                else dataclasses.replace(s, spacing_span=kind) for i, s in enumerate(sections)]
    return sections, sum(s.panels_span for s in sections[:-1])


_ROTOR_SECTION_KEYS = {"cl0", "cl_alpha", "cl_min", "cl_max", "cd0", "cd2", "cl_cd0", "re_ref",
                       "re_exp"}


def _parse_rotor(t: dict, ctx: _Ctx) -> Rotor:
    _check_keys(
        t, ctx,
        {"name", "hub", "axis", "spin", "diameter", "blades", "r_over_R", "chord_over_R",
         "twist_deg", "section"},
        {"group", "tilt_axis", "tilt_range_deg", "hub_radius"},
    )
    name = _string(t, "name", ctx)
    ctx = _Ctx(ctx.source, f"rotor '{name}'")
    diameter = _number(t, "diameter", ctx, positive=True, unit=" [m]")
    hub_radius = _number(t, "hub_radius", ctx, nonneg=True, default=0.1 * diameter / 2)
    if hub_radius >= 0.5 * diameter:
        raise ctx.fail("hub_radius", hub_radius, f"less than the radius {diameter / 2} m",
                       "use a smaller hub radius")
    r = _array(t, "r_over_R", ctx)
    c = _array(t, "chord_over_R", ctx)
    tw = _array(t, "twist_deg", ctx)
    for key, arr in (("chord_over_R", c), ("twist_deg", tw)):
        if len(arr) != len(r):
            raise ctx.fail(key, list(arr), f"{len(r)} values, one per r_over_R entry",
                           "give r_over_R, chord_over_R and twist_deg the same length")
    if np.any(np.diff(r) <= 0) or r[0] < 0 or r[-1] > 1.0:
        raise ctx.fail("r_over_R", list(r), "strictly increasing fractions in [0, 1]",
                       "sort the stations and keep them within the blade")
    if np.any(c <= 0):
        raise ctx.fail("chord_over_R", list(c), "positive chords", "use values > 0")
    sec = t["section"]
    sctx = ctx.sub("section")
    _check_keys(sec, sctx, _ROTOR_SECTION_KEYS, set())
    section = RotorSection(
        cl0=_number(sec, "cl0", sctx),
        cl_alpha=_number(sec, "cl_alpha", sctx, positive=True, unit=" [1/rad]"),
        cl_min=_number(sec, "cl_min", sctx),
        cl_max=_number(sec, "cl_max", sctx),
        cd0=_number(sec, "cd0", sctx, nonneg=True),
        cd2=_number(sec, "cd2", sctx, nonneg=True),
        cl_cd0=_number(sec, "cl_cd0", sctx),
        re_ref=_number(sec, "re_ref", sctx, positive=True),
        re_exp=_number(sec, "re_exp", sctx, lo=-2.0, hi=0.0),
    )
    if not section.cl_min < section.cl0 < section.cl_max:
        raise sctx.fail("cl_max", section.cl_max, f"cl_min < cl0 < cl_max (cl0 = {section.cl0})",
                        "check the section's lift limits")
    axis = _vector(t, "axis", ctx, unit=True)
    tilt_axis = None
    tilt_range = (0.0, 0.0)
    if "tilt_axis" in t:
        tilt_axis = _vector(t, "tilt_axis", ctx, unit=True)
        if abs(float(tilt_axis @ axis)) > 0.999:
            raise ctx.fail("tilt_axis", t["tilt_axis"], "an axis not parallel to the thrust axis",
                           "tilt about an axis perpendicular to 'axis'")
        lo, hi = _vector(t, "tilt_range_deg", ctx, n=2, default=[0.0, 90.0])
        if not -180 <= lo < hi <= 180:
            raise ctx.fail("tilt_range_deg", [lo, hi], "[min, max] with min < max in degrees",
                           "write e.g. tilt_range_deg = [0.0, 110.0]")
        tilt_range = (math.radians(lo), math.radians(hi))
    elif "tilt_range_deg" in t:
        raise ctx.fail("tilt_range_deg", t["tilt_range_deg"], "no tilt range on a fixed rotor",
                       "add tilt_axis, or remove tilt_range_deg")
    spin = _string(t, "spin", ctx, choices={"ccw", "cw"})
    return Rotor(
        name=name,
        group=_string(t, "group", ctx, default=name),
        hub=_vector(t, "hub", ctx),
        axis=axis,
        tilt_axis=tilt_axis,
        tilt_range=tilt_range,
        spin=1.0 if spin == "ccw" else -1.0,
        diameter=diameter,
        hub_radius=hub_radius,
        blades=_integer(t, "blades", ctx, lo=1, hi=12),
        r_over_R=r,
        chord_over_R=c,
        twist=np.radians(tw),
        section=section,
    )


def _parse_body(t: dict, ctx: _Ctx) -> Body:
    _check_keys(t, ctx, {"name", "center", "length", "diameter"}, {"axis"})
    length = _number(t, "length", ctx, positive=True, unit=" [m]")
    diameter = _number(t, "diameter", ctx, positive=True, unit=" [m]")
    if diameter > length:
        raise ctx.fail("diameter", diameter, f"at most the length ({length:g} m)",
                       "describe a slender body (length >= diameter)")
    return Body(name=_string(t, "name", ctx), center=_vector(t, "center", ctx),
                axis=_vector(t, "axis", ctx, unit=True, default=[1.0, 0.0, 0.0]),
                length=length, diameter=diameter)


def _inside_surface(point, srf) -> bool:
    """Whether ``point`` lies inside the thin slab of one surface: between two sections in span,
    between leading and trailing edge, within 5 % of the local chord of its mean plane."""
    halves = [1.0, -1.0] if srf.mirror else [1.0]
    for sign in halves:
        p = np.array(point, dtype=float) * np.array([1.0, sign, 1.0])
        for a, b in zip(srf.sections, srf.sections[1:], strict=False):
            d = (b.le - a.le)[1:]
            span2 = float(d @ d)
            t = float((p[1:] - a.le[1:]) @ d) / span2
            if not 0.0 <= t <= 1.0:
                continue
            le = a.le + t * (b.le - a.le)
            chord = a.chord + t * (b.chord - a.chord)
            normal = np.array([-d[1], d[0]]) / np.sqrt(span2)  # in the y-z plane
            off = abs(float((p[1:] - le[1:]) @ normal))
            if le[0] <= p[0] <= le[0] + chord and off <= 0.05 * chord:
                return True
    return False


def parse_aircraft(data: dict, source: str = "<memory>", sha256: str = "") -> Aircraft:
    """Validate a TOML document already read into a dict and return the :class:`Aircraft`."""
    ctx = _Ctx(source)
    _check_keys(data, ctx, {"reference", "mass"}, {"name", "air", "surface", "rotor", "body"})
    reference = _parse_reference(data["reference"], ctx.sub("reference"))
    air = _parse_air(data.get("air", {}), ctx.sub("air"))
    surfaces = tuple(_parse_surface(s, _Ctx(source, f"surface[{i}]"), reference, air)
                     for i, s in enumerate(data.get("surface", [])))
    rotors = tuple(_parse_rotor(r, _Ctx(source, f"rotor[{i}]"))
                   for i, r in enumerate(data.get("rotor", [])))
    bodies = tuple(_parse_body(b, _Ctx(source, f"body[{i}]"))
                   for i, b in enumerate(data.get("body", [])))
    if not surfaces and not rotors:
        raise AircraftFileError(f"{source}: no [[surface]] and no [[rotor]]. Fix: describe at "
                                "least one lifting surface or one rotor.")
    for kind, names in (("surface", [s.name for s in surfaces]),
                        ("rotor", [r.name for r in rotors]),
                        ("body", [b.name for b in bodies])):
        dup = {n for n in names if names.count(n) > 1}
        if dup:
            raise AircraftFileError(f"{source}: {kind} name '{sorted(dup)[0]}' is used twice. "
                                    "Fix: give every one a unique name.")
    clash = {r.group for r in rotors} & {r.name for r in rotors} - {
        r.name for r in rotors if r.group == r.name}
    if clash:
        raise AircraftFileError(f"{source}: '{sorted(clash)[0]}' is both a rotor name and another "
                                "rotor's group. Fix: rename one of them.")
    name = data.get("name", Path(source).stem)
    if not isinstance(name, str):
        raise ctx.fail("name", name, "a string", 'write name = "my aircraft"')
    n_panels = sum(s.panels_chord * s.panels_span * (2 if s.mirror else 1) for s in surfaces)
    if n_panels > MAX_PANELS:
        gb = LATTICE_BYTES_PER_PANEL2 * n_panels**2 / 1e9
        raise AircraftFileError(f"{source}: {n_panels} lattice panels in all (panels_chord x "
                                f"panels_span, mirrored halves counted); at most {MAX_PANELS}. "
                                f"The lattice would need about {gb:.1f} GB (the reference model "
                                f"{9 * gb:.0f} GB). Fix: lower panels_chord or panels_span.")
    for r in rotors:
        for srf in surfaces:
            if _inside_surface(r.hub, srf):
                warnings.warn(f"{source}: rotor '{r.name}' has its hub {list(r.hub)} inside "
                              f"surface '{srf.name}' (within its planform and 5 % of the chord "
                              "of its plane); the model will not stop you, but check the hub "
                              "position.", GeometryWarning, stacklevel=2)
    return Aircraft(
        name=name,
        source=source,
        sha256=sha256,
        reference=reference,
        mass=_parse_mass(data["mass"], ctx.sub("mass")),
        air=air,
        surfaces=surfaces,
        rotors=rotors,
        bodies=bodies,
    )


def read_aircraft_toml(path: str | Path = DEFAULT_AIRCRAFT) -> tuple[dict, str, str]:
    """The aircraft file read into a dict, not yet validated: ``(data, source, sha256)``.
    ``"default"`` reads the embedded aircraft. Raises :class:`AircraftFileError` for a missing
    file or bad TOML."""
    if str(path) == DEFAULT_AIRCRAFT:
        raw = resources.files("vtol_aero").joinpath("data/default_aircraft.toml").read_bytes()
        source = "default"
    else:
        p = Path(path)
        if not p.is_file():
            raise AircraftFileError(f"{p}: no such file. Fix: give the path of an aircraft TOML "
                                    "file, or 'default' for the embedded aircraft.")
        raw = p.read_bytes()
        source = str(p)
    try:
        data = tomllib.loads(raw.decode("utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise AircraftFileError(f"{source}: not valid TOML ({exc}). Fix: check the syntax near "
                                "the position given.") from None
    except RecursionError:
        raise AircraftFileError(f"{source}: tables or arrays nested too deeply to read. Fix: "
                                "an aircraft file nests a few levels at most; check the "
                                "file.") from None
    return data, source, hashlib.sha256(raw).hexdigest()


def load_aircraft(path: str | Path = DEFAULT_AIRCRAFT) -> Aircraft:
    """Read and validate an aircraft file; ``"default"`` gives the embedded 6-rotor tilt-rotor.

    A path ending in ``.avl`` is read as an AVL geometry file (:func:`vtol_aero.avl.read_avl`,
    with a ``.mass`` file of the same stem if there is one); each keyword it skips or
    approximates is reported as an :class:`AvlImportNote` warning.

    Raises
    ------
    AircraftFileError
        If the file is missing, is not valid TOML, or breaks the format; the message names the
        file, the key and the fix.
    """
    if Path(str(path)).suffix.lower() == ".avl":
        from .avl import read_avl

        imported = read_avl(path)
        for note in imported.notes:
            warnings.warn(f"{path}: {note}", AvlImportNote, stacklevel=2)
        raw = Path(path).read_bytes()
        return parse_aircraft(imported.data, source=str(path),
                              sha256=hashlib.sha256(raw).hexdigest())
    data, source, sha256 = read_aircraft_toml(path)
    return parse_aircraft(data, source=source, sha256=sha256)
