"""AVL input files in and out: ``.avl`` geometry (and ``.mass``) to the aircraft TOML, and back.

AVL (Drela & Youngren, ``avl_doc.txt``) and vtol-aero describe lifting surfaces the same way:
sections with leading edge, chord and incidence, interpolated linearly, in the same axes (x aft,
y right, z up). :func:`read_avl` turns a file into the dict that ``load_aircraft`` validates (so
``load_aircraft("plane.avl")`` works directly), with a list of notes: one line for each keyword
it skipped or approximated, naming the keyword and the line. What would change the answer and has
no counterpart here (a ground plane, a hinge axis far from the hinge line) is refused with the
line number and the fix; a leading-edge control is left out, noted. :func:`write_avl` writes an
aircraft's surfaces back to an ``.avl`` file, so AVL itself can be run on exactly the geometry
vtol-aero analyses (``docs/avl.md``).

Mapped: the header (Sref, Cref, Bref, Xref/Yref/Zref; Mach and CDp noted), iYsym = 1 (every
surface mirrored), SURFACE with Nchord/Cspace/Nspan/Sspace, YDUPLICATE 0, SCALE, TRANSLATE,
ANGLE, CDCL; SECTION with Nspan Sspace (each interval's own when the surface gives none),
NACA, AIRFOIL, AFILE, CLAF, CDCL and CONTROL (gain, hinge, SgnDup, and a hinge vector as a gain
factor). Skipped with a note: BODY, NOALBE, NOLOAD, DESIGN. COMPONENT/INDEX n becomes the
surface's ``component``, NOWAKE its ``wake = false``. Rotors are not part of AVL's format: add
``[[rotor]]`` tables to the TOML that ``vtol-aero import-avl`` writes.
"""

from __future__ import annotations

import math
import os
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .aircraft import Aircraft, AircraftFileError
from .lattice import section_fractions

__all__ = ["AvlImport", "read_avl", "computed_polars", "read_avl_mass", "write_avl",
           "write_avl_mass", "aircraft_toml"]

# a reference speed for q_ref (AVL has none): the coefficients' scale in hover, not the physics
AVL_REFERENCE_SPEED = 10.0

_SKIP = {"NOAL": "NOALBE (every surface moves with the body here)",
         "NOLO": "NOLOAD (every surface's load is counted here)"}


@dataclass
class AvlImport:
    """An ``.avl`` file read: the aircraft-file ``data`` dict and one-line ``notes``."""

    data: dict
    notes: list[str] = field(default_factory=list)


class _Lines:
    """The file's meaningful lines, with their line numbers; ``#`` and ``!`` start comments."""

    def __init__(self, path: Path):
        self.path = path
        self.items: list[tuple[int, str]] = []
        for n, raw in enumerate(path.read_text(errors="replace").splitlines(), start=1):
            text = raw.split("!")[0]
            if text.lstrip().startswith("#"):
                continue
            if text.strip():
                self.items.append((n, text.strip()))
        self.i = 0

    def more(self) -> bool:
        return self.i < len(self.items)

    def peek(self) -> tuple[int, str]:
        return self.items[self.i]

    def next(self, what: str) -> tuple[int, str]:
        if not self.more():
            raise self.error(len(self.items) and self.items[-1][0], f"the file ends where {what} "
                             "was expected", f"add {what}")
        item = self.items[self.i]
        self.i += 1
        return item

    def numbers(self, what: str, n_min: int, n_max: int | None = None) -> tuple[int, list[float]]:
        line, text = self.next(what)
        vals = _leading_numbers(text)
        if len(vals) < n_min:
            raise self.error(line, f"got {text!r}, expected {what} ({n_min} number"
                             f"{'s' if n_min > 1 else ''})", "write the numbers AVL's format "
                             "asks for here (avl_doc.txt)")
        return line, vals[:n_max] if n_max else vals

    def error(self, line: int, what: str, fix: str) -> AircraftFileError:
        return AircraftFileError(f"{self.path}, line {line}: {what}. Fix: {fix}.")


def _leading_numbers(text: str) -> list[float]:
    out = []
    for tok in text.replace(",", " ").split():
        try:
            v = float(tok)
        except ValueError:
            break
        if not math.isfinite(v):
            break
        out.append(v)
    return out


def _keyword(text: str) -> str:
    return text.split()[0][:4].upper()


_SURFACE_KEYS = {"COMP", "INDE", "YDUP", "SCAL", "TRAN", "ANGL", "NOWA", "NOAL", "NOLO", "CDCL",
                 "SECT"}
_SECTION_KEYS = {"NACA", "AIRF", "AFIL", "CLAF", "CDCL", "CONT", "DESI"}
_TOP_KEYS = {"SURF", "BODY"}


def _avl_spacing_in(value: float) -> str | float:
    """AVL's Sspace or Cspace as ``spacing_span`` or ``spacing_chord``, exactly: a name for a
    pure spacing, else the number (the lattice blends as AVL's spacers do)."""
    names = {0.0: "uniform", 3.0: "uniform", 1.0: "cosine", -1.0: "cosine", -3.0: "uniform",
             2.0: "sine", -2.0: "-sine"}
    return names.get(float(value), float(value))


