"""Spend the expensive samples where the optimiser looks: trust-region model management of a
surrogate against its data's source.

Each round of :func:`refine`

1. trims the current model at every requested speed that is still open, as a user would
   (:func:`~trim.trim_point.solve_trim`: every start, the least power);
2. asks the oracle, in one batch, at those trims (where the model finds none: at its closest
   point, so an "infeasible" claim is checked too; where the oracle already failed to answer
   at that very state: at two points on the way there from the speed's last answered state,
   closer to it each time they go unanswered too, so answers nearby can move the model's trim),
   and at ``around`` points per speed drawn
   inside its trust region (a box of half-width ``radius`` box-widths about the trim, over the
   five trim controls), which tell the correction how the error changes nearby;
3. scores each trim by ``max(worst residual / tol, |power error| / power_tol)`` on the oracle:
   at most 1 and the speed *holds* (its verifying row is kept out of the correction, so the
   verified trim stays the model's trim). The trust region grows where the model predicted the
   oracle's residuals and power within the tolerances and shrinks where it missed them by more
   than four times;
4. fits the discrepancy (:mod:`vtol_aero.discrepancy`: oracle minus base at every usable refine
   row but the verifying ones) and re-solves the speeds that hold: one whose trim moved by more
   than ``MOVED`` box-widths from its verified point (or that another start now beats) is open
   again, unless it moved at most ``CARRY`` box-widths and the oracle's residuals and power there,
   estimated to first order (its answer at the verified row plus the model's own change between
   the two points), are still within the tolerances.

A speed where the model finds no trim is *infeasible* once the oracle, at the model's closest
point, agrees with the model's residuals and power there within the tolerances: both say no
trim. It is re-solved after every refit, and open again if the refitted model trims there. A
state where the oracle cannot give an answer (not converged) is not asked again; after
``MAX_ORACLE_FAILURES`` rounds without an answer at the model's trim a speed is given up as
``oracle failed``, named. The loop stops
when every speed holds or is infeasible on both (``converged``), when every speed is settled but
some could not be checked (``incomplete``: the oracle gave no answer, or the speed lies outside
the box), when the budget of oracle rows is spent (``budget spent``), or after ``max_rounds``
(``stalled``); it never raises for a failed solve or oracle row
(the result says what failed).

With ``slopes=STEP``, once every speed is settled, each verified trim is also asked about at
points STEP box-widths from it along its trim manifold (at most ``SLOPE_ROUNDS`` times a speed),
so that the correction matches the oracle's slopes there and not only its values (first-order
consistency): a trim that holds is then also the oracle's least-power trim, not only one of its
trims.

With ``corridor=(speeds, tilts)`` each round also computes the model's transition corridor on
that grid and asks the oracle at the cells on its edge (:class:`CorridorTrack`), until every edge
cell of the current corridor holds as a trim.

With ``folder`` every oracle batch is checkpointed there (``oracle_rows.csv``) as it returns;
``resume=True`` replays the loop, which is deterministic, and takes each row it asks for from
the checkpoint, so a crash or Ctrl-C costs no oracle evaluation that had come back.
"""

from __future__ import annotations

import csv
import io
import json
import math
import time
from dataclasses import dataclass, field, replace
from pathlib import Path

import jax
import numpy as np

from vtol_aero.data import UNITS, DataError, Dataset
from vtol_aero.discrepancy import Refined, fit_discrepancy
from vtol_aero.files import save_figure, write_text
from vtol_aero.oracle import OracleResult
from vtol_aero.paper import PAPER_INPUTS

from .model import TrimModel
from .trim_point import TrimResult, mass_properties, solve_trim, trim_residuals
from .verify import PointCheck, Verification, force_residuals

__all__ = ["refine", "speed_support_default", "output_scales", "RefineResult", "RoundSummary",
           "SpeedTrack", "ScheduleTrack", "CorridorTrack", "load_checkpoint", "write_result",
           "plot_refine", "CHECKPOINT"]

CHECKPOINT = "oracle_rows.csv"
MOVED = 2e-5  # [box widths] a verified trim that moves further than this is checked again,
# unless it moved at most CARRY and its verification carries to the new point (_carries)
CARRY = 0.01
RADIUS = (0.01, 0.1, 0.5)  # trust-region half-width: smallest, initial, largest [box widths]
SLOPE_ROUNDS = 2  # per speed: slopes asked at most at this many of its verified trims
MAX_ROUNDS = 12  # refine's default round limit
MAX_ROUNDS_SLOPES = 24  # the same with slopes (each slope round reopens the trims it moves)
MAX_ORACLE_FAILURES = 3  # per speed, before it is given up as "oracle failed"
NODE_MARGIN = 0.5  # a schedule holds when its fresh nodes hold within this fraction of the tol
# memory maps a round may compile into, with margin: the first fit compiles the corrected model
# (PIML-A: about 1100 maps); later rounds reuse it (about 6 maps a round, measured)
MAPS_PER_ROUND = 3000
_SYM_IDX = {"alpha_deg": 1, "rpm_tilt": 2, "tilt_deg": 4, "elevator_deg": 6, "rpm_hover": 7}


@dataclass
class SpeedTrack:
    """Where one speed stands."""

    speed: float
    state: str = "open"  # open, holds, infeasible, outside, oracle failed
    centre: np.ndarray | None = None  # (8,) the last point evaluated for it
    radius: float = RADIUS[1]
    verified: int | None = None  # index of the row that verified it
    failures: int = 0
    history: list = field(default_factory=list)  # (round, worst residual, power error, kind)
    result: TrimResult | None = None
    sloped: int | None = None  # the verifying row whose slopes were asked (refine(slopes=))
    slope_rounds: int = 0  # how many times they were asked
    message: str = ""


@dataclass
class ScheduleTrack:
    """Where the transition schedule stands (``refine(..., transition=V)``): each round solves
    the model's minimum-energy transition to ``v_final`` and asks the oracle at ``rows`` of its
    nodes, those farthest from every row asked so far (where the correction knows least). The
    schedule *holds* when every node asked in a round, none of them fitted yet, agrees with the
    oracle: its lift, drag and pitching-moment residuals within ``NODE_MARGIN x tol`` (of W,
    W c) of the oracle's at the node's state. The margin is there because the nodes asked are a
    sample: the nodes between them, and those of a schedule solved afresh at another node count,
    are held to ``tol``.

    After a round whose nodes miss, the next schedule is solved inside a trust region about the
    last one (each node's controls within ``radius`` box-widths), which grows where the model
    predicted the oracle within ``tol`` and shrinks where it missed by more than four times:
    the optimiser cannot run from the rows just asked to states the correction has never seen.
    Nodes that hold inside the trust region do not settle the schedule: the round after solves
    the model's own schedule without it and checks that."""

    v_final: float
    nodes: int
    rows: int
    tol: float
    state: str = "open"  # open, holds, failed (no schedule in MAX_ORACLE_FAILURES rounds)
    result: object = None  # the last TransitionResult
    # trust region about the last schedule's controls [box widths]; None: the model's own
    # schedule, unconstrained (the first round, and the check after fresh nodes held in one)
    radius: float | None = None
    constrained: bool = False  # the last schedule was solved inside the trust region
    failures: int = 0
    history: list = field(default_factory=list)  # (round, worst node miss, nodes answered)
    message: str = ""

    def to_dict(self) -> dict:
        r = self.result
        return {"v_final": self.v_final, "nodes": self.nodes, "rows_per_round": self.rows,
                "tol": self.tol, "state": self.state, "message": self.message,
                "trust_radius": self.radius,
                "schedule_status": getattr(r, "status", None),
                "history": [{"round": h[0], "worst_node_miss": _num(h[1]), "nodes": h[2]}
                            for h in self.history]}


