"""Aircraft variants: any number in an aircraft file, addressed by a path, changed and validated.

A path walks the TOML document: ``mass.mass``, ``mass.cg[0]``, ``reference.area``,
``air.density``. Arrays of tables are entered by name: ``surface.wing.section[1].twist_deg``,
``surface.htail.control.elevator.hinge``; a rotor may also be addressed by its group, which changes
every rotor of the group (``rotor.tilt.diameter``). A few derived numbers read more naturally
than the file's own:

========================== ===================================================================
``surface.NAME.span_scale``  stretches the surface along its span (y for a surface that advances
                             in y, about y = 0 when mirrored, else about its root; z for a fin);
                             chords, x positions and the reference area stay as the file has them
``surface.NAME.chord_scale`` multiplies every section's chord
``surface.NAME.twist_offset_deg`` adds to every section's twist
``rotor.NAME.radius``        half the diameter [m]; an explicit hub radius scales with it
``rotor.NAME.pitch_offset_deg`` adds to the blade's twist at every station (collective pitch)
========================== ===================================================================

Derived scales are 1 and offsets 0 in the file as written. Short names kept from the first sweep
module: ``mass`` (``mass.mass``), ``cg_x`` (``mass.cg[0]``) and ``wing_span_scale``
(``surface.wing.span_scale``).

Every change goes through the file's own validation (:func:`vtol_aero.aircraft.parse_aircraft`),
so a variant that is not a valid aircraft (a negative chord) fails with the file format's message.
"""

from __future__ import annotations

import copy
import dataclasses
import re
from collections.abc import Mapping

from .aircraft import Air, Aircraft, AircraftFileError, parse_aircraft, read_aircraft_toml

__all__ = ["DesignPathError", "ALIASES", "canonical", "trim_parameter", "design_value",
           "apply_changes", "aircraft_variant"]

ALIASES = {"mass": "mass.mass", "cg_x": "mass.cg[0]", "cg_y": "mass.cg[1]", "cg_z": "mass.cg[2]",
           "wing_span_scale": "surface.wing.span_scale"}
_TABLE_ARRAYS = ("surface", "rotor", "body")
_DERIVED = {"surface": ("span_scale", "chord_scale", "twist_offset_deg"),
            "rotor": ("radius", "pitch_offset_deg")}
_SEGMENT = re.compile(r"^([A-Za-z_][A-Za-z0-9_]*)(?:\[(\d+)\])?$")


class DesignPathError(ValueError):
    """A design-parameter path that does not name a number of the aircraft file."""


def canonical(path: str) -> str:
    """The path with its short name expanded (``mass`` -> ``mass.mass``)."""
    return ALIASES.get(path.strip(), path.strip())


def trim_parameter(path: str) -> tuple[str, int | None] | None:
    """``("mass", None)`` or ``("cg", i)`` when the path is a number the trim NLP takes as a
    parameter (any model, one compiled solver for all values); None when the path changes the
    aircraft (a new low-fidelity model per value)."""
    p = canonical(path)
    if p == "mass.mass":
        return ("mass", None)
    m = re.fullmatch(r"mass\.cg\[([012])\]", p)
    return ("cg", int(m.group(1))) if m else None


def _segments(path: str) -> list[tuple[str, int | None]]:
    out = []
    for seg in path.split("."):
        m = _SEGMENT.match(seg)
        if not m:
            raise DesignPathError(f"design parameter {path!r}: cannot read the part {seg!r}; "
                                  "expected KEY or KEY[INDEX] between the dots, e.g. "
                                  "surface.wing.section[1].chord.")
        out.append((m.group(1), None if m.group(2) is None else int(m.group(2))))
    return out


