"""The transition corridor: trimmed level flight on a (tilt, speed) grid, cell by cell with
one compiled trim NLP, by continuation along each tilt row and from row to row, on one or more
worker processes."""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from vtol_aero.files import write_text

from .model import TrimModel
from .trim_point import ELASTIC_WEIGHTS, solve_trim
from .workers import core_queue, cores, pin_to_core

__all__ = ["CorridorResult", "corridor"]


@dataclass
class CorridorResult:
    speeds: np.ndarray
    tilts: np.ndarray
    feasible: np.ndarray  # (n_tilt, n_speed) bool
    power_W: np.ndarray  # NaN where infeasible
    alpha_deg: np.ndarray
    rpm_tilt: np.ndarray
    rpm_hover: np.ndarray
    elevator_deg: np.ndarray
    limit: np.ndarray  # (n_tilt, n_speed) str: what closes it ('' where feasible)
    time_s: float = 0.0

    def speed_range(self):
        """(tilt, lowest, highest feasible speed) per tilt row (NaN when none)."""
        out = []
        for i, t in enumerate(self.tilts):
            v = self.speeds[self.feasible[i]]
            out.append((float(t), float(v.min()) if v.size else math.nan,
                        float(v.max()) if v.size else math.nan))
        return out

    @staticmethod
    def from_csv(path) -> CorridorResult:
        """Read a corridor written by :meth:`to_csv` (or ``vtol-aero corridor``)."""
        import csv

        with open(path, newline="", encoding="utf-8") as fh:
            rows = list(csv.DictReader(fh))
        need = {"speed_mps", "tilt_deg", "feasible", "power_W", "alpha_deg", "rpm_tilt",
                "rpm_hover", "elevator_deg", "limit"}
        if not rows or need - set(rows[0]):
            missing = sorted(need - set(rows[0])) if rows else ["every row"]
            raise ValueError(f"{path}: not a corridor CSV (missing {', '.join(missing)}). Fix: "
                             "give a file written by 'vtol-aero corridor'.")
        speeds = np.unique([float(r["speed_mps"]) for r in rows])
        tilts = np.unique([float(r["tilt_deg"]) for r in rows])
        if len(rows) != len(speeds) * len(tilts):
            raise ValueError(f"{path}: {len(rows)} rows do not form a grid of {len(tilts)} tilts "
                             f"x {len(speeds)} speeds. Fix: give an unedited corridor CSV.")
        shape = (len(tilts), len(speeds))
        cols = {k: np.full(shape, np.nan) for k in ("power_W", "alpha_deg", "rpm_tilt",
                                                    "rpm_hover", "elevator_deg")}
        feas = np.zeros(shape, bool)
        limit = np.full(shape, "", dtype=object)
        for r in rows:
            i = int(np.searchsorted(tilts, float(r["tilt_deg"])))
            j = int(np.searchsorted(speeds, float(r["speed_mps"])))
            feas[i, j] = r["feasible"].strip() == "1"
            limit[i, j] = r["limit"]
            for k in cols:
                cols[k][i, j] = float(r[k])
        return CorridorResult(speeds, tilts, feas, cols["power_W"], cols["alpha_deg"],
                              cols["rpm_tilt"], cols["rpm_hover"], cols["elevator_deg"],
                              limit.astype(str))

    def to_csv(self, path):
        lines = ["speed_mps,tilt_deg,feasible,power_W,alpha_deg,rpm_tilt,rpm_hover,elevator_deg,"
                 "limit"]
        for i, t in enumerate(self.tilts):
            for j, v in enumerate(self.speeds):
                lines.append(f"{v:g},{t:g},{int(self.feasible[i, j])},{self.power_W[i, j]:.6g},"
                             f"{self.alpha_deg[i, j]:.6g},{self.rpm_tilt[i, j]:.6g},"
                             f"{self.rpm_hover[i, j]:.6g},{self.elevator_deg[i, j]:.6g},"
                             f"\"{self.limit[i, j]}\"")
        write_text(path, "\n".join(lines) + "\n")