@dataclass
class CorridorTrack:
    """Where the transition corridor stands (``refine(..., corridor=(speeds, tilts))``): each
    round computes the model's corridor on the grid and asks the oracle at up to ``rows`` of the
    cells on its edge (:func:`trim.verify.corridor_cells`: a trimmed cell beside a closed one)
    that are not verified yet, those farthest from every row asked so far. A cell holds as a trim
    does (its residuals on the oracle within ``tol``, its power within ``power_tol``); its row is
    then kept out of the correction, as a verified trim's is, so the cell stays the model's trim.
    A verified cell whose trim moves by more than ``MOVED`` box-widths, or that leaves the edge,
    is verified again. The corridor *holds* when every cell on the current edge holds; it is
    ``incomplete`` when the only cells left are ones where the oracle gave no answer."""

    speeds: np.ndarray
    tilts: np.ndarray
    hover_rotors: bool
    rows: int
    state: str = "open"  # open, holds, incomplete
    result: object = None  # the last CorridorResult
    verified: dict = field(default_factory=dict)  # (tilt index, speed index) -> row index
    unanswered: set = field(default_factory=set)  # cells the oracle could not evaluate
    history: list = field(default_factory=list)  # (round, worst residual asked, asked, edge)
    message: str = ""

    def to_dict(self) -> dict:
        return {"speeds": [float(v) for v in self.speeds],
                "tilts": [float(v) for v in self.tilts], "hover_rotors": self.hover_rotors,
                "rows_per_round": self.rows, "state": self.state, "message": self.message,
                "verified_cells": [{"tilt_deg": float(self.tilts[i]),
                                    "speed_mps": float(self.speeds[j])}
                                   for i, j in sorted(self.verified)],
                "history": [{"round": h[0], "worst_residual": _num(h[1]), "asked": h[2],
                             "edge_cells": h[3]} for h in self.history]}


def _farthest(cands, seen, k: int, width) -> list[int]:
    """Indices of ``k`` rows of ``cands`` chosen greedily, each the farthest (box-scaled
    Euclidean distance) from ``seen`` and the ones chosen before it."""
    c = np.asarray(cands, dtype=float) / width
    ref = [np.asarray(x, dtype=float) / width for x in seen]
    d = (np.min([np.linalg.norm(c - r, axis=1) for r in ref], axis=0) if ref
         else np.full(len(c), np.inf))
    out = []
    for _ in range(min(k, len(c))):
        i = int(np.argmax(d))
        out.append(i)
        d = np.minimum(d, np.linalg.norm(c - c[i], axis=1))
        d[out] = -1.0
    return out


@dataclass
class RoundSummary:
    round: int
    rows: int  # oracle rows asked for in this round
    total_rows: int
    settled: int
    open: int
    worst_residual: float  # over this round's trims, on the oracle
    worst_power_error: float
    radius: float  # median trust-region half-width of the open speeds
    length: float  # the discrepancy's length after the round
    time_s: float
    oracle_time_s: float
    reused: int = 0  # rows taken from the checkpoint instead of the oracle
    node_miss: float = math.nan  # worst transition node asked this round, model vs oracle
    edge: tuple = ()  # (cells verified, cells on the corridor's edge) after the round

    def line(self) -> str:
        f = lambda v, p: f"{100 * v:.{p}f} %" if math.isfinite(v) else "-"  # noqa: E731
        return (f"round {self.round}: {self.rows} oracle rows ({self.total_rows} in all"
                + (f", {self.reused} from the checkpoint" if self.reused else "")
                + f"); settled {self.settled}, open {self.open}; worst residual "
                f"{f(self.worst_residual, 2)}, worst power error {f(self.worst_power_error, 1)}; "
                + (f"worst transition node {f(self.node_miss, 2)}; "
                   if math.isfinite(self.node_miss) else "")
                + (f"corridor edge {self.edge[0]} of {self.edge[1]} cells hold; "
                   if self.edge else "")
                + f"trust region {self.radius:.3g}; {self.time_s:.1f} s")

    def to_dict(self) -> dict:
        return {k: (v if not isinstance(v, float) or math.isfinite(v) else None)
                for k, v in self.__dict__.items()}


@dataclass
class RefineResult:
    status: str  # converged, incomplete (oracle failed / outside the box), budget spent, stalled,
    # stopped (the process is running out of memory maps for compiled code)
    message: str
    model: TrimModel  # base + discrepancy (the base itself when no row was usable)
    trims: list[TrimResult]
    verification: Verification
    rounds: list[RoundSummary]
    tracks: list[SpeedTrack]
    rows: OracleResult  # every oracle row of the loop, in order
    row_round: np.ndarray  # (n,) the round that asked for each row
    dataset: Dataset | None  # the input dataset with the usable refine rows appended
    discrepancy_record: dict = field(default_factory=dict)
    schedule: ScheduleTrack | None = None
    corridor: CorridorTrack | None = None

    @property
    def settled(self) -> bool:
        return self.status == "converged"

    def to_json(self) -> str:
        return json.dumps({"status": self.status, "message": self.message,
                           "oracle_rows": len(self.row_round),
                           "rounds": [r.to_dict() for r in self.rounds],
                           "speeds": [{"speed": t.speed, "state": t.state, "message": t.message,
                                       "trust_radius": t.radius,
                                       "history": [{"round": h[0], "worst_residual": _num(h[1]),
                                                    "power_error": _num(h[2]), "kind": h[3]}
                                                   for h in t.history]} for t in self.tracks],
                           "discrepancy": self.discrepancy_record,
                           "transition": self.schedule.to_dict() if self.schedule else None,
                           "corridor": self.corridor.to_dict() if self.corridor else None,
                           "verification": json.loads(self.verification.to_json())}, indent=2)


def _num(v):
    return float(v) if v is not None and math.isfinite(v) else None


# ------------------------------------------------------------------------------ checkpoint
def _rows_csv(x, names, y, status, rounds) -> str:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow([f"{k} [{UNITS[k]}]" for k in PAPER_INPUTS] + [f"{k} [{UNITS[k]}]" for k in names]
               + ["status", "refine_round"])
    for i in range(len(x)):
        w.writerow([repr(float(v)) for v in x[i]] + [repr(float(v)) for v in y[i]]
                   + [status[i], int(rounds[i])])
    return "# vtol-aero refine checkpoint: every oracle row, in the order asked\n" + buf.getvalue()


def load_checkpoint(folder) -> tuple[np.ndarray, tuple, np.ndarray, np.ndarray, np.ndarray]:
    """The rows of a refine checkpoint: inputs, output names, outputs, status, round."""
    p = Path(folder) / CHECKPOINT
    if not p.is_file():
        raise DataError(f"{p}: no checkpoint to resume from. Fix: run without --resume, or give "
                        "the folder of an interrupted 'vtol-aero refine'.")
    lines = [ln for ln in p.read_text(encoding="utf-8").splitlines() if not ln.startswith("#")]
    rows = list(csv.reader(lines))
    try:
        head = [c.split("[")[0].strip() for c in rows[0]]
        if head[:8] != list(PAPER_INPUTS) or head[-2:] != ["status", "refine_round"]:
            raise ValueError("columns")
        names = tuple(head[8:-2])
        body = rows[1:]
        x = np.array([[float(v) for v in r[:8]] for r in body]).reshape(-1, 8)
        y = np.array([[float(v) for v in r[8:-2]] for r in body]).reshape(-1, len(names))
        st = np.array([r[-2] for r in body], dtype=object)
        rd = np.array([int(r[-1]) for r in body], dtype=int)
    except (ValueError, IndexError):
        raise DataError(f"{p}: not a refine checkpoint (damaged or edited). Fix: start again "
                        "with --force, or restore the file.") from None
    return x, names, y, st, rd


