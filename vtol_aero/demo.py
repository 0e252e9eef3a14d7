"""``vtol-aero demo``: the whole chain on the embedded default aircraft and the bundled data.

Every step is one ``vtol-aero`` command, run in this process exactly as a user would type it
(the report lists each one, so any step can be repeated on its own, on another aircraft or
dataset). The steps:

1. ``view``: the geometry figure;
2. ``train``: PIML-A, PIML-B and the pure ANN on the bundled trim dataset's train rows, each with
   a step count and a time budget, and (full and quick modes) ``lowfi-gp``, the physics plus a
   Gaussian-process discrepancy, in one fit;
3. ``evaluate-model``: the paper-style comparison on the validation rows, the low-fidelity model
   alongside;
4. ``trim``: hover, mid-transition and cruise, with the low-fidelity model and with PIML-A (the
   trained network through the CasADi bridge);
5. ``verify``: every model's trims at several speeds re-evaluated on the reference model (the
   data's source): do they hold?
6. ``refine``: PIML-A corrected where its trims are, with a small budget of reference-model
   rows (``trim.refine``), and its trims verified again;
7. ``corridor``: PIML-A's transition corridor, with every rotor free and wing-borne (hover
   rotors stopped); in full and quick modes the free corridor's edge cells are verified on the
   reference model;
8. ``transition``: PIML-A's minimum-energy hover-to-cruise schedule, started from that corridor.

The report (``report.html``, static) takes every number it shows from the CSV files the steps
wrote, and ``run.json`` records the command, versions, seed, budgets and each step's time.
"""

from __future__ import annotations

import csv
import html
import json
import math
import platform
import shlex
import sys
import time
from dataclasses import dataclass
from pathlib import Path

__all__ = ["run_demo", "BUDGETS"]

# what each step may spend, per mode; steps and budgets are stated in the report. "smoke" runs
# every step with the least work that still exercises it: a check that an installation works end
# to end (and the suite's check that the report is the CSVs), not a result.
BUDGETS = {
    "full": {"piml-a": (1000, 240.0), "piml-b": (600, 60.0), "ann": (3000, 30.0),
             "speeds": "0:45:1", "tilts": "0:110:2", "nodes": 60, "transition_s": 240.0,
             "verify_speeds": "0,5,10,15,20,25,30,35,40,45", "refine_budget": 60,
             "refine_rounds": 8, "gp": True, "corridor_verify": True,
             "verify_models": ("lowfi", "piml-a", "piml-b", "ann", "lowfi-gp")},
    "quick": {"piml-a": (400, 75.0), "piml-b": (60, 15.0), "ann": (800, 10.0),
              "speeds": "0:45:5", "tilts": "0:110:10", "nodes": 20, "transition_s": 45.0,
              "verify_speeds": "0,15,35", "refine_budget": 12,
              "refine_rounds": 4, "gp": True, "corridor_verify": True,
              "verify_models": ("lowfi", "piml-a", "piml-b", "ann", "lowfi-gp")},
    "smoke": {"piml-a": (60, 20.0), "piml-b": (10, 10.0), "ann": (100, 5.0),
              "speeds": "0:45:15", "tilts": "0:110:55", "nodes": 10, "transition_s": 30.0,
              "verify_speeds": "35", "refine_budget": 2, "refine_rounds": 1,
              "verify_models": ("lowfi", "piml-a"), "pretrain_steps": 100},
}
MODES = tuple(BUDGETS)
TRIM_SPEEDS = "0,15,35"  # hover, mid-transition, cruise
FINAL_SPEED = 35.0


@dataclass
class Step:
    title: str
    argv: list
    seconds: float = 0.0
    code: int | None = None
    error: str = ""

    shown: str = ""  # the folder written into, as the user named it (steps run in a staging one)
    staging: str = ""

    @property
    def command(self) -> str:
        argv = [a.replace(self.staging, self.shown, 1) if self.staging and a.startswith(
            self.staging) else a for a in self.argv]
        return "vtol-aero " + " ".join(shlex.quote(a) for a in argv)


