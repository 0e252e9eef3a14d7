"""Trim points, solved by CasADi's SQP method and IPOPT through the bridge.

Steady flight at speed V on flight-path angle gamma, in wind axes (the model's lift and drag
already include every rotor's thrust)::

    L = W cos(gamma),    D = -W sin(gamma),    M_cg = 0

(and, with ``asymmetric=True``, side force, rolling and yawing moments zero too). Forces are the
model's coefficients times q_ref S; the pitching moment is moved from the reference point to the
centre of gravity. At V = 0 the wind axes are the body axes rotated by alpha, so alpha is the
hover pitch attitude.

Decision variables are scaled to [0, 1] over the model's trusted box, so trim never leaves the
region where a surrogate was trained. The NLP is built once per model and problem kind and
reused (speed and flight-path angle are parameters, fixed controls enter as bounds).

Each cold start is tried first with CasADi's ``sqpmethod`` (BFGS, its ``qrqp`` QP solver): on a
problem of five to seven variables IPOPT's own work costs 0.6-1 ms an iteration, more than the
model's evaluation, where an SQP iteration costs a small fraction of that. A start the SQP method
does not converge to a trim is solved again by IPOPT, whose statuses give the verdict (no trim
in the box, or none found), as do warm starts and the elastic form, which IPOPT alone solves.
``solver="ipopt"`` solves every start with IPOPT.
"""

from __future__ import annotations

import math
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from .bridge import casadi_name
from .model import TrimModel
from .workers import cores

__all__ = ["TrimResult", "solve_trim", "controls_dict", "trim_residuals", "mass_properties",
           "trim_nlp", "TrimNLP", "G"]

G = 9.80665
# penalty weights of the elastic trim NLP [kW per unit residual, a fraction of the weight]: the
# first is above the multipliers of ordinary trims; the second, tried where the first leaves a
# residual, is above any (the least-violation point then names the limit that closes the cell)
ELASTIC_WEIGHTS = (100.0, 1e4)
# symmetric problem: the tilt rotors share RPM and tilt
_SYM = ("alpha_deg", "rpm_tilt", "tilt_deg", "elevator_deg", "rpm_hover")
_ASYM = ("alpha_deg", "rpm_star", "rpm_port", "tilt_star_deg", "tilt_port_deg", "elevator_deg",
         "rpm_hover")
# IPOPT's statuses that end a start at a point it judges infeasible (for the elastic form, a
# least-violation point: its optimum with residuals left). At its iteration limit or on a
# breakdown it has judged nothing: where every start ends so, the result is "failed", not
# "infeasible"
_NO_TRIM = ("Infeasible_Problem_Detected", "Restoration_Failed", "Local_Infeasibility",
            "Solve_Succeeded", "Solved_To_Acceptable_Level")
_LIMIT_NAMES = {"alpha_deg": "alpha / stall", "rpm_tilt": "tilt-rotor RPM / thrust",
                "rpm_star": "tilt-rotor RPM / thrust", "rpm_port": "tilt-rotor RPM / thrust",
                "elevator_deg": "elevator", "rpm_hover": "hover-rotor RPM",
                "tilt_deg": "tilt", "tilt_star_deg": "tilt", "tilt_port_deg": "tilt"}