# ------------------------------------------------------------------------------ the loop
def _matches(xs, p) -> np.ndarray:
    """Indices of the rows of ``xs`` at the inputs ``p`` (to 1e-9, relative)."""
    return np.flatnonzero(np.all(np.abs(xs - p) <= 1e-9 * (1 + np.abs(p)), axis=1))


class _Rows:
    """Every oracle row of the loop, and the checkpoint they are written to."""

    def __init__(self, names, folder, previous):
        self.names = tuple(names)
        self.x = np.zeros((0, 8))
        self.y = np.zeros((0, len(self.names)))
        self.status = np.zeros(0, dtype=object)
        self.round = np.zeros(0, dtype=int)
        self.folder = Path(folder) if folder else None
        self.previous = previous  # checkpoint rows of an interrupted run (resume)
        self.reused = 0

    def find(self, p) -> int | None:
        """The index of an earlier row at the inputs ``p`` (to 1e-9), if any."""
        hit = _matches(self.x, p)
        return int(hit[0]) if hit.size else None

    def ask(self, oracle, pts, rnd) -> tuple[np.ndarray, float, str]:
        """Indices of the rows for points ``pts`` (a point asked before is not asked again; a new
        one is taken from the checkpoint when resuming, else from one call of the oracle), the
        oracle's time and message."""
        pts = np.atleast_2d(pts)
        idx = np.full(len(pts), -1)
        new = []
        for i, p in enumerate(pts):
            j = self.find(p)
            if j is None:
                j = next((len(self.x) + k for k, q in enumerate(new)
                          if _matches(q[None, :], p).size), None)
            if j is None:
                j = len(self.x) + len(new)
                new.append(p)
            idx[i] = j
        if not new:
            return idx, 0.0, ""
        new = np.array(new)
        y = np.full((len(new), len(self.names)), np.nan)
        st = np.array(["missing"] * len(new), dtype=object)
        todo = list(range(len(new)))
        if self.previous is not None:
            px, pnames, py, pst, _ = self.previous
            todo = []
            for i, p in enumerate(new):
                hit = _matches(px, p)
                if hit.size:
                    for k, n in enumerate(self.names):
                        if n in pnames:
                            y[i, k] = py[hit[0], pnames.index(n)]
                    st[i] = pst[hit[0]]
                    if st[i] == "ok" and not np.all(np.isfinite(y[i])):
                        st[i] = "missing"  # the checkpoint lacks an output this model needs
                    self.reused += 1
                else:
                    todo.append(i)
        t, msg = 0.0, ""
        if todo:
            res = oracle(new[todo])
            t, msg = res.time_s, res.message
            for j, i in enumerate(todo):
                st[i] = res.status[j]
                for k, n in enumerate(self.names):
                    if n in res.output_names:
                        y[i, k] = res.outputs[j, res.output_names.index(n)]
                if st[i] == "ok" and not np.all(np.isfinite(y[i])):
                    st[i] = "missing"  # the oracle does not give every output the model needs
        self.x = np.concatenate([self.x, new])
        self.y = np.concatenate([self.y, y])
        self.status = np.concatenate([self.status, st])
        self.round = np.concatenate([self.round, np.full(len(new), rnd)])
        if self.folder is not None:
            write_text(self.folder / CHECKPOINT,
                       _rows_csv(self.x, self.names, self.y, self.status, self.round))
        return idx, t, msg

    def result(self, source) -> OracleResult:
        return OracleResult(self.x, self.y, self.names, self.status.astype(str), "", 0.0, source)


def _around(model: TrimModel, x, radius, k, rng) -> np.ndarray:
    """``k`` points about ``x`` inside its trust region (the five symmetric trim controls moved
    by up to ``radius`` box-widths), clipped to the box."""
    lo, hi = model.lo, model.hi
    out = np.repeat(np.asarray(x, dtype=float)[None, :], k, axis=0)
    for n, i in _SYM_IDX.items():
        step = rng.uniform(-radius, radius, k) * (hi[i] - lo[i])
        cols = [i] + ([i + 1] if n in ("rpm_tilt", "tilt_deg") else [])  # star and port
        for c in cols:
            out[:, c] = np.clip(x[i] + step, lo[c], hi[c])
    return out


def _alternatives(model: TrimModel, speed: float, r: TrimResult) -> list:
    """Other trims of the model at ``speed`` worth one oracle row each: the other starts' local
    optima, and the wing-borne trim (tilt and hover-rotor RPM at their lowest)."""
    out = [np.asarray(x) for x, _ in r.alternatives]
    lo = model.lo
    if speed > 0 and (lo[4] < model.hi[4] or lo[7] < model.hi[7]):
        w = solve_trim(model, speed, fixed={"tilt_deg": max(lo[4], lo[5]), "rpm_hover": lo[7]})
        if w.ok:
            out.append(w.inputs)
    keep = []
    for x in out:
        if all(_distance(model, x, y) > 1e-3 for y in [r.inputs] + keep):
            keep.append(x)
    return keep


def _slopes(model: TrimModel, x, aircraft, mp, step: float) -> list:
    """Points ``step`` box-widths (in the largest control) from a trim ``x`` along each direction
    in which a trim can move: off each trim control that sits on a box limit (into the box), and
    along the trim equations' null space over the controls that do not, each corrected to first
    order (the model's finite-difference Jacobian of its lift, drag and pitch residuals) so that
    the model stays trimmed. At its least-power trim the model says none of them saves power;
    the oracle's answers there give the correction the oracle's slopes along the trim manifold
    (first-order consistency, Alexandrov et al. 1998), which values at the trim alone cannot, so
    the refitted model's least-power trim moves towards the oracle's. Five controls and three
    equations: two points a trim (three where three controls sit on limits)."""
    x = np.asarray(x, dtype=float)
    lo, hi = model.lo, model.hi
    width = np.where(hi > lo, hi - lo, 1.0)
    names = list(_SYM_IDX)
    cols = [[i] + ([i + 1] if n in ("rpm_tilt", "tilt_deg") else []) for n, i in _SYM_IDX.items()]
    free = [k for k, c in enumerate(cols) if all(hi[j] > lo[j] for j in c)]

    def moved(u):  # u: (5,) box-width moves of the symmetric controls
        y = x.copy()
        for k, c in enumerate(cols):
            for j in c:
                y[j] = x[j] + u[k] * width[cols[k][0]]
        return y

    def res(y):
        r = force_residuals(trim_residuals(aircraft, model.outputs_at(y), y, 0.0, mp))
        return np.array([r["lift"], r["drag"], r["pitch"]])

    first = [c[0] for c in cols]
    pos = (x[first] - lo[first]) / width[first]
    at_lo = [k for k in free if pos[k] < 1e-3]
    at_hi = [k for k in free if pos[k] > 1 - 1e-3]
    h = 1e-4
    jac = np.zeros((3, len(names)))
    r0 = res(x)
    for k in free:  # one-sided into the box at a limit (a model is not asked outside it)
        e = np.zeros(len(names))
        e[k] = h
        if k in at_lo:
            jac[:, k] = (res(moved(e)) - r0) / h
        elif k in at_hi:
            jac[:, k] = (r0 - res(moved(-e))) / h
        else:
            jac[:, k] = (res(moved(e)) - res(moved(-e))) / (2 * h)
    inner = [k for k in free if k not in at_lo and k not in at_hi]
    dirs = []
    ji = jac[:, inner]
    for k in at_lo + at_hi:
        d = np.zeros(len(names))
        d[k] = 1.0 if k in at_lo else -1.0
        if inner:
            d[inner] = -np.linalg.lstsq(ji, jac[:, k] * d[k], rcond=None)[0]
        dirs.append(d)
    if inner:
        _, sv, vt = np.linalg.svd(ji)
        rank = int(np.sum(sv > 1e-8 * max(sv.max(), 1e-300)))
        for v in vt[rank:]:
            d = np.zeros(len(names))
            d[inner] = v
            dirs.append(d)
    out = []
    for d in dirs:
        y = moved(step * d / np.max(np.abs(d)))
        out.append(np.clip(y, lo, hi))
    return out