def _steps(out: Path, mode: str, seed: int, workers: str) -> list[Step]:
    b = BUDGETS[mode]
    m = out / "models"
    steps = [Step("geometry", ["view", "--speed", "15", "--alpha-deg", "2", "--rpm", "tilt=6500",
                               "--rpm", "hover=3500", "--tilt-deg", "tilt=45", "-o",
                               str(out / "geometry.png"), "--quiet"])]
    for kind in ("piml-a", "piml-b", "ann"):
        n, budget = b[kind]
        steps.append(Step(f"train {kind}", ["train", "--model", kind, "--data", "trim", "--out",
                                            str(m / kind), "--steps", str(n), "--time-budget",
                                            f"{budget:g}", "--seed", str(seed)] + (
                                                ["--pretrain-steps", str(b["pretrain_steps"])]
                                                if kind == "piml-a" and "pretrain_steps" in b
                                                else [])))
    if b.get("gp"):  # one fit, no seed and no budget: about 20 s
        steps.append(Step("train lowfi-gp", ["train", "--model", "lowfi-gp", "--data", "trim",
                                             "--out", str(m / "lowfi-gp")]))
    compared = ["piml-a", "piml-b", "ann"] + (["lowfi-gp"] if b.get("gp") else [])
    steps.append(Step("comparison", ["evaluate-model", *(str(m / k) for k in compared),
                                     "--data", "trim", "-o", str(out / "comparison"),
                                     "--quiet"]))
    for name, model in (("lowfi", "lowfi"), ("piml-a", str(m / "piml-a"))):
        steps.append(Step(f"trim {name}", ["trim", "--model", model, "--speed", TRIM_SPEEDS,
                                           "--out", str(out / f"trim_{name}.csv")]))
    verified = [a for k in b["verify_models"] for a in ("--model", k if k == "lowfi"
                                                         else str(m / k))]
    steps.append(Step("verify", ["verify", *verified, "--speed", b["verify_speeds"],
                                 "--out", str(out / "verify.csv"), "-o", str(out / "verify.png"),
                                 "--quiet"]))
    steps.append(Step("refine", ["refine", "--model", str(m / "piml-a"), "--data", "trim",
                                 "--speed", b["verify_speeds"], "--budget",
                                 str(b["refine_budget"]), "--max-rounds",
                                 str(b["refine_rounds"]), "--out",
                                 str(out / "refine"), "--quiet"]))
    steps.append(Step("corridor", ["corridor", "--model", str(m / "piml-a"), "--speeds",
                                   b["speeds"], "--tilts", b["tilts"], "--workers", workers,
                                   "-o", str(out / "corridor.png")]
                      + (["--verify", "reference"] if b.get("corridor_verify") else [])))
    steps.append(Step("corridor wing-borne", ["corridor", "--model", str(m / "piml-a"),
                                              "--no-hover-rotors", "--speeds", b["speeds"],
                                              "--tilts", b["tilts"], "--workers", workers, "-o",
                                              str(out / "corridor_wingborne.png")]))
    steps.append(Step("transition", ["transition", "--model", str(m / "piml-a"),
                                     "--final-speed", f"{FINAL_SPEED:g}", "--nodes",
                                     str(b["nodes"]), "--corridor", str(out / "corridor.csv"),
                                     "--time-limit", f"{b['transition_s']:g}",
                                     "-o", str(out / "transition.png")]))
    return steps


RUN_FORMAT = "vtol-aero demo run"


def _manifest(folder: Path) -> dict:
    """sha256 of every file under ``folder`` (relative POSIX paths), run.json excepted."""
    import hashlib

    return {p.relative_to(folder).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file() and p.name != "run.json"}


def is_previous_demo(folder: Path) -> bool:
    """True only for a folder this command wrote and nobody changed since: its run.json has the
    demo's format tag, and its manifest lists exactly the files there, with their hashes."""
    try:
        record = json.loads((folder / "run.json").read_text(encoding="utf-8"))
        return (isinstance(record, dict) and record.get("format") == RUN_FORMAT
                and record.get("files") == _manifest(folder))
    except (OSError, ValueError, UnicodeDecodeError):
        return False


def _check_target(out: Path) -> None:
    """A new or empty folder, or an unchanged previous demo (replaced only at the end, whole);
    anything else is refused before any work."""
    from .model import InputError

    if out.exists() and not out.is_dir():
        raise InputError(f"demo: {out} is a file. Fix: give a folder with -o.")
    parent = out.parent if str(out.parent) else Path(".")
    if not parent.exists():
        parent.mkdir(parents=True)
    if out.is_dir() and any(out.iterdir()) and not is_previous_demo(out):
        raise InputError(f"demo: {out} is not empty and is not an unchanged previous demo "
                         "(run.json with its file list). Nothing was changed. Fix: give a new or "
                         "empty folder with -o.")