@dataclass
class TrimResult:
    speed: float
    flight_path_angle_deg: float
    status: str  # "trimmed", "infeasible", "outside_trusted_box", "failed"
    message: str
    inputs: np.ndarray  # (8,) paper inputs at the solution (or at the last iterate)
    controls: dict
    power_W: float
    residuals: dict  # equation -> value, recomputed by the model outside the optimiser
    outputs: dict
    iterations: int = 0
    time_s: float = 0.0
    active_bounds: list = field(default_factory=list)
    limit: str = ""  # the limit that blocks an infeasible point
    # the solver's (lam_x, lam_g) at the solution (the SQP method's or IPOPT's: CasADi gives
    # both in one sign convention)
    multipliers: tuple | None = field(default=None, repr=False)
    # the other starts' trims, [(inputs (8,), power [W])], distinct from this one: local optima
    # that cost more on this model (and may cost less on the truth)
    alternatives: list = field(default_factory=list, repr=False)
    # (weight [N], reference point - cg in x and z [m]) the trim was solved for
    mass_props: tuple | None = field(default=None, repr=False)
    asymmetric: bool = field(default=False, repr=False)
    # the solver's optimality test passed at this point (the SQP method's or IPOPT's); a trim
    # with False satisfies the trim equations but is only the least power found (IPOPT stopped
    # at its iteration limit)
    converged: bool = True

    @property
    def ok(self) -> bool:
        return self.status == "trimmed"

    def to_dict(self) -> dict:
        num = lambda v: None if v is None or not math.isfinite(v) else float(v)  # noqa: E731
        return {"speed": self.speed, "gamma_deg": self.flight_path_angle_deg,
                "status": self.status, "message": self.message, "power_W": num(self.power_W),
                "controls": self.controls, "residuals": {k: num(v) for k, v in
                                                         self.residuals.items()},
                "iterations": self.iterations, "time_s": self.time_s,
                "converged": self.converged,
                "active_bounds": self.active_bounds, "limit": self.limit}


def controls_dict(model: TrimModel, x) -> dict:
    """Paper inputs -> the names ``vtol-aero evaluate`` takes."""
    x = [float(v) for v in x]
    ac = model.aircraft
    hover_group = "hover" if "hover" in ac.groups else None
    rpm = {"star": x[2], "port": x[3]}
    if hover_group:
        rpm[hover_group] = x[7]
    ctl = ac.control_names[0] if ac.control_names else "elevator"
    return {"alpha_deg": x[1], "rpm": rpm, "tilt_deg": {"star": x[4], "port": x[5]},
            "deflect_deg": {ctl: x[6]}}