def _polar_from_cdcl(vals: list[float], where: str, notes: list[str]) -> dict:
    """AVL's CDCL (CL1 CD1 CL2 CD2 CL3 CD3: negative stall, least drag, positive stall) as
    cd = cd0 + cd2 cl^2 (least squares through the three points) and cl_max = CL3."""
    cl = np.array(vals[0:6:2])
    cd = np.array(vals[1:6:2])
    a = np.stack([np.ones(3), cl**2], axis=1)
    (cd0, cd2), *_ = np.linalg.lstsq(a, cd, rcond=None)
    cd0, cd2 = max(float(cd0), 0.0), max(float(cd2), 0.0)
    miss = float(np.max(np.abs(cd0 + cd2 * cl**2 - cd)))
    if abs(cl[1]) > 1e-9 or miss > 1e-4:
        notes.append(f"{where}: CDCL's least drag sits at CL = {cl[1]:g}; vtol-aero's polar "
                     f"cd0 + cd2 cl^2 is centred at cl = 0 and misses AVL's points by up to "
                     f"{miss:.2g}")
    if cl[2] <= 0:
        raise AircraftFileError(f"{where}: CDCL's CL3 = {cl[2]:g}; expected the positive-stall "
                                "lift coefficient (> 0). Fix: order CL1 < CL2 < CL3.")
    return {"cd0": _round(cd0), "cd2": _round(cd2), "cl_max": float(cl[2])}


def computed_polars(data: dict) -> list[str]:
    """Mark every imported surface whose sections all have a shape (NACA, AIRFOIL or AFILE) and
    no CDCL for section polars from NeuralFoil (``polar = { from = "neuralfoil" }``, in
    place); returns a note for each surface left with the file's numbers, and why."""
    notes = []
    for srf in data.get("surface", []):
        secs = srf.get("section", [])
        flat = [i for i, s in enumerate(secs) if "airfoil" not in s]
        cdcl = "polar" in srf or any("polar" in s for s in secs)
        if flat or cdcl:
            why = (f"section(s) {flat} have no NACA, AIRFOIL or AFILE (AVL's flat plate)" if flat
                   else "the file gives CDCL")
            notes.append(f"surface '{srf['name']}': polars from the file, not NeuralFoil: {why}")
            continue
        srf["polar"] = {"from": "neuralfoil"}
    return notes


def _round(v: float) -> float:
    return float(f"{v:.10g}")  # a least-squares fit's last-bit noise out of the TOML


def read_avl_mass(path: str | Path) -> dict:
    """An AVL ``.mass`` file: ``{"lunit": m per file length, "mass": {...}, "air": {...}}``
    with the ``[mass]`` table about the total centre of gravity, in SI units."""
    p = Path(path)
    if not p.is_file():
        raise AircraftFileError(f"{p}: no such mass file. Fix: give the path of an AVL .mass "
                                "file, or leave --mass out.")
    units = {"lunit": 1.0, "munit": 1.0, "tunit": 1.0}
    consts: dict[str, float] = {}
    mul, add = np.ones(10), np.zeros(10)
    rows = []
    for n, raw in enumerate(p.read_text(errors="replace").splitlines(), start=1):
        text = raw.split("!")[0].strip()
        if not text or text.startswith("#"):
            continue
        if "=" in text:
            key, val = (s.strip() for s in text.split("=", 1))
            nums = _leading_numbers(val)
            if not nums:
                raise AircraftFileError(f"{p}, line {n}: got {text!r}, expected 'NAME = number "
                                        "[unit]'. Fix: write e.g. 'Lunit = 0.0254 m'.")
            k = key.lower()
            if k in units:
                units[k] = nums[0]
            elif k in ("g", "rho"):
                consts[k] = nums[0]
            continue
        if text[0] in "*+":
            vals = _leading_numbers(text[1:])
            target = mul if text[0] == "*" else add
            target[:] = 1.0 if text[0] == "*" else 0.0
            target[:len(vals)] = vals[:10]
            continue
        vals = _leading_numbers(text)
        if len(vals) < 4:
            raise AircraftFileError(f"{p}, line {n}: got {text!r}, expected 'mass x y z [Ixx Iyy "
                                    "Izz Ixy Ixz Iyz]'. Fix: give at least mass and position.")
        row = np.zeros(10)
        row[:min(len(vals), 10)] = vals[:10]
        rows.append(row * mul + add)
    if not rows:
        raise AircraftFileError(f"{p}: no mass lines. Fix: add lines 'mass x y z [Ixx Iyy Izz]'.")
    r = np.array(rows)
    lu, mu = units["lunit"], units["munit"]
    m = r[:, 0] * mu
    pos = r[:, 1:4] * lu
    total = float(m.sum())
    if total <= 0:
        raise AircraftFileError(f"{p}: total mass {total:g} kg. Fix: give positive masses.")
    cg = (m[:, None] * pos).sum(axis=0) / total
    own = r[:, 4:10] * mu * lu**2  # Ixx Iyy Izz Ixy Ixz Iyz about each item's own cg
    tensor = np.zeros((3, 3))
    for mi, d, (ixx, iyy, izz, ixy, ixz, iyz) in zip(m, pos - cg, own, strict=True):
        tensor += np.array([[ixx, -ixy, -ixz], [-ixy, iyy, -iyz], [-ixz, -iyz, izz]])
        tensor += mi * (float(d @ d) * np.eye(3) - np.outer(d, d))  # parallel axes
    inertia = [float(tensor[0, 0]), float(tensor[1, 1]), float(tensor[2, 2])]
    products = [-float(tensor[0, 1]), -float(tensor[0, 2]), -float(tensor[1, 2])]
    out = {"lunit": lu, "mass": {"mass": total, "cg": [float(v) for v in cg],
                                 "inertia": inertia}}
    if any(abs(v) > 0 for v in products):
        out["mass"]["products"] = products
    if min(inertia) <= 0:
        out["mass"]["inertia"] = [max(v, 1e-6 * total) for v in inertia]
        out["note"] = (f"{p}: a principal moment of inertia was zero (point masses on a line); "
                       "set to a small positive value")
    if "rho" in consts:
        out["air"] = {"density": consts["rho"] * mu / lu**3}
    return out