def _capacity(budget: int, rows: int) -> int:
    """Rows the corrected model is compiled for: the whole budget (up to 256 rows), else the
    next power of two, so a large budget compiles a few times, not every round."""
    if budget <= 256:
        return max(budget, rows)
    return max(256, 1 << (max(rows, 1) - 1).bit_length())


def _maps_left() -> int | None:
    """Memory maps this process may still open (Linux; None elsewhere): JAX's compiled code
    lives in them, and running out ends the process inside LLVM."""
    try:
        limit = int(Path("/proc/sys/vm/max_map_count").read_text())
        with open("/proc/self/maps", "rb") as fh:
            used = sum(1 for _ in fh)
    except (OSError, ValueError):
        return None
    return limit - used


def _distance(model: TrimModel, a, b) -> float:
    w = np.where(model.hi > model.lo, model.hi - model.lo, 1.0)
    return float(np.max(np.abs((np.asarray(a) - np.asarray(b)) / w)))


def _carries(model: TrimModel, x_new, i: int, rows: _Rows, names, aircraft, mp, tol: float,
             power_tol: float) -> bool:
    """Whether the oracle's answer at row ``i`` (a verified trim) still verifies the model's trim
    after a refit moved it to ``x_new``, by at most ``CARRY`` box-widths: the oracle's residuals
    and power at ``x_new`` estimated to first order, as its values at the row plus the model's
    change between the two points, must be within ``tol`` and ``power_tol``. The row itself
    stays out of the correction, so the model's change is its own prediction, not a fit to it."""
    x_old = rows.x[i]
    if _distance(model, x_new, x_old) > CARRY:
        return False
    o = dict(zip(names, rows.y[i]))
    m_old, m_new = model.outputs_at(x_old), model.outputs_at(x_new)
    r_o, r_old, r_new = (force_residuals(trim_residuals(aircraft, y, x, 0.0, mp)) for y, x in
                         ((o, x_old), (m_old, x_old), (m_new, x_new)))
    worst = max(abs(r_o[k] + r_new[k] - r_old[k]) for k in r_o)
    p_est = o["power"] + m_new["power"] - m_old["power"]
    perr = (m_new["power"] - p_est) / max(abs(p_est), 1e-9)
    return worst <= tol and abs(perr) <= power_tol


def speed_support_default(speeds, width) -> float:
    """How far along speed [m/s] a refine row reaches by default: 0.9 x the smallest spacing of
    ``speeds`` (a row at one speed cannot move another speed's trim), or a tenth of the box's
    speed range (``width[0]``) for a single speed."""
    gaps = np.diff(np.unique(np.asarray(speeds, dtype=float)))
    return 0.9 * float(gaps.min()) if gaps.size else 0.1 * float(width[0])


def output_scales(dataset: Dataset | None, names) -> np.ndarray:
    """The spread (standard deviation over the usable rows) of each output in ``names``, by
    which the discrepancy is normalised; 1 where the dataset lacks the output or is absent."""
    if dataset is None or not len(dataset.usable):
        return np.ones(len(names))
    ok = dataset.usable
    return np.array([ok.columns([n]).std() if n in ok.output_names else 1.0 for n in names])


