"""Command line: ``vtol-aero demo``, ``evaluate``, ``view``, ``data generate|check``, ``train``,
``evaluate-model``, ``trim``, ``corridor``, ``sweep``, ``transition``, ``verify`` and ``refine``
(``vtol-aero COMMAND --help``).

User errors (a bad aircraft file, a bad operating point) print one line and exit with status 2;
they never print a traceback.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import warnings
from pathlib import Path

import numpy as np

from .aircraft import AircraftFileError, AvlImportNote, GeometryWarning, load_aircraft
from .data import DataError, ModelFileError
from .files import OutputError, check_outputs, replace_folder, staging_folder, write_text
from .model import COEFFICIENTS, InputError, LowFidelityModel, PrecisionError
from .report import point_report
from .variants import trim_parameter

MAX_CORRIDOR_CELLS = 50_000
MAX_TRANSITION_NODES = 1000
MAX_SWEEP_TRIMS = 100_000
# the transition NLP's memory grows about linearly with the nodes: 36 GB asked for 100000 nodes
# (measured, issue 11), so about 0.36 MB a node
TRANSITION_BYTES_PER_NODE = 360e3


class _FloatLike:
    """argparse's test for 'a negative number, not an option': anything Python's float() reads
    (-1.5e-13, -inf, -1_000), where argparse's own pattern knows only -1 and -1.5."""

    @staticmethod
    def match(text: str) -> bool:
        if not text.startswith("-"):
            return False
        try:
            float(text)
        except ValueError:
            return False
        return True


class _Parser(argparse.ArgumentParser):
    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self._negative_number_matcher = _FloatLike()

EPILOG_EVALUATE = """examples:
  vtol-aero evaluate --speed 30 --alpha-deg 3 --rpm tilt=6000 --deflect-deg elevator=2
  vtol-aero evaluate --speed 0 --rpm hover=4500 --json
  vtol-aero evaluate my_aircraft.toml --speed 20 --rpm star=7000 --rpm port=7000 \\
      --tilt-deg tilt=45 --json
The JSON's "strips" give the span loading strip by strip: position, chord and width, cl on the
local and on the freestream q, c * cl (what `view` plots), the local speed over the freestream's
(slipstreams included) and whether the strip is past its cl_max; the table prints the peak.
"""

EPILOG_DATA = """examples:
  vtol-aero data generate --samples 100 --seed 0 --out paper.csv
  vtol-aero data generate --samples 400 --bounds rpm_hover=0:6000 --train-fraction 0.8 \
      --workers 2 --out trim.csv
  vtol-aero data check paper.csv
"""

EPILOG_TRAIN = """examples:
  vtol-aero train --model piml-a --data paper --out models/piml-a
  vtol-aero train --model ann --data my_cfd.csv --out models/ann --steps 5000 --seed 3
  vtol-aero train --model piml-b --data paper --out models/piml-b --ensemble 3
  vtol-aero train --model lowfi-gp --data trim --out models/lowfi-gp
('paper' and 'trim' name the bundled synthetic datasets; lowfi-gp: the physics plus a
 Gaussian-process discrepancy per output, no network, no seed: docs/surrogates.md; it and
 lowfi refuse the network options --steps, --pretrain-steps, --learning-rate, --seed, --width,
 --depth, --activation and --time-budget rather than ignore them)
"""

EPILOG_EVALUATE_MODEL = """examples:
  vtol-aero evaluate-model models/piml-a models/ann --data paper -o comparison
  vtol-aero evaluate-model models/* --data my_cfd.csv --split all --json
(the low-fidelity model is always scored alongside, as the baseline)
"""

EPILOG_TRIM = """examples:
  vtol-aero trim --speed 0,10,20,30,40
  vtol-aero trim --model models/piml-a --speed 0,15,30 --json
  vtol-aero trim my_aircraft.toml --speed 25 --gamma-deg 3 --out climb.csv
(re-evaluate a point: vtol-aero evaluate --speed V --alpha-deg A --rpm star=.. --rpm port=..
 --rpm hover=.. --tilt-deg star=.. --tilt-deg port=.. --deflect-deg elevator=..)
"""

EPILOG_CORRIDOR = """examples:
  vtol-aero corridor --speeds 0:45:5 --tilts 0:110:10 -o corridor.png
  vtol-aero corridor --model models/piml-a --speeds 0:45:1 --tilts 0:110:2 -o corridor.png
  vtol-aero corridor --no-hover-rotors -o wingborne.png
  vtol-aero corridor --model models/piml-a --verify reference -o corridor.png   # edge cells
(with --verify: exit status 1 when a verified cell does not hold on the oracle)
"""

EPILOG_SWEEP = """examples:
  vtol-aero sweep --param mass=20:30:0.5 --speeds 0,20,35 -o mass.csv
  vtol-aero sweep --param surface.wing.span_scale=0.8:1.2:0.05 --speeds 20,30,40 -o span.csv
  vtol-aero sweep --param rotor.tilt.radius=0.15:0.22:0.01 --param mass=22,25 -o radius.csv
  vtol-aero sweep --model models/piml-a --param cg_x=0.12:0.22:0.01 --workers 2 -o cg.csv
  vtol-aero sweep --param mass=20:30:1 --scheduler tcp://10.0.0.5:8786 -o mass.csv

Parameters are paths into the aircraft file (docs/sweeps.md): mass (mass.mass), cg_x
(mass.cg[0]), reference.area, air.density, surface.NAME.span_scale | chord_scale |
twist_offset_deg, surface.NAME.section[I].chord, rotor.NAME_OR_GROUP.radius | pitch_offset_deg
| diameter | hub[I], ... Mass and cg work with any model; the rest change the aircraft and need
--model lowfi (each value compiles its own model, about 10 s).
"""

EPILOG_TRANSITION = """examples:
  vtol-aero transition -o transition.png
  vtol-aero transition --model models/piml-a --final-speed 35 --nodes 60 --objective energy
  vtol-aero transition --objective time --max-accel-g 0.25 -o fast.png
  vtol-aero transition --model models/piml-a --corridor corridor.csv -o transition.png
  vtol-aero transition --model refined/model --nodes 40 --verify reference -o transition.png
(exit status 1 when IPOPT did not finish, or with --verify when a node does not hold on the oracle)
"""

EPILOG_VERIFY = """examples:
  vtol-aero verify --model models/piml-a --model lowfi -o verify.png
  vtol-aero verify --model models/piml-a --speed 0,15,30,45 --json
  vtol-aero verify --model models/piml-a --oracle "python my_cfd_wrapper.py" --oracle-timeout 7200
(the oracle is run as COMMAND INPUTS.csv OUTPUTS.csv; docs/oracle.md has a tiny example)
exit status 0 when every trim a model claims holds on the oracle, 1 when one does not
"""

EPILOG_REFINE = """examples:
  vtol-aero refine --model models/piml-a --data trim --budget 40 --out refined
  vtol-aero trim --model refined/model --speed 0,5,10    # every command reads the refined model
  vtol-aero refine --model models/piml-a --data trim --out refined --resume   # after Ctrl-C
  vtol-aero refine --model m --data mine.csv --oracle "python my_cfd.py" --budget 20 --out r
  vtol-aero refine --model models/lowfi-gp --data trim --corridor --budget 80 --out refined
  vtol-aero refine --model models/piml-a --data trim --slopes --budget 120 --out refined
  (--slopes: rows at each verified trim's slopes too, so it is the least-power trim of the
  oracle and not only one of its trims)
  vtol-aero refine --model models/lowfi-gp --data trim --transition 35 --transition-nodes 40 \\
      --budget 200 --max-rounds 25 --out refined
  vtol-aero transition --model refined/model --nodes 40 --guess ramp --verify reference
  (the loop's schedules start from the ramp guess: check that one; docs/refine.md)
Each round trims the model at the open speeds (inside a trust region), asks the oracle there in
one batch (checkpointed to OUT/oracle_rows.csv as it returns) and fits a local correction; it
stops when every trim (and, asked for, every schedule node and corridor edge cell) holds (exit
0) or the budget is spent (exit 1). OUT gets model/, data.csv
(the dataset with the new rows), verify.csv, refine.json and refine.png. docs/refine.md explains.
"""

EPILOG_DEMO = """examples:
  vtol-aero demo                      # ~7 minutes on 2 cores; open vtol-aero-demo/report.html
  vtol-aero demo --quick -o try       # ~4 minutes, smaller budgets (stated in the report)
  vtol-aero demo --smoke -o check     # ~2 minutes: every step runs, the numbers mean nothing
  vtol-aero demo --seed 3 -o seed3    # another training seed
Each step is one vtol-aero command; the report lists them, so any step can be rerun alone.
"""

