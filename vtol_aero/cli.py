"""Command line: ``vtol-aero evaluate`` and ``vtol-aero view``.

User errors (a bad aircraft file, a bad operating point) print one line and exit with status 2;
they never print a traceback.
"""

from __future__ import annotations

import argparse
import json
import math
import sys

import numpy as np

from .aircraft import AircraftFileError
from .model import COEFFICIENTS, InputError, LowFidelityModel

EPILOG_EVALUATE = """examples:
  vtol-aero evaluate --speed 30 --alpha-deg 3 --rpm tilt=6000 --deflect-deg elevator=2
  vtol-aero evaluate --speed 0 --rpm hover=4500 --json
  vtol-aero evaluate my_aircraft.toml --speed 20 --rpm star=7000 --rpm port=7000 \\
      --tilt-deg tilt=45 --json
"""

EPILOG_VIEW = """examples:
  vtol-aero view -o geometry.png
  vtol-aero view my_aircraft.toml --speed 25 --alpha-deg 4 --rpm tilt=8000 -o mine.png
"""


def _pairs(items, what):
    out = {}
    for item in items or []:
        name, sep, value = item.partition("=")
        try:
            if not sep or not name:
                raise ValueError
            out[name] = float(value)
        except ValueError:
            raise InputError(f"--{what} {item!r}: expected NAME=NUMBER, e.g. --{what} "
                             "tilt=7000") from None
    return out


def _add_point_args(p):
    p.add_argument("aircraft", nargs="?", default="default",
                   help="aircraft TOML file (default: the embedded default aircraft)")
    p.add_argument("--speed", type=float, default=0.0, help="airspeed [m/s] (default 0)")
    p.add_argument("--alpha-deg", type=float, default=0.0, help="angle of attack [deg]")
    p.add_argument("--beta-deg", type=float, default=0.0, help="sideslip [deg]")
    p.add_argument("--rpm", action="append", metavar="NAME=RPM",
                   help="rotor or group speed, repeatable; unnamed rotors are stopped")
    p.add_argument("--tilt-deg", action="append", metavar="NAME=DEG",
                   help="tilt of a tilting rotor or group, repeatable")
    p.add_argument("--deflect-deg", action="append", metavar="NAME=DEG",
                   help="control deflection, trailing edge down positive, repeatable")


def _point(args):
    model = LowFidelityModel(args.aircraft)
    kw = dict(speed=args.speed, alpha_deg=args.alpha_deg, beta_deg=args.beta_deg,
              rpm=_pairs(args.rpm, "rpm"), tilt_deg=_pairs(args.tilt_deg, "tilt-deg"),
              deflect_deg=_pairs(args.deflect_deg, "deflect-deg"))
    op = model.operating_point(**kw)
    loads = model.evaluate(**kw)
    return model, op, loads


def _num(x):
    x = float(x)
    return None if not math.isfinite(x) else x


def loads_to_dict(model: LowFidelityModel, op, loads) -> dict:
    """The JSON document of ``vtol-aero evaluate --json``."""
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
        "rotors": {
            n: {"thrust_N": _num(rs.thrust[i]), "torque_N_m": _num(rs.torque[i]),
                "power_W": _num(loads.rotor_power[i]), "induced_axial_mps": _num(rs.va[i]),
                "induced_tangential_mps": _num(rs.vt[i]), "bemt_residual": _num(resid[i])}
            for i, n in enumerate(ac.rotor_names)
        },
    }


def _print_table(d: dict) -> None:
    f = lambda v: "   n/a" if v is None else f"{v:11.4g}"  # noqa: E731
    print(f"{d['aircraft']}: V = {d['inputs']['speed']:g} m/s, alpha = "
          f"{d['inputs']['alpha_deg']:g} deg, beta = {d['inputs']['beta_deg']:g} deg")
    print("\nforces (wind axes) [N]     " + "  ".join(f"{k}={f(v)}"
                                                   for k, v in d["forces_wind_N"].items()))
    print("moments (body axes) [N m]  " + "  ".join(f"{k}={f(v)}"
                                                   for k, v in d["moments_body_N_m"].items()))
    print(f"total shaft power [W]      {f(d['power_W'])}")
    print(f"\n{'coefficient':12s}{'on q':>12s}{'on q_ref':>12s}   (q_ref = {d['q_ref_Pa']:.1f} Pa)")
    for k in COEFFICIENTS:
        print(f"{k:12s}{f(d['coefficients'][k]):>12s}{f(d['coefficients_ref'][k]):>12s}")
    print(f"\n{'rotor':10s}{'RPM':>8s}{'thrust N':>11s}{'torque Nm':>11s}{'power W':>11s}"
          f"{'va m/s':>9s}{'vt m/s':>9s}")
    for n, r in d["rotors"].items():
        print(f"{n:10s}{d['inputs']['rpm'][n]:8.0f}{f(r['thrust_N'])}{f(r['torque_N_m'])}"
              f"{f(r['power_W'])}{r['induced_axial_mps']:9.3f}{r['induced_tangential_mps']:9.3f}")


def cmd_evaluate(args) -> int:
    model, op, loads = _point(args)
    d = loads_to_dict(model, op, loads)
    if args.json:
        print(json.dumps(d, indent=2))
    else:
        _print_table(d)
    return 0


def cmd_view(args) -> int:
    from .plotting import plot_aircraft

    model, op, loads = _point(args)
    plot_aircraft(model, op, loads, args.output)
    if not args.quiet:
        print(f"wrote {args.output}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="vtol-aero", description="Tilt-rotor eVTOL aerodynamics: low-fidelity physics "
        "(BEMT + blown-wing vortex lattice) in JAX.")
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("evaluate", help="loads at one operating point",
                       epilog=EPILOG_EVALUATE, formatter_class=argparse.RawDescriptionHelpFormatter)
    _add_point_args(p)
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=cmd_evaluate)
    p = sub.add_parser("view", help="picture of the lattice, rotors, slipstreams and loading",
                       epilog=EPILOG_VIEW, formatter_class=argparse.RawDescriptionHelpFormatter)
    _add_point_args(p)
    p.add_argument("-o", "--output", default="geometry.png", help="PNG file to write")
    p.add_argument("--quiet", action="store_true", help="print nothing on success")
    p.set_defaults(func=cmd_view)
    return parser


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except (AircraftFileError, InputError) as exc:
        print(f"vtol-aero: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