def _pick(items: list, token: str, index: int | None, where: str, path: str,
          by_group: bool = False) -> list[dict]:
    """Tables of an array selected by name (or rotor group), or by index."""
    if not isinstance(items, list) or not all(isinstance(t, Mapping) for t in items):
        raise DesignPathError(f"design parameter {path!r}: {where} is not a list of tables.")
    if index is not None:  # surface[0]: by position
        if index >= len(items):
            raise DesignPathError(f"design parameter {path!r}: {where}[{index}] does not exist; "
                                  f"the file has {len(items)}.")
        return [items[index]]
    hits = [t for t in items if t.get("name") == token]
    if not hits and by_group:
        hits = [t for t in items if t.get("group") == token]
    if not hits:
        names = [t.get("name") for t in items]
        if by_group:
            names += sorted({t["group"] for t in items if "group" in t})
        raise DesignPathError(f"design parameter {path!r}: no {where} named {token!r}; the file "
                              f"has {names}.")
    return hits


def _locate(data: dict, path: str):
    """``(targets, leaf, index, kind)``: the tables holding the number, its key, its list index
    (or None) and the kind of table array it is in ("surface", "rotor", "body" or "")."""
    segs = _segments(canonical(path))
    head, hidx = segs[0]
    kind = ""
    if head in _TABLE_ARRAYS:
        kind = head
        if hidx is not None:
            tables, rest = _pick(data.get(head, []), "", hidx, head, path), segs[1:]
        else:
            if len(segs) < 3:
                raise DesignPathError(f"design parameter {path!r}: expected {head}.NAME.KEY, "
                                      f"e.g. {head}.{_example(data, head)}.")
            tables = _pick(data.get(head, []), segs[1][0], segs[1][1], head, path,
                           by_group=head == "rotor")
            rest = segs[2:]
    else:
        tables, rest = [data], segs
    k = 0
    while k < len(rest) - 1:  # walk down to the tables that hold the leaf
        key, idx = rest[k]
        step, nxt = 1, []
        for t in tables:
            if key not in t:
                raise DesignPathError(f"design parameter {path!r}: no key {key!r} here; expected "
                                      f"one of {sorted(t)}.")
            v = t[key]
            if isinstance(v, Mapping) and idx is None:
                nxt.append(v)
            elif isinstance(v, list) and idx is not None:
                nxt.extend(_pick(v, "", idx, key, path))
            elif isinstance(v, list) and k + 2 < len(rest):  # named tables: the next part names one
                nxt.extend(_pick(v, rest[k + 1][0], rest[k + 1][1], key, path))
                step = 2
            else:
                raise DesignPathError(f"design parameter {path!r}: {key!r} holds "
                                      f"{type(v).__name__} {v!r}; expected a table to go into.")
        tables, k = nxt, k + step
    leaf, lidx = rest[-1]
    return tables, leaf, lidx, kind


def _example(data: dict, kind: str) -> str:
    items = data.get(kind, [])
    name = items[0].get("name", "NAME") if items else "NAME"
    return f"{name}." + {"surface": "span_scale", "rotor": "radius", "body": "length"}[kind]


def _number_at(t: dict, leaf: str, lidx: int | None, path: str):
    if leaf not in t:
        raise DesignPathError(f"design parameter {path!r}: no key {leaf!r}; expected one of "
                              f"{sorted(k for k in t if _is_numberish(t[k]))}.")
    v = t[leaf]
    if lidx is not None:
        if not isinstance(v, list) or lidx >= len(v):
            raise DesignPathError(f"design parameter {path!r}: {leaf}[{lidx}] does not exist "
                                  f"({leaf} is {v!r}).")
        v = v[lidx]
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise DesignPathError(f"design parameter {path!r}: {leaf} is {v!r}, not a number. Fix: "
                              f"address a number (for a list, one entry: {leaf}[0]).")
    return v


def _is_numberish(v) -> bool:
    return (isinstance(v, (int, float)) and not isinstance(v, bool)) or (
        isinstance(v, list) and v and all(isinstance(x, (int, float)) for x in v))


