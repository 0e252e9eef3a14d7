"""Do a surrogate's optima hold on the data's source? Trim points and schedule nodes re-evaluated
on an oracle (``vtol_aero.oracle``: the reference model, or the user's own solver).

A trim point of the surrogate balances the surrogate's forces. At the same state (the same eight
inputs) the oracle's forces leave residuals: lift - W cos(gamma) and drag + W sin(gamma) as
fractions of the weight, and the pitching moment about the cg as a fraction of W c, the same
equations the trim solved (:func:`trim.trim_point.trim_residuals`). A trim *holds* when every
residual is within ``tol`` and the surrogate's shaft power is within ``power_tol`` of the
oracle's at that state. A point where the surrogate found no trim is reported as such (the
oracle cannot say whether a trim exists elsewhere; only where the surrogate claims one can it be
checked). Schedule nodes are accelerating flight, so there the residual is the oracle's force
minus the surrogate's, as a fraction of the weight: what the schedule's dynamics got wrong.
Corridor cells are level trims at a fixed tilt, checked as trims are; by default only the cells
on the corridor's edge (a feasible cell next to a closed one), where a wrong surrogate moves the
boundary a designer reads off the figure.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field

import numpy as np

from vtol_aero.files import save_figure, write_text

from .model import TrimModel
from .trim_point import TrimResult, mass_properties, trim_residuals

__all__ = ["PointCheck", "Verification", "verify_trims", "verify_models", "verify_schedule",
           "verify_corridor", "corridor_cells", "cell_inputs", "plot_verification",
           "force_residuals"]

_RES_KEYS = ("lift", "drag", "pitch")


@dataclass
class PointCheck:
    model: str
    kind: str  # "trim", "node" or "cell" (a corridor cell)
    speed: float
    status: str  # the surrogate's status at this point ("trimmed", "infeasible", "optimal", ...)
    verdict: str  # "holds", "fails", "no trim (surrogate)", "oracle failed", "not verified"
    inputs: np.ndarray  # (8,)
    residuals: dict  # lift / drag / pitch on the oracle, fractions of W (and W c)
    power_pred_W: float
    power_oracle_W: float
    message: str = ""
    spread: dict = field(default_factory=dict)  # ensemble spread at the point, when known

    @property
    def worst(self) -> float:
        v = [abs(x) for x in self.residuals.values() if math.isfinite(x)]
        return max(v) if v else math.nan

    @property
    def power_error(self) -> float:
        if not (math.isfinite(self.power_oracle_W) and abs(self.power_oracle_W) > 1e-9):
            return math.nan
        return (self.power_pred_W - self.power_oracle_W) / abs(self.power_oracle_W)

    def to_dict(self) -> dict:
        num = lambda v: float(v) if math.isfinite(v) else None  # noqa: E731
        return {"model": self.model, "kind": self.kind, "speed": self.speed,
                "status": self.status, "verdict": self.verdict,
                "inputs": [float(v) for v in self.inputs],
                "residuals": {k: num(v) for k, v in self.residuals.items()},
                "worst_residual": num(self.worst), "power_pred_W": num(self.power_pred_W),
                "power_oracle_W": num(self.power_oracle_W), "power_error": num(self.power_error),
                "spread": {k: num(v) for k, v in self.spread.items()}, "message": self.message}


@dataclass
class Verification:
    points: list[PointCheck]
    oracle: str
    tol: float
    power_tol: float
    oracle_message: str = ""
    oracle_time_s: float = 0.0

    @property
    def holds(self) -> bool:
        """Every point the surrogate claims is a trim (or node) holds on the oracle."""
        claimed = [p for p in self.points if p.verdict != "no trim (surrogate)"]
        return bool(claimed) and all(p.verdict == "holds" for p in claimed)

    def summary(self) -> dict:
        out = {}
        for p in self.points:
            s = out.setdefault(p.model, {"points": 0, "holds": 0, "fails": 0, "no_trim": 0,
                                         "oracle_failed": 0, "not_verified": 0,
                                         "worst_residual": 0.0, "worst_power_error": 0.0})
            s["points"] += 1
            key = {"holds": "holds", "fails": "fails", "no trim (surrogate)": "no_trim",
                   "not verified": "not_verified"}.get(p.verdict, "oracle_failed")
            s[key] += 1
            if math.isfinite(p.worst):
                s["worst_residual"] = max(s["worst_residual"], p.worst)
            if math.isfinite(p.power_error):
                s["worst_power_error"] = max(s["worst_power_error"], abs(p.power_error))
        return out

    def to_json(self) -> str:
        return json.dumps({"oracle": self.oracle, "oracle_message": self.oracle_message,
                           "tolerance": {"force_moment": self.tol, "power": self.power_tol},
                           "holds": self.holds, "summary": self.summary(),
                           "points": [p.to_dict() for p in self.points]}, indent=2)

    def to_csv(self, path) -> None:
        head = ["model", "kind", "speed_mps", "status", "verdict", "lift_residual",
                "drag_residual", "pitch_residual", "worst_residual", "power_pred_W",
                "power_oracle_W", "power_error", "alpha_deg", "rpm_star", "rpm_port",
                "tilt_star_deg", "tilt_port_deg", "elevator_deg", "rpm_hover", "spread_CL",
                "spread_Cm", "spread_power", "message"]
        rows = [",".join(head)]
        for p in self.points:
            r = p.residuals
            vals = [r.get(k, math.nan) for k in _RES_KEYS] + [p.worst, p.power_pred_W,
                                                               p.power_oracle_W, p.power_error]
            rows.append(",".join([p.model, p.kind, f"{p.speed:g}", p.status, p.verdict]
                                 + [f"{v:.6g}" for v in vals]
                                 + [f"{v:.6g}" for v in p.inputs[1:]]
                                 + [f"{p.spread.get(k, math.nan):.6g}"
                                    for k in ("CL", "Cm", "power")]
                                 + ['"' + p.message.replace('"', "'") + '"']))
        write_text(path, "\n".join(rows) + "\n")

    def table(self) -> str:
        n = max([5] + [len(p.model) for p in self.points])
        spread = any(p.spread for p in self.points)
        lines = [f"{'model':{n}s} {'V m/s':>6s} {'verdict':>20s} {'lift':>8s} {'drag':>8s} "
                 f"{'pitch':>8s} {'P pred W':>9s} {'P oracle':>9s} {'P err':>7s}"
                 + (f" {'P spread':>9s}" if spread else "")]
        for p in self.points:
            r = p.residuals
            f = lambda v: f"{v:+8.3f}" if math.isfinite(v) else f"{'-':>8s}"  # noqa: E731
            pe = f"{100 * p.power_error:+6.1f}%" if math.isfinite(p.power_error) else "      -"
            po = f"{p.power_oracle_W:9.0f}" if math.isfinite(p.power_oracle_W) else f"{'-':>9s}"
            pp = f"{p.power_pred_W:9.0f}" if math.isfinite(p.power_pred_W) else f"{'-':>9s}"
            lines.append(f"{p.model:{n}s} {p.speed:6.1f} {p.verdict:>20s} "
                         f"{f(r.get('lift', math.nan))} {f(r.get('drag', math.nan))} "
                         f"{f(r.get('pitch', math.nan))} {pp} {po} {pe}"
                         + (f" {p.spread.get('power', math.nan):9.0f}" if spread else ""))
        return "\n".join(lines)


def _verdict(res: dict, p_pred, p_true, tol, power_tol) -> str:
    worst = max(abs(v) for v in res.values())
    perr = abs(p_pred - p_true) / max(abs(p_true), 1e-9)
    return "holds" if worst <= tol and perr <= power_tol else "fails"


def force_residuals(res: dict) -> dict:
    """The three level-flight residuals of :func:`trim.trim_point.trim_residuals` under short
    names: lift, drag, pitch."""
    return {"lift": res["lift - W cos(gamma)"], "drag": res["drag + W sin(gamma)"],
            "pitch": res["pitching moment"]}


def verify_trims(model: TrimModel, results: list[TrimResult], oracle, tol: float = 0.02,
                 power_tol: float = 0.05, spread=None) -> Verification:
    """Re-evaluate ``results`` (trim points of ``model``) on ``oracle`` in one batch.

    ``spread`` (optional): a function of the inputs (m, 8) giving the ensemble spread per output
    (m, k), reported at each point so a user sees where the surrogate extrapolates."""
    claimed = [r for r in results if r.ok]
    checks: list[PointCheck] = []
    res_o = oracle(np.array([r.inputs for r in claimed])) if claimed else None
    sd = np.asarray(spread(np.array([r.inputs for r in claimed]))) if (
        spread is not None and claimed) else None
    k = 0
    mass_props = mass_properties(model.aircraft)
    for r in results:
        if not r.ok:
            checks.append(PointCheck(model.name, "trim", r.speed, r.status,
                                     "no trim (surrogate)", r.inputs,
                                     {k_: math.nan for k_ in _RES_KEYS}, r.power_W, math.nan,
                                     r.limit or r.message))
            continue
        i = k
        k += 1
        spread_i = dict(zip(model.outputs, map(float, sd[i]))) if sd is not None else {}
        if res_o.status[i] != "ok":
            checks.append(PointCheck(model.name, "trim", r.speed, r.status, "oracle failed",
                                     r.inputs, {k_: math.nan for k_ in _RES_KEYS}, r.power_W,
                                     math.nan, f"oracle: {res_o.status[i]}", spread_i))
            continue
        o = res_o.row(i)
        res = force_residuals(trim_residuals(model.aircraft, o, r.inputs,
                                    math.radians(r.flight_path_angle_deg), mass_props))
        checks.append(PointCheck(model.name, "trim", r.speed, r.status,
                                 _verdict(res, r.power_W, o["power"], tol, power_tol), r.inputs,
                                 res, r.power_W, o["power"], "", spread_i))
    return Verification(checks, getattr(oracle, "name", "oracle"), tol, power_tol,
                        res_o.message if res_o else "", res_o.time_s if res_o else 0.0)


def verify_models(models: list[TrimModel], speeds, oracle, tol: float = 0.02,
                  power_tol: float = 0.05) -> Verification:
    """Least-power level trims of each model at each speed, all verified on ``oracle`` (what
    ``vtol-aero verify`` does): one :class:`Verification` of every point, models in order."""
    from .trim_point import solve_trim

    points, messages, t_oracle = [], [], 0.0
    for model in models:
        results = [solve_trim(model, float(v)) for v in speeds]
        ver = verify_trims(model, results, oracle, tol, power_tol, spread=model.spread)
        points += ver.points
        messages.append(f"{model.name}: {ver.oracle_message}")
        t_oracle += ver.oracle_time_s
    return Verification(points, oracle.name, tol, power_tol, "; ".join(messages), t_oracle)


def verify_schedule(model: TrimModel, sched, oracle, tol: float = 0.02,
                    power_tol: float = 0.05) -> Verification:
    """Each node of a transition schedule on ``oracle``: the oracle's lift, drag and pitching
    moment minus the surrogate's at the node's state, as fractions of W (and W c), and the power
    of both."""
    x = np.asarray(sched.inputs)
    res_o = oracle(x)
    mass_props = mass_properties(model.aircraft)
    checks = []
    for i in range(len(x)):
        pred = model.outputs_at(x[i])
        if res_o.status[i] != "ok":
            checks.append(PointCheck(model.name, "node", float(x[i, 0]), sched.status,
                                     "oracle failed", x[i], {k: math.nan for k in _RES_KEYS},
                                     pred["power"], math.nan, f"oracle: {res_o.status[i]}"))
            continue
        o = res_o.row(i)
        a = force_residuals(trim_residuals(model.aircraft, o, x[i], 0.0, mass_props))
        b = force_residuals(trim_residuals(model.aircraft, pred, x[i], 0.0, mass_props))
        res = {k: a[k] - b[k] for k in _RES_KEYS}
        checks.append(PointCheck(model.name, "node", float(x[i, 0]), sched.status,
                                 _verdict(res, pred["power"], o["power"], tol, power_tol), x[i],
                                 res, pred["power"], o["power"], f"t = {sched.time[i]:.2f} s"))
    return Verification(checks, getattr(oracle, "name", "oracle"), tol, power_tol,
                        res_o.message, res_o.time_s)


def corridor_cells(corr, which: str = "edge") -> list[tuple[int, int]]:
    """(tilt index, speed index) of the corridor's feasible cells to verify: ``"edge"``, those
    with a closed cell beside them along speed or tilt (the corridor's boundary), or ``"all"``."""
    if which not in ("edge", "all"):
        raise ValueError(f"corridor cells {which!r}: expected 'edge' or 'all'.")
    f = np.asarray(corr.feasible, dtype=bool)
    out = []
    for i, j in zip(*np.nonzero(f)):
        if which == "all":
            out.append((int(i), int(j)))
            continue
        nb = [(i + di, j + dj) for di, dj in ((1, 0), (-1, 0), (0, 1), (0, -1))]
        if any(0 <= a < f.shape[0] and 0 <= b < f.shape[1] and not f[a, b] for a, b in nb):
            out.append((int(i), int(j)))
    return out


def cell_inputs(corr, i: int, j: int) -> np.ndarray:
    """The 8 inputs of a corridor's trimmed cell (tilt index ``i``, speed index ``j``): the tilt
    rotors share RPM and tilt, as in the symmetric trim."""
    return np.array([corr.speeds[j], corr.alpha_deg[i, j], corr.rpm_tilt[i, j],
                     corr.rpm_tilt[i, j], corr.tilts[i], corr.tilts[i], corr.elevator_deg[i, j],
                     corr.rpm_hover[i, j]], dtype=float)


def verify_corridor(model: TrimModel, corr, oracle, tol: float = 0.02, power_tol: float = 0.05,
                    cells: str = "edge") -> Verification:
    """The corridor's trimmed cells (:func:`corridor_cells`: its edge, or all) re-evaluated on
    ``oracle`` in one batch, each checked as a level trim (residuals and power at the cell's
    state). The cells' states come from ``corr`` (a :class:`~trim.corridor_map.CorridorResult`
    of ``model``, or one read back from its CSV)."""
    idx = corridor_cells(corr, cells)
    x = np.array([cell_inputs(corr, i, j) for i, j in idx], dtype=float).reshape(-1, 8)
    if not len(x):
        return Verification([], getattr(oracle, "name", "oracle"), tol, power_tol,
                            "no trimmed cell to verify")
    res_o = oracle(x)
    sd = np.asarray(model.spread(x)) if model.spread is not None else None
    mass_props = mass_properties(model.aircraft)
    checks = []
    for k, (i, j) in enumerate(idx):
        spread_k = dict(zip(model.outputs, map(float, sd[k]))) if sd is not None else {}
        p_pred = float(corr.power_W[i, j])
        where = f"tilt {corr.tilts[i]:g} deg"
        if res_o.status[k] != "ok":
            checks.append(PointCheck(model.name, "cell", float(x[k, 0]), "trimmed",
                                     "oracle failed", x[k], {q: math.nan for q in _RES_KEYS},
                                     p_pred, math.nan, f"{where}; oracle: {res_o.status[k]}",
                                     spread_k))
            continue
        o = res_o.row(k)
        res = force_residuals(trim_residuals(model.aircraft, o, x[k], 0.0, mass_props))
        checks.append(PointCheck(model.name, "cell", float(x[k, 0]), "trimmed",
                                 _verdict(res, p_pred, o["power"], tol, power_tol), x[k], res,
                                 p_pred, o["power"], where, spread_k))
    return Verification(checks, getattr(oracle, "name", "oracle"), tol, power_tol,
                        res_o.message, res_o.time_s)


def plot_verification(ver: Verification, path, title: str = "") -> None:
    """Worst residual on the oracle and power error against speed, one line per model."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a1, a2) = plt.subplots(1, 2, figsize=(11, 4))
    floor = 0.05  # [%] where "no trim" points are drawn on the log axis
    styles = [("o", "-"), ("s", "--"), ("^", "-."), ("D", ":"), ("v", "-")]
    for k, name in enumerate(dict.fromkeys(p.model for p in ver.points)):
        mk, ls = styles[k % len(styles)]
        pts = [p for p in ver.points if p.model == name]
        v = np.array([p.speed for p in pts])
        w = np.array([100 * p.worst for p in pts])
        pe = np.array([100 * p.power_error for p in pts])
        (line,) = a1.plot(v, w, marker=mk, ls=ls, mfc="none", label=name)
        a2.plot(v, pe, marker=mk, ls=ls, mfc="none", color=line.get_color(), label=name)
        none = np.array([p.verdict == "no trim (surrogate)" for p in pts])
        if none.any():
            a1.plot(v[none], np.full(none.sum(), floor), "x", color=line.get_color(), ms=9)
    a1.axhline(100 * ver.tol, color="k", ls="--", lw=0.8, label=f"tolerance {100 * ver.tol:g} %")
    a2.axhspan(-100 * ver.power_tol, 100 * ver.power_tol, color="0.9",
               label=f"+-{100 * ver.power_tol:g} %")
    a1.set_ylabel("worst residual on the oracle [% of W, W c]")
    a2.set_ylabel("power error, predicted vs oracle [%]")
    for ax in (a1, a2):
        ax.set_xlabel("airspeed [m/s]")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    a1.set_yscale("log")
    a1.set_ylim(bottom=0.5 * floor)
    fig.suptitle(title or f"trims verified on {ver.oracle} (x at the bottom: the model found no "
                 "trim; gaps: the oracle could not evaluate the state)")
    fig.tight_layout()
    save_figure(fig, path, dpi=110)
    plt.close(fig)