def refine(model: TrimModel, oracle, speeds, dataset: Dataset | None = None, budget: int = 40,
           tol: float = 0.01, power_tol: float = 0.03, max_rounds: int | None = None,
           around: int = 0, explore: bool = True,
           folder=None, resume: bool = False, length: float | None = None,
           speed_support: float | None = None, transition: float | None = None,
           transition_nodes: int = 20, node_rows: int = 6, node_tol: float = 0.02,
           corridor=None, corridor_rows: int = 8, corridor_hover_rotors: bool = True,
           slopes: float = 0.0, progress: bool = True, say=print) -> RefineResult:
    """Refine ``model`` (a :class:`~trim.model.TrimModel`) against ``oracle`` until its trims at
    ``speeds`` [m/s] hold within ``tol`` (of W, and of W c for the pitching moment) and
    ``power_tol`` (relative shaft power), or ``budget`` oracle rows are spent.

    ``dataset`` (the model's training data) gives the outputs' scales and receives the usable
    refine rows (split ``train``, column ``refine_round``). ``length`` fixes the discrepancy's
    length (fraction of the box; default: leave-one-out); ``speed_support`` [m/s] how far along
    speed a refine row reaches (default: 0.9 x the smallest spacing of ``speeds``, so a row at one
    speed cannot move another speed's trim; a tenth of the speed range for a single speed).
    ``around`` extra points per open speed and round are drawn inside its trust region.
    ``explore`` (round 0) also asks at the model's other local trims (the other starts' optima)
    and at its wing-borne trim (tilt and hover-rotor RPM at their lowest), where the truth's
    least-power trim may lie although the model's is elsewhere.
    ``transition`` [m/s] also refines the minimum-energy transition from hover to that speed
    (``transition_nodes`` nodes): each round asks at ``node_rows`` of its nodes until the nodes
    asked hold within ``node_tol`` (:class:`ScheduleTrack`); the loop has converged only when
    the schedule holds too.
    ``corridor`` ``(speeds [m/s], tilts [deg])`` also refines the edge of the model's transition
    corridor on that grid (``corridor_hover_rotors=False``: the wing-borne one), asking at up to
    ``corridor_rows`` edge cells a round (:class:`CorridorTrack`); the loop has converged only
    when every cell on the edge holds too.
    ``slopes`` (a step in box-widths, 0: off) asks, once every speed is settled, at the points
    that step away from each verified trim along its trim manifold (:func:`_slopes`: off each
    control on a box limit, and along the trim equations' null space), at most
    ``SLOPE_ROUNDS`` times a speed: the correction then has the oracle's slopes there as well as
    its values, and the refined model's least-power trim moves to the oracle's (re-verified as
    any moved trim). Costs rows; measured in docs/refine.md.
    ``max_rounds`` defaults to ``MAX_ROUNDS`` (12), ``MAX_ROUNDS_SLOPES`` (24) with slopes.
    ``say`` gets the one-line summary of each round (``None``: silent)."""
    from tqdm.auto import tqdm

    speeds = [float(v) for v in speeds]
    if not speeds:
        raise ValueError("refine: no speeds given. Fix: give at least one, e.g. speeds=[10, 30].")
    if budget < 1:
        raise ValueError(f"refine: budget {budget}; expected at least 1 oracle row.")
    if not 0.0 <= slopes <= RADIUS[2]:
        raise ValueError(f"refine: slopes {slopes}; expected a step of 0 (off) to {RADIUS[2]} "
                         "box-widths, e.g. 0.02.")
    if max_rounds is None:  # the slopes' rounds come after the trims hold, and each moves them
        max_rounds = MAX_ROUNDS_SLOPES if slopes else MAX_ROUNDS
    if not (tol > 0 and power_tol > 0 and max_rounds >= 1):
        raise ValueError(f"refine: tol {tol}, power_tol {power_tol}, max_rounds {max_rounds}; "
                         "expected fractions > 0 and at least one round.")
    sched = None
    if transition is not None:
        if not (transition > 0 and transition_nodes >= 3 and node_rows >= 1 and node_tol > 0):
            raise ValueError(f"refine: transition to {transition} m/s with {transition_nodes} "
                             f"nodes, {node_rows} rows a round, node_tol {node_tol}; expected a "
                             "final speed > 0, at least 3 nodes, 1 row and a tolerance > 0.")
        sched = ScheduleTrack(float(transition), int(transition_nodes), int(node_rows),
                              float(node_tol))
    ctrack = None
    if corridor is not None:
        try:
            c_speeds, c_tilts = (np.asarray(sorted(set(map(float, g))), dtype=float)
                                 for g in corridor)
        except (TypeError, ValueError):
            raise ValueError(f"refine: corridor {corridor!r}; expected (speeds, tilts), two lists "
                             "of numbers, e.g. ([0, 5, ..., 45], [0, 10, ..., 110])") from None
        if len(c_speeds) < 2 or len(c_tilts) < 2 or corridor_rows < 1:
            raise ValueError(f"refine: a corridor of {len(c_speeds)} speeds and {len(c_tilts)} "
                             f"tilts, {corridor_rows} rows a round; expected at least 2 of each "
                             "and 1 row.")
        ctrack = CorridorTrack(c_speeds, c_tilts, bool(corridor_hover_rotors),
                               int(corridor_rows))
    names = tuple(model.outputs)
    previous = load_checkpoint(folder) if resume else None
    rows = _Rows(names, folder, previous)
    base_fun = model.fun
    base_jit = jax.jit(jax.vmap(lambda x: base_fun(x)))

    def base_batch(xs):  # in chunks of 8 rows, so a growing row count compiles nothing new
        pad = -len(xs) % 8
        full = np.concatenate([xs, np.repeat(xs[-1:], pad, axis=0)]) if pad else xs
        return np.concatenate([np.asarray(base_jit(full[i:i + 8]))
                               for i in range(0, len(full), 8)])[:len(xs)]
    mp = mass_properties(model.aircraft)
    y_scale = output_scales(dataset, names)
    lo, hi = model.lo, model.hi
    width = np.where(hi > lo, hi - lo, 1.0)
    tracks = [SpeedTrack(v) for v in speeds]
    support = speed_support or speed_support_default(speeds, width)
    current = model
    refined: TrimModel | None = None  # one corrected model, its arrays updated each round
    rounds: list[RoundSummary] = []
    record: dict = {}
    status, message = "stalled", ""
    slope_rows = 0  # rows asked at the verified trims' slopes (slopes=)

    def fit():
        """Discrepancy on every usable row but the verifying ones; the model it gives."""
        nonlocal record, refined
        keep = {t.verified for t in tracks if t.state == "holds" and t.verified is not None}
        if ctrack is not None:
            keep |= set(ctrack.verified.values())
        use = [i for i in range(len(rows.x)) if rows.status[i] == "ok" and i not in keep]
        if not use:
            record = {"rows": 0}
            return model, ()
        xs = rows.x[use]
        resid = rows.y[use] - np.asarray(base_batch(xs))
        disc, record = fit_discrepancy(xs, resid, lo, width, y_scale, length, support)
        # padded to a fixed number of rows, the corrected model compiles once for the whole
        # loop: later rounds only hand the solvers new arrays (TrimModel.update)
        fun = Refined(base_fun, disc.padded(_capacity(budget, len(use))), names)
        if refined is None or not refined.update(fun):
            refined = TrimModel(model.name, fun, names, dict(model.box), model.aircraft)
            refined.spread = model.spread
        return refined, tuple(use)

    for rnd in range(max_rounds):
        t0 = time.perf_counter()
        open_ = [t for t in tracks if t.state == "open"]
        # slopes once every speed is settled: making the trims hold comes first, and rows at
        # slopes taken earlier spent the budget the open trims needed (PIML-A seed 0, trim data,
        # budget 40: 3 of 10 hold, against 9 of 10 without slopes)
        sloping = [t for t in tracks if slopes and not open_ and t.state == "holds"
                   and t.verified is not None and t.sloped != t.verified
                   and t.slope_rounds < SLOPE_ROUNDS]
        if not open_ and not sloping and not (sched is not None and sched.state == "open") and not (
                ctrack is not None and ctrack.state == "open"):
            break
        maps = _maps_left()
        if maps is not None and maps < MAPS_PER_ROUND:
            status = "stopped"
            message = (f"this process has {maps} memory maps left of the kernel's "
                       f"vm.max_map_count, fewer than a round may need ({MAPS_PER_ROUND}, when "
                       "it compiles the corrected model); run refine in a fresh process (the "
                       "CLI: one refine per run)")
            break
        left = budget - len(rows.x)
        if left <= 0:
            status = "budget spent"
            break
        plan, extra = [], []  # (track, point, kind, result): the trims, the points about them
        bar = tqdm(open_, desc=f"refine round {rnd}: trims", disable=not progress, leave=False)
        for t in bar:
            r = solve_trim(current, t.speed)  # what a user gets: every start, least power
            t.result = r
            if r.status == "outside_trusted_box":
                t.state, t.message = "outside", r.message
                continue
            seen = rows.find(r.inputs)
            rng = np.random.default_rng([rnd, int(round(100 * t.speed))])
            if seen is not None and rows.status[seen] != "ok":
                # the oracle had no answer at this very state: ask about it instead, so that
                # answers nearby can move the model's trim, until MAX_ORACLE_FAILURES
                if t.failures >= MAX_ORACLE_FAILURES:
                    t.state = "oracle failed"
                    t.message = (f"the model's trim lies where the oracle gave no answer "
                                 f"({rows.status[seen]}), also after {t.failures} tries "
                                 "around it; not verified")
                    continue
                if t.centre is not None and rows.find(t.centre) is not None and rows.status[
                        rows.find(t.centre)] == "ok":  # on the way from the last answered state
                    shrink = 0.5 ** max(0, t.failures - 1)  # closer each time they fail
                    probes = [t.centre + shrink * f * (r.inputs - t.centre)
                              for f in (1 / 3, 2 / 3)]
                else:
                    probes = list(_around(current, r.inputs, t.radius, 2, rng))
                for xa in probes:
                    plan.append((t, xa, "probe", r))
                continue
            plan.append((t, r.inputs, "trim" if r.ok else "closest", r))
            if explore and rnd == 0:
                for xe in _alternatives(current, t.speed, r):
                    extra.append((t, xe, "explore", r))
            if around:
                for xa in _around(current, r.inputs, t.radius, around, rng):
                    extra.append((t, xa, "around", r))
        bar.close()
        for t in sloping:
            t.sloped = t.verified
            t.slope_rounds += 1
            for xs in _slopes(current, rows.x[t.verified], model.aircraft, mp, slopes):
                extra.append((t, xs, "slope", t.result))
        nodes = []
        if sched is not None and sched.state == "open":
            nodes = _schedule_plan(sched, current, rows, width, rnd)
        cells = []
        if ctrack is not None and ctrack.state == "open":
            cells = _corridor_plan(ctrack, current, rows, width, rnd,
                                   lambda x, i, m=current: _carries(
                                       m, x, i, rows, names, model.aircraft, mp, tol,
                                       power_tol))
        plan = (plan + nodes + cells + extra)[:left]
        slope_rows += sum(p[2] == "slope" for p in plan)
        if not plan:
            continue
        idx, t_oracle, o_msg = rows.ask(oracle, np.array([p[1] for p in plan]), rnd)
        worst_r, worst_p = 0.0, 0.0
        probed = {}
        asked_nodes, asked_cells = [], []
        for (t, x, kind, r), i in zip(plan, idx):
            if kind == "node":
                asked_nodes.append((x, i))
                continue
            if kind == "cell":
                asked_cells.append((t, x, i))
                continue
            if kind == "probe":
                probed.setdefault(id(t), (t, []))[1].append(rows.status[i] == "ok")
            if kind in ("around", "probe", "explore", "slope"):
                continue
            if rows.status[i] != "ok":
                t.failures += 1
                t.radius = max(RADIUS[0], 0.5 * t.radius)
                t.history.append((rnd, math.nan, math.nan, kind))
                t.message = f"oracle: {rows.status[i]} at the model's trim, round {rnd}" + (
                    f" ({o_msg})" if o_msg else "")
                if t.failures >= MAX_ORACLE_FAILURES:
                    t.state = "oracle failed"
                continue
            o = dict(zip(names, rows.y[i]))
            res = force_residuals(trim_residuals(model.aircraft, o, x, 0.0, mp))
            worst = max(abs(v) for v in res.values())
            pred = current.outputs_at(x)
            mine = force_residuals(trim_residuals(model.aircraft, pred, x, 0.0, mp))
            perr = (pred["power"] - o["power"]) / max(abs(o["power"]), 1e-9)
            miss = max(max(abs(res[k] - mine[k]) for k in res) / tol, abs(perr) / power_tol)
            t.history.append((rnd, worst, perr, kind))
            if kind == "trim":
                worst_r, worst_p = max(worst_r, worst), max(worst_p, abs(perr))
            t.centre = x
            if miss <= 1.0:
                t.radius = min(RADIUS[2], 2.0 * t.radius)
            elif miss > 4.0:
                t.radius = max(RADIUS[0], 0.5 * t.radius)
            if kind == "trim" and max(worst / tol, abs(perr) / power_tol) <= 1.0:
                t.state, t.verified = "holds", int(i)
                t.message = f"holds (round {rnd})"
            elif kind == "closest" and miss <= 1.0:
                mw = max(abs(v) for v in mine.values())
                lim = r.limit or "no bound active"
                t.state = "infeasible"
                t.message = (f"no trim: at the model's closest point ({lim}) the model leaves "
                             f"{100 * mw:.2f} % and the oracle {100 * worst:.2f} % (round {rnd})")
        if asked_nodes:
            _score_nodes(sched, current, rows, asked_nodes, names, model.aircraft, mp, rnd)
        if asked_cells:
            _score_cells(ctrack, current, rows, asked_cells, names, model.aircraft, mp, rnd,
                         tol, power_tol)
        for t, ok in probed.values():
            t.failures += 1  # a round spent about a state the oracle could not answer
            t.radius = max(RADIUS[0], 0.5 * t.radius)
            t.history.append((rnd, math.nan, math.nan, "probe"))
            t.message = f"round {rnd}: probed about an unanswered trim ({sum(ok)} answers)"
        current, _ = fit()
        reopened = False
        for t in tracks:  # a verified trim must still be the model's trim
            if t.state == "infeasible":  # and "no trim on both" must still be the model's verdict
                r = solve_trim(current, t.speed)
                if r.ok:
                    t.result, t.state = r, "open"
                    t.message = f"reopened in round {rnd}: the refit model trims here"
                continue
            if t.state != "holds":
                continue
            r = solve_trim(current, t.speed)
            t.result = r
            d = _distance(current, r.inputs, rows.x[t.verified]) if r.ok else math.inf
            if d <= MOVED:
                continue
            # not after slopes were asked: their rows bend the model about the trim, and the
            # first-order estimate missed (PIML-A at 45 m/s: 2.0 % of W c in pitch after a
            # 0.0095 box-width move, estimated within 1 %)
            if not t.slope_rounds and _carries(current, r.inputs, t.verified, rows, names,
                                               model.aircraft, mp, tol, power_tol):
                t.message = (f"holds (the refit of round {rnd} moved its trim {d:.2g} "
                             "box-widths from the row that verified it; first-order estimate "
                             "within the tolerances)")
                continue
            t.state, t.verified, reopened = "open", None, True
            t.message = f"reopened in round {rnd}: the refit moved its trim"
        if reopened:  # their rows are ordinary data now
            current, _ = fit()
        rads = [t.radius for t in tracks if t.state == "open"]
        summ = RoundSummary(rnd, len(plan), len(rows.x),
                            sum(t.state != "open" for t in tracks),
                            sum(t.state == "open" for t in tracks), worst_r, worst_p,
                            float(np.median(rads)) if rads else math.nan,
                            float(record.get("length", math.nan)),
                            time.perf_counter() - t0, t_oracle, rows.reused,
                            sched.history[-1][1] if sched is not None and sched.history
                            and sched.history[-1][0] == rnd else math.nan,
                            _edge_count(ctrack))
        rows.reused = 0
        rounds.append(summ)
        if say:
            say(summ.line())
    sched_ok = sched is None or sched.state == "holds"
    sched_open = sched is not None and sched.state == "open"
    corr_ok = ctrack is None or ctrack.state == "holds"
    corr_open = ctrack is not None and ctrack.state == "open"
    if all(t.state in ("holds", "infeasible") for t in tracks) and sched_ok and corr_ok:
        status = "converged"
    elif all(t.state != "open" for t in tracks) and not sched_open and not corr_open:
        status = "incomplete"  # a speed outside the box, or where the oracle gave no answer
    # the final trims and their verification
    trims, checks = [], []
    for t in tracks:
        r = t.result if t.result is not None else solve_trim(current, t.speed)
        if t.state in ("holds",) and t.verified is not None:
            i = t.verified
            o = dict(zip(names, rows.y[i]))
            res = force_residuals(trim_residuals(model.aircraft, o, rows.x[i], 0.0, mp))
            pc = PointCheck(model.name, "trim", t.speed, r.status, "holds", rows.x[i], res,
                            current.outputs_at(rows.x[i])["power"], o["power"], t.message)
        elif t.state == "infeasible":
            pc = PointCheck(model.name, "trim", t.speed, "infeasible", "no trim (surrogate)",
                            t.centre, {k: math.nan for k in ("lift", "drag", "pitch")},
                            math.nan, math.nan, t.message)
            r = replace(r, status="infeasible", message=t.message)
        else:
            last = [h for h in t.history if math.isfinite(h[1])]
            verdict = {"outside": "no trim (surrogate)", "oracle failed": "oracle failed"}.get(
                t.state, "not verified")  # open: the final model's trim was not asked about
            pc = PointCheck(model.name, "trim", t.speed, r.status, verdict, r.inputs,
                            {k: math.nan for k in ("lift", "drag", "pitch")}, r.power_W,
                            math.nan, t.message or (
                                f"not verified: {status}; last residual on the oracle "
                                f"{100 * last[-1][1]:.2f} %" if last else f"not verified: "
                                f"{status}"))
        trims.append(r)
        checks.append(pc)
    ver = Verification(checks, getattr(oracle, "name", "oracle"), tol, power_tol)
    n_hold = sum(t.state == "holds" for t in tracks)
    n_inf = sum(t.state == "infeasible" for t in tracks)
    left = [f"{t.speed:g}" for t in tracks if t.state == "open"]
    failed = [f"{t.speed:g}" for t in tracks if t.state == "oracle failed"]
    stop_note = f" ({message})" if message else ""
    message = (f"{status}{stop_note}: {n_hold} of {len(tracks)} trims hold on {ver.oracle} within "
               f"{100 * tol:g} % (power {100 * power_tol:g} %)"
               + (f", {n_inf} infeasible on both" if n_inf else "")
               + (f"; still open at {', '.join(left)} m/s" if left else "")
               + (f"; the oracle gave no answer at the trim at {', '.join(failed)} m/s"
                  if failed else "")
               + (f"; transition to {sched.v_final:g} m/s: {sched.state} ({sched.message})"
                  if sched is not None else "")
               + (f"; corridor edge: {ctrack.state} ({ctrack.message})"
                  if ctrack is not None else "")
               + f"; {len(rows.x)} oracle rows of a budget of {budget}"
               + (f" ({slope_rows} at the trims' slopes)" if slopes else "")
               + f", {len(rounds)} rounds.")
    ds_out = None
    if dataset is not None:
        ds_out = _augment(dataset, rows, getattr(oracle, "name", "oracle"))
    return RefineResult(status, message, current, trims, ver, rounds, tracks,
                        rows.result(getattr(oracle, "name", "oracle")), rows.round, ds_out,
                        record, sched, ctrack)


