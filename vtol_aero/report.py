"""Evaluated points as plain documents (JSON-ready dicts): totals, rotors and the span loading
that a designer checks first. ``vtol-aero evaluate --json`` prints :func:`point_report`.

>>> import vtol_aero
>>> from vtol_aero.report import point_report
>>> m = vtol_aero.LowFidelityModel()
>>> kw = dict(speed=20.0, alpha_deg=4.0, rpm={"tilt": 6000})
>>> doc = point_report(m, m.operating_point(**kw), m.evaluate(**kw))   # doctest: +SKIP
>>> max(s["cl_over_cl_max"] for s in doc["strips"])                    # doctest: +SKIP
"""

from __future__ import annotations

import math

import numpy as np

from .model import COEFFICIENTS, Loads, LowFidelityModel, OperatingPoint, validity_notes

__all__ = ["point_report", "span_loading"]


def _num(x):
    """A float, or None where it is not finite (JSON has no NaN)."""
    x = float(x)
    return None if not math.isfinite(x) else x


def point_report(model: LowFidelityModel, op: OperatingPoint, loads: Loads) -> dict:
    """One evaluated point as a JSON-ready document (what ``vtol-aero evaluate --json``
    prints): inputs in user units, forces, moments, coefficients, power, the span loading
    (:func:`span_loading`), each rotor's loads and the validity notes. Non-finite numbers are
    None."""
    ac = model.aircraft
    rs = loads.rotors
    resid = np.asarray(model.bemt_residual(op))
    return {
        "aircraft": ac.name,
        "inputs": {
            "speed": _num(op.speed), "alpha_deg": _num(np.degrees(op.alpha)),
            "beta_deg": _num(np.degrees(op.beta)),
            "rpm": {n: _num(w * 60 / (2 * np.pi)) for n, w in zip(ac.rotor_names, op.omega)},
            "tilt_deg": {r.name: _num(np.degrees(op.tilt[i])) for i, r in enumerate(ac.rotors)
                         if r.tilts},
            "deflect_deg": {c: _num(np.degrees(d)) for c, d in zip(ac.control_names,
                                                                   op.deflection)},
        },
        "forces_wind_N": dict(zip(("lift", "drag", "side"), map(_num, loads.force_wind))),
        "moments_body_N_m": dict(zip(("roll", "pitch", "yaw"), map(_num, loads.moment_body))),
        "coefficients": dict(zip(COEFFICIENTS, map(_num, loads.coefficients))),
        "coefficients_ref": dict(zip(COEFFICIENTS, map(_num, loads.coefficients_ref))),
        "q_ref_Pa": model.q_ref,
        "power_W": _num(loads.power),
        "cl_max_ratio": _num(loads.cl_max_ratio),
        "stalled_strips": int(np.sum(np.abs(np.asarray(loads.strip_cl))
                                     > np.asarray(model.vlm.strip_cl_max)))
        if model.vlm is not None else 0,
        "validity_notes": validity_notes(model, op, loads),
        "strips": span_loading(model, op, loads),
        "rotors": {
            n: {"thrust_N": _num(rs.thrust[i]), "torque_N_m": _num(rs.torque[i]),
                "power_W": _num(loads.rotor_power[i]), "induced_axial_mps": _num(rs.va[i]),
                "induced_tangential_mps": _num(rs.vt[i]), "bemt_residual": _num(resid[i])}
            for i, n in enumerate(ac.rotor_names)
        },
    }


def span_loading(model: LowFidelityModel, op: OperatingPoint, loads: Loads) -> list[dict]:
    """The span loading, strip by strip: where it is, its chord, its section normal-force
    coefficient on the local and on the freestream dynamic pressure, c * cl (what ``view``
    plots), the local onset speed over the freestream's (slipstreams included) and whether the
    strip is past its cl_max. Freestream-based values are null in hover (V = 0)."""
    g = model.geometry
    if g is None:
        return []
    cl = np.asarray(loads.strip_cl)
    v_local = np.asarray(loads.strip_speed)
    v = float(op.speed)
    out = []
    for k in range(g.n_strips):
        ratio = v_local[k] / v if v > 0 else None
        out.append({
            "surface": g.surface_names[g.strip_surface[k]],
            "center_m": [_num(x) for x in g.strip_center[k]],
            "chord_m": _num(g.strip_chord[k]),
            "width_m": _num(g.strip_width[k]),
            "cl_local": _num(cl[k]),
            "cl_freestream": _num(cl[k] * ratio**2) if ratio is not None else None,
            "c_cl_m": _num(g.strip_chord[k] * cl[k]),
            "speed_ratio": _num(ratio) if ratio is not None else None,
            "local_speed_mps": _num(v_local[k]),
            "cl_over_cl_max": _num(abs(cl[k]) / g.strip_cl_max[k]),
            "past_cl_max": bool(abs(cl[k]) > g.strip_cl_max[k]),
        })
    return out