EPILOG_IMPORT_AVL = """examples:
  vtol-aero import-avl plane.avl -o plane.toml
  vtol-aero import-avl plane.avl --mass plane.mass -o plane.toml

Each AVL keyword that is skipped or approximated is printed as one note. Any command also reads
plane.avl directly (with plane.mass beside it, if there is one); docs/avl.md says what maps to
what. Rotors are not part of AVL's format: add [[rotor]] tables to the TOML written here.
"""

EPILOG_EXPORT_AVL = """examples:
  vtol-aero export-avl -o default.avl
  vtol-aero export-avl my_aircraft.toml -o mine.avl --mass mine.mass

The lifting surfaces only (AVL has no rotors); run AVL on the file to check vtol-aero's lattice
(benchmarks/avl_referee.py does, with AVL from the optvl package).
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
    if d["strips"]:
        peak = max(d["strips"], key=lambda s: s["cl_over_cl_max"])
        y = peak["center_m"][1]
        n_past = sum(s["past_cl_max"] for s in d["strips"])
        print(f"\nspan loading: peak cl = {peak['cl_local']:.3f} on the local q "
              f"({100 * peak['cl_over_cl_max']:.0f} % of cl_max) on {peak['surface']} at "
              f"y = {y:+.3f} m; {n_past} of {len(d['strips'])} strips past cl_max "
              "(per strip: --json)")
    for note in d["validity_notes"]:
        print(f"\nNOTE: {note}")


def cmd_evaluate(args) -> int:
    model, op, loads = _point(args)
    d = point_report(model, op, loads)
    if args.json:
        print(json.dumps(d, indent=2))
    else:
        _print_table(d)
    return 0


def cmd_import_avl(args) -> int:
    from .aircraft import parse_aircraft
    from .avl import aircraft_toml, read_avl

    check_outputs([args.output], args.force)
    imported = read_avl(args.avl, mass=args.mass)
    if args.polars == "neuralfoil":
        from .avl import computed_polars

        imported.notes.extend(computed_polars(imported.data))
    parse_aircraft(imported.data, source=str(args.avl))  # refuse what would not load
    write_text(Path(args.output), aircraft_toml(imported.data, args.output, imported.notes))
    for note in imported.notes:
        _say(args, f"vtol-aero: note: {args.avl}: {note}")
    _say(args, f"wrote {args.output} ({len(imported.data['surface'])} surfaces; add rotors as "
         "[[rotor]] tables)")
    return 0


def cmd_export_avl(args) -> int:
    from .avl import write_avl

    check_outputs([args.output], args.force)
    ac = load_aircraft(args.aircraft)
    if not ac.surfaces:
        raise InputError(f"{args.aircraft}: no lifting surfaces to export. Fix: give an aircraft "
                         "file with at least one [[surface]].")
    outs = [args.output] + ([args.mass] if args.mass else [])
    check_outputs(outs, args.force)
    write_avl(ac, args.output)
    if args.mass:
        from .avl import write_avl_mass

        write_avl_mass(ac, args.mass)
    skipped = [f"{len(ac.rotors)} rotors"] if ac.rotors else []
    skipped += [f"{len(ac.bodies)} bodies"] if ac.bodies else []
    _say(args, f"wrote {args.output} ({len(ac.surfaces)} surfaces"
         + (f"; {' and '.join(skipped)} left out: AVL has no counterpart" if skipped else "")
         + ")")
    return 0


def cmd_view(args) -> int:
    from .plotting import plot_aircraft

    check_outputs([args.output], args.force)
    model, op, loads = _point(args)
    plot_aircraft(model, op, loads, args.output)
    if not args.quiet:
        from .polars import polar_table

        print(polar_table(model.aircraft))
        print(f"wrote {args.output}")
    return 0


def _say(args, msg):
    if not getattr(args, "quiet", False):
        print(msg, file=sys.stderr)


def _bounds(items):
    from .paper import PAPER_BOUNDS

    out = dict(PAPER_BOUNDS)
    for item in items or []:
        name, sep, rng = item.partition("=")
        lo, sep2, hi = rng.partition(":")
        try:
            if not sep or not sep2:
                raise ValueError
            out[name] = (float(lo), float(hi))
        except ValueError:
            raise InputError(f"--bounds {item!r}: expected NAME=LO:HI, e.g. --bounds "
                             "rpm_hover=0:6000") from None
        if name not in PAPER_BOUNDS:
            raise InputError(f"--bounds {item!r}: unknown input '{name}'; expected one of "
                             f"{list(PAPER_BOUNDS)}.")
    return out


def cmd_data_generate(args) -> int:
    from .data import generate, save_dataset

    if args.samples < 2:
        raise InputError(f"--samples {args.samples}: expected at least 2.")
    if args.samples > 100_000:
        raise InputError(f"--samples {args.samples}: at most 100000 rows per file (about 0.3 s "
                         "each on 2 cores). Fix: generate in several files.")
    if args.workers < 1:
        raise InputError(f"--workers {args.workers}: expected a positive integer.")
    check_outputs([args.out], args.force)
    ds = generate(args.samples, bounds=_bounds(args.bounds), seed=args.seed,
                  aircraft=args.aircraft, workers=args.workers, progress=not args.quiet,
                  command="vtol-aero " + " ".join(sys.argv[1:]),
                  train_fraction=args.train_fraction)
    save_dataset(ds, args.out)
    _say(args, f"wrote {args.out}: {ds.header['usable']}; {ds.header['split']}")
    return 0


def cmd_data_check(args) -> int:
    from .data import load_dataset

    ds = load_dataset(args.file)
    n_ok = int(np.sum(ds.status == "ok"))
    if args.json:
        print(json.dumps({"source": ds.source, "rows": len(ds), "usable": n_ok,
                          "outputs": list(ds.output_names), "train": len(ds.part("train")),
                          "validation": len(ds.part("validation")),
                          "bounds": {k: list(v) for k, v in ds.bounds.items()},
                          "header": ds.header}, indent=2))
        return 0
    print(f"{ds.source}: {len(ds)} rows, {n_ok} usable, outputs {', '.join(ds.output_names)}; "
          f"train {int(np.sum((ds.split == 'train') & (ds.status == 'ok')))}, validation "
          f"{int(np.sum((ds.split == 'validation') & (ds.status == 'ok')))}")
    for k, v in ds.header.items():
        print(f"  {k}: {v}")
    return 0


# kinds with no network: the options below would be silently ignored, so they are refused
NO_NETWORK = ("lowfi-gp", "lowfi")
# train's options that only a network uses, and their defaults (argparse's, below)
NETWORK_OPTIONS = {"steps": 2000, "pretrain_steps": None, "learning_rate": 3e-3, "seed": 0,
                   "width": None, "depth": None, "activation": "tanh", "time_budget": None}


def _network_options(args) -> list[str]:
    """The network-only options of ``train`` given other values than their defaults."""
    return [f"--{k.replace('_', '-')} {getattr(args, k)}" for k, d in NETWORK_OPTIONS.items()
            if getattr(args, k) != d]


def cmd_train(args) -> int:
    from .data import load_dataset
    from .surrogates import SurrogateConfig
    from .training import TrainConfig, train_on_dataset

    if args.ensemble < 1:
        raise InputError(f"--ensemble {args.ensemble}: expected at least 1 member.")
    if args.steps < 1:
        raise InputError(f"--steps {args.steps}: expected at least 1.")
    if args.pretrain_steps is not None and args.pretrain_steps < 0:
        raise InputError(f"--pretrain-steps {args.pretrain_steps}: expected 0 or more (0: "
                         "PIML-A's transfer network starts untrained, not at the physics).")
    if args.model in NO_NETWORK:
        given = _network_options(args)
        if given:
            raise InputError(
                f"train --model {args.model} with {', '.join(given)}: "
                + ("those set how a network trains, and a Gaussian process has none (it chooses "
                   "its lengths and noise by marginal likelihood and draws nothing at random)."
                   if args.model == "lowfi-gp" else
                   "those set how a network trains, and the bare physics has none.")
                + " Fix: leave them out, or train --model piml-a, piml-b or ann.")
    check_outputs([args.out], force=args.force, folders=True)  # before minutes of training
    ds = load_dataset(args.data)
    outputs = tuple(args.outputs.split(",")) if args.outputs else ds.output_names
    ds.columns(outputs)  # an unknown output fails here, before any compile
    cfg = SurrogateConfig(kind=args.model, outputs=outputs, width=args.width, depth=args.depth,
                          activation=args.activation)
    tc = TrainConfig(steps=args.steps, seed=args.seed, learning_rate=args.learning_rate,
                     time_budget_s=args.time_budget)
    if args.pretrain_steps is not None:
        tc.pretrain_steps = args.pretrain_steps
    trained = train_on_dataset(cfg, ds, tc, ensemble=args.ensemble, cv=args.cv,
                               aircraft=args.aircraft, progress=not args.quiet,
                               inplane_force=args.inplane_force,
                               say=lambda m: _say(args, m),
                               command="vtol-aero " + " ".join(sys.argv[1:]))
    trained.save(args.out, overwrite=args.force)
    _say(args, f"wrote {args.out}")
    return 0


def cmd_evaluate_model(args) -> int:
    import shutil

    from .compare import compare
    from .data import load_dataset

    check_outputs([args.output], args.force, folders=True)
    names = [Path(d).name for d in args.models]
    twice = sorted({n for n in names if names.count(n) > 1})
    if twice:
        raise InputError(f"evaluate-model: two models are both named {twice[0]!r} (the table "
                         "names each model by its folder's name). Fix: give them folders of "
                         "different names.")
    ds = load_dataset(args.data)
    cmp = compare(dict(zip(names, args.models)), ds, split=args.split,
                  aircraft=args.aircraft)
    final = Path(args.output)
    out = staging_folder(final)  # written whole, then renamed into place
    try:
        cmp.write(out)
        replace_folder(out, final)
    except BaseException:  # nothing half-written is left beside the target
        shutil.rmtree(out, ignore_errors=True)
        raise
    if args.json:
        print(json.dumps({**cmp.to_dict(), "folder": str(final)}, indent=2))
    else:
        print(cmp.table())
        _say(args, f"wrote {final}/rmse.csv and figures")
    return 0


# --model: trim.model.LOWFI_MODELS (the physics itself) or a folder
MODEL_HELP = ("'lowfi', 'lowfi+inplane' (with the rotors' in-plane force) or a saved model "
              "folder")


# models this process has built for a --model, by what they were built from (see _trim_model)
_MODELS: dict = {}
_MODELS_KEPT = 8


def _stamp(path) -> tuple:
    """What a model built from ``path`` (a file or a folder) depends on: every file's path, size
    and modification time, so that a file written since (a retrained model, an edited aircraft
    file) gives another stamp."""
    p = Path(path)
    files = sorted(f for f in p.rglob("*") if f.is_file()) if p.is_dir() else [p]
    return tuple((str(f), st.st_size, st.st_mtime_ns) for f in files if f.exists()
                 for st in [f.stat()])


def _trim_model(args, name=None):
    """The model of --model (or ``name``): 'lowfi', 'lowfi+inplane' or a saved model's folder.

    One process running several commands (``vtol-aero demo``, or main() called from Python)
    gets the same model object for the same files, with the solvers it compiled: a model is
    built again only where its folder or aircraft file changed since."""
    from trim import TrimModel
    from trim.model import LOWFI_MODELS

    name = args.model if name is None else name
    aircraft = args.aircraft
    key = (name, aircraft, _stamp(aircraft) if aircraft != "default" else (),
           _stamp(name) if name not in LOWFI_MODELS else ())
    if key not in _MODELS:
        if name in LOWFI_MODELS:
            model = TrimModel.named(name, aircraft)
        else:
            model = TrimModel.load(name, None if aircraft == "default" else aircraft)
        while len(_MODELS) >= _MODELS_KEPT:
            _MODELS.pop(next(iter(_MODELS)))
        _MODELS[key] = model
    return _MODELS[key]


def _floats(text, what):
    try:
        vals = [float(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise InputError(f"--{what} {text!r}: expected comma-separated numbers, e.g. "
                         f"--{what} 0,10,20") from None
    if not vals or not all(math.isfinite(v) for v in vals):
        raise InputError(f"--{what} {text!r}: expected finite numbers.")
    return vals


def _grid(text, what, max_points: int = 1000):
    lo, _, rest = text.partition(":")
    hi, _, step = rest.partition(":")
    try:
        lo, hi, step = float(lo), float(hi), float(step)
        if not (math.isfinite(lo) and math.isfinite(hi) and math.isfinite(step)):
            raise ValueError
        if step <= 0 or hi < lo:
            raise ValueError
    except ValueError:
        raise InputError(f"--{what} {text!r}: expected finite LO:HI:STEP with STEP > 0, e.g. "
                         f"--{what} 0:45:1") from None
    n = math.floor((hi - lo) / step + 0.5) + 1  # counted before anything is allocated
    if n > max_points:
        raise InputError(f"--{what} {text!r}: {n} points; at most {max_points} per axis. Fix: "
                         "use a larger STEP.")
    return np.arange(lo, hi + 0.5 * step, step)


def cmd_trim(args) -> int:
    from trim import solve_trim

    out = args.out if args.out or args.json else "trim.csv"
    check_outputs([out], args.force)
    speeds = _floats(args.speed, "speed")
    if len(speeds) > 1000:
        raise InputError(f"--speed: {len(speeds)} speeds; at most 1000 per call.")
    model = _trim_model(args)
    gamma = math.radians(args.gamma_deg)
    results = [solve_trim(model, v, gamma, asymmetric=args.asymmetric) for v in speeds]
    spread = _trim_spread(model, results)
    rows = ["speed_mps,gamma_deg,status,power_W,alpha_deg,rpm_star,rpm_port,rpm_hover,"
            "tilt_star_deg,tilt_port_deg,elevator_deg,max_residual,spread_lift,spread_pitch,"
            "spread_power_W,message"]
    for r, sd in zip(results, spread):
        x = r.inputs
        res = max((abs(v) for v in r.residuals.values()), default=float("nan"))
        rows.append(f"{r.speed:g},{r.flight_path_angle_deg:g},{r.status},{r.power_W:.6g},"
                    f"{x[1]:.6g},{x[2]:.6g},{x[3]:.6g},{x[7]:.6g},{x[4]:.6g},{x[5]:.6g},"
                    f"{x[6]:.6g},{res:.3g},{sd[0]:.3g},{sd[1]:.3g},{sd[2]:.4g},"
                    f"\"{r.message}\"")
    if out:
        write_text(out, "\n".join(rows) + "\n")
    has_spread = model.spread is not None
    if args.json:
        print(json.dumps([{**r.to_dict(), **({"spread": {
            "lift": _num(sd[0]), "pitch": _num(sd[1]), "power_W": _num(sd[2])}}
            if has_spread else {})} for r, sd in zip(results, spread)], indent=2))
    else:
        print(f"{'V m/s':>6s} {'status':>20s} {'power W':>9s} {'alpha':>7s} {'rpm tilt':>9s} "
              f"{'rpm hover':>9s} {'tilt':>6s} {'elev':>6s}"
              + (f" {'2sd lift':>9s} {'2sd P W':>8s}" if has_spread else ""))
        for r, sd in zip(results, spread):
            x = r.inputs
            print(f"{r.speed:6.1f} {r.status:>20s} {r.power_W:9.1f} {x[1]:7.2f} {x[2]:9.0f} "
                  f"{x[7]:9.0f} {x[4]:6.1f} {x[6]:6.2f}"
                  + (f" {200 * sd[0]:8.1f}% {2 * sd[2]:8.0f}" if has_spread else ""))
            if not r.ok:
                print(f"       {r.message}")
        from .discrepancy import Refined

        # a refined model's spread is its base model's, which its refine rows have corrected
        # near them: its trims' check is refine's verify.csv, not this note
        wide = [] if isinstance(model.fun, Refined) else [
            f"{r.speed:g}" for r, sd in zip(results, spread)
            if r.ok and max(2 * sd[0], 2 * sd[1]) > SPREAD_WARN]
        if wide:
            print(f"vtol-aero: note: at {', '.join(wide)} m/s the model's own spread (two "
                  f"standard deviations of lift or pitching moment) exceeds {SPREAD_WARN:.0%} of "
                  "W (W c): check those trims on the data's source ('vtol-aero verify') or "
                  "refine the model there ('vtol-aero refine').", file=sys.stderr)
        if out:
            _say(args, f"wrote {out}")
    return 0 if all(r.ok for r in results) else 1


SPREAD_WARN = 0.02  # two spreads of lift or pitch above this (of W, W c): a trim to check


def _trim_spread(model, results) -> list:
    """Per trim: the model's spread (an ensemble's or a Gaussian process's standard deviation)
    of lift and of the pitching-moment coefficient's moment as fractions of W and W c, and of
    power in W; NaN where the model has none or found no trim."""
    nan = (math.nan,) * 3
    if model.spread is None:
        return [nan] * len(results)
    from trim.trim_point import mass_properties

    ok = [r for r in results if r.ok]
    if not ok:
        return [nan] * len(results)
    sd = np.asarray(model.spread(np.array([r.inputs for r in ok])))
    ref, w = model.aircraft.reference, mass_properties(model.aircraft)[0]
    qs = 0.5 * model.aircraft.air.density * ref.speed**2 * ref.area
    i = {k: model.outputs.index(k) for k in ("CL", "Cm", "power")}
    it = iter(sd)
    out = []
    for r in results:
        if not r.ok:
            out.append(nan)
            continue
        row = next(it)
        out.append((row[i["CL"]] * qs / w, row[i["Cm"]] * qs / w, row[i["power"]]))
    return out


def cmd_corridor(args) -> int:
    from trim import corridor
    from trim.plots import plot_corridor

    speeds, tilts = _grid(args.speeds, "speeds"), _grid(args.tilts, "tilts")
    if len(speeds) * len(tilts) > MAX_CORRIDOR_CELLS:
        raise InputError(f"--speeds {args.speeds} --tilts {args.tilts}: {len(speeds)} x "
                         f"{len(tilts)} = {len(speeds) * len(tilts)} cells; at most "
                         f"{MAX_CORRIDOR_CELLS} (about 25 ms each). Fix: use coarser steps.")
    csv_path = args.output.rsplit(".", 1)[0] + ".csv"
    verify_path = csv_path.rsplit(".", 1)[0] + "_verify.csv"
    for flag, v in (("--tol", args.tol), ("--power-tol", args.power_tol)):
        if not (math.isfinite(v) and v > 0):
            raise InputError(f"{flag} {v:g}: expected a fraction > 0, e.g. 0.02 for 2 %.")
    check_outputs([args.output, csv_path] + ([verify_path] if args.verify else []), args.force)
    oracle = None
    if args.verify:  # before minutes of corridor: a bad oracle command fails here
        args.oracle = args.verify
        oracle = _oracle(args)
    workers = _workers(args.workers)
    model = _trim_model(args)
    res = corridor(model, speeds, tilts, hover_rotors=not args.no_hover_rotors,
                   progress=not args.quiet, workers=workers)
    res.to_csv(csv_path)
    ver = None
    if oracle is not None:
        from trim.verify import verify_corridor

        ver = verify_corridor(model, res, oracle, args.tol, args.power_tol, args.verify_cells)
        ver.to_csv(verify_path)
    plot_corridor(res, args.output, title=f"transition corridor, {model.name} model"
                  + (" (hover rotors stopped)" if args.no_hover_rotors else ""), checks=ver)
    if args.json:
        print(json.dumps({"feasible_cells": int(res.feasible.sum()), "cells": res.feasible.size,
                          "time_s": res.time_s, "speed_range": [
                              {"tilt_deg": t, "lowest_mps": _num(lo), "highest_mps": _num(hi)}
                              for t, lo, hi in res.speed_range()],
                          "verification": json.loads(ver.to_json()) if ver else None},
                         indent=2))
    elif not args.quiet:
        for tilt, lo, hi in res.speed_range():
            span = "closed" if math.isnan(lo) else f"{lo:g}-{hi:g} m/s"
            print(f"tilt {tilt:5.1f} deg: {span}")
        if ver is not None:
            s = ver.summary().get(model.name)
            if s is None:
                print(f"on {ver.oracle}: no trimmed cell to verify")
            else:
                print(f"on {ver.oracle}: {s['holds']} of {s['points']} {args.verify_cells} "
                      f"cells hold (within {args.tol:g} of W and W c, power within "
                      f"{args.power_tol:g}), {s['fails']} fail, {s['oracle_failed']} without "
                      f"an answer; worst residual {s['worst_residual']:.3g}, worst power "
                      f"error {s['worst_power_error']:.3g}")
        _say(args, f"wrote {args.output} and {csv_path}"
             + (f" and {verify_path}" if ver is not None else "") + f" ({res.time_s:.0f} s)")
    return 0 if ver is None or ver.holds or not ver.points else 1


def _workers(text):
    """--workers: 'auto' (one per core for large grids) or a positive count, capped at the cores
    this process may use."""
    if text == "auto":
        return None
    try:
        n = int(text)
        if n < 1:
            raise ValueError
    except ValueError:
        raise InputError(f"--workers {text!r}: expected 'auto' or a positive integer.") from None
    cores = _cores()
    if n > cores:
        print(f"vtol-aero: --workers {n}: this machine has {cores} cores; using {cores}.",
              file=sys.stderr)
        n = cores
    return n


def _values(text, what):
    """LO:HI:STEP or comma-separated numbers."""
    return list(_grid(text, what)) if ":" in text else _floats(text, what)


def cmd_sweep(args) -> int:
    from trim.sweep import check_grid, plot_sweep, rows_to_csv, slope_column, sweep

    grid = {}
    for item in args.param:
        path, sep, vals = item.partition("=")
        if not sep or not path.strip() or not vals.strip():
            raise InputError(f"--param {item!r}: expected PATH=VALUES, e.g. --param mass=20:30:1 "
                             "or --param surface.wing.span_scale=0.9,1.0,1.1.")
        grid[path.strip()] = _values(vals, f"param {path.strip()}")
    speeds = _floats(args.speeds, "speeds")
    n_points = math.prod(len(v) for v in grid.values())
    if n_points * len(speeds) > MAX_SWEEP_TRIMS:
        raise InputError(f"--param ... --speeds {args.speeds}: {n_points} grid points x "
                         f"{len(speeds)} speeds = {n_points * len(speeds)} trims; at most "
                         f"{MAX_SWEEP_TRIMS} per call. Fix: use coarser steps.")
    try:
        base = check_grid(grid, args.model, args.aircraft)
    except ValueError as exc:
        raise InputError(str(exc)) from None
    fig = args.output.rsplit(".", 1)[0] + ".png"
    check_outputs([args.output, fig], args.force)
    client = None
    if args.scheduler:
        try:
            from dask.distributed import Client
        except ImportError:
            raise InputError("--scheduler needs Dask. Fix: pip install 'vtol-aero[dask]' (on "
                             "this machine and on every worker).") from None
        try:
            client = Client(args.scheduler, timeout=args.scheduler_timeout)
        except (OSError, TimeoutError, ValueError) as exc:
            raise InputError(f"--scheduler {args.scheduler!r}: cannot connect ({exc}). Fix: "
                             "check the address (tcp://HOST:PORT) and that the scheduler "
                             "runs.") from None
    workers = _workers(args.workers)
    if workers is None:  # auto: processes pay off once the trims outweigh their compilation
        geometric = any(trim_parameter(p) is None for p in grid)
        workers = _cores() if (n_points > 1 and geometric) or n_points * len(speeds) >= 40 else 1
        workers = min(workers, n_points)
    _say(args, f"sweep: {n_points} grid points x {len(speeds)} speeds with the {args.model} "
         "model, " + (f"on {args.scheduler}" if client else f"{workers} process(es)")
         + "; the file's values: " + ", ".join(f"{k} = {v:g}" for k, v in base.items()))
    try:
        rows = sweep(grid, speeds, model=args.model, aircraft=args.aircraft,
                     flight_path_angle=math.radians(args.gamma_deg), workers=workers,
                     client=client, progress=not args.quiet, slopes=args.slopes)
    finally:
        if client is not None:
            client.close()
    rows_to_csv(rows, args.output)
    plot_sweep(rows, next(iter(grid)), fig,
               title=f"{args.model} model: trimmed power against {next(iter(grid))}")
    if args.json:
        print(json.dumps([{k: (_num(v) if isinstance(v, float) else v) for k, v in r.items()}
                          for r in rows], indent=2))
    elif not args.quiet:
        wid = {k: max(len(k), 9) + 2 for k in grid}
        slope_cols = [slope_column(k) for k in grid if args.slopes and any(
            slope_column(k) in r for r in rows)]
        print("".join(f"{k:>{wid[k]}s}" for k in grid) + f"{'V m/s':>7s} {'status':>12s} "
              f"{'power W':>9s}" + "".join(f"{c:>{len(c) + 2}s}" for c in slope_cols)
              + "  limit")
        for r in rows:
            print("".join(f"{r[k]:{wid[k]}.6g}" for k in grid) + f"{r['speed']:7.1f} "
                  f"{r['status']:>12s} " + (f"{r['power_W']:9.1f}" if r["status"] == "trimmed"
                                            else f"{'-':>9s}")
                  + "".join(f"{r.get(c, math.nan):{len(c) + 2}.4g}" for c in slope_cols)
                  + f"  {r['limit']}")
        _say(args, f"wrote {args.output} and {fig}")
    bad = [r for r in rows if r["status"] in ("error", "failed")]
    for r in bad[:3]:
        print(f"vtol-aero: {r['status']} at " + ", ".join(f"{k} = {r[k]:g}" for k in grid)
              + f", {r['speed']:g} m/s: {r['message']}", file=sys.stderr)
    return 1 if bad else 0


def _cores() -> int:
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (
        os.cpu_count() or 1)


def cmd_transition(args) -> int:
    from trim import corridor
    from trim.plots import plot_transition
    from trim.transition import transition

    # the cheap checks first: nothing below may fail after minutes of corridor
    if not 3 <= args.nodes <= MAX_TRANSITION_NODES:
        est = args.nodes * TRANSITION_BYTES_PER_NODE / 2**30
        raise InputError(f"--nodes {args.nodes}: expected 3 to {MAX_TRANSITION_NODES} "
                         f"collocation nodes" + (f" (about {est:.1f} GiB of memory for "
                                                 f"{args.nodes})" if args.nodes > 3 else "")
                         + ". Fix: 20-100 nodes are typical.")
    for flag, v in (("--max-accel-g", args.max_accel_g), ("--tilt-rate-deg-s",
                    args.tilt_rate_deg_s), ("--altitude-band", args.altitude_band),
                    ("--final-speed", args.final_speed)):
        if not (math.isfinite(v) and v > 0):
            raise InputError(f"{flag} {v:g}: expected a finite number > 0.")
    if args.time_limit is not None and not (math.isfinite(args.time_limit)
                                            and args.time_limit > 0):
        raise InputError(f"--time-limit {args.time_limit:g}: expected seconds > 0.")
    csv_path = args.output.rsplit(".", 1)[0] + ".csv"
    check_outputs([args.output, csv_path] + ([csv_path.rsplit(".", 1)[0] + "_verify.csv"]
                                             if args.verify else []), args.force)
    if args.verify:
        args.oracle = args.verify
        oracle = _oracle(args)
    workers = _workers(args.workers)
    model = _trim_model(args)
    lo_v, hi_v = model.box["speed"]
    if not lo_v <= args.final_speed <= hi_v:
        raise InputError(f"--final-speed {args.final_speed:g}: outside the {model.name} model's "
                         f"trusted speed range [{lo_v:g}, {hi_v:g}] m/s. Fix: give a speed in "
                         "that range.")
    corr = None
    if args.corridor:
        from trim import CorridorResult

        try:
            corr = CorridorResult.from_csv(args.corridor)
        except FileNotFoundError:
            raise InputError(f"--corridor {args.corridor}: no such file. Fix: write one with "
                             "'vtol-aero corridor -o corridor.png' (corridor.csv is written "
                             "beside it).") from None
        except (OSError, ValueError) as exc:
            raise InputError(f"--corridor: {exc}") from None
    elif args.guess == "corridor":
        # a coarse corridor: the initial guess (least-power tilt at each speed) and the figure's
        # background
        corr = corridor(model, np.arange(0.0, args.final_speed + 1e-9, 2.5),
                        np.arange(0.0, 110.0 + 1e-9, 10.0), progress=not args.quiet,
                        workers=workers)
    res = transition(model, v_final=args.final_speed, nodes=args.nodes, objective=args.objective,
                     max_accel_g=args.max_accel_g, tilt_rate_deg_s=args.tilt_rate_deg_s,
                     altitude_band_m=args.altitude_band, corridor=corr,
                     max_time_s=args.time_limit)
    ver = None
    if args.verify and len(res.time):
        from trim.verify import verify_schedule

        ver = verify_schedule(model, res, oracle, args.tol, args.power_tol)
        ver.to_csv(csv_path.rsplit(".", 1)[0] + "_verify.csv")
    if len(res.time):
        res.to_csv(csv_path)
        plot_transition(res, args.output, title=f"{args.objective} transition, {model.name}",
                        corridor=corr)
    if args.json:
        print(json.dumps({"status": res.status, "message": res.message,
                          "duration_s": _num(res.duration_s), "energy_J": _num(res.energy_J),
                          "max_accel_g": _num(res.max_accel_g),
                          "dynamics_defect_mps": _num(res.defects),
                          "pitch_residual_Wc": _num(res.pitch_residual),
                          "solve_time_s": res.solve_time_s,
                          "verification": json.loads(ver.to_json()) if ver else None}, indent=2))
    else:
        print(res.message)
        if ver:
            s = ver.summary()[model.name]
            print(f"on {ver.oracle}: {s['holds']} of {s['points']} nodes hold (force mismatch "
                  f"within {args.tol:g} of W, power within {args.power_tol:g}); worst force "
                  f"mismatch {s['worst_residual']:.3g}, worst power error "
                  f"{s['worst_power_error']:.3g}")
        if len(res.time):
            _say(args, f"wrote {args.output} and {csv_path} (solve {res.solve_time_s:.0f} s)")
    # as corridor --verify and verify: a node that does not hold on the oracle fails the command
    return 0 if res.ok and (ver is None or ver.holds or not ver.points) else 1


def _oracle(args):
    from .oracle import make_oracle

    if not (math.isfinite(args.oracle_timeout) and args.oracle_timeout > 0):
        raise InputError(f"--oracle-timeout {args.oracle_timeout:g}: expected seconds > 0.")
    return make_oracle(args.oracle, args.aircraft, args.oracle_timeout,
                       progress=not args.quiet)


def cmd_verify(args) -> int:
    from trim.verify import plot_verification, verify_models

    for flag, v in (("--tol", args.tol), ("--power-tol", args.power_tol)):
        if not (math.isfinite(v) and v > 0):
            raise InputError(f"{flag} {v:g}: expected a fraction > 0, e.g. 0.02 for 2 %.")
    speeds = _floats(args.speed, "speed")
    if len(speeds) > 200:
        raise InputError(f"--speed: {len(speeds)} speeds; at most 200 per call.")
    csv_out = args.out if args.out or args.json else "verify.csv"
    check_outputs([csv_out, args.output], args.force)
    oracle = _oracle(args)
    models = [_trim_model(args, name) for name in args.model or ["lowfi"]]
    ver = verify_models(models, speeds, oracle, args.tol, args.power_tol)
    if csv_out:
        ver.to_csv(csv_out)
    if args.output:
        plot_verification(ver, args.output)
    if args.json:
        print(ver.to_json())
    else:
        print(f"trims verified on {oracle.name} (residuals: fractions of W, pitch of W c; "
              f"holds: all within {args.tol:g} and power within {args.power_tol:g})")
        print(ver.table())
        for name, s in ver.summary().items():
            print(f"{name}: {s['holds']} of {s['points']} hold, {s['fails']} fail, "
                  f"{s['no_trim']} without a trim, {s['oracle_failed']} oracle failures; worst "
                  f"residual {s['worst_residual']:.3g}, worst power error "
                  f"{s['worst_power_error']:.3g}")
        _say(args, f"wrote {', '.join(p for p in (csv_out, args.output) if p)}")
    return 0 if ver.holds else 1


def cmd_refine(args) -> int:
    from pathlib import Path

    from trim.model import LOWFI_MODELS
    from trim.refine import CHECKPOINT, refine, write_result

    from .data import load_dataset
    from .files import write_text

    for flag, v in (("--tol", args.tol), ("--power-tol", args.power_tol),
                    ("--node-tol", args.node_tol)):
        if not (math.isfinite(v) and v > 0):
            raise InputError(f"{flag} {v:g}: expected a fraction > 0, e.g. 0.01 for 1 %.")
    if args.transition is not None and not (math.isfinite(args.transition)
                                            and args.transition > 0):
        raise InputError(f"--transition {args.transition:g}: expected the final speed of the "
                         "transition, > 0 m/s, e.g. 35.")
    if not 3 <= args.transition_nodes <= 200 or not 1 <= args.node_rows <= 200:
        raise InputError(f"--transition-nodes {args.transition_nodes}, --node-rows "
                         f"{args.node_rows}: expected 3 to 200 nodes and 1 to 200 rows a round.")
    if args.budget < 1 or args.budget > 10000:
        raise InputError(f"--budget {args.budget}: expected 1 to 10000 oracle rows.")
    if not (math.isfinite(args.slopes) and 0 <= args.slopes <= 0.5):
        raise InputError(f"--slopes {args.slopes:g}: expected a step of 0 (off) to 0.5 "
                         "box-widths, e.g. --slopes (0.02) or --slopes 0.05.")
    corridor = None
    if args.corridor:
        corridor = (_grid(args.corridor_speeds, "corridor-speeds"),
                    _grid(args.corridor_tilts, "corridor-tilts"))
        if len(corridor[0]) * len(corridor[1]) > MAX_CORRIDOR_CELLS:
            raise InputError(f"--corridor-speeds {args.corridor_speeds} --corridor-tilts "
                             f"{args.corridor_tilts}: more than {MAX_CORRIDOR_CELLS} cells. "
                             "Fix: use coarser steps.")
        if not 1 <= args.corridor_rows <= 200:
            raise InputError(f"--corridor-rows {args.corridor_rows}: expected 1 to 200 rows a "
                             "round.")
    if args.max_rounds is not None and not 1 <= args.max_rounds <= 200:
        raise InputError(f"--max-rounds {args.max_rounds}: expected 1 to 200.")
    speeds = _floats(args.speed, "speed")
    if len(speeds) > 200:
        raise InputError(f"--speed: {len(speeds)} speeds; at most 200 per call.")
    if args.model in LOWFI_MODELS or not Path(args.model).is_dir():
        raise InputError(f"--model {args.model}: expected a model folder written by 'vtol-aero "
                         "train' (refine adds a correction to a saved model; for the physics "
                         "alone, 'vtol-aero train --model lowfi --data D --out F' writes one).")
    out = Path(args.out)
    if args.resume:
        if not (out / CHECKPOINT).is_file():
            raise InputError(f"--resume: {out / CHECKPOINT} does not exist. Fix: run without "
                             "--resume, or give the folder of an interrupted refine.")
    else:
        check_outputs([out], args.force, folders=True)
    ds = load_dataset(args.data)
    model = _trim_model(args)
    oracle = _oracle(args)
    out.mkdir(parents=True, exist_ok=True)
    write_text(out / "refine.json", json.dumps({"status": "running", "command": " ".join(
        args.argv or [])}) + "\n")
    say = None if (args.quiet or args.json) else print
    try:
        res = refine(model, oracle, speeds, dataset=ds, budget=args.budget, tol=args.tol,
                     power_tol=args.power_tol, max_rounds=args.max_rounds,
                     explore=not args.no_explore, slopes=args.slopes, folder=out,
                     resume=args.resume, transition=args.transition,
                     transition_nodes=args.transition_nodes, node_rows=args.node_rows,
                     node_tol=args.node_tol, corridor=corridor,
                     corridor_rows=args.corridor_rows,
                     corridor_hover_rotors=not args.corridor_no_hover_rotors,
                     progress=not args.quiet, say=say)
    except KeyboardInterrupt:
        print(f"vtol-aero: interrupted; every oracle row that came back is in "
              f"{out / CHECKPOINT}. Continue with the same command and --resume.",
              file=sys.stderr)
        return 130
    paths = write_result(res, out, args.model, overwrite=True)
    if args.json:
        print(res.to_json())
    else:
        print(res.verification.table())
        print(res.message)
        _say(args, f"wrote {', '.join(str(p) for p in paths.values())}")
    return 0 if res.status == "converged" else 1


def cmd_demo(args) -> int:
    from .demo import run_demo

    _workers(args.workers)  # a bad value fails here, before minutes of training
    if args.quick and args.smoke:
        raise InputError("demo: --quick and --smoke together; give one (--smoke is smaller).")
    return run_demo(args.output, seed=args.seed, workers=args.workers, argv=args.argv, run=main,
                    mode="smoke" if args.smoke else "quick" if args.quick else "full")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="vtol-aero", description="Tilt-rotor eVTOL aerodynamics: low-fidelity physics "
        "(BEMT + blown-wing vortex lattice) in JAX.")
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("demo", help="the whole chain on the default aircraft: train, compare, "
                       "trim, corridor, transition, report.html", epilog=EPILOG_DEMO,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("-o", "--output", default="vtol-aero-demo", help="output folder")
    p.add_argument("--quick", action="store_true", help="smaller budgets: about 4 minutes")
    p.add_argument("--smoke", action="store_true", help="the least work that runs every step "
                   "(about 2 minutes): checks an installation, means nothing")
    p.add_argument("--seed", type=int, default=0, help="training seed")
    p.add_argument("--workers", default="auto", help="processes for the corridor")
    p.set_defaults(func=cmd_demo)
    p = sub.add_parser("evaluate", help="loads at one operating point",
                       epilog=EPILOG_EVALUATE, formatter_class=argparse.RawDescriptionHelpFormatter)
    _add_point_args(p)
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=cmd_evaluate)
    p = sub.add_parser("import-avl", help="an AVL geometry file (and .mass) as an aircraft TOML",
                       epilog=EPILOG_IMPORT_AVL,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("avl", help="AVL .avl geometry file")
    p.add_argument("--mass", help="AVL .mass file (default: the one beside the .avl file, if any)")
    p.add_argument("-o", "--output", required=True, help="aircraft TOML file to write")
    p.add_argument("--polars", choices=("file", "neuralfoil"), default="file",
                   help="section polars: the file's (CDCL, else none) or computed from the "
                        "NACA and AFILE shapes by NeuralFoil where the file gives no CDCL "
                        "(needs the airfoils extra)")
    p.add_argument("--force", action="store_true", help="replace an existing file")
    p.add_argument("--quiet", action="store_true", help="print nothing on success")
    p.set_defaults(func=cmd_import_avl)
    p = sub.add_parser("export-avl", help="an aircraft's lifting surfaces as an AVL .avl file",
                       epilog=EPILOG_EXPORT_AVL,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("aircraft", nargs="?", default="default",
                   help="aircraft TOML (or .avl) file (default: the embedded aircraft)")
    p.add_argument("-o", "--output", required=True, help=".avl file to write")
    p.add_argument("--mass", help="also write the mass and inertia as this AVL .mass file")
    p.add_argument("--force", action="store_true", help="replace an existing file")
    p.add_argument("--quiet", action="store_true", help="print nothing on success")
    p.set_defaults(func=cmd_export_avl)
    p = sub.add_parser("view", help="picture of the lattice, rotors, slipstreams and loading",
                       epilog=EPILOG_VIEW, formatter_class=argparse.RawDescriptionHelpFormatter)
    _add_point_args(p)
    p.add_argument("-o", "--output", default="geometry.png", help="PNG file to write")
    p.add_argument("--force", action="store_true", help="replace an existing file")
    p.add_argument("--quiet", action="store_true", help="print nothing on success")
    p.set_defaults(func=cmd_view)

    p = sub.add_parser("data", help="generate or check a dataset")
    dsub = p.add_subparsers(dest="data_command", required=True)
    q = dsub.add_parser("generate", help="Latin-hypercube samples of the reference model",
                        epilog=EPILOG_DATA, formatter_class=argparse.RawDescriptionHelpFormatter)
    q.add_argument("aircraft", nargs="?", default="default", help="aircraft TOML file")
    q.add_argument("--samples", type=int, default=100, help="rows to draw (default 100)")
    q.add_argument("--seed", type=int, default=0)
    q.add_argument("--bounds", action="append", metavar="NAME=LO:HI",
                   help="override one input's range (default: the paper's box)")
    q.add_argument("--workers", type=int, default=1, help="parallel processes")
    q.add_argument("--train-fraction", type=float, default=None,
                   help="label every usable row, this fraction as train (default: 70 / 17)")
    q.add_argument("--out", required=True, help="CSV file to write")
    q.add_argument("--force", action="store_true", help="replace an existing file")
    q.add_argument("--quiet", action="store_true")
    q.set_defaults(func=cmd_data_generate)
    q = dsub.add_parser("check", help="validate a dataset CSV and summarise it",
                        epilog=EPILOG_DATA, formatter_class=argparse.RawDescriptionHelpFormatter)
    q.add_argument("file", help="dataset CSV, or 'paper' / 'trim'")
    q.add_argument("--json", action="store_true", help="print one JSON object")
    q.set_defaults(func=cmd_data_check)

    p = sub.add_parser("train", help="train a surrogate on a dataset", epilog=EPILOG_TRAIN,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--model", required=True,
                   choices=["piml-a", "piml-b", "ann", "lowfi", "lowfi-gp"])
    p.add_argument("--data", required=True, help="dataset CSV, or 'paper' / 'trim'")
    p.add_argument("--out", required=True, help="folder to write the model to")
    p.add_argument("--aircraft", default="default", help="aircraft TOML of the physics")
    p.add_argument("--inplane-force", action="store_true",
                   help="physics with the rotors' in-plane force (recorded in the model)")
    p.add_argument("--outputs", default=None, help="comma-separated outputs (default: all)")
    # (the network-only options' defaults are NETWORK_OPTIONS's: lowfi-gp and lowfi refuse others)
    p.add_argument("--steps", type=int, default=NETWORK_OPTIONS["steps"])
    p.add_argument("--pretrain-steps", type=int, default=None,
                   help="PIML-A: steps that fit the transfer network to the physics' induced "
                        "velocities before training (default 1500)")
    p.add_argument("--learning-rate", type=float, default=NETWORK_OPTIONS["learning_rate"])
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--ensemble", type=int, default=1, help="members (seeds seed, seed+1, ...)")
    p.add_argument("--width", type=int, default=None, help="hidden width (paper's default)")
    p.add_argument("--depth", type=int, default=None, help="hidden layers (paper's default)")
    p.add_argument("--activation", default=NETWORK_OPTIONS["activation"])
    p.add_argument("--time-budget", type=float, default=None, help="seconds per member")
    p.add_argument("--cv", type=int, default=0, metavar="K",
                   help="choose width and regularisation by K-fold cross-validation on the "
                        "training rows (3-4 settings: trains up to 4 K extra models; default: "
                        "the settings chosen that way on the bundled trim data)")
    p.add_argument("--force", action="store_true", help="replace an existing model folder")
    p.add_argument("--quiet", action="store_true")
    p.set_defaults(func=cmd_train)

    p = sub.add_parser("evaluate-model", help="score saved models (and the low-fidelity "
                       "baseline) on a dataset", epilog=EPILOG_EVALUATE_MODEL,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("models", nargs="+", help="saved model folders")
    p.add_argument("--data", required=True, help="dataset CSV, or 'paper' / 'trim'")
    p.add_argument("--split", default="validation", choices=["validation", "train", "all"])
    p.add_argument("--aircraft", default="default", help="aircraft of the low-fidelity baseline")
    p.add_argument("-o", "--output", default="model-evaluation", help="folder for CSV + figures")
    p.add_argument("--force", action="store_true", help="replace an existing folder")
    p.add_argument("--json", action="store_true")
    p.add_argument("--quiet", action="store_true")
    p.set_defaults(func=cmd_evaluate_model)

    p = sub.add_parser("trim", help="least-power trim points (IPOPT)", epilog=EPILOG_TRIM,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("aircraft", nargs="?", default="default", help="aircraft TOML file")
    p.add_argument("--model", default="lowfi", help=MODEL_HELP)
    p.add_argument("--speed", default="0,10,20,30,40", help="comma-separated speeds [m/s]")
    p.add_argument("--gamma-deg", type=float, default=0.0, help="flight-path angle [deg]")
    p.add_argument("--asymmetric", action="store_true",
                   help="free differential tilt and RPM; also balance CY, Cl, Cn")
    p.add_argument("--out", default=None,
                   help="CSV file to write (default trim.csv; with --json, none unless given)")
    p.add_argument("--force", action="store_true", help="replace an existing output file")
    p.add_argument("--json", action="store_true")
    p.add_argument("--quiet", action="store_true")
    p.set_defaults(func=cmd_trim)

    p = sub.add_parser("corridor", help="transition corridor on a speed x tilt grid",
                       epilog=EPILOG_CORRIDOR, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("aircraft", nargs="?", default="default", help="aircraft TOML file")
    p.add_argument("--model", default="lowfi", help=MODEL_HELP)
    p.add_argument("--speeds", default="0:45:5", help="LO:HI:STEP [m/s]")
    p.add_argument("--tilts", default="0:110:10", help="LO:HI:STEP [deg]")
    p.add_argument("--no-hover-rotors", action="store_true", help="hover rotors stopped")
    p.add_argument("--workers", default="auto",
                   help="processes sharing the tilt rows: 'auto' (one per core for grids of "
                        "400 cells or more) or a number")
    p.add_argument("-o", "--output", default="corridor.png", help="PNG (a CSV is written beside)")
    p.add_argument("--verify", default=None, metavar="ORACLE",
                   help="re-evaluate trimmed cells on 'reference' or a command (see verify); "
                        "writes NAME_verify.csv beside the CSV and rings the cells in the figure")
    p.add_argument("--verify-cells", default="edge", choices=["edge", "all"],
                   help="which trimmed cells --verify asks about: the corridor's edge (a "
                        "trimmed cell next to a closed one; default) or all")
    _add_oracle_tolerances(p)
    p.add_argument("--force", action="store_true", help="replace existing files")
    p.add_argument("--json", action="store_true", help="print the speed range per tilt as JSON")
    p.add_argument("--quiet", action="store_true")
    p.set_defaults(func=cmd_corridor)

    p = sub.add_parser("sweep", help="trimmed power over a grid of design parameters (any number "
                       "of the aircraft file)", epilog=EPILOG_SWEEP,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("aircraft", nargs="?", default="default", help="aircraft TOML file")
    p.add_argument("--model", default="lowfi", help=MODEL_HELP)
    p.add_argument("--param", action="append", required=True, metavar="PATH=VALUES",
                   help="a parameter and its values, LO:HI:STEP or comma-separated; repeat for "
                        "a grid (every combination)")
    p.add_argument("--speeds", default="0,10,20,30,40", help="comma-separated speeds [m/s]")
    p.add_argument("--gamma-deg", type=float, default=0.0, help="flight-path angle [deg]")
    p.add_argument("--workers", default="auto",
                   help="local processes: 'auto' (one per core when the sweep is large enough "
                        "to repay their start-up) or a number")
    p.add_argument("--slopes", action="store_true",
                   help="also give d(trimmed power)/d(parameter) for mass and cg parameters "
                        "(and, with --model lowfi, a surface's span_scale, chord_scale or "
                        "twist_offset_deg), by the implicit function theorem at each trim "
                        "(compiles the model's Hessian once per process; a geometric slope "
                        "one more compilation per grid point)")
    p.add_argument("--scheduler", default=None, metavar="ADDRESS",
                   help="run on this Dask scheduler (tcp://HOST:PORT) instead of local "
                        "processes; needs the dask extra")
    p.add_argument("--scheduler-timeout", type=float, default=30.0, metavar="SECONDS",
                   help=argparse.SUPPRESS)
    p.add_argument("-o", "--output", default="sweep.csv", help="CSV (a PNG figure is written "
                   "beside)")
    p.add_argument("--force", action="store_true", help="replace existing files")
    p.add_argument("--json", action="store_true", help="print the rows as JSON")
    p.add_argument("--quiet", action="store_true")
    p.set_defaults(func=cmd_sweep)

    p = sub.add_parser("transition", help="optimal hover-to-cruise transition (collocation)",
                       epilog=EPILOG_TRANSITION,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("aircraft", nargs="?", default="default", help="aircraft TOML file")
    p.add_argument("--model", default="lowfi", help=MODEL_HELP)
    p.add_argument("--final-speed", type=float, default=35.0, help="cruise speed [m/s]")
    p.add_argument("--nodes", type=int, default=40, help="collocation nodes")
    p.add_argument("--objective", default="energy", choices=["energy", "time", "mix"])
    p.add_argument("--max-accel-g", type=float, default=0.3)
    p.add_argument("--tilt-rate-deg-s", type=float, default=15.0)
    p.add_argument("--altitude-band", type=float, default=2.0, help="+- metres")
    p.add_argument("--guess", default="corridor", choices=["corridor", "ramp"],
                   help="initial guess: a coarse corridor (2.5 m/s x 10 deg, also drawn behind "
                        "the path) or trims along a speed ramp")
    p.add_argument("--corridor", default=None, metavar="CSV",
                   help="a corridor CSV of the same model (from 'vtol-aero corridor') to start "
                        "from and draw behind, instead of computing a coarse one")
    p.add_argument("--workers", default="auto", help="processes for the corridor")
    p.add_argument("--time-limit", type=float, default=None, metavar="SECONDS",
                   help="stop IPOPT after this wall time (the result is then 'failed')")
    p.add_argument("--verify", default=None, metavar="ORACLE",
                   help="re-evaluate every node on 'reference' or a command (see verify); "
                        "writes NAME_verify.csv beside the CSV")
    _add_oracle_tolerances(p)
    p.add_argument("-o", "--output", default="transition.png", help="PNG (a CSV beside it)")
    p.add_argument("--force", action="store_true", help="replace existing files")
    p.add_argument("--json", action="store_true")
    p.add_argument("--quiet", action="store_true")
    p.set_defaults(func=cmd_transition)
    p = sub.add_parser("verify", help="trim with each model, then check every trim on the data's "
                       "source (reference model or your solver)", epilog=EPILOG_VERIFY,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("aircraft", nargs="?", default="default", help="aircraft TOML file")
    p.add_argument("--model", action="append", default=None,
                   help="'lowfi' or a saved model folder; repeatable (default lowfi)")
    p.add_argument("--speed", default="0,5,10,15,20,25,30,35,40,45",
                   help="comma-separated speeds [m/s]")
    _add_oracle(p)
    _add_oracle_tolerances(p)
    p.add_argument("--out", default=None,
                   help="CSV file (default verify.csv; with --json, none unless given)")
    p.add_argument("-o", "--output", default=None, help="PNG: residual against speed per model")
    p.add_argument("--force", action="store_true", help="replace existing files")
    p.add_argument("--json", action="store_true")
    p.add_argument("--quiet", action="store_true")
    p.set_defaults(func=cmd_verify)
    p = sub.add_parser("refine", help="spend oracle rows where the trims are: correct a saved "
                       "model until its trims hold on the data's source", epilog=EPILOG_REFINE,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("aircraft", nargs="?", default="default", help="aircraft TOML file")
    p.add_argument("--model", required=True, help="a saved model folder ('vtol-aero train')")
    p.add_argument("--data", required=True,
                   help="its training data: 'paper', 'trim' or a dataset CSV (gets the new rows)")
    p.add_argument("--speed", default="0,5,10,15,20,25,30,35,40,45",
                   help="comma-separated speeds [m/s] whose trims must hold")
    _add_oracle(p)
    _add_oracle_tolerances(p, tol=0.01, power_tol=0.03)
    p.add_argument("--budget", type=int, default=40, help="oracle rows to spend at most")
    p.add_argument("--max-rounds", type=int, default=None,
                   help="rounds at most (default 12; 24 with --slopes)")
    p.add_argument("--no-explore", action="store_true",
                   help="do not ask, in round 0, at the model's other local trims and its "
                        "wing-borne trim (fewer rows; the least-power trim may be missed)")
    p.add_argument("--slopes", type=float, nargs="?", const=0.02, default=0.0, metavar="STEP",
                   help="after a trim holds, also ask at two points STEP box-widths from it "
                        "along its trim manifold (default STEP 0.02), so the corrected model's "
                        "slopes there are the oracle's and its least-power trim is the "
                        "oracle's too; about 2-7 more rows a speed (docs/refine.md)")
    p.add_argument("--transition", type=float, default=None, metavar="V",
                   help="also refine the minimum-energy transition from hover to V m/s: each "
                        "round asks at the schedule's nodes farthest from the rows so far, until "
                        "they hold within --node-tol")
    p.add_argument("--transition-nodes", type=int, default=20, help="the schedule's nodes")
    p.add_argument("--node-rows", type=int, default=6, help="oracle rows at nodes per round")
    p.add_argument("--node-tol", type=float, default=0.02,
                   help="node force residual tolerance, fraction of W (and W c)")
    p.add_argument("--corridor", action="store_true",
                   help="also refine the edge of the transition corridor: each round computes "
                        "it on the grid below and asks at edge cells not yet verified, until "
                        "every edge cell holds within --tol")
    p.add_argument("--corridor-speeds", default="0:45:5", help="the corridor's LO:HI:STEP [m/s]")
    p.add_argument("--corridor-tilts", default="0:110:10", help="the corridor's LO:HI:STEP [deg]")
    p.add_argument("--corridor-rows", type=int, default=8,
                   help="oracle rows at edge cells per round")
    p.add_argument("--corridor-no-hover-rotors", action="store_true",
                   help="refine the wing-borne corridor (hover rotors stopped) instead")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--resume", action="store_true",
                   help="continue an interrupted refine in --out from its checkpoint (no oracle "
                        "row is asked twice)")
    p.add_argument("--force", action="store_true", help="start again in an existing --out")
    p.add_argument("--json", action="store_true")
    p.add_argument("--quiet", action="store_true")
    p.set_defaults(func=cmd_refine)
    return parser


def _add_oracle(p):
    p.add_argument("--oracle", default="reference",
                   help="'reference' (the bundled data's source) or a command line that reads "
                        "an inputs CSV and writes an outputs CSV (docs/oracle.md)")


def _add_oracle_tolerances(p, tol=0.02, power_tol=0.05):
    p.add_argument("--oracle-timeout", type=float, default=3600.0, metavar="SECONDS",
                   help="stop an external oracle after this long (its returned rows are kept)")
    p.add_argument("--tol", type=float, default=tol,
                   help="force residual tolerance, fraction of W (and W c for pitch)")
    p.add_argument("--power-tol", type=float, default=power_tol,
                   help="power tolerance, fraction of the oracle's power")


def cli_reference() -> str:
    """The CLI reference in Markdown: every command's ``--help`` (docs/cli.md is this text; a
    test keeps the two equal, so regenerate with ``python -m vtol_aero.cli --markdown``)."""
    import os

    columns = os.environ.get("COLUMNS")
    os.environ["COLUMNS"] = "100"  # argparse wraps to the terminal; fix it for a stable text
    parser = build_parser()
    lines = ["# Command-line reference", "",
             "Generated from the parser (`python -m vtol_aero.cli --markdown > docs/cli.md`). "
             "Every command exits with 0 on success, 1 when it ran but a result is not usable "
             "(an infeasible trim, a failed solve) and 2 on bad input, with a one-line reason "
             "and no traceback.", ""]
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    lines += ["```text", parser.format_help().rstrip(), "```", ""]
    for name, p in sub.choices.items():
        subs = [a for a in p._actions if isinstance(a, argparse._SubParsersAction)]
        for full, q in ([(f"{name} {n}", q) for n, q in subs[0].choices.items()] if subs
                        else [(name, p)]):
            lines += [f"## `vtol-aero {full}`", "", "```text", q.format_help().rstrip(), "```",
                      ""]
    if columns is None:
        os.environ.pop("COLUMNS")
    else:
        os.environ["COLUMNS"] = columns
    return "\n".join(lines)


def compile_cache() -> str | None:
    """Keep compiled programs between runs, so the second ``vtol-aero trim`` of a model does not
    compile it again: JAX's persistent compilation cache in ``$XDG_CACHE_HOME/vtol-aero/jax``
    (``~/.cache/vtol-aero/jax``), at most 2 GB, oldest entries dropped first. A folder given in
    ``JAX_COMPILATION_CACHE_DIR`` is used instead; ``VTOL_AERO_CACHE=off`` turns the cache off.
    The folder is set in the environment too, so worker processes share it. The traced programs
    are kept in its ``traces`` subfolder (:mod:`vtol_aero.exported`). Returns the folder used
    (None: off, or the folder cannot be made)."""
    import jax

    if os.environ.get("VTOL_AERO_CACHE", "").lower() in ("off", "0", "no", "false"):
        return None
    folder = os.environ.get("JAX_COMPILATION_CACHE_DIR")
    if not folder:
        base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
        folder = str(Path(base) / "vtol-aero" / "jax")
        try:
            Path(folder).mkdir(parents=True, exist_ok=True)
        except OSError:  # a read-only home: run without the cache, as before
            return None
        size = str(CACHE_MAX_BYTES)
        jax.config.update("jax_compilation_cache_max_size", CACHE_MAX_BYTES)
        os.environ["JAX_COMPILATION_CACHE_DIR"] = folder
        # worker processes (sweeps, corridors) read the folder from the environment: they must
        # keep the same size limit, or they write entries without the access-time files that
        # the limit's eviction reads, and every later write to the folder fails
        os.environ["JAX_COMPILATION_CACHE_MAX_SIZE"] = size
        _repair_cache(Path(folder))
    jax.config.update("jax_compilation_cache_dir", folder)
    # and the traced programs (vtol_aero.exported), in it: a second run skips the trace too
    from . import exported

    exported.enable(Path(folder) / "traces")
    # keep programs that compile in 0.1 s or more (JAX's default keeps those of 1 s or more):
    # a model's lattice assembly compiles in under a second at every start of a command or a
    # worker; kept, a worker starts about 0.9 s sooner. Workers read it from the environment
    min_s = os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS",
                                  str(CACHE_MIN_COMPILE_S))
    try:
        jax.config.update("jax_persistent_cache_min_compile_time_secs", float(min_s))
    except ValueError:  # not a number: JAX's own default stays
        pass
    return folder


CACHE_MAX_BYTES = 2 * 1024**3
CACHE_MIN_COMPILE_S = 0.1


def _repair_cache(folder: Path) -> None:
    """Give every entry of the cache an access-time file. Entries written with no size limit
    (by vtol-aero 2026-12-14's worker processes) lack one, and JAX's eviction then fails on
    every write ('Error writing persistent compilation cache entry ... -atime')."""
    try:
        for entry in folder.glob("*-cache"):
            atime = entry.with_name(entry.name[: -len("-cache")] + "-atime")
            if not atime.exists():
                atime.write_bytes(int(entry.stat().st_mtime_ns).to_bytes(8, "little"))
    except OSError:  # a read-only or vanishing folder: JAX copes, or runs without the cache
        pass


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    compile_cache()
    args.argv = list(sys.argv[1:] if argv is None else argv)  # what made this run (demo records it)
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always", GeometryWarning)
            warnings.simplefilter("always", AvlImportNote)
            code = args.func(args)
        for w in caught:  # geometry notes: one line each, after the result
            if issubclass(w.category, GeometryWarning):
                print(f"vtol-aero: warning: {w.message}", file=sys.stderr)
            elif issubclass(w.category, AvlImportNote):
                if not getattr(args, "quiet", False):
                    print(f"vtol-aero: note: {w.message}", file=sys.stderr)
            else:
                warnings.showwarning(w.message, w.category, w.filename, w.lineno)
        return code
    except (AircraftFileError, InputError, DataError, ModelFileError, OutputError,
            PrecisionError) as exc:  # (OracleError is a DataError)
        print(f"vtol-aero: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    if sys.argv[1:] == ["--markdown"]:
        print(cli_reference())
        sys.exit(0)
    sys.exit(main())