def read_avl(path: str | Path, mass: str | Path | None = None) -> AvlImport:
    """Read an AVL geometry file (and, if given, its ``.mass`` file) into an aircraft-file dict.

    Without ``mass``, a ``.mass`` file of the same stem beside it is used if there is one (as AVL
    does); otherwise lengths are taken as metres and the aircraft gets a placeholder mass (1 kg at
    the reference point, noted), which is enough for aerodynamics but not for trim.
    """
    p = Path(path)
    if not p.is_file():
        raise AircraftFileError(f"{p}: no such file. Fix: give the path of an AVL .avl file.")
    notes: list[str] = []
    if mass is None and p.with_suffix(".mass").is_file():
        mass = p.with_suffix(".mass")
        notes.append(f"mass and units from {mass} (beside the .avl file)")
    mass_info = read_avl_mass(mass) if mass is not None else None
    lu = mass_info["lunit"] if mass_info else 1.0
    if mass_info and "note" in mass_info:
        notes.append(mass_info["note"])
    L = _Lines(p)
    _, title = L.next("the title line")
    line, (mach,) = L.numbers("Mach", 1, 1)
    if mach:
        notes.append(f"line {line}: Mach {mach:g} ignored (no compressibility correction here)")
    line, sym = L.numbers("iYsym iZsym Zsym", 3, 3)
    iysym, izsym = int(sym[0]), int(sym[1])
    if izsym != 0:
        raise L.error(line, f"iZsym = {izsym} (a ground or symmetry plane at Z = {sym[2]:g})",
                      "vtol-aero has no ground plane; set iZsym = 0")
    if iysym not in (0, 1):
        raise L.error(line, f"iYsym = {iysym} (an antisymmetric image)",
                      "use iYsym = 0 with YDUPLICATE, or iYsym = 1")
    _, (sref, cref, bref) = L.numbers("Sref Cref Bref", 3, 3)
    _, (xref, yref, zref) = L.numbers("Xref Yref Zref", 3, 3)
    if L.more() and _leading_numbers(L.peek()[1]):
        line, (cdp,) = L.numbers("CDp", 1, 1)
        if cdp:
            notes.append(f"line {line}: CDp = {cdp:g} skipped (add a [[body]] or the sections' "
                         "polars for parasite drag)")
    data: dict = {
        "name": title,
        "reference": {"area": sref * lu**2, "chord": cref * lu, "span": bref * lu,
                      "point": [xref * lu, yref * lu, zref * lu], "speed": AVL_REFERENCE_SPEED},
        "surface": [],
    }
    if mass_info:
        data["mass"] = mass_info["mass"]
        if "air" in mass_info:
            data["air"] = mass_info["air"]
    else:
        data["mass"] = {"mass": 1.0, "cg": list(data["reference"]["point"]),
                        "inertia": [1.0, 1.0, 1.0]}
        notes.append("no .mass file: lengths taken as metres, and a placeholder mass of 1 kg at "
                     "the reference point (enough for aerodynamics; set [mass] before trimming)")
    notes.append(f"reference speed {AVL_REFERENCE_SPEED:g} m/s for the hover-safe coefficients "
                 "(AVL has none; [reference].speed)")
    names: list[str] = []
    while L.more():
        line, text = L.next("a keyword")
        key = _keyword(text)
        if key == "SURF":
            srf = _read_surface(L, line, lu, iysym, notes)
            base, k = srf["name"], 2
            while srf["name"] in names:
                srf["name"] = f"{base} {k}"
                k += 1
            if srf["name"] != base:
                notes.append(f"line {line}: surface '{base}' renamed '{srf['name']}' (names must "
                             "be unique here)")
            names.append(srf["name"])
            data["surface"].append(srf)
        elif key == "BODY":
            _, name = L.next("the body's name")
            notes.append(f"line {line}: BODY '{name}' skipped (AVL's source-line bodies are not "
                         "modelled; describe it as a [[body]] for its drag)")
            while L.more() and _keyword(L.peek()[1]) not in _TOP_KEYS:
                L.next("body data")
        else:
            raise L.error(line, f"got {text!r}, expected a keyword (SURFACE or BODY)",
                          "check the keyword's spelling, or remove the line")
    if not data["surface"]:
        raise AircraftFileError(f"{p}: no SURFACE. Fix: describe at least one lifting surface.")
    return AvlImport(data=data, notes=notes)