def _versions() -> dict:
    from importlib import metadata

    out = {"python": platform.python_version(), "platform": platform.platform()}
    for pkg in ("vtol-aero", "jax", "jaxlib", "equinox", "optax", "casadi", "numpy", "scipy",
                "matplotlib"):
        try:
            out[pkg] = metadata.version(pkg)
        except metadata.PackageNotFoundError:
            out[pkg] = "not installed"
    return out


def run_demo(out="vtol-aero-demo", quick: bool = False, seed: int = 0, workers: str = "auto",
             argv=None, mode: str | None = None, run=None) -> int:
    """Run every step into the folder ``out``; write ``report.html`` and ``run.json``.
    ``mode`` is one of :data:`MODES` ("full", "quick", "smoke"; default "quick" if ``quick``
    else "full"). Returns 0 when every step ran (an infeasible trim is a result, not a
    failure), else 1.

    Each step is a ``vtol-aero`` command. ``run(argv) -> exit code`` runs one: ``vtol-aero
    demo`` passes its own command line's entry point, so every step shares one process and its
    compiled functions; by default (``run=None``) each step runs as ``python -m vtol_aero.cli``
    in a process of its own. (This module never imports the command line: the command line
    imports it.)"""
    mode = mode or ("quick" if quick else "full")
    if mode not in BUDGETS:
        from .model import InputError

        raise InputError(f"demo: mode {mode!r}; expected one of {list(BUDGETS)}.")
    import shutil

    from .files import replace_folder, staging_folder

    final = Path(out)
    _check_target(final)
    out = staging_folder(final)  # every step writes here; the old results stay whole meanwhile
    try:
        return _run(final, out, mode, seed, workers, argv, replace_folder, run or _subprocess)
    finally:
        if out.exists():
            shutil.rmtree(out, ignore_errors=True)


def _subprocess(argv) -> int:
    """One step as its own process: ``python -m vtol_aero.cli ARGV``."""
    import subprocess

    return subprocess.run([sys.executable, "-m", "vtol_aero.cli", *argv]).returncode


def _run(final: Path, out: Path, mode, seed, workers, argv, replace_folder, run) -> int:
    steps = _steps(out, mode, seed, workers)
    for st in steps:
        st.shown, st.staging = str(final), str(out)
    t_start = time.perf_counter()
    for k, st in enumerate(steps, 1):
        print(f"[{k}/{len(steps)}] {st.title}: {st.command}", file=sys.stderr, flush=True)
        t0 = time.perf_counter()
        try:
            st.code = run(st.argv)
        except SystemExit as exc:  # argparse: a bad flag
            st.code, st.error = int(exc.code or 2), "bad arguments"
        except Exception as exc:  # noqa: BLE001 - recorded in the report, the demo goes on
            st.code, st.error = 1, f"{type(exc).__name__}: {exc}"
            print(f"      failed: {st.error}", file=sys.stderr)
        st.seconds = time.perf_counter() - t0
    total = time.perf_counter() - t_start
    record = {"format": RUN_FORMAT, "command": "vtol-aero " + " ".join(shlex.quote(a) for a in (
        argv if argv is not None else sys.argv[1:])), "mode": mode, "seed": seed,
        "budgets": BUDGETS[mode], "versions": _versions(), "total_s": round(total, 1),
        "steps": [{"title": s.title, "command": s.command, "exit_code": s.code,
                   "seconds": round(s.seconds, 1), "error": s.error} for s in steps]}
    (out / "report.html").write_text(_report(out, steps, record), encoding="utf-8")
    record["files"] = _manifest(out)
    (out / "run.json").write_text(json.dumps(record, indent=1), encoding="utf-8")
    replace_folder(out, final)
    print(f"wrote {final / 'report.html'} ({total:.0f} s)", file=sys.stderr)
    crashed = [s for s in steps if s.error or (s.code not in (0, 1))]
    return 1 if crashed else 0


# ----------------------------------------------------------------------------- the report

def _read_csv(path: Path) -> list[dict]:
    with open(path, newline="", encoding="utf-8") as fh:
        return list(csv.DictReader(fh))


def _fmt(v, digits=4) -> str:
    try:
        x = float(v)
    except (TypeError, ValueError):
        return html.escape(str(v))
    if not math.isfinite(x):
        return "-"
    return "0" if abs(x) < 1e-6 else f"{x:.{digits}g}"


