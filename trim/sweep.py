"""Design sweeps: trim over a grid of design parameters, on local processes or a Dask cluster.

A parameter is any number of the aircraft file, addressed by a path (see
:mod:`vtol_aero.variants`): ``mass.mass``, ``mass.cg[0]``, ``surface.wing.span_scale``,
``rotor.tilt.radius``, ``surface.htail.section[1].chord`` ...
- The mass and the cg (``mass``, ``cg_x``, ``mass.cg[i]``) work with any model. They enter the
  trim NLP as parameters, so one compiled solver serves the whole grid.
- Every other number changes the aircraft, which only the low-fidelity model knows: each value
  builds (and compiles) its own low-fidelity model. A surrogate is refused with the reason.

Each grid point is one task; a task that fails becomes a row with ``status = "error"`` and the
reason, never a failed sweep. The result is a tidy list of rows: one per (grid point, speed).
"""

from __future__ import annotations

import itertools
import math

import numpy as np

from vtol_aero.variants import (
    DesignPathError,
    aircraft_variant,
    canonical,
    design_value,
    trim_parameter,
)

from .model import LOWFI_MODELS

__all__ = ["sweep", "plot_sweep", "check_grid", "rows_to_csv", "slope_column", "SWEEP_PARAMETERS",
           "ROW_FIELDS"]

# the short names (any path of the aircraft file works too)
SWEEP_PARAMETERS = ("mass", "cg_x", "wing_span_scale")
ROW_FIELDS = ("speed", "status", "power_W", "alpha_deg", "rpm_tilt", "tilt_deg", "elevator_deg",
              "rpm_hover", "limit", "message")
_SLOPE = "dpower_W/d("  # the slope columns: dpower_W/d(PATH)


def slope_column(path: str) -> str:
    """The column of d(trimmed power)/d(parameter) [W per unit] that ``slopes=True`` adds."""
    return f"{_SLOPE}{path})"


def _parameters(row: dict) -> list[str]:
    """The swept parameters' columns of a row (not the results, not the slopes)."""
    return [k for k in row if k not in ROW_FIELDS and not k.startswith(_SLOPE)]


_CACHE: dict = {}  # per process: (model spec, aircraft, changes) -> TrimModel, compiled once


def check_grid(grid: dict, model: str = "lowfi", aircraft: str = "default") -> dict:
    """Validate a sweep's grid before any work: every path names a number of the aircraft file,
    every value list is finite and non-empty, and a surrogate is asked only for mass and cg.
    Returns the file's value at each path (derived scales 1). Raises ValueError with the fix."""
    from vtol_aero.aircraft import read_aircraft_toml

    data, source, _ = read_aircraft_toml(aircraft)
    if not grid:
        raise ValueError("sweep: no parameter to sweep. Fix: give at least one, e.g. "
                         "{'mass': [22, 25, 28]} (vtol-aero sweep --param mass=22:28:1).")
    base = {}
    for path, values in grid.items():
        vals = np.asarray(values, dtype=float).ravel()
        if vals.size == 0 or not np.isfinite(vals).all():
            raise ValueError(f"sweep: parameter {path!r} has values {list(values)!r}; expected "
                             "a non-empty list of finite numbers.")
        base[path] = design_value(data, path)  # DesignPathError (a ValueError) names the fix
        if model not in LOWFI_MODELS and trim_parameter(path) is None:
            raise DesignPathError(
                f"sweep: parameter {path!r} changes the aircraft, and the model {model!r} is a "
                "surrogate trained on one aircraft: it does not know geometry. Fix: sweep it with "
                "--model lowfi, or sweep mass / cg (mass, cg_x, mass.cg[i]) with the surrogate.")
    for path, values in grid.items():  # a range that leaves the file's format fails here, not
        if trim_parameter(path) is None:  # in a worker after minutes
            for v in (min(values), max(values)):
                aircraft_variant(aircraft, {path: float(v)})  # AircraftFileError names the fix
    if len({canonical(p) for p in grid}) < len(grid):
        raise ValueError(f"sweep: a parameter is given twice in {list(grid)} (short names "
                         "included: mass = mass.mass). Fix: give each once.")
    return base