def _read_surface(L: _Lines, kw_line: int, lu: float, iysym: int, notes: list[str]) -> dict:
    _, name = L.next("the surface's name")
    _, vals = L.numbers("Nchord Cspace [Nspan Sspace]", 2)
    nchord = int(vals[0])
    srf: dict = {"name": name, "panels_chord": nchord, "spacing_chord": _avl_spacing_in(vals[1])}
    nspan = int(vals[2]) if len(vals) >= 4 else None
    sspace = vals[3] if len(vals) >= 4 else None
    scale, trans, angle = np.ones(3), np.zeros(3), 0.0
    ydup = False
    surface_polar = None
    sections: list[dict] = []
    while L.more():
        line, text = L.peek()
        key = _keyword(text)
        if key in _TOP_KEYS:
            break
        if key not in _SURFACE_KEYS:
            raise L.error(line, f"got {text!r} in surface '{name}', expected one of its keywords "
                          "(SECTION, YDUPLICATE, SCALE, TRANSLATE, ANGLE, CDCL, ...)",
                          "check the spelling; vtol-aero reads the keywords of avl_doc.txt")
        L.next("a keyword")
        if key in ("COMP", "INDE"):
            # AVL's component: surfaces that share one see each other's vortices without the
            # finite core AVL (and the lattice) puts between components (a wing in two
            # surfaces, whose coincident tip and root trailing legs then cancel)
            _, (index,) = L.numbers("the component index", 1, 1)
            srf["component"] = f"avl component {int(index)}"
        elif key == "NOWA":  # no wake: each strip's circulations sum to zero (as in AVL)
            srf["wake"] = False
        elif key in _SKIP:
            notes.append(f"line {line}: {_SKIP[key]} skipped")
        elif key == "YDUP":
            dl, (y0,) = L.numbers("the Y of the mirror plane", 1, 1)
            if y0 != 0.0:
                raise L.error(dl, f"YDUPLICATE about Y = {y0:g}", "vtol-aero mirrors about "
                              "Y = 0 only; translate the surface and duplicate about 0")
            if iysym == 1:
                raise L.error(line, "YDUPLICATE with iYsym = 1 (the surface would be doubled "
                              "twice)", "use one of the two")
            ydup = True
        elif key == "SCAL":
            _, v = L.numbers("Xscale Yscale Zscale", 3, 3)
            scale = np.array(v)
        elif key == "TRAN":
            _, v = L.numbers("dX dY dZ", 3, 3)
            trans = np.array(v)
        elif key == "ANGL":
            _, (angle,) = L.numbers("dAinc", 1, 1)
        elif key == "CDCL":
            dl, v = L.numbers("CL1 CD1 CL2 CD2 CL3 CD3", 6, 6)
            surface_polar = _polar_from_cdcl(v, f"line {dl} (surface '{name}')", notes)
        elif key == "SECT":
            sections.append(_read_section(L, line, name, notes))
    if len(sections) < 2:
        raise L.error(kw_line, f"surface '{name}' has {len(sections)} SECTION(s)",
                      "give at least two sections (root and tip)")
    raw = np.array([s["xyz"] for s in sections])
    le = raw * scale + trans
    le = le * lu
    chords = np.array([s["chord"] for s in sections]) * scale[0] * lu
    srf["mirror"] = ydup or iysym == 1
    if nspan is None:  # each section's Nspan Sspace for the interval to the next
        per = [s["nspan"] for s in sections[:-1]]
        if any(n is None for n in per):
            missing = next(s["line"] for s in sections[:-1] if s["nspan"] is None)
            raise L.error(missing, f"surface '{name}' gives no Nspan, nor does this section",
                          "give Nspan Sspace on the surface's second line or on every section")
        bad = next((s for s in sections[:-1] if s["nspan"] < 1), None)
        if bad is not None:
            raise L.error(bad["line"], f"Nspan {bad['nspan']}", "give at least one strip")
    else:
        srf["panels_span"] = nspan
        srf["spacing_span"] = _avl_spacing_in(sspace)
        # AVL lays the spacing over the sections' y-z arc before SCALE (MAKESURF's YZLEN)
        before, after = section_fractions(raw), section_fractions(le)
        if not np.allclose(before, after, rtol=0.0, atol=1e-9):
            srf["spacing_stations"] = [float(v) for v in before]
    if surface_polar is not None:
        srf["polar"] = surface_polar
    t = section_fractions(le)
    out_sections = []
    for s, x, c in zip(sections, le, chords, strict=True):
        d = {"le": [float(v) for v in x], "chord": float(c),
             "twist_deg": float(s["ainc"] + angle)}
        if s["airfoil"] is not None:
            d["airfoil"] = s["airfoil"]
        if s["claf"] != 1.0:
            d["claf"] = s["claf"]
        if s["polar"] is not None:
            d["polar"] = s["polar"]
        if nspan is None and s is not sections[-1]:
            d["panels_span"] = s["nspan"]
            d["spacing_span"] = _avl_spacing_in(s["sspace"])
        out_sections.append(d)
    srf["airfoil"] = {"camber": 0.0}
    srf["section"] = out_sections
    controls = _controls(L, name, sections, le, t, chords, notes)
    if controls:
        srf["control"] = controls
    return srf