def _table(tid: str, header: list, rows: list) -> str:
    head = "".join(f"<th>{html.escape(h)}</th>" for h in header)
    body = "".join("<tr>" + "".join(f"<td>{c}</td>" for c in r) + "</tr>" for r in rows)
    return f'<table id="{tid}"><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>'


def _img(out: Path, p: Path, alt: str) -> str:
    if not p.is_file():
        return f"<p class='missing'>(figure {html.escape(p.name)} was not written)</p>"
    return f'<img src="{html.escape(str(p.relative_to(out)))}" alt="{html.escape(alt)}">'


def _cmd(st: Step) -> str:
    status = ("ran" if st.code == 0 else f"exit code {st.code}") + (
        f"; {html.escape(st.error)}" if st.error else "")
    return (f"<p class='cmd'><code>{html.escape(st.command)}</code> "
            f"<span>({st.seconds:.0f} s, {status})</span></p>")


def _body(body) -> str:
    """A section's results, or why there are none (a step that failed leaves no CSV)."""
    try:
        return body()
    except (OSError, KeyError, ValueError, IndexError) as exc:
        return f"<p class='missing'>no results: {html.escape(str(exc))}</p>"


def _report(out: Path, steps: list[Step], record: dict) -> str:
    b = record["budgets"]
    parts = []

    def geometry():
        return _img(out, out / "geometry.png", "aircraft geometry")

    def surrogates():
        rows = _read_csv(out / "comparison" / "rmse.csv")
        outputs = [k for k in rows[0] if k != "model"]
        table = _table("rmse", ["model", *outputs],
                       [[html.escape(r["model"]), *(_fmt(r[o]) for o in outputs)] for r in rows])
        figs = "".join(_img(out, out / "comparison" / f, f) for f in
                       ("rmse.png", "scatter.png", "convergence.png"))
        return ("<p>Root-mean-square error on the validation rows of the bundled trim dataset "
                "(the last row is the spread of the data). Lower is better.</p>" + table + figs)

    def trims():
        rows = []
        for name in ("lowfi", "piml-a"):
            for r in _read_csv(out / f"trim_{name}.csv"):
                rows.append([html.escape(name), _fmt(r["speed_mps"]), html.escape(r["status"]),
                             _fmt(r["power_W"]), _fmt(r["alpha_deg"]), _fmt(r["rpm_star"]),
                             _fmt(r["rpm_hover"]), _fmt(r["tilt_star_deg"]),
                             _fmt(r["elevator_deg"]), html.escape(r["message"])])
        return _table("trim", ["model", "speed [m/s]", "status", "power [W]", "alpha [deg]",
                               "tilt-rotor RPM", "hover-rotor RPM", "tilt [deg]",
                               "elevator [deg]", "message"], rows)

    def verify_():
        rows = _read_csv(out / "verify.csv")
        table = _table("verify", ["model", "speed [m/s]", "verdict", "lift residual",
                                  "drag residual", "pitch residual", "power predicted [W]",
                                  "power on the reference [W]", "power error"],
                       [[html.escape(r["model"]), _fmt(r["speed_mps"]),
                         html.escape(r["verdict"]), _fmt(r["lift_residual"], 3),
                         _fmt(r["drag_residual"], 3), _fmt(r["pitch_residual"], 3),
                         _fmt(r["power_pred_W"]), _fmt(r["power_oracle_W"]),
                         _fmt(r["power_error"], 3)] for r in rows])
        held = {}
        for r in rows:
            h = held.setdefault(r["model"], [0, 0])
            h[0] += r["verdict"] == "holds"
            h[1] += 1
        summary = "; ".join(f"{html.escape(k)}: {a} of {n} hold" for k, (a, n) in held.items())
        return (_img(out, out / "verify.png", "trims verified on the reference model")
                + f"<p>{summary}.</p>" + table)

    def refine_():
        before = {r["speed_mps"]: r for r in _read_csv(out / "verify.csv")
                  if r["model"] == "piml-a"}
        after = _read_csv(out / "refine" / "verify.csv")
        info = json.loads((out / "refine" / "refine.json").read_text(encoding="utf-8"))
        rows = []
        for r in after:
            b0 = before.get(r["speed_mps"], {})
            rows.append([_fmt(r["speed_mps"]), html.escape(b0.get("verdict", "-")),
                         _fmt(b0.get("worst_residual", "nan"), 3),
                         _fmt(b0.get("power_error", "nan"), 3), html.escape(r["verdict"]),
                         _fmt(r["worst_residual"], 3), _fmt(r["power_error"], 3),
                         _fmt(r["power_oracle_W"]), html.escape(r["message"])])
        table = _table("refine", ["speed [m/s]", "before", "worst residual", "power error",
                                  "after refine", "worst residual", "power error",
                                  "power on the reference [W]", "note"], rows)
        return (f"<p>{html.escape(info.get('message', ''))}</p>" + table
                + _img(out, out / "refine" / "refine.png", "refine rounds"))

    def corridor_():
        def ranges(path):
            rows = _read_csv(path)
            out_ = {}
            for r in rows:
                if r["feasible"] == "1":
                    out_.setdefault(float(r["tilt_deg"]), []).append(float(r["speed_mps"]))
                else:
                    out_.setdefault(float(r["tilt_deg"]), [])
            return out_, sum(r["feasible"] == "1" for r in rows), len(rows)

        free, n_free, n_cells = ranges(out / "corridor.csv")
        wing_path = out / "corridor_wingborne.csv"
        wing, n_wing, _ = ranges(wing_path) if wing_path.exists() else ({}, 0, 0)
        span = lambda v: (_fmt(min(v)), _fmt(max(v))) if v else ("closed", "closed")  # noqa: E731
        table_rows = [[_fmt(t), *span(free[t])] + ([*span(wing.get(t, []))] if wing else [])
                      for t in sorted(free)]
        head = ["tilt [deg]", "lowest speed [m/s]", "highest speed [m/s]"]
        if wing:
            head = ["tilt [deg]", "free: lowest [m/s]", "free: highest [m/s]",
                    "wing-borne: lowest [m/s]", "wing-borne: highest [m/s]"]
        text = f"<p>{n_free} of {n_cells} grid cells trim in level flight with every rotor free"
        text += (f"; {n_wing} with the hover rotors stopped (wing-borne).</p>" if wing
                 else ".</p>")
        imgs = _img(out, out / "corridor.png", "transition corridor, every rotor free")
        if wing:
            imgs += _img(out, out / "corridor_wingborne.png",
                         "wing-borne corridor: hover rotors stopped")
        return imgs + text + _table("corridor", head, table_rows)

    def transition_():
        rows = _read_csv(out / "transition.csv")
        t = [float(r["time_s"]) for r in rows]
        p = [float(r["power_W"]) for r in rows]
        energy = sum(0.5 * (t[k + 1] - t[k]) * (p[k + 1] + p[k]) for k in range(len(t) - 1))
        summary = [[_fmt(t[-1]), _fmt(energy / 1000.0), _fmt(max(p) / 1000.0),
                    _fmt(float(rows[-1]["speed_mps"]))]]
        return (_img(out, out / "transition.png", "transition schedule")
                + _table("transition", ["duration [s]", "energy [kJ]", "peak power [kW]",
                                        "final speed [m/s]"], summary))

    sections = [
        ("The aircraft", ("geometry",), geometry,
         "The embedded default aircraft: 4 fixed hover rotors, 2 wing-tip tilt rotors, elevator; "
         "drawn at 15 m/s with the tilt rotors at 45 deg, with the lattice, rotor disks and "
         "slipstreams of the low-fidelity model."),
        ("Surrogates against the reference data", ("train", "comparison"), surrogates,
         "PIML-A, PIML-B and the pure ANN, each trained on the dataset's train rows "
         f"(PIML-A {b['piml-a'][0]} steps or {b['piml-a'][1]:g} s, PIML-B {b['piml-b'][0]} steps "
         f"or {b['piml-b'][1]:g} s, ANN {b['ann'][0]} steps or {b['ann'][1]:g} s, whichever "
         "comes first)"
         + (", and lowfi-gp, the physics plus a Gaussian-process discrepancy per output (one "
            "fit by maximum marginal likelihood)" if b.get("gp") else "")
         + ", scored with the bare low-fidelity model alongside."),
        ("Trim points", ("trim",), trims,
         "Least-power steady level flight at hover, mid-transition and cruise, solved by IPOPT "
         "with the model called through the CasADi bridge (JAX derivatives). Residuals are "
         "re-evaluated outside the optimiser. PIML-A is held to its training data's box (tilt "
         "rotors at 4000 RPM or more, as in the paper's data); the low-fidelity model may stop "
         "them. A point without a trim says which limit blocks it."),
        ("Do the trims hold on the reference model?", ("verify",), verify_,
         f"The least-power trims of {', '.join(b['verify_models'])} at "
         f"{b['verify_speeds']} m/s, re-evaluated on the reference model (the source of the "
         "data) at the same state: the lift, drag and pitching-moment residuals as fractions of "
         "the weight (pitch: of W c), and the power the model predicted against the reference "
         "model's. A trim holds when every residual is within 0.02 and the power within 5 %; an "
         "optimum that does not hold is a wrong answer, however good the RMSE above."),
        ("Refined where the trims are", ("refine",), refine_,
         f"PIML-A refined with at most {b['refine_budget']} reference-model rows, asked at its "
         "trims round by round (vtol-aero refine: a local correction fitted to the reference "
         "at the optimiser's points, the trust-region model management of Alexandrov et al. "
         "1998), then its trims verified again, re-solved from scratch. Tolerances: 1 % of W "
         "(and W c), power within 3 %; before: the verify step's numbers for the same speeds."),
        ("Transition corridor", ("corridor",), corridor_,
         f"PIML-A, speeds {b['speeds']} m/s by tilts {b['tilts']} deg: where trimmed level "
         "flight exists, with its power, and which limit closes each other cell. Twice: with "
         "every rotor free, and wing-borne, with the hover rotors stopped: the corridor "
         "tilt-rotor designers draw, whose lower edge is the speed at which the wing and the "
         "tilt rotors alone can hold the aircraft."
         + (" The first figure rings each cell on the free corridor's edge by whether its trim "
            "holds on the reference model (corridor_verify.csv)." if b.get("corridor_verify")
            else "")),
        ("Hover-to-cruise transition", ("transition",), transition_,
         f"Minimum-energy schedule from hover to {FINAL_SPEED:g} m/s level flight, "
         f"{b['nodes']} trapezoidal collocation nodes, acceleration at most 0.3 g, tilt rate at "
         "most 15 deg/s, altitude within +-2 m, hover rotors stopped at the end; started from "
         "the corridor's least-power tilt at each speed."),
    ]
    for title, prefixes, body, text in sections:
        cmds = "".join(_cmd(s) for s in steps if s.title.startswith(prefixes))
        parts.append(f"<section><h2>{html.escape(title)}</h2><p>{html.escape(text)}</p>{cmds}"
                     f"{_body(body)}</section>")
    v = record["versions"]
    versions = ", ".join(f"{k} {html.escape(str(x))}" for k, x in v.items())
    mode_note = {
        "quick": "<p class='note'><b>Quick mode:</b> smaller budgets than the full demo "
                 "(fewer training steps, a coarser corridor grid, fewer collocation nodes); the "
                 "numbers are for trying the chain, not for quoting.</p>",
        "smoke": "<p class='note'><b>Smoke mode:</b> the least work that runs every step, to "
                 "check an installation end to end; the models are barely trained and the "
                 "numbers mean nothing.</p>"}.get(record["mode"], "")
    return f"""<!doctype html>
<html lang="en"><head><meta charset="utf-8"><title>vtol-aero demo report</title>
<style>
body {{ font-family: system-ui, sans-serif; max-width: 1100px; margin: 2em auto; padding: 0 1em;
       color: #222; line-height: 1.45; }}
table {{ border-collapse: collapse; margin: 0.8em 0; font-size: 0.9em; }}
th, td {{ border: 1px solid #ccc; padding: 0.25em 0.6em; text-align: right; }}
th {{ background: #f2f2f2; }}
td:last-child {{ text-align: left; }}
img {{ max-width: 100%; margin: 0.5em 0; border: 1px solid #eee; }}
code {{ background: #f5f5f5; padding: 0.1em 0.3em; }}
.cmd span {{ color: #666; font-size: 0.85em; }}
.note {{ background: #fff7e0; padding: 0.6em; border-left: 4px solid #e0b000; }}
.missing {{ color: #a00; }}
</style></head><body>
<h1>vtol-aero demo report</h1>
<p>Made by <code>{html.escape(record['command'])}</code> ({record['mode']} mode, seed
{record['seed']}) in {record['total_s']:.0f} s. Versions: {versions}.</p>
{mode_note}
<p class='note'>The "high-fidelity" data are SYNTHETIC: they come from vtol-aero's own reference
model (azimuthal blade elements, skewed slipstream, stall), not from CHARM, CFD or flight test.
The surrogates learn that model from its sparse samples, as the paper's learn CHARM.</p>
{''.join(parts)}
<p>Every command above can be run on its own; <code>run.json</code> beside this report records
the steps, their times, the seed and the versions.</p>
</body></html>
"""