class TrimNLP:
    """One compiled NLP per (model, symmetric/asymmetric)."""

    def __init__(self, model: TrimModel, asymmetric: bool, hessian: str, elastic: bool = False):
        self.model = model
        self.elastic = elastic
        self.names = _ASYM if asymmetric else _SYM
        self.asym = asymmetric
        lo, hi = model.lo, model.hi
        # each decision variable's index into the 8 inputs (the symmetric ones cover two)
        self.map = {"alpha_deg": [1], "rpm_tilt": [2, 3], "tilt_deg": [4, 5],
                    "elevator_deg": [6], "rpm_hover": [7], "rpm_star": [2], "rpm_port": [3],
                    "tilt_star_deg": [4], "tilt_port_deg": [5]}
        self.lo = np.array([max(lo[i] for i in self.map[n]) for n in self.names])
        self.hi = np.array([min(hi[i] for i in self.map[n]) for n in self.names])
        self.width = np.where(self.hi > self.lo, self.hi - self.lo, 1.0)
        u = ca.MX.sym("u", len(self.names))
        # speed [m/s], gamma [rad], weight [N], cg offset x, z [m], elastic penalty weight
        p = ca.MX.sym("p", 6)
        # the model as a CasADi function (kept: trim.sensitivity builds on the same one)
        self.model_function = model.casadi(f"{model.name}_trim", speculate=True)
        g, power, reg = self.equations(self.model_function, u, p)
        self.power_kw = power  # the objective without its regularisation (trim.sensitivity)
        self.n_g = g.shape[0]
        x_all, f = u, power + reg
        if elastic:
            # exact-penalty (elastic) form: g = s+ - s-, s >= 0, penalised by p[5] per unit (of
            # weight) residual. Where the weight exceeds the multipliers |lambda_g|, a feasible
            # trim is the same optimum; an infeasible cell converges in a few iterations to a
            # least-violation point instead of ending in IPOPT's restoration phase.
            s = ca.MX.sym("s", 2 * self.n_g)
            g = g - s[: self.n_g] + s[self.n_g:]
            x_all, f = ca.vertcat(u, s), f + p[5] * ca.sum1(s)
        nlp = {"x": x_all, "p": p, "f": f, "g": g}
        opts = {"ipopt.print_level": 0, "print_time": 0, "ipopt.sb": "yes",
                "ipopt.hessian_approximation": hessian, "ipopt.max_iter": 200,
                "ipopt.tol": 1e-8, "ipopt.constr_viol_tol": 1e-9, "error_on_fail": False}
        self.problem, self._opts = nlp, opts  # CasADi NLP dict (trim.sensitivity reads it)
        self._solvers: dict = {}
        # trim.sensitivity's KKT derivative functions, built on first use: key None for the
        # NLP's own parameters, a geometric parameter's path for its columns
        self.sensitivity_functions: dict = {}
        self.get_solver(False, None)  # build the cold solver now, with the NLP

    def equations(self, f, u, p):
        """The trim equations ``g`` (fractions of the weight; pitch of W c), the power [kW] and
        the objective's regularisation, as CasADi expressions of the scaled controls ``u``, the
        NLP parameters ``p`` and ``f`` (the model: the 8 inputs -> its outputs, a CasADi
        function or any callable of a CasADi vector)."""
        model = self.model
        parts = [None] * 8
        parts[0] = p[0]
        for j, n in enumerate(self.names):
            for i in self.map[n]:
                parts[i] = self.lo[j] + self.width[j] * u[j]
        x8 = ca.vertcat(*parts)
        y = f(x8)
        o = {k: y[i] for i, k in enumerate(model.outputs)}
        ac = model.aircraft
        r = ac.reference
        w = p[2]
        qs = 0.5 * ac.air.density * r.speed**2 * r.area
        alpha = x8[1] * math.pi / 180
        lift, drag = o["CL"] * qs, o["CD"] * qs
        # total force in geometry axes (x aft, z up), then the moment about the cg
        fx = -lift * ca.sin(alpha) + drag * ca.cos(alpha)
        fz = lift * ca.cos(alpha) + drag * ca.sin(alpha)
        m_cg = o["Cm"] * qs * r.chord + p[4] * fx - p[3] * fz  # p[3:5] = reference point - cg
        g = [lift / w - ca.cos(p[1]), drag / w + ca.sin(p[1]), m_cg / (w * r.chord)]
        if self.asym:  # side force, rolling and yawing moments, as fractions of the weight
            g += [o[k] * qs / w for k in ("CY", "Cl", "Cn") if k in o]
        reg = 1e-4 * ((x8[1] / 10.0) ** 2 + (x8[6] / 10.0) ** 2)
        return ca.vertcat(*g), o["power"] / 1000.0, reg

    def get_solver(self, warm: bool, max_iter: int | None, slot: int = 0):
        """IPOPT on this NLP: cold, or warm-started from a neighbour's primal and dual solution,
        optionally with a lower iteration cap (corridor sweeps); built once each. Starts solved
        side by side each take their own ``slot`` (an IPOPT instance and its statistics are not
        shared between threads)."""
        key = (warm, max_iter, slot)
        if key not in self._solvers:
            opts = dict(self._opts)
            if warm:
                opts.update({"ipopt.warm_start_init_point": "yes", "ipopt.mu_init": 1e-6,
                             "ipopt.warm_start_bound_push": 1e-9,
                             "ipopt.warm_start_mult_bound_push": 1e-9,
                             "ipopt.warm_start_slack_bound_push": 1e-9})
            if max_iter:
                opts["ipopt.max_iter"] = int(max_iter)
            name = casadi_name(f"trim_{self.model.name}_{'warm' if warm else 'cold'}_"
                               f"{max_iter or 'x'}{'_elastic' if self.elastic else ''}_{slot}")
            self._solvers[key] = ca.nlpsol(name, "ipopt", self.problem, opts)
        return self._solvers[key]

    def get_sqp(self, slot: int = 0):
        """CasADi's SQP method on this NLP (BFGS, the ``qrqp`` QP solver), one per ``slot``, as
        :meth:`get_solver`; its tolerances are IPOPT's (1e-9 on the trim equations)."""
        key = ("sqp", slot)
        if key not in self._solvers:
            opts = {"print_time": 0, "print_header": False, "print_iteration": False,
                    "print_status": False, "hessian_approximation": "limited-memory",
                    "qpsol": "qrqp", "qpsol_options": {"print_iter": False,
                                                        "print_header": False,
                                                        "error_on_fail": False},
                    "max_iter": 100, "tol_pr": 1e-9, "tol_du": 1e-8, "error_on_fail": False,
                    # a start that wanders where the model is not finite fails, and IPOPT then
                    # solves it: no warning for the user to read
                    "show_eval_warnings": False}
            name = casadi_name(f"trim_{self.model.name}_sqp_{slot}")
            self._solvers[key] = ca.nlpsol(name, "sqpmethod", self.problem, opts)
        return self._solvers[key]

    def guesses(self, speed):
        """Initial guesses in physical units: hover-like, transition-like and cruise-like."""
        base = {"alpha_deg": 2.0, "elevator_deg": 0.0}
        hover = {**base, "alpha_deg": 0.0, "rpm_tilt": 6000.0, "rpm_star": 6000.0,
                 "rpm_port": 6000.0, "tilt_deg": 90.0, "tilt_star_deg": 90.0,
                 "tilt_port_deg": 90.0, "rpm_hover": 4500.0}
        mid = {**hover, "tilt_deg": 45.0, "tilt_star_deg": 45.0, "tilt_port_deg": 45.0,
               "rpm_hover": 3000.0, "rpm_tilt": 7000.0, "rpm_star": 7000.0, "rpm_port": 7000.0}
        cruise = {**hover, "alpha_deg": 3.0, "tilt_deg": 0.0, "tilt_star_deg": 0.0,
                  "tilt_port_deg": 0.0, "rpm_hover": 0.0}
        order = [hover, mid, cruise] if speed < 12 else [cruise, mid, hover]
        return [np.array([gs[n] for n in self.names]) for gs in order]

    def solve(self, speed, gamma, fixed: dict, x0_phys, mass_props, lam=None, max_iter=None,
              weight=0.0, slot: int = 0, sqp: bool = False):
        n_u = len(self.names)
        lbx = np.zeros(n_u)
        ubx = np.ones(n_u)
        for n, v in fixed.items():
            j = self.names.index(n)
            lbx[j] = ubx[j] = (v - self.lo[j]) / self.width[j]
        u0 = np.clip((x0_phys - self.lo) / self.width, lbx, ubx)
        if self.elastic:
            n_s = 2 * self.n_g
            lbx, ubx = np.r_[lbx, np.zeros(n_s)], np.r_[ubx, np.full(n_s, np.inf)]
            u0 = np.r_[u0, np.zeros(n_s)]
        t0 = time.perf_counter()
        args = dict(x0=u0, p=[speed, gamma, *mass_props, weight], lbx=lbx, ubx=ubx, lbg=0, ubg=0)
        if sqp:
            solver = self.get_sqp(slot)
        else:
            solver = self.get_solver(lam is not None, max_iter, slot)
            if lam is not None:
                args.update(lam_x0=lam[0], lam_g0=lam[1])
        sol = solver(**args)
        st = dict(solver.stats())
        st["solver"] = "SQP" if sqp else "IPOPT"
        st["lam"] = (sol["lam_x"].full().ravel(), sol["lam_g"].full().ravel())
        u = np.clip(sol["x"].full().ravel()[:n_u], lbx[:n_u], ubx[:n_u])  # IPOPT relaxes
        return u, st, time.perf_counter() - t0  # bounds by ~1e-8

    def inputs(self, u, speed):
        x = np.zeros(8)
        x[0] = speed
        phys = self.lo + self.width * u
        for j, n in enumerate(self.names):
            for i in self.map[n]:
                x[i] = phys[j]
        return x

    def residuals(self, x, gamma, mass_props):
        """The trim equations recomputed with the model's JAX function, outside the optimiser."""
        o = self.model.outputs_at(x)
        return trim_residuals(self.model.aircraft, o, x, gamma, mass_props, self.asym), o