def _read_section(L: _Lines, kw_line: int, surface: str, notes: list[str]) -> dict:
    line, v = L.numbers("Xle Yle Zle Chord Ainc [Nspan Sspace]", 5)
    sec = {"line": line, "xyz": v[:3], "chord": v[3], "ainc": v[4],
           "nspan": int(v[5]) if len(v) >= 7 else None, "sspace": v[6] if len(v) >= 7 else None,
           "airfoil": None, "claf": 1.0, "polar": None, "controls": []}
    if v[3] <= 0:
        raise L.error(line, f"chord {v[3]:g}", "give a positive chord")
    where = f"surface '{surface}'"
    while L.more():
        kl, text = L.peek()
        key = _keyword(text)
        if key not in _SECTION_KEYS:
            break
        L.next("a keyword")
        args = _leading_numbers(text.split(None, 1)[1]) if len(text.split()) > 1 else []
        if args and (len(args) < 2 or args[0] != 0.0 or args[1] != 1.0):
            raise L.error(kl, f"{text!r}: an airfoil over part of the chord (X1 X2 = "
                          f"{args[:2]})", "use the whole chord (0 1) or leave X1 X2 out")
        if key == "NACA":
            dl, code = L.next("a NACA designation")
            code = code.split()[0]
            if not (len(code) == 4 and code.isdigit()):
                raise L.error(dl, f"NACA '{code}'", "AVL and vtol-aero take 4-digit NACA codes; "
                              "give the section as AFILE coordinates instead")
            if code[0] != "0" and code[1] == "0":
                raise L.error(dl, f"NACA '{code}' (camber without a camber position)",
                              "give a position digit 1-9")
            sec["airfoil"] = {"naca": code}
        elif key == "AFIL":
            dl, fname = L.next("an airfoil file name")
            fname = fname.strip().strip('"')
            fpath = Path(fname) if Path(fname).is_absolute() else L.path.parent / fname
            if not fpath.is_file():
                raise L.error(dl, f"AFILE '{fname}' not found (looked for {fpath})",
                              "put the coordinate file there, or correct the path (relative "
                              "paths are taken from the .avl file's folder)")
            sec["airfoil"] = {"file": str(fpath.resolve())}
        elif key == "AIRF":
            pts = []
            while L.more():
                vals = _leading_numbers(L.peek()[1])
                if len(vals) < 2 or _keyword(L.peek()[1]) in _SECTION_KEYS | _SURFACE_KEYS:
                    break
                pts.append(vals[:2])
                L.next("coordinates")
            if len(pts) < 5:
                raise L.error(kl, f"AIRFOIL with {len(pts)} coordinate lines",
                              "give the outline as 'x y' lines (at least 5) after AIRFOIL")
            sec["airfoil"] = {"coordinates": pts}
        elif key == "CLAF":
            dl, (claf,) = L.numbers("CLaf", 1, 1)
            if not 0.5 <= claf <= 2.0:
                raise L.error(dl, f"CLAF {claf:g}", "give a lift-slope factor in [0.5, 2]")
            sec["claf"] = claf
        elif key == "CDCL":
            dl, vals = L.numbers("CL1 CD1 CL2 CD2 CL3 CD3", 6, 6)
            sec["polar"] = _polar_from_cdcl(vals, f"line {dl} ({where})", notes)
        elif key == "DESI":
            L.next("a design variable")
            notes.append(f"line {kl}: DESIGN skipped (AVL's design variables; vtol-aero sweeps "
                         "and differentiates aircraft-file numbers instead)")
        elif key == "CONT":
            dl, text2 = L.next("CONTROL data")
            parts = text2.split()
            vals = _leading_numbers(" ".join(parts[1:]))
            if len(vals) < 5:
                raise L.error(dl, f"got {text2!r}, expected 'name gain Xhinge XYZhvec SgnDup'",
                              "write e.g. 'elevator 1.0 0.7 0. 0. 0. 1'")
            gain, xh = vals[0], vals[1]
            hvec = vals[2:5]
            sgn = vals[5] if len(vals) >= 6 else 1.0
            if xh < 0:  # AVL's leading-edge surface (a slat): no counterpart, so left out
                notes.append(f"line {dl}: control '{parts[0]}' skipped: Xhinge {xh:g} is a "
                             "leading-edge surface, which vtol-aero does not model (the "
                             "aircraft is analysed with it undeflected, and has no such control)")
                continue
            if xh >= 1:
                raise L.error(dl, f"Xhinge {xh:g}", "give a hinge chord fraction below 1")
            sec["controls"].append({"name": parts[0], "gain": gain, "hinge": xh, "hvec": hvec,
                                    "sign": sgn, "line": dl})
    return sec


def _hinge_factor(hvec, le0, le1, c0, c1, h0, h1) -> float:
    """How much of a deflection about AVL's hinge vector ``hvec`` the lattice sees, against one
    about the interval's hinge line (AVL's XYZhvec = 0), to first order.

    A rotation by d about a unit axis h moves a panel's normal n0 by d (h x n0). Written in the
    panel's triad (x; the in-plane hinge direction e = n0 x x; n0), that is d (h.e)(e x n0) -
    d (h.x) e: a tilt of the normal in the streamwise plane, as large as h.e, and a tilt towards
    e (spanwise), which the streamwise onset flow does not see. The lattice turns the normal in
    the streamwise plane by the deflection times e.(unit hinge line) (``lattice.py``), so AVL's
    axis is the same control with its gain scaled by (h.e) / (e.(unit hinge line)). Both are
    constant along a straight interval between two sections."""
    x = np.array([1.0, 0.0, 0.0])
    sdir = (le1 - le0) / np.linalg.norm(le1 - le0)
    n0 = np.cross(x, sdir)
    n0 = n0 / np.linalg.norm(n0)
    e = np.cross(n0, x)
    line = (le1 + c1 * h1 * x) - (le0 + c0 * h0 * x)
    h = np.asarray(hvec, dtype=float) / np.linalg.norm(hvec)
    return float(h @ e) / float(e @ (line / np.linalg.norm(line)))