def _schedule_plan(sched: ScheduleTrack, model: TrimModel, rows: _Rows, width, rnd: int) -> list:
    """Solve the model's transition (from the last schedule, when there is one) and plan the
    oracle rows at its nodes farthest from every row asked so far."""
    from .transition import transition

    prev = sched.result if sched.result is not None and sched.result.ok else None
    box = None
    if prev is not None and sched.radius is not None:
        x0, step = np.asarray(prev.inputs, dtype=float), sched.radius * width
        box = (np.clip(x0 - step, model.lo, model.hi), np.clip(x0 + step, model.lo, model.hi))
    s = transition(model, v_final=sched.v_final, nodes=sched.nodes, progress=False, start=prev,
                   control_box=box)
    sched.constrained = box is not None and s.ok
    if not s.ok and prev is not None:  # from scratch, as a user would
        s = transition(model, v_final=sched.v_final, nodes=sched.nodes, progress=False)
    if not len(s.inputs):
        sched.failures += 1
        sched.history.append((rnd, math.nan, 0))
        sched.message = f"round {rnd}: no schedule ({s.status}: {s.message})"
        if sched.failures >= MAX_ORACLE_FAILURES:
            sched.state = "failed"
        return []
    sched.result = s
    seen = [x for x, st in zip(rows.x, rows.status) if st == "ok"]
    pick = _farthest(s.inputs, seen, sched.rows, width)
    return [(sched, np.asarray(s.inputs[i], dtype=float), "node", s) for i in pick]