def mass_properties(aircraft, mass: float | None = None, cg=None) -> tuple[float, float, float]:
    """(weight [N], x and z of reference point minus cg [m]) that the trim equations take."""
    m_kg = aircraft.mass.mass if mass is None else float(mass)
    cg_v = np.asarray(aircraft.mass.cg if cg is None else cg, dtype=float)
    d = np.asarray(aircraft.reference.point) - cg_v
    return (m_kg * G, float(d[0]), float(d[2]))


def trim_residuals(aircraft, o: dict, x, gamma: float, mass_props, asymmetric: bool = False):
    """Steady-flight residuals of outputs ``o`` (coefficients on q_ref, any model: a surrogate,
    the reference model, an external oracle) at inputs ``x`` (8,): lift - W cos(gamma), drag +
    W sin(gamma) as fractions of the weight, the pitching moment about the cg as a fraction of
    W c (and, asymmetric, side force, rolling and yawing moments as fractions of the weight)."""
    r = aircraft.reference
    w, dx, dz = mass_props
    qs = 0.5 * aircraft.air.density * r.speed**2 * r.area
    a = math.radians(x[1])
    lift, drag = o["CL"] * qs, o["CD"] * qs
    fx = -lift * math.sin(a) + drag * math.cos(a)
    fz = lift * math.cos(a) + drag * math.sin(a)
    res = {"lift - W cos(gamma)": lift / w - math.cos(gamma),
           "drag + W sin(gamma)": drag / w + math.sin(gamma),
           "pitching moment": (o["Cm"] * qs * r.chord + dz * fx - dx * fz) / (w * r.chord)}
    if asymmetric:
        for k, label in (("CY", "side force"), ("Cl", "rolling moment"),
                         ("Cn", "yawing moment")):
            if k in o:
                res[label] = o[k] * qs / w
    return res