_ROW_KEYS = ("power", "alpha", "rpm_t", "rpm_h", "elev")


def _warm(r) -> dict:
    """A solved cell as the starting point of its neighbour (primal and dual)."""
    x = r.inputs
    return {"alpha_deg": x[1], "rpm_tilt": x[2], "tilt_deg": x[4], "elevator_deg": x[6],
            "rpm_hover": x[7], "_multipliers": r.multipliers}


def _corridor_row(model: TrimModel, speeds, tilt: float, hover_rotors: bool, elastic: bool,
                  on_cell=None, below=None) -> tuple[dict, object]:
    """One tilt row of the corridor by continuation in speed; returns the row and its first
    cell's result (the ``below`` of the next row).

    Upwards in speed, each cell starts from its neighbour: from a trim, warm (capped at 60
    iterations) plus one cold guess if that fails; from a neighbour without a trim, from its
    least-violation point at the last (largest) penalty weight alone, which settles in a few
    iterations where the cell has no trim either. The first cell starts the same way from
    ``below`` (the neighbouring row's first cell), or cold from every guess without one. Then
    downwards: each cell without a trim next to a trimmed one at the higher speed is tried again
    from that trim, so a corridor's low-speed edge is reached from its feasible side whatever the
    upward pass found.
    """
    n = len(speeds)
    fixed = {"tilt_deg": float(tilt)}
    if not hover_rotors:
        fixed["rpm_hover"] = float(max(0.0, model.box["rpm_hover"][0]))
    weights = {"elastic_weights": (ELASTIC_WEIGHTS[-1],)} if elastic else {}
    cells = []
    for v in speeds:
        prev = cells[-1] if cells else below
        if prev is None or prev.multipliers is None:
            r = solve_trim(model, float(v), fixed=fixed, max_iter=100, elastic=elastic)
        elif prev.ok:
            r = solve_trim(model, float(v), fixed=fixed, x0=_warm(prev), max_starts=2,
                           max_iter=60, elastic=elastic)
        else:
            r = solve_trim(model, float(v), fixed=fixed, x0=_warm(prev), max_starts=1,
                           max_iter=60, elastic=elastic, **weights)
        cells.append(r)
        if on_cell:
            on_cell()
    for j in range(n - 2, -1, -1):
        if not cells[j].ok and cells[j + 1].ok:
            r = solve_trim(model, float(speeds[j]), fixed=fixed, x0=_warm(cells[j + 1]),
                           max_starts=2, max_iter=60, elastic=elastic)
            if r.ok:
                cells[j] = r
    row = {"feasible": np.array([r.ok for r in cells], bool),
           "limit": ["" if r.ok else (r.limit or r.status) for r in cells]}
    for key, pick in (("power", lambda r: r.power_W), ("alpha", lambda r: r.inputs[1]),
                      ("rpm_t", lambda r: r.inputs[2]), ("rpm_h", lambda r: r.inputs[7]),
                      ("elev", lambda r: r.inputs[6])):
        row[key] = np.array([pick(r) if r.ok else np.nan for r in cells])
    return row, cells[0]


def _corridor_rows(model: TrimModel, speeds, tilts, hover_rotors: bool, elastic: bool,
                   on_cell=None) -> list[dict]:
    """Neighbouring tilt rows, each row's first cell continued from the one below."""
    rows, below = [], None
    for t in tilts:
        row, below = _corridor_row(model, speeds, float(t), hover_rotors, elastic, on_cell,
                                   below)
        rows.append(row)
    return rows


_WORKER: dict = {}  # per worker process: the rebuilt model and the row settings


def _worker_init(origin, speeds, hover_rotors, elastic, cpus):
    """Start of a corridor worker: pin it to one core, then rebuild the model and compile its
    trim NLP once."""
    pin_to_core(cpus)
    model = TrimModel.rebuild(origin)
    _WORKER.update(model=model, speeds=speeds, hover_rotors=hover_rotors, elastic=elastic)


def _worker_rows(tilts) -> list[dict]:
    w = _WORKER
    return _corridor_rows(w["model"], w["speeds"], tilts, w["hover_rotors"], w["elastic"])