def _controls(L: _Lines, surface: str, sections: list[dict], le: np.ndarray,
              t: np.ndarray, chords: np.ndarray, notes: list[str]) -> list[dict]:
    """AVL's per-section CONTROL lines as control entries over section intervals: a control acts
    on an interval whose two end sections both declare it; the hinge runs linearly between. A
    hinge vector (XYZhvec not zero) becomes a gain factor (:func:`_hinge_factor`), noted."""
    entries: list[dict] = []
    for i in range(len(sections) - 1):
        a = {c["name"]: c for c in sections[i]["controls"]}
        b = {c["name"]: c for c in sections[i + 1]["controls"]}
        for nm in [n for n in a if n in b]:
            ca, cb = a[nm], b[nm]
            if ca["gain"] != cb["gain"]:
                raise L.error(cb["line"], f"control '{nm}' gain {ca['gain']:g} at line "
                              f"{ca['line']} and {cb['gain']:g} here (a gain that varies "
                              "along the span)", "give both sections the same gain, or split "
                              "the control into two names")
            if ca["sign"] != cb["sign"]:
                raise L.error(cb["line"], f"control '{nm}' SgnDup {ca['sign']:g} at line "
                              f"{ca['line']} and {cb['sign']:g} here", "give both the same SgnDup")
            hv = [np.array(c["hvec"], dtype=float) for c in (ca, cb)]
            given = [np.linalg.norm(v) > 0 for v in hv]
            if given[0] != given[1] or (all(given) and float(
                    hv[0] @ hv[1]) < (1 - 1e-9) * np.linalg.norm(hv[0]) * np.linalg.norm(hv[1])):
                raise L.error(cb["line"], f"control '{nm}' hinge vector {cb['hvec']} here and "
                              f"{ca['hvec']} at line {ca['line']} (an axis that changes along "
                              "the span)", "give both sections the same XYZhvec (or 0 0 0: "
                              "the hinge line)")
            factor = 1.0  # the gain's factor from a hinge vector
            if given[0]:
                factor = _hinge_factor(hv[0], le[i], le[i + 1], chords[i], chords[i + 1],
                                     ca["hinge"], cb["hinge"])
                if abs(factor) < 0.5:
                    raise L.error(ca["line"], f"control '{nm}' hinge vector {ca['hvec']} is "
                                  f"more than 60 deg from the hinge line (it keeps "
                                  f"{abs(factor):.2f} of a hinge-line deflection's effect)",
                                  "give XYZhvec = 0 0 0 (the hinge line) or an axis near it; "
                                  "a surface turned about a skewed axis is not modelled")
                if abs(factor - 1.0) > 1e-12:
                    notes.append(f"line {ca['line']}: control '{nm}' turns about its hinge "
                                 f"vector {ca['hvec']}: gain x {factor:.6g} on the interval from "
                                 f"this section (the streamwise tilt of a deflection about "
                                 "that axis, against one about the hinge line)")
            entry = {"name": nm, "span": [float(t[i]), float(t[i + 1])],
                     "hinge": (ca["hinge"] if ca["hinge"] == cb["hinge"]
                               else [ca["hinge"], cb["hinge"]]),
                     "mirror_sign": ca["sign"], "gain": factor * ca["gain"]}
            prev = next((e for e in reversed(entries) if e["name"] == nm), None)
            if (prev is not None and prev["span"][1] == entry["span"][0]
                    and prev["hinge"] == entry["hinge"] and not isinstance(entry["hinge"], list)
                    and prev["gain"] == entry["gain"]
                    and prev["mirror_sign"] == entry["mirror_sign"]):
                prev["span"][1] = entry["span"][1]  # one entry over consecutive intervals
            else:
                entries.append(entry)
    for e in entries:
        if e["gain"] == 1.0:
            del e["gain"]
    return entries


# --------------------------------------------------------------------------------------------
# out: the aircraft's surfaces as an .avl file; the import's dict as TOML
# --------------------------------------------------------------------------------------------
def _avl_spacing(kind) -> float:
    if isinstance(kind, int | float):
        return float(kind)
    return {"cosine": 1.0, "uniform": 0.0, "sine": 2.0, "-sine": -2.0}[kind]


def write_avl(aircraft: Aircraft, path: str | Path | None = None) -> str:
    """The aircraft's lifting surfaces as AVL input text (written to ``path`` if given).

    Rotors and bodies have no AVL counterpart and are left out (the header comment says so);
    a control's span ends become sections where they do not fall on one, so AVL deflects the
    same strips. The file uses metres; AVL's results are then per metre and radian as here.
    """
    ref = aircraft.reference
    lines = [aircraft.name, "# written by vtol-aero export-avl from " + aircraft.source,
             "# rotors and bodies are not exported (AVL has no counterpart)",
             "0.0                          ! Mach",
             "0  0  0.0                    ! iYsym iZsym Zsym",
             f"{ref.area:.8g} {ref.chord:.8g} {ref.span:.8g}   ! Sref Cref Bref",
             f"{ref.point[0]:.8g} {ref.point[1]:.8g} {ref.point[2]:.8g}   ! Xref Yref Zref", ""]
    # surfaces that share a component (two or more) as AVL's COMPONENT 1, 2, ...: the cores
    # between surfaces stay as the lattice has them
    names = [s.component for s in aircraft.surfaces]
    shared = [c for c in dict.fromkeys(names) if names.count(c) > 1]
    for srf in aircraft.surfaces:
        index = shared.index(srf.component) + 1 if srf.component in shared else None
        lines += _surface_avl(srf, index)
    text = "\n".join(lines) + "\n"
    if path is not None:
        from .files import write_text

        write_text(Path(path), text)
    return text


def write_avl_mass(aircraft: Aircraft, path: str | Path | None = None) -> str:
    """The aircraft's mass, centre of gravity and inertia as an AVL ``.mass`` file (SI units,
    one line: the inertia is about the centre of gravity, as AVL's items' own inertias are)."""
    m, air = aircraft.mass, aircraft.air
    i = m.inertia
    text = "\n".join([
        f"# {aircraft.name}: written by vtol-aero export-avl from {aircraft.source}",
        "Lunit = 1.0 m", "Munit = 1.0 kg", "Tunit = 1.0 s", "g = 9.80665",
        f"rho = {air.density:.8g}",
        "#  mass   x   y   z   Ixx   Iyy   Izz   Ixy   Ixz   Iyz",
        " ".join(f"{v:.10g}" for v in (m.mass, *m.cg, i[0, 0], i[1, 1], i[2, 2], -i[0, 1],
                                        -i[0, 2], -i[1, 2])) + "   ! the whole aircraft",
    ]) + "\n"
    if path is not None:
        from .files import write_text

        write_text(Path(path), text)
    return text