def trim_nlp(model: TrimModel, asymmetric: bool, hessian: str, elastic: bool = False) -> TrimNLP:
    """The model's compiled trim NLP of this kind, built on first use and kept in its cache."""
    key = ("trim", asymmetric, hessian, elastic)
    if key not in model.cache:
        model.cache[key] = TrimNLP(model, asymmetric, hessian, elastic)
    return model.cache[key]


def _describe(nlp: TrimNLP, u, res, fixed=()):
    active = []
    for j, n in enumerate(nlp.names):
        if nlp.hi[j] - nlp.lo[j] < 1e-12 or n in fixed:
            continue
        if u[j] <= 1e-4:
            active.append(f"{n} at its lower bound {nlp.lo[j]:g}")
        elif u[j] >= 1 - 1e-4:
            active.append(f"{n} at its upper bound {nlp.hi[j]:g}")
    worst = max(res, key=lambda k: abs(res[k]))
    return active, worst


def _symmetric_candidate(nlp: TrimNLP, sym: TrimResult, fixed: dict, gamma, mass_props, tol):
    """The symmetric trim ``sym`` as a candidate of the asymmetric problem ``nlp`` (a tuple as
    :func:`solve_trim`'s attempts make), or None where it leaves a lateral residual (an aircraft
    that is not mirror-symmetric). It is a feasible point of the asymmetric problem, and the
    asymmetric starts can end at a costlier local optimum: IPOPT starts them off the bounds the
    symmetric optimum sits on (which of them it reaches changed with the number of threads XLA
    ran on). By mirror symmetry its multipliers carry over: each shared control's bound
    multiplier splits equally between its two sides, and the lateral equations' are zero."""
    x = np.asarray(sym.inputs, dtype=float)
    if any(abs(x[nlp.map[n][0]] - v) > 1e-9 * max(1.0, abs(v)) for n, v in fixed.items()):
        return None  # it does not hold what the asymmetric problem pins
    res, out = nlp.residuals(x, gamma, mass_props)
    if max(abs(v) for v in res.values()) >= tol or sym.multipliers is None:
        return None
    u = np.array([(x[nlp.map[n][0]] - nlp.lo[j]) / nlp.width[j] for j, n in enumerate(nlp.names)])
    lam_x_sym, lam_g_sym = (np.asarray(v, dtype=float) for v in sym.multipliers)
    share = {"alpha_deg": ("alpha_deg", 1.0), "rpm_star": ("rpm_tilt", 0.5),
             "rpm_port": ("rpm_tilt", 0.5), "tilt_star_deg": ("tilt_deg", 0.5),
             "tilt_port_deg": ("tilt_deg", 0.5), "elevator_deg": ("elevator_deg", 1.0),
             "rpm_hover": ("rpm_hover", 1.0)}
    lam_x = np.array([f * lam_x_sym[_SYM.index(n)] for n, f in (share[m] for m in nlp.names)])
    lam_g = np.r_[lam_g_sym[:3], np.zeros(nlp.n_g - 3)]
    st = {"success": True, "return_status": "Solve_Succeeded (the symmetric trim)",
          "iter_count": 0, "lam": (lam_x, lam_g)}
    return (True, -out["power"], u, x, res, out, st, 0.0)