def _with_defaults(data: dict) -> dict:
    """A deep copy with the optional ``[air]`` table filled in, so ``air.density`` can be
    addressed in a file that relies on the defaults."""
    out = copy.deepcopy(data)
    out["air"] = {**dataclasses.asdict(Air()), **out.get("air", {})}
    return out


def design_value(data: dict, path: str) -> float:
    """The number at ``path`` in the file as written (derived scales 1, offsets 0)."""
    tables, leaf, lidx, kind = _locate(_with_defaults(data), path)
    t = tables[0]
    if kind and leaf in _DERIVED.get(kind, ()) and lidx is None:
        if leaf == "radius":
            return float(t["diameter"]) / 2.0
        return 0.0 if leaf.endswith("offset_deg") else 1.0
    return float(_number_at(t, leaf, lidx, path))


def _span_axis(sections: list) -> int:
    y = [float(s["le"][1]) for s in sections]
    return 1 if max(y) - min(y) > 1e-12 else 2


def _set(t: dict, leaf: str, lidx: int | None, value: float, kind: str, path: str) -> None:
    if kind == "surface" and leaf in _DERIVED["surface"] and lidx is None:
        secs = t.get("section", [])
        if leaf == "span_scale":
            if value <= 0:
                raise DesignPathError(f"design parameter {path!r} = {value:g}: a span scale must "
                                      "be positive.")
            ax = _span_axis(secs)
            origin = 0.0 if (ax == 1 and t.get("mirror", False)) else float(secs[0]["le"][ax])
            for s in secs:
                le = [float(c) for c in s["le"]]
                le[ax] = origin + (le[ax] - origin) * value
                s["le"] = le
        elif leaf == "chord_scale":
            for s in secs:
                s["chord"] = float(s["chord"]) * value
        else:
            for s in secs:
                s["twist_deg"] = float(s.get("twist_deg", 0.0)) + value
        return
    if kind == "rotor" and leaf in _DERIVED["rotor"] and lidx is None:
        if leaf == "radius":
            old = float(t["diameter"]) / 2.0
            t["diameter"] = 2.0 * value
            if "hub_radius" in t and old > 0:
                t["hub_radius"] = float(t["hub_radius"]) * value / old
        else:
            t["twist_deg"] = [float(x) + value for x in t["twist_deg"]]
        return
    old = _number_at(t, leaf, lidx, path)
    if isinstance(old, int) and not float(value).is_integer():
        raise DesignPathError(f"design parameter {path!r} = {value:g}: {leaf} is a whole number "
                              f"in the file ({old}). Fix: sweep whole values.")
    new = int(value) if isinstance(old, int) else float(value)
    if lidx is None:
        t[leaf] = new
    else:
        t[leaf] = list(t[leaf])
        t[leaf][lidx] = new


def apply_changes(data: dict, changes: Mapping[str, float]) -> dict:
    """A deep copy of the file's dict with each ``path: value`` applied in order."""
    out = _with_defaults(data)
    for path, value in changes.items():
        tables, leaf, lidx, kind = _locate(out, path)
        for t in tables:
            _set(t, leaf, lidx, float(value), kind, path)
    return out


def aircraft_variant(base: str = "default", changes: Mapping[str, float] | None = None
                     ) -> Aircraft:
    """The aircraft file ``base`` with ``changes`` applied and validated. Its name records the
    changes; an invalid variant raises :class:`AircraftFileError` naming the path and value."""
    data, source, sha = read_aircraft_toml(base)
    changes = dict(changes or {})
    if not changes:
        return parse_aircraft(data, source=source, sha256=sha)
    new = apply_changes(data, changes)
    label = ", ".join(f"{canonical(k)} = {v:g}" for k, v in changes.items())
    new["name"] = f"{data.get('name', source)} ({label})"
    try:
        return parse_aircraft(new, source=f"{source} with {label}", sha256="")
    except AircraftFileError as exc:
        raise AircraftFileError(f"{exc} (the variant {label} of {source} is not a valid "
                                "aircraft; sweep a narrower range)") from None