def _surface_avl(srf, component: int | None = None) -> list[str]:
    per = srf.interval_spacing  # the sections' own strips (AVL's section Nspan Sspace)
    if per is None:
        out = ["#" + "=" * 60, "SURFACE", srf.name,
               f"{srf.panels_chord} {_avl_spacing(srf.spacing_chord):.8g} {srf.panels_span} "
               f"{_avl_spacing(srf.spacing_span):.8g}   ! Nchord Cspace Nspan Sspace"]
    else:
        out = ["#" + "=" * 60, "SURFACE", srf.name,
               f"{srf.panels_chord} {_avl_spacing(srf.spacing_chord):.8g}   ! Nchord Cspace "
               "(each section's Nspan Sspace)"]
    if component is not None:
        out += ["COMPONENT", str(component)]
    if not srf.wake:
        out += ["NOWAKE"]
    if srf.mirror:
        out += ["YDUPLICATE", "0.0"]
    cd0, cd2, clm = srf.cd0, srf.cd2, srf.cl_max
    t_sec = section_fractions([s.le for s in srf.sections])
    if srf.spacing_stations is not None and not np.allclose(srf.spacing_stations, t_sec,
                                                            rtol=0.0, atol=1e-9):
        stations = [round(float(v), 6) for v in srf.spacing_stations]
        msg = (f"surface '{srf.name}': its strips are laid over spacing_stations {stations}, "
               "which AVL cannot be told; AVL lays them over the written sections' arc length, "
               "so the two lattices' strips differ (add sections, or give each section its own "
               "Nspan, to pin them)")
        warnings.warn(msg, stacklevel=3)
        out.insert(3, "# " + msg)
    cuts = sorted({float(v) for c in srf.controls for v in c.span} | set(t_sec.tolist()))
    le = np.array([s.le for s in srf.sections])
    ch = np.array([s.chord for s in srf.sections])
    # a computed zero-lift angle's shift (vtol_aero.polars) is incidence to AVL
    tw = np.array([s.twist + s.incidence_shift for s in srf.sections])
    claf = np.array([s.claf for s in srf.sections])
    if per is not None and len(cuts) != len(t_sec):
        raise ValueError(f"surface '{srf.name}': a control ends between two sections, and its "
                         "sections give their own strips (panels_span on each section); AVL "
                         "would need a section there with a strip count of its own. Put a "
                         "section at the control's end.")
    for t in cuts:
        # a section at t: the nearest given one's airfoil and polar (cuts inside an interval
        # take the interval's start)
        i = int(np.searchsorted(t_sec, t + 1e-12) - 1)
        i = min(max(i, 0), len(srf.sections) - 1)
        xyz = [float(np.interp(t, t_sec, le[:, k])) for k in range(3)]
        strips = ("" if per is None or i >= len(per) else
                  f" {per[i][0]} {_avl_spacing(per[i][1]):.8g}")
        out += ["#" + "-" * 40, "SECTION",
                f"{xyz[0]:.8g} {xyz[1]:.8g} {xyz[2]:.8g} "
                f"{float(np.interp(t, t_sec, ch)):.8g} "
                f"{math.degrees(float(np.interp(t, t_sec, tw))):.8g}{strips}   ! Xle Yle Zle "
                f"Chord Ainc{' Nspan Sspace' if strips else ''}"]
        exact = np.isclose(t_sec, t, atol=1e-12)
        if not exact.any() and (srf.section_airfoil(i) is not srf.section_airfoil(i + 1)):
            raise ValueError(f"surface '{srf.name}': a control ends between two sections with "
                             "different airfoils; AVL would interpolate a camber line that "
                             "vtol-aero does not. Put a section at the control's end.")
        out += _airfoil_avl(srf.section_airfoil(i))
        c = float(np.interp(t, t_sec, claf))
        if c != 1.0:
            out += ["CLAF", f"{c:.8g}"]
        s0, s2, sm = srf.section_polar(i)
        if (s0, s2) != (0.0, 0.0) or (s0, s2, sm) != (cd0, cd2, clm):
            out += ["CDCL", f"{-sm:.6g} {s0 + s2 * sm**2:.6g} 0.0 {s0:.6g} {sm:.6g} "
                            f"{s0 + s2 * sm**2:.6g}   ! CL1 CD1 CL2 CD2 CL3 CD3"]
        for ctl in srf.controls:
            if ctl.span[0] - 1e-9 <= t <= ctl.span[1] + 1e-9:
                out += ["CONTROL", f"{ctl.name} {ctl.gain:.8g} {ctl.hinge_at(t):.8g} 0. 0. 0. "
                                   f"{ctl.mirror_sign:.8g}   ! name gain Xhinge XYZhvec SgnDup"]
    return out + [""]


def _airfoil_avl(af) -> list[str]:
    if af.naca is not None:
        return [] if af.naca[:2] == "00" else ["NACA", af.naca]
    if af.line_z is None:
        if af.camber == 0.0:
            return []
        x = 0.5 * (1.0 - np.cos(np.linspace(0.0, np.pi, 41)))
        z = af.height(x)
        xy = np.concatenate([np.stack([x, z], 1)[::-1], np.stack([x, z], 1)[1:]])
    else:
        xy = af.coordinates
    return ["AIRFOIL"] + [f"{p[0]:.8f} {p[1]:.8f}" for p in xy]


def aircraft_toml(data: dict, out: str | Path, notes: list[str] = ()) -> str:
    """The import's dict as TOML text for a file at ``out``, laid out like
    ``docs/aircraft_format.md`` (vectors and small tables inline): airfoil files are referred to
    relative to that file's folder, and the notes become comments at the top."""
    doc = _relative_files(data, Path(out).resolve().parent)
    lines = ["# imported from AVL by vtol-aero import-avl (docs/avl.md says what maps to what).",
             "# Add rotors as [[rotor]] tables (docs/aircraft_format.md)."]
    lines += [f"# note: {n}" for n in notes]
    lines.append("")
    if "name" in doc:
        lines.append(f"name = {_toml(doc['name'])}")
    for key in ("reference", "mass", "air"):
        if key in doc:
            lines += ["", f"[{key}]"] + [f"{k} = {_toml(v)}" for k, v in doc[key].items()]
    for srf in doc.get("surface", []):
        lines += ["", "[[surface]]"]
        lines += [f"{k} = {_toml(v)}" for k, v in srf.items() if k not in ("section", "control")]
        for sub in ("section", "control"):
            for item in srf.get(sub, []):
                lines.append(f"  [[surface.{sub}]]")
                lines += [f"  {k} = {_toml(v)}" for k, v in item.items()]
    return "\n".join(lines) + "\n"