def _model(spec: str, aircraft: str, changes: tuple):
    from .model import TrimModel

    key = (spec, aircraft, changes)
    if key not in _CACHE:
        if spec in LOWFI_MODELS:
            _CACHE[key] = TrimModel.named(spec, aircraft_variant(aircraft, dict(changes)))
        else:
            if changes:
                raise ValueError(f"{[c[0] for c in changes]} need the low-fidelity model (a "
                                 "surrogate does not know geometry)")
            _CACHE[key] = TrimModel.load(spec, None if aircraft == "default" else aircraft)
    return _CACHE[key]


def _task(job: dict) -> list[list[dict]]:
    """Some grid points of one aircraft variant: trims at every speed, one list of rows per point.
    Runs in a worker process (or inline)."""
    return [_point({**job, "point": p}) for p in job["points"]]


def _point(job: dict) -> list[dict]:
    import vtol_aero  # noqa: F401  (float64 in fresh workers)

    from .sensitivity import geometric_parameter, sensitivity
    from .trim_point import solve_trim

    point = job["point"]
    rows = []
    try:
        changes = tuple((k, v) for k, v in point.items() if trim_parameter(k) is None)
        model = _model(job["model"], job["aircraft"], changes)
        ac = model.aircraft
        mass = float(ac.mass.mass)
        cg = np.array(ac.mass.cg, dtype=float)
        for k, v in point.items():
            which = trim_parameter(k)
            if which == ("mass", None):
                mass = float(v)
            elif which is not None:
                cg[which[1]] = float(v)
        slopes = [k for k in point if job.get("slopes") and trim_parameter(k) is not None]
        # with the low-fidelity model, a surface's span, chord or twist too: the derivative at
        # this variant, per unit of the swept (absolute) value
        geometric = [k for k in point if job.get("slopes") and job["model"] in LOWFI_MODELS
                     and geometric_parameter(k) is not None]
        for v in job["speeds"]:
            r = solve_trim(model, float(v), job["gamma"], mass=mass, cg=cg)
            extra = {}
            for k in slopes:  # the implicit function theorem at the trim (trim.sensitivity)
                which = trim_parameter(k)
                name = "mass" if which[0] == "mass" else ("cg_x", "cg_y", "cg_z")[which[1]]
                d = math.nan
                if r.ok and name != "cg_y":
                    sens = sensitivity(model, r, name)
                    d = sens.power_W if sens.ok else math.nan
                extra[slope_column(k)] = d
            for k in geometric:
                surface, leaf = geometric_parameter(k)
                d = math.nan
                if r.ok:
                    sens = sensitivity(model, r, f"surface.{surface}.{leaf}")
                    # a scale of this variant is relative: d/d(absolute scale) = d/d(rel) / v
                    per = float(point[k]) if leaf.endswith("_scale") else 1.0
                    d = sens.power_W / per if sens.ok else math.nan
                extra[slope_column(k)] = d
            # power only where there is a trim; an infeasible point keeps the controls of its
            # least-violation point (the limit names what blocks it)
            rows.append({**point, "speed": float(v), "status": r.status,
                         "power_W": r.power_W if r.ok else math.nan,
                         "alpha_deg": float(r.inputs[1]), "rpm_tilt": float(r.inputs[2]),
                         "tilt_deg": float(r.inputs[4]), "elevator_deg": float(r.inputs[6]),
                         "rpm_hover": float(r.inputs[7]), "limit": r.limit,
                         "message": r.message, **extra})
    except Exception as exc:  # a failed point is a row of the table, not a failed sweep
        for v in job["speeds"]:
            rows.append({**point, "speed": float(v), "status": "error", "power_W": math.nan,
                         "alpha_deg": math.nan, "rpm_tilt": math.nan, "tilt_deg": math.nan,
                         "elevator_deg": math.nan, "rpm_hover": math.nan, "limit": "",
                         "message": f"{type(exc).__name__}: {exc}"})
    return rows