def _score_nodes(sched: ScheduleTrack, model: TrimModel, rows: _Rows, asked, names, aircraft,
                 mp, rnd: int) -> None:
    """The asked nodes against the oracle: the model's residuals minus the oracle's at each
    node's state (what :func:`trim.verify.verify_schedule` reports)."""
    misses = []
    for x, i in asked:
        if rows.status[i] != "ok":
            continue
        o = force_residuals(trim_residuals(aircraft, dict(zip(names, rows.y[i])), x, 0.0, mp))
        m = force_residuals(trim_residuals(aircraft, model.outputs_at(x), x, 0.0, mp))
        misses.append(max(abs(o[k] - m[k]) for k in o))
    worst = max(misses) if misses else math.nan
    sched.history.append((rnd, worst, len(misses)))
    status = sched.result.status if sched.result is not None else "-"
    region = (f" in a trust region of {sched.radius:.3g} box-widths" if sched.constrained
              else "")
    if misses and len(misses) == len(asked) and worst <= NODE_MARGIN * sched.tol:
        if sched.constrained or not sched.result.ok:  # next: the model's own schedule
            sched.radius = None
            why = ("the schedule without it is checked next" if sched.constrained else
                   "but IPOPT did not finish that schedule; it is solved again next round")
            sched.message = (f"round {rnd}: {len(misses)} fresh nodes of the {status} "
                             f"schedule{region} hold (worst {100 * worst:.2f} % of W); {why}")
            return
        sched.state = "holds"
        sched.message = (f"round {rnd}: {len(misses)} fresh nodes of the {status} schedule hold "
                         f"(worst {100 * worst:.2f} % of W)")
    else:
        if sched.radius is None or not sched.constrained:
            sched.radius = RADIUS[1]
        elif math.isfinite(worst) and worst <= sched.tol:
            sched.radius = min(RADIUS[2], 2.0 * sched.radius)
        elif not math.isfinite(worst) or worst > 4.0 * sched.tol:
            sched.radius = max(RADIUS[0], 0.5 * sched.radius)
        sched.message = (f"round {rnd}: worst of {len(misses)} fresh nodes of the {status} "
                         f"schedule{region} {100 * worst:.2f} % of W (to hold: "
                         f"{100 * NODE_MARGIN * sched.tol:g} %)"
                         + (f"; {len(asked) - len(misses)} not answered" if len(misses) < len(
                             asked) else ""))


def _corridor_plan(ct: CorridorTrack, model: TrimModel, rows: _Rows, width, rnd: int,
                   carries=None) -> list:
    """Compute the model's corridor, keep the verified cells that are still on its edge at the
    state they were verified at (or whose verification ``carries(x, row)`` to where the cell's
    trim moved), and plan oracle rows at up to ``ct.rows`` of the others."""
    from .corridor_map import corridor
    from .verify import cell_inputs, corridor_cells

    corr = corridor(model, ct.speeds, ct.tilts, hover_rotors=ct.hover_rotors, progress=False,
                    workers=1)
    ct.result = corr
    edge = corridor_cells(corr, "edge")
    xs = {c: cell_inputs(corr, *c) for c in edge}
    ct.verified = {c: i for c, i in ct.verified.items()
                   if c in xs and (_distance(model, xs[c], rows.x[i]) <= MOVED
                                   or (carries is not None and carries(xs[c], i)))}
    todo = [c for c in edge if c not in ct.verified and c not in ct.unanswered]
    if not todo:
        if not edge:
            ct.state, ct.message = "holds", f"round {rnd}: the corridor has no edge on the grid"
        elif ct.unanswered & set(edge):
            ct.state = "incomplete"
            ct.message = (f"round {rnd}: {len(ct.verified)} of {len(edge)} edge cells hold; "
                          f"the oracle gave no answer at the other {len(edge) - len(ct.verified)}")
        else:
            ct.state = "holds"
            ct.message = f"round {rnd}: every one of the {len(edge)} edge cells holds"
        ct.history.append((rnd, math.nan, 0, len(edge)))
        return []
    seen = [x for x, st in zip(rows.x, rows.status) if st == "ok"]
    pick = _farthest(np.array([xs[c] for c in todo]), seen, ct.rows, width)
    ct.message = (f"round {rnd}: {len(ct.verified)} of {len(edge)} edge cells hold; asking at "
                  f"{len(pick)} more")
    return [((ct, todo[k]), xs[todo[k]], "cell", corr) for k in pick]


