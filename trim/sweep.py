"""Design sweeps: trim over a grid of design parameters, on local processes or a Dask cluster.

Parameters:
- ``mass`` [kg] and ``cg_x`` [m] work with any model. They enter the trim NLP as parameters, so
  one compiled solver serves the whole grid.
- ``wing_span_scale`` works with the low-fidelity model only, the model that knows geometry. It
  scales the wing's sections in y together with the reference area and span, and each value
  builds (and compiles) its own model.

Each grid point is one task; a task that fails becomes a row with ``status = "error"`` and the
reason, never a failed sweep. The result is a tidy list of rows: one per (grid point, speed).
"""

from __future__ import annotations

import dataclasses
import itertools
import math

import numpy as np

__all__ = ["sweep", "plot_sweep", "SWEEP_PARAMETERS"]

SWEEP_PARAMETERS = ("mass", "cg_x", "wing_span_scale")
_CACHE: dict = {}  # per process: (model spec, geometry) -> TrimModel, so compilation happens once


def _aircraft(base: str, span_scale: float):
    from vtol_aero.aircraft import load_aircraft

    ac = load_aircraft(base)
    if span_scale == 1.0:
        return ac
    surfaces = []
    for s in ac.surfaces:
        if s.name == "wing":
            secs = tuple(dataclasses.replace(sec, le=np.array([sec.le[0], sec.le[1] * span_scale,
                                                               sec.le[2]]))
                         for sec in s.sections)
            s = dataclasses.replace(s, sections=secs)
        surfaces.append(s)
    ref = dataclasses.replace(ac.reference, area=ac.reference.area * span_scale,
                              span=ac.reference.span * span_scale)
    return dataclasses.replace(ac, surfaces=tuple(surfaces), reference=ref,
                               name=f"{ac.name} (wing span x {span_scale:g})")


def _model(spec: str, aircraft: str, span_scale: float):
    from .model import TrimModel

    key = (spec, aircraft, span_scale)
    if key not in _CACHE:
        if spec == "lowfi":
            _CACHE[key] = TrimModel.lowfi(_aircraft(aircraft, span_scale))
        else:
            if span_scale != 1.0:
                raise ValueError("wing_span_scale needs the low-fidelity model (a surrogate "
                                 "does not know geometry)")
            _CACHE[key] = TrimModel.load(spec, None if aircraft == "default" else aircraft)
    return _CACHE[key]


def _task(job: dict) -> list[dict]:
    """One grid point: trims at every speed. Runs in a worker process (or inline)."""
    import vtol_aero  # noqa: F401  (float64 in fresh workers)

    from .problems import solve_trim

    point = job["point"]
    rows = []
    try:
        model = _model(job["model"], job["aircraft"], float(point.get("wing_span_scale", 1.0)))
        ac = model.aircraft
        mass = float(point.get("mass", ac.mass.mass))
        cg = np.array(ac.mass.cg, dtype=float)
        if "cg_x" in point:
            cg[0] = float(point["cg_x"])
        for v in job["speeds"]:
            r = solve_trim(model, float(v), job["gamma"], mass=mass, cg=cg)
            rows.append({**point, "speed": float(v), "status": r.status, "power_W": r.power_W,
                         "alpha_deg": float(r.inputs[1]), "rpm_tilt": float(r.inputs[2]),
                         "tilt_deg": float(r.inputs[4]), "elevator_deg": float(r.inputs[6]),
                         "rpm_hover": float(r.inputs[7]), "message": r.message})
    except Exception as exc:  # a failed point is a row of the table, not a failed sweep
        for v in job["speeds"]:
            rows.append({**point, "speed": float(v), "status": "error", "power_W": math.nan,
                         "alpha_deg": math.nan, "rpm_tilt": math.nan, "tilt_deg": math.nan,
                         "elevator_deg": math.nan, "rpm_hover": math.nan,
                         "message": f"{type(exc).__name__}: {exc}"})
    return rows


def sweep(grid: dict, speeds=(0.0, 10.0, 20.0, 30.0, 40.0), model: str = "lowfi",
          aircraft: str = "default", flight_path_angle: float = 0.0, workers: int = 1,
          client=None, progress: bool = True) -> list[dict]:
    """Trim at ``speeds`` for every combination of ``grid`` ({parameter: values}).

    ``model`` is ``"lowfi"`` or a saved model folder. By default it runs in ``workers`` local
    processes (inline when 1); pass a ``dask.distributed.Client`` to run on its cluster instead.
    Rows come back in grid order whichever engine ran them.
    """
    from tqdm.auto import tqdm

    bad = [k for k in grid if k not in SWEEP_PARAMETERS]
    if bad:
        raise ValueError(f"sweep: unknown parameter {bad[0]!r}; expected some of "
                         f"{list(SWEEP_PARAMETERS)}.")
    keys = list(grid)
    points = [dict(zip(keys, map(float, vals)))
              for vals in itertools.product(*(grid[k] for k in keys))]
    jobs = [{"point": p, "speeds": [float(v) for v in speeds], "model": str(model),
             "aircraft": str(aircraft), "gamma": float(flight_path_angle)} for p in points]
    bar = tqdm(total=len(jobs), desc="sweep", disable=not progress)
    results: list = [None] * len(jobs)
    if client is not None:
        from dask.distributed import as_completed

        futures = client.map(_task, jobs, pure=False)
        index = {f.key: i for i, f in enumerate(futures)}
        for fut in as_completed(futures):
            results[index[fut.key]] = fut.result()
            bar.update()
    elif workers > 1:
        import multiprocessing as mp
        from concurrent.futures import ProcessPoolExecutor

        with ProcessPoolExecutor(workers, mp_context=mp.get_context("spawn")) as ex:
            for i, rows in enumerate(ex.map(_task, jobs)):
                results[i] = rows
                bar.update()
    else:
        for i, job in enumerate(jobs):
            results[i] = _task(job)
            bar.update()
    bar.close()
    return [row for rows in results for row in rows]


def plot_sweep(rows: list[dict], parameter: str, path, speed=None):
    """Trimmed power against one swept parameter, one line per speed (or one speed)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from vtol_aero.files import save_figure

    fig, ax = plt.subplots(figsize=(6, 4))
    speeds = sorted({r["speed"] for r in rows}) if speed is None else [speed]
    for v in speeds:
        sel = [r for r in rows if r["speed"] == v]
        xs = [r[parameter] for r in sel]
        ys = [r["power_W"] if r["status"] == "trimmed" else math.nan for r in sel]
        order = np.argsort(xs)
        ax.plot(np.asarray(xs)[order], np.asarray(ys)[order] / 1000.0, "o-", label=f"{v:g} m/s")
    ax.set_xlabel(parameter)
    ax.set_ylabel("trimmed shaft power [kW]")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    save_figure(fig, path, dpi=120)
    plt.close(fig)