def _toml(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int | float):
        return repr(float(v)) if isinstance(v, float) else str(v)
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{k} = {_toml(x)}" for k, x in v.items()) + " }"
    if isinstance(v, list | tuple):
        return "[" + ", ".join(_toml(x) for x in v) + "]"
    raise TypeError(f"no TOML form for {type(v).__name__}")


def _relative_files(obj, out_dir: Path):
    if isinstance(obj, dict):
        out = {}
        for k, v in obj.items():
            if k == "file" and isinstance(v, str):
                try:
                    v = os.path.relpath(v, out_dir)
                except ValueError:  # another drive (Windows)
                    pass
            out[k] = _relative_files(v, out_dir)
        return out
    if isinstance(obj, list):
        return [_relative_files(v, out_dir) for v in obj]
    return obj


# --------------------------------------------------------------------------------------------
# the derivatives AVL reports, from vtol-aero's model and from AVL itself (optvl), to compare
# --------------------------------------------------------------------------------------------
def derivatives(model, alpha_deg: float = 0.0) -> dict[str, float]:
    """CL and Cm, their slopes per radian of alpha, CY and Cn per radian of beta, and CL, CY, Cl,
    Cm, Cn per degree of each control, at ``alpha_deg`` with the rotors stopped: the numbers AVL
    prints as ``CLtot``, ``CLa``, ``CYb``, ``Cnb`` and ``CLd01`` ..., named as
    :func:`avl_derivatives` names AVL's. Freestream-q coefficients. CY is AVL's: the force along
    the body y axis, which a sideslip does not turn (AVL's stability axes are the body axes
    turned by alpha alone), not the model's wind-axis side force (``Loads.coefficients[2]``),
    whose derivative in beta also carries the drag turned by beta (CD per radian: 0.0040 of the
    referee wing's CY_beta of -0.021). The moments are about body axes, which are AVL's
    stability axes at alpha = 0 (the default)."""
    import jax
    import jax.numpy as jnp

    op0 = model.operating_point(speed=10.0, alpha_deg=alpha_deg)
    qs = 0.5 * model.rho * 10.0**2 * model.aircraft.reference.area

    def co(a, b, d):
        loads = model(op0._replace(alpha=a, beta=b, deflection=d))
        return loads.coefficients.at[2].set(loads.force_geom[1] / qs)

    args = (jnp.deg2rad(alpha_deg), jnp.asarray(0.0), op0.deflection)
    c = co(*args)
    ja, jb, jd = jax.jit(jax.jacfwd(co, (0, 1, 2)))(*args)
    out = {"CL": c[0], "Cm": c[4], "CLa": ja[0], "Cma": ja[4], "CYb": jb[2], "Cnb": jb[5]}
    if model.vlm is not None and abs(alpha_deg) < 1e-12:
        # span efficiency from the Trefftz plane (planar wake along x: alpha = 0 only), as AVL's
        # e = CL^2 / (pi AR CDi) with AR = Bref^2 / Sref
        from .vlm import solve_circulation, trefftz_plane

        vl, ref = model.vlm, model.aircraft.reference
        u = jnp.broadcast_to(jnp.array([10.0, 0.0, 0.0]), vl.cp.shape)
        gamma = solve_circulation(vl, u, vl.theta0 + vl.control_gain @ op0.deflection)
        lift, drag = trefftz_plane(vl, gamma, model.rho, 10.0)
        qs = 0.5 * model.rho * 100.0 * ref.area
        out["e"] = (lift / qs) ** 2 / (math.pi * ref.span**2 / ref.area * drag / qs)
    for j, name in enumerate(model.aircraft.control_names):
        for i, k in ((0, "CL"), (2, "CY"), (3, "Cl"), (4, "Cm"), (5, "Cn")):
            out[f"d{k}/d{name}"] = jd[i, j] * math.pi / 180
    return {k: float(v) for k, v in out.items()}


def avl_derivatives(path: str | Path, alpha_deg: float = 0.0) -> dict[str, float]:
    """The same numbers from AVL itself run on the ``.avl`` file (the ``optvl`` package: AVL
    compiled with a Python interface; ``pip install optvl``, part of the test extra)."""
    try:
        import optvl
    except ImportError:
        raise ImportError("AVL is not installed: pip install optvl (or pip install -e "
                          "'.[test]'), then run again.") from None
    s = optvl.OVLSolver(geo_file=str(path), debug=False)
    s.set_constraint("alpha", "alpha", float(alpha_deg))
    s.execute_run()
    f, d, c = s.get_total_forces(), s.get_stab_derivs(), s.get_control_stab_derivs()
    out = {"CL": f["CL"], "Cm": f["Cm"], "CLa": d["dCL/dalpha"], "Cma": d["dCm/dalpha"],
           "CYb": d["dCY/dbeta"], "Cnb": d["dCn'/dbeta"], "e": f["e"]}
    for key, v in c.items():
        head = key.split("/")[0]
        if head in ("dCL", "dCm", "dCY"):
            out[key] = v
        elif head in ("dCl'", "dCn'"):  # stability axes: body axes at alpha = 0
            out[key.replace("'", "")] = v
    return {k: float(v) for k, v in out.items()}