def _edge_count(ct: CorridorTrack | None) -> tuple:
    """(cells verified, cells on the edge) of the corridor last computed; () without one."""
    if ct is None or ct.result is None:
        return ()
    from .verify import corridor_cells

    return (len(ct.verified), len(corridor_cells(ct.result, "edge")))


def _score_cells(ct: CorridorTrack, model: TrimModel, rows: _Rows, asked, names, aircraft, mp,
                 rnd: int, tol: float, power_tol: float) -> None:
    """The asked edge cells on the oracle, each as a trim: its residuals there within ``tol``
    and the model's power within ``power_tol`` of the oracle's."""
    worst_all = 0.0
    for (_, cell), x, i in asked:
        if rows.status[i] != "ok":
            ct.unanswered.add(cell)
            continue
        o = dict(zip(names, rows.y[i]))
        res = force_residuals(trim_residuals(aircraft, o, x, 0.0, mp))
        worst = max(abs(v) for v in res.values())
        p_pred = model.outputs_at(x)["power"]
        perr = (p_pred - o["power"]) / max(abs(o["power"]), 1e-9)
        worst_all = max(worst_all, worst)
        if worst <= tol and abs(perr) <= power_tol:
            ct.verified[cell] = int(i)
    ct.history.append((rnd, worst_all, len(asked), _edge_count(ct)[1]))
    ct.message = (f"round {rnd}: {len(ct.verified)} edge cells hold; worst of the {len(asked)} "
                  f"asked {100 * worst_all:.2f} % of W")


def _augment(ds: Dataset, rows: _Rows, source: str) -> Dataset:
    """``ds`` with the refine rows appended (split ``train``; not-converged rows kept with their
    status), a ``refine_round`` column (-1 for the original rows) and a provenance line."""
    n = len(rows.x)
    y = np.full((n, len(ds.output_names)), np.nan)
    for k, name in enumerate(ds.output_names):
        if name in rows.names:
            y[:, k] = rows.y[:, rows.names.index(name)]
    st = np.array([s if s in ("ok", "not_converged") else "not_converged" for s in rows.status])
    st = np.where(np.all(np.isfinite(y), axis=1) | (st != "ok"), st, "not_converged")
    # rows the dataset already has (a refine point on a training row) are not added twice
    key = {tuple(np.round(r, 9)) for r in ds.inputs}
    new = np.array([tuple(np.round(r, 9)) not in key for r in rows.x], dtype=bool)
    _, first = np.unique(np.round(rows.x, 9), axis=0, return_index=True)
    uniq = np.zeros(n, dtype=bool)
    uniq[first] = True
    keep = new & uniq
    extra = {k: np.concatenate([v, np.full(int(keep.sum()), np.nan)]) for k, v in ds.extra.items()}
    extra["refine_round"] = np.concatenate([ds.extra.get("refine_round", np.full(len(ds), -1.0)),
                                            rows.round[keep].astype(float)])
    header = dict(ds.header)
    header["refine"] = (f"{int(keep.sum())} rows added by vtol-aero refine from the oracle "
                        f"'{source}' (refine_round >= 0; split train)")
    return replace(ds, inputs=np.concatenate([ds.inputs, rows.x[keep]]),
                   outputs=np.concatenate([ds.outputs, y[keep]]),
                   status=np.concatenate([ds.status, st[keep]]),
                   split=np.concatenate([ds.split, np.array(["train"] * int(keep.sum()))]),
                   extra=extra)


def plot_refine(result: RefineResult, path, title: str = "") -> None:
    """Worst residual on the oracle against round, one line per speed."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a1, a2) = plt.subplots(1, 2, figsize=(11, 4))
    cmap = plt.get_cmap("viridis")
    vmax = max(t.speed for t in result.tracks) or 1.0
    for t in result.tracks:
        h = [x for x in t.history if math.isfinite(x[1])]
        if not h:
            continue
        c = cmap(t.speed / vmax)
        r = [x[0] for x in h]
        a1.plot(r, [100 * x[1] for x in h], "o-", color=c, mfc="none", label=f"{t.speed:g} m/s")
        a2.plot(r, [100 * abs(x[2]) for x in h], "o-", color=c, mfc="none")
        closest = [x for x in h if x[3] == "closest"]
        if closest:
            a1.plot([x[0] for x in closest], [100 * x[1] for x in closest], "x", color=c, ms=9)
    sc = result.schedule
    h = [x for x in sc.history if math.isfinite(x[1])] if sc is not None else []
    if h:
        a1.plot([x[0] for x in h], [100 * x[1] for x in h], "s--", color="C3", mfc="none",
                label=f"transition to {sc.v_final:g} m/s: worst fresh node")
        a1.axhline(100 * NODE_MARGIN * sc.tol, color="C3", ls=":", lw=0.8,
                   label="nodes hold below")
    a1.axhline(100 * result.verification.tol, color="k", ls="--", lw=0.8, label="tolerance")
    a2.axhline(100 * result.verification.power_tol, color="k", ls="--", lw=0.8)
    a1.set_ylabel("worst residual on the oracle [% of W, W c]")
    a2.set_ylabel("|power error| at the trim [%]")
    for ax in (a1, a2):
        ax.set_xlabel("round")
        ax.set_yscale("log")
        ax.grid(alpha=0.3)
    a1.legend(fontsize=7, ncol=2)
    fig.suptitle(title or f"refine on {result.verification.oracle}: {result.status} "
                 "(x: the model's closest point where it finds no trim)")
    fig.tight_layout()
    save_figure(fig, path, dpi=110)
    plt.close(fig)


def write_result(result: RefineResult, folder, base_folder, overwrite: bool = False) -> dict:
    """Write a finished refine into ``folder``: the refined model (``model/``), the dataset with
    the refine rows (``data.csv``), the final verification (``verify.csv``), ``refine.json`` and
    the figure ``refine.png`` (the checkpoint ``oracle_rows.csv`` is already there). Returns the
    paths written."""
    import jax.numpy as jnp

    from vtol_aero.data import save_dataset
    from vtol_aero.discrepancy import Discrepancy, save_refined

    folder = Path(folder)
    fun = result.model.fun
    disc = fun.discrepancy if isinstance(fun, Refined) else Discrepancy(
        jnp.zeros((0, 8)), jnp.zeros((0, 8)), jnp.zeros((0, len(result.model.outputs))),
        jnp.ones(len(result.model.outputs)))
    paths = {"model": folder / "model", "data": folder / "data.csv",
             "verify": folder / "verify.csv", "json": folder / "refine.json",
             "figure": folder / "refine.png", "checkpoint": folder / CHECKPOINT}
    save_refined(paths["model"], base_folder, disc, result.model.outputs,
                 {"refine": {"status": result.status, "message": result.message,
                             "oracle": result.verification.oracle,
                             "oracle_rows": int(len(result.row_round)),
                             "tolerance": {"force_moment": result.verification.tol,
                                           "power": result.verification.power_tol},
                             "discrepancy": result.discrepancy_record}},
                 overwrite=overwrite)
    if result.dataset is not None:
        save_dataset(result.dataset, paths["data"])
    else:
        paths.pop("data")
    result.verification.to_csv(paths["verify"])
    plot_refine(result, paths["figure"])
    write_text(paths["json"], result.to_json())
    return paths