def _spawned_blocks(model, blocks, speeds, hover_rotors, elastic, workers, bar) -> dict:
    """Row blocks shared by ``workers`` spawned processes, each pinned to a core (a process whose
    JAX started on every core runs about 1.4x slower beside another; see trim.workers)."""
    import multiprocessing as mp
    import tempfile
    from concurrent.futures import ProcessPoolExecutor

    ctx = mp.get_context("spawn")
    cpus = core_queue(ctx)
    done = {}
    with tempfile.TemporaryDirectory(prefix="vtol-aero-corridor-") as scratch:
        origin = model.portable(scratch)
        with ProcessPoolExecutor(workers, mp_context=ctx, initializer=_worker_init,
                                 initargs=(origin, speeds, hover_rotors, elastic, cpus)) as ex:
            for i, rows in enumerate(ex.map(_worker_rows, blocks)):
                done[i] = rows
                bar.update(len(blocks[i]) * len(speeds))
    return done


def _default_workers(n_cells: int) -> int:
    """Processes worth starting: each costs one model build and compile (seconds), so small grids
    stay in this process."""
    return max(1, min(cores(), 8)) if n_cells >= 400 else 1


def corridor(model: TrimModel, speeds, tilts, hover_rotors: bool = True,
             progress: bool = True, elastic: bool = True, workers: int = 1) -> CorridorResult:
    """Trimmed level flight on a (tilt, speed) grid: :func:`solve_trim` cell by cell with the
    model's one compiled trim NLP, by continuation: each cell starts from its neighbour at the
    lower speed (a trim, or a least-violation point), each row's first cell from the row below,
    and each row is walked back down from its trims (see :func:`_corridor_row`). On the 46 x 56
    grid of ``benchmarks/bench_trim.py`` this finds the same cells, at the same power, as the
    previous warm start from the last trimmed cell of the row (every cell before a row's first
    trim solved cold from three guesses), in half the time.

    ``hover_rotors=False`` keeps the hover rotors stopped (the wing-borne corridor).
    ``elastic`` solves each cell's exact-penalty form, so a cell without a trim ends at its
    least-violation point in a few iterations instead of in IPOPT's restoration phase.
    ``workers`` processes share the tilt rows (``None``: one per core for grids of 400 cells or
    more, else this process); each rebuilds the model (a surrogate that was never saved is
    written to a temporary folder for them) and compiles it once. They are spawned, so a script
    that asks for them needs the ``if __name__ == "__main__":`` guard.
    """
    from tqdm.auto import tqdm

    speeds = np.asarray(speeds, dtype=float)
    tilts = np.asarray(tilts, dtype=float)
    shape = (len(tilts), len(speeds))
    if workers is None:
        workers = _default_workers(shape[0] * shape[1])
    workers = max(1, min(int(workers), len(tilts), cores()))  # no more than the cores
    t0 = time.perf_counter()
    bar = tqdm(total=shape[0] * shape[1], desc=f"corridor {model.name}", disable=not progress)
    # blocks of neighbouring rows (each row's first cell continues from the one below), about four
    # per process so that the processes finish together
    n_block = max(1, math.ceil(len(tilts) / (4 * workers))) if workers > 1 else len(tilts)
    blocks = [tilts[i:i + n_block] for i in range(0, len(tilts), n_block)]
    if workers == 1:
        done = {0: _corridor_rows(model, speeds, tilts, hover_rotors, elastic, bar.update)}
    else:
        done = _spawned_blocks(model, blocks, speeds, hover_rotors, elastic, workers, bar)
    rows = [row for i in range(len(blocks)) for row in done[i]]
    bar.close()
    stack = {k: np.array([r[k] for r in rows]) for k in ("feasible", *_ROW_KEYS)}
    limit = np.array([r["limit"] for r in rows], dtype=object).astype(str)
    return CorridorResult(speeds, tilts, stack["feasible"].astype(bool), stack["power"],
                          stack["alpha"], stack["rpm_t"], stack["rpm_h"], stack["elev"], limit,
                          time.perf_counter() - t0)