def sweep(grid: dict, speeds=(0.0, 10.0, 20.0, 30.0, 40.0), model: str = "lowfi",
          aircraft: str = "default", flight_path_angle: float = 0.0, workers: int = 1,
          client=None, progress: bool = True, slopes: bool = False) -> list[dict]:
    """Trim at ``speeds`` for every combination of ``grid`` ({parameter path: values}).

    ``slopes=True`` adds, for each swept mass or cg parameter (and, with the low-fidelity
    model, each swept ``surface.NAME.span_scale``, ``chord_scale`` or ``twist_offset_deg``), the
    column :func:`slope_column` (``dpower_W/d(mass)``): the trimmed power's derivative at that
    trim by the implicit function theorem (:func:`trim.sensitivity.sensitivity`), NaN where
    there is no trim or no derivative. It costs one compilation of the model's Hessian per
    process, and a geometric slope one more compilation per grid point (about 20 s on 2 cores:
    each point is another aircraft).

    ``model`` is ``"lowfi"``, ``"lowfi+inplane"`` (with the rotors' in-plane force) or a saved
    model folder. By default it runs in ``workers`` local
    processes (inline when 1); pass a ``dask.distributed.Client`` to run on its cluster instead.
    Rows come back in grid order whichever engine ran them.
    """
    from tqdm.auto import tqdm

    check_grid(grid, str(model), str(aircraft))
    keys = list(grid)
    points = [dict(zip(keys, map(float, vals)))
              for vals in itertools.product(*(grid[k] for k in keys))]
    # a task is some points of one aircraft variant, so a variant is built and compiled once;
    # a variant with many points (a mass sweep) is shared out among the processes. Every trim
    # starts cold, so the numbers do not depend on how the points were shared out.
    groups: dict = {}
    for i, p in enumerate(points):
        groups.setdefault(tuple((k, v) for k, v in p.items() if trim_parameter(k) is None),
                          []).append(i)
    share = max(1, len(client.nthreads()) if client is not None else int(workers))
    tasks = []
    for members in groups.values():
        # about four tasks per process: the bar moves and the load evens out, while each
        # process still compiles a variant once (its models are cached across tasks)
        size = max(1, math.ceil(len(members) / (4 * max(1, share // len(groups)))))
        tasks += [members[j:j + size] for j in range(0, len(members), size)]
    jobs = [{"points": [points[i] for i in t], "speeds": [float(v) for v in speeds],
             "model": str(model), "aircraft": str(aircraft), "gamma": float(flight_path_angle),
             "slopes": bool(slopes)}
            for t in tasks]
    bar = tqdm(total=len(points), desc="sweep", unit="point", disable=not progress)
    results: list = [None] * len(points)

    def keep(k, out):
        for i, rows in zip(tasks[k], out):
            results[i] = rows
        bar.update(len(out))

    if client is not None:
        from dask.distributed import as_completed

        futures = client.map(_task, jobs, pure=False)
        index = {f.key: k for k, f in enumerate(futures)}
        for fut in as_completed(futures):
            keep(index[fut.key], fut.result())
    elif workers > 1 and len(jobs) > 1:
        import multiprocessing as mp
        from concurrent.futures import ProcessPoolExecutor, as_completed

        from .workers import core_queue, pin_to_core

        ctx = mp.get_context("spawn")
        with ProcessPoolExecutor(min(workers, len(jobs)), mp_context=ctx,
                                 initializer=pin_to_core, initargs=(core_queue(ctx),)) as ex:
            futs = {ex.submit(_task, job): k for k, job in enumerate(jobs)}
            for fut in as_completed(futs):
                keep(futs[fut], fut.result())
    else:
        for k, job in enumerate(jobs):
            keep(k, _task(job))
    bar.close()
    return [row for rows in results for row in rows]


def rows_to_csv(rows: list[dict], path) -> None:
    """The sweep's rows as a CSV (written atomically): the swept parameters first, then
    :data:`ROW_FIELDS`."""
    import csv
    import io

    from vtol_aero.files import write_text

    if not rows:
        raise ValueError("rows_to_csv: no rows to write.")
    slopes = sorted({k for r in rows for k in r if k.startswith(_SLOPE)})
    cols = _parameters(rows[0]) + list(ROW_FIELDS) + slopes
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(cols)
    for r in rows:
        w.writerow([f"{r.get(c, math.nan):.8g}" if isinstance(r.get(c, math.nan), float)
                    else r[c] for c in cols])
    write_text(path, buf.getvalue())


def plot_sweep(rows: list[dict], parameter: str, path, speed=None, title: str | None = None):
    """Trimmed power against one swept parameter: a colour per speed, a line style per value of
    any other swept parameter. Points without a trim go on a strip below, a row per speed, one
    marker shape per limit that blocks them (named in its legend); failed solves and errors are
    marked as such."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.lines import Line2D

    from vtol_aero.files import save_figure

    if not rows:
        raise ValueError("plot_sweep: no rows to plot.")
    if parameter not in rows[0]:
        raise ValueError(f"plot_sweep: {parameter!r} is not a column of the rows; expected one "
                         f"of {_parameters(rows[0])}.")
    others = [k for k in _parameters(rows[0]) if k != parameter]
    combos = sorted({tuple(r[k] for k in others) for r in rows})
    speeds = sorted({r["speed"] for r in rows}) if speed is None else [speed]
    colours = plt.get_cmap("viridis")(np.linspace(0.0, 0.9, max(len(speeds), 1)))
    styles = ["-", "--", ":", "-."]
    shapes = ["x", "+", "^", "v", "s", "D", "*", "1", "2", "3"]
    reasons: dict[str, str] = {}  # limit text -> marker
    blocked = [r for r in rows if r["status"] != "trimmed" and r["speed"] in speeds]
    if blocked:  # a strip below the plot: which points have no trim, and why
        fig, (ax, bx) = plt.subplots(2, 1, figsize=(7, 5.4), sharex=True, layout="constrained",
                                     gridspec_kw={"height_ratios": [5, 1.2]})
    else:
        fig, ax = plt.subplots(figsize=(7, 4.5), layout="constrained")
    for i, v in enumerate(speeds):
        for j, combo in enumerate(combos):
            sel = [r for r in rows if r["speed"] == v and tuple(r[k] for k in others) == combo]
            sel.sort(key=lambda r: r[parameter])
            xs = np.array([r[parameter] for r in sel])
            ys = np.array([r["power_W"] if r["status"] == "trimmed" else math.nan for r in sel])
            label = f"{v:g} m/s" + "".join(f", {k} = {c:g}" for k, c in zip(others, combo))
            ax.plot(xs, ys / 1000.0, styles[j % len(styles)], marker="o", ms=3,
                    color=colours[i], label=label)
            for r in sel:
                if r["status"] == "trimmed":
                    continue
                why = (f"no trim: {r['limit']}" if r["status"] == "infeasible" and r["limit"]
                       else f"{r['status']} (see the CSV's message)")
                mk = reasons.setdefault(why, shapes[len(reasons) % len(shapes)])
                bx.plot([r[parameter]], [i + 0.25 * (j - (len(combos) - 1) / 2)], mk,
                        color=colours[i], ms=6)
    handles, _ = ax.get_legend_handles_labels()
    handles += [Line2D([], [], ls="", marker=mk, color="k", label=why)
                for why, mk in reasons.items()]
    ax.legend(handles=handles, fontsize=7, loc="best")
    ax.set_ylabel("trimmed shaft power [kW]")
    ax.set_title(title or f"trimmed power against {parameter}", fontsize=10)
    ax.grid(alpha=0.3)
    last = ax
    if blocked:
        bx.set_yticks(range(len(speeds)), [f"{v:g} m/s" for v in speeds], fontsize=7)
        bx.set_ylim(-0.7, len(speeds) - 0.3)
        bx.grid(alpha=0.3)
        bx.set_ylabel("no trim", fontsize=8)
        last = bx
    last.set_xlabel(parameter)
    save_figure(fig, path, dpi=120)
    plt.close(fig)