def start_threads(n_starts: int) -> int:
    """How many of a trim's ``n_starts`` starts run side by side by default: all of them where
    this process may run on several cores, one in a corridor or sweep worker (pinned to one core).
    A thread waits for Python's lock in the bridge's callbacks part of the time, so three starts
    on two cores finish sooner on three threads than on two."""
    return n_starts if cores() > 1 else 1


def solve_trim(model: TrimModel, speed: float, flight_path_angle: float = 0.0,
               asymmetric: bool = False, fixed: dict | None = None, x0: dict | None = None,
               hessian: str = "limited-memory", tol: float = 1e-6, mass: float | None = None,
               cg=None, max_starts: int | None = None, max_iter: int | None = None,
               elastic: bool = False, elastic_weights: tuple | None = None,
               threads: int | None = None, solver: str = "auto") -> TrimResult:
    """Least-power steady flight at ``speed`` [m/s] on ``flight_path_angle`` [rad].

    ``fixed`` pins decision variables (``tilt_deg``, ``rpm_hover``, ...; names as in the result's
    controls for the asymmetric problem). ``x0`` gives an initial guess in the same names.
    ``mass`` [kg] and ``cg`` [m, (3,)] override the aircraft file's (the NLP takes them as
    parameters, so a mass / cg sweep reuses one compiled solver). ``max_starts`` limits how many
    initial guesses are tried (``x0`` first, then hover-, transition- and cruise-like ones) and
    ``max_iter`` caps IPOPT's iterations per start (default 200). ``elastic=True`` solves the
    exact-penalty form (residuals as penalised slacks): the same optimum where a trim exists, and
    a fast least-violation point where none does (what the corridor uses).
    ``elastic_weights`` replaces the penalty weights tried in turn (default
    :data:`ELASTIC_WEIGHTS`): the corridor continues from a neighbour's least-violation point at
    the last weight alone. ``threads`` runs that many starts side by side (default
    :func:`start_threads`: one per core this process may use, so one in a pinned worker); the
    result does not depend on it. ``solver``: "auto" tries each cold start with the SQP method
    first and solves it with IPOPT where that finds no trim (see the module's docstring); "ipopt"
    uses IPOPT alone.
    Infeasible requests and speeds outside the trusted box come back as a status, never raise.
    """
    if solver not in ("auto", "ipopt"):
        raise ValueError(f"solve_trim: solver {solver!r}; expected 'auto' (SQP, then IPOPT "
                         "where it finds no trim) or 'ipopt'.")
    fixed = dict(fixed or {})
    mass_props = mass_properties(model.aircraft, mass, cg)
    gamma_deg = math.degrees(flight_path_angle)
    lo_v, hi_v = model.box["speed"]
    nlp = trim_nlp(model, asymmetric, hessian, elastic)
    if not (lo_v - 1e-9 <= speed <= hi_v + 1e-9):
        x = nlp.inputs(np.full(len(nlp.names), 0.5), speed)
        return TrimResult(speed, gamma_deg, "outside_trusted_box",
                          f"speed {speed:g} m/s lies outside the model's trusted range "
                          f"[{lo_v:g}, {hi_v:g}] m/s (its training data); not solved.",
                          x, controls_dict(model, x), float("nan"), {}, {})
    bad = [n for n in fixed if n not in nlp.names]
    if bad:
        raise ValueError(f"solve_trim: cannot fix {bad[0]!r}; expected one of {list(nlp.names)}.")
    for n, v in fixed.items():
        j = nlp.names.index(n)
        if not nlp.lo[j] - 1e-9 <= v <= nlp.hi[j] + 1e-9:
            x = nlp.inputs(np.full(len(nlp.names), 0.5), speed)
            return TrimResult(speed, gamma_deg, "outside_trusted_box",
                              f"{n} = {v:g} lies outside the trusted range [{nlp.lo[j]:g}, "
                              f"{nlp.hi[j]:g}]; not solved.", x, controls_dict(model, x),
                              float("nan"), {}, {})
    starts = nlp.guesses(speed)
    lam0 = (x0 or {}).get("_multipliers")
    if asymmetric:  # the symmetric optimum is a good start (and a feasible point) for this one
        fixed_sym = {k: v for k, v in fixed.items() if k in _SYM}
        sym = solve_trim(model, speed, flight_path_angle, fixed=fixed_sym, hessian=hessian,
                         tol=tol, mass=mass, cg=cg, solver=solver)
        if sym.ok:
            xs = sym.inputs
            starts.insert(0, np.array([xs[1], xs[2], xs[3], xs[4], xs[5], xs[6], xs[7]]))
    if x0:
        starts.insert(0, np.array([x0.get(n, s) for n, s in zip(nlp.names, starts[0])]))
    lams = [lam0 if (x0 and k == 0) else None for k in range(len(starts))]

    use_sqp = (solver == "auto" and not elastic and hessian == "limited-memory"
               and max_iter is None)

    def attempt(start, lam, weight, slot=0):
        t0 = time.perf_counter()
        iters = 0
        for sqp in ((True, False) if use_sqp and lam is None else (False,)):
            u, st, _ = nlp.solve(speed, flight_path_angle, fixed, start, mass_props, lam,
                                 max_iter, weight, slot, sqp=sqp)
            iters += int(st.get("iter_count", 0))
            x = nlp.inputs(u, speed)
            res, out = nlp.residuals(x, flight_path_angle, mass_props)
            worst = max(abs(v) for v in res.values())
            # a point whose residuals (recomputed by the model) are within tol is a trim,
            # whatever IPOPT's status: one that stopped at its iteration limit on such a point
            # has found a trim it has not proven least power (the reference model at 10 m/s:
            # residuals 1e-10 after 200 iterations, reported "infeasible" before)
            ok = bool(worst < tol) and math.isfinite(out["power"])
            if not sqp or (ok and st.get("success")):
                break  # the SQP method's trim, or IPOPT's verdict
        st["iter_count"] = iters
        return (ok, -out["power"] if ok else -worst, u, x, res, out, st, time.perf_counter() - t0)

    weights = (tuple(elastic_weights or ELASTIC_WEIGHTS)) if elastic else (0.0,)
    runs = list(zip(starts, lams))[:max_starts]
    t_begin = time.perf_counter()
    tried = []
    if x0:  # a warm start that works is kept (corridor sweeps): the other starts only if not
        tried.append(attempt(*runs[0], weights[0]))
        runs = [] if tried[0][0] else runs[1:]
    n_par = min(len(runs), start_threads(len(runs)) if threads is None else max(1, int(threads)))
    if n_par > 1:
        # the starts side by side: IPOPT runs outside Python's lock and JAX inside its own, so
        # threads overlap on several cores; each start has its own IPOPT (slot), and the results
        # are the same numbers as one after another
        slots = range(len(tried), len(tried) + len(runs))
        for k, (_, lam) in zip(slots, runs):  # built here, not by two threads at once
            nlp.get_solver(lam is not None, max_iter, k)
            if use_sqp:
                nlp.get_sqp(k)
        with ThreadPoolExecutor(max_workers=n_par) as pool:
            tried += list(pool.map(lambda a: attempt(a[1][0], a[1][1], weights[0], a[0]),
                                   zip(slots, runs)))
    else:
        tried += [attempt(start, lam, weights[0]) for start, lam in runs]
    best = None
    iters = 0
    judged = False  # some start ended where IPOPT judges the problem infeasible (_NO_TRIM)
    local = []  # every start's trim: the other local optima (refine asks the oracle there too)
    for cand in tried:
        iters += int(cand[6].get("iter_count", 0))
        judged |= cand[6].get("return_status") in _NO_TRIM
        if cand[0]:
            local.append((cand[3], -cand[1]))
        if best is None or (cand[0], cand[1]) > (best[0], best[1]):
            best = cand
    for weight in weights[1:]:
        if best[0]:
            break
        # the elastic form escalates its penalty weight where the first left a residual,
        # from the least-violation point found so far
        cand = attempt(nlp.lo + nlp.width * best[2], best[6]["lam"], weight)
        iters += int(cand[6].get("iter_count", 0))
        judged |= cand[6].get("return_status") in _NO_TRIM
        if (cand[0], cand[1]) > (best[0], best[1]) or not cand[0]:
            best = cand  # the escalated point names the limits of an infeasible cell
    t_total = time.perf_counter() - t_begin
    if asymmetric and sym.ok and not elastic:
        cand = _symmetric_candidate(nlp, sym, fixed, flight_path_angle, mass_props, tol)
        if cand is not None and (cand[0], cand[1]) > (best[0], best[1]):
            best = cand
    ok, _, u, x, res, out, st, _ = best
    multipliers = st.get("lam")
    others = []
    for xo, po in local:  # distinct from the chosen trim and from each other
        if all(np.max(np.abs(xo - y) / np.where(model.hi > model.lo, model.hi - model.lo, 1.0))
               > 1e-3 for y in [x] + [o[0] for o in others]):
            others.append((xo, po))
    active, worst = _describe(nlp, u, res, fixed)
    converged = bool(st.get("success", False))
    if ok:
        status = "trimmed"
        msg = (f"trimmed: {st.get('solver', 'IPOPT')} {st.get('return_status')}; residuals "
               f"below {tol:g}")
        if not converged:
            msg += (" (the least power found, not proven a local optimum: IPOPT stopped before "
                    "its optimality test passed; more iterations, max_iter, may lower it)")
        limit = ""
    else:
        why = st.get("return_status")
        limits = sorted({_LIMIT_NAMES[a.split()[0]] for a in active})
        limit = ", ".join(limits) or "no bound active (no trim found)"
        if judged:
            status = "infeasible"
            msg = (f"infeasible: no steady flight within the trusted box (IPOPT {why} at the "
                   f"closest point, which leaves '{worst}' at {res[worst]:+.3g} (of weight)"
                   + (f", with {', '.join(active)}" if active else "") + ").")
        else:  # every start stopped short (its iteration limit) or broke down: no verdict
            status = "failed"
            msg = (f"failed: IPOPT {why} at a point that leaves '{worst}' at {res[worst]:+.3g} "
                   "(of weight)" + (f", with {', '.join(active)}" if active else "")
                   + "; no trim found, and none shown not to exist. Fix: more iterations "
                   "(max_iter), another start (x0), or check the model near this point.")
    return TrimResult(speed=float(speed), flight_path_angle_deg=gamma_deg, status=status,
                      message=msg, inputs=x, controls=controls_dict(model, x),
                      power_W=float(out["power"]), residuals=res, outputs=out,
                      iterations=iters, time_s=t_total, active_bounds=active, limit=limit,
                      multipliers=multipliers, alternatives=others, mass_props=mass_props,
                      asymmetric=asymmetric, converged=converged)
