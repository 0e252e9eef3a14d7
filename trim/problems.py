"""Trim points and the transition corridor, solved by IPOPT through the bridge.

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
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from .bridge import casadi_name, jax_function
from .model import TrimModel

__all__ = ["TrimResult", "solve_trim", "corridor", "CorridorResult", "controls_dict"]

G = 9.80665
_ANGLES = ("alpha_deg", "tilt_star_deg", "tilt_port_deg", "elevator_deg")
# symmetric problem: the tilt rotors share RPM and tilt
_SYM = ("alpha_deg", "rpm_tilt", "tilt_deg", "elevator_deg", "rpm_hover")
_ASYM = ("alpha_deg", "rpm_star", "rpm_port", "tilt_star_deg", "tilt_port_deg", "elevator_deg",
         "rpm_hover")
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
    multipliers: tuple | None = field(default=None, repr=False)  # IPOPT's (lam_x, lam_g)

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


class _TrimNLP:
    """One compiled NLP per (model, symmetric/asymmetric)."""

    def __init__(self, model: TrimModel, asymmetric: bool, hessian: str):
        self.model = model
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
        p = ca.MX.sym("p", 5)  # speed [m/s], gamma [rad], weight [N], cg offset x, z [m]
        parts = [None] * 8
        parts[0] = p[0]
        for j, n in enumerate(self.names):
            for i in self.map[n]:
                parts[i] = self.lo[j] + self.width[j] * u[j]
        x8 = ca.vertcat(*parts)
        f = jax_function(model.fun, 8, name=f"{model.name}_trim")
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
        self.eq = ["lift - W cos(gamma)", "drag + W sin(gamma)", "pitching moment"]
        if asymmetric:
            for k, label, ref_len in (("CY", "side force", None), ("Cl", "rolling moment", r.span),
                                      ("Cn", "yawing moment", r.span)):
                if k in o:
                    val = o[k] * qs * (ref_len or 1.0) / (w * (ref_len or 1.0))
                    g.append(val)
                    self.eq.append(label)
        power = o["power"] / 1000.0
        reg = 1e-4 * ((x8[1] / 10.0) ** 2 + (x8[6] / 10.0) ** 2)
        nlp = {"x": u, "p": p, "f": power + reg, "g": ca.vertcat(*g)}
        opts = {"ipopt.print_level": 0, "print_time": 0, "ipopt.sb": "yes",
                "ipopt.hessian_approximation": hessian, "ipopt.max_iter": 200,
                "ipopt.tol": 1e-8, "ipopt.constr_viol_tol": 1e-9, "error_on_fail": False}
        self._nlp, self._opts = nlp, opts
        self._solvers: dict = {}
        self.solver = self.get_solver(False, None)
        self.n_g = len(g)

    def get_solver(self, warm: bool, max_iter: int | None):
        """IPOPT on this NLP: cold, or warm-started from a neighbour's primal and dual solution,
        optionally with a lower iteration cap (corridor sweeps); built once each."""
        key = (warm, max_iter)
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
                               f"{max_iter or 'x'}")
            self._solvers[key] = ca.nlpsol(name, "ipopt", self._nlp, opts)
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

    def solve(self, speed, gamma, fixed: dict, x0_phys, mass_props, lam=None, max_iter=None):
        lbx = np.zeros(len(self.names))
        ubx = np.ones(len(self.names))
        for n, v in fixed.items():
            j = self.names.index(n)
            lbx[j] = ubx[j] = (v - self.lo[j]) / self.width[j]
        u0 = np.clip((x0_phys - self.lo) / self.width, lbx, ubx)
        t0 = time.perf_counter()
        args = dict(x0=u0, p=[speed, gamma, *mass_props], lbx=lbx, ubx=ubx, lbg=0, ubg=0)
        solver = self.get_solver(lam is not None, max_iter)
        if lam is not None:
            args.update(lam_x0=lam[0], lam_g0=lam[1])
        sol = solver(**args)
        st = dict(solver.stats())
        st["lam"] = (sol["lam_x"].full().ravel(), sol["lam_g"].full().ravel())
        u = np.clip(sol["x"].full().ravel(), lbx, ubx)  # IPOPT relaxes bounds by ~1e-8
        return u, st, time.perf_counter() - t0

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
        m = self.model
        o = m.evaluate(x)
        ac = m.aircraft
        r = ac.reference
        w, dx, dz = mass_props
        qs = 0.5 * ac.air.density * r.speed**2 * r.area
        a = math.radians(x[1])
        lift, drag = o["CL"] * qs, o["CD"] * qs
        fx = -lift * math.sin(a) + drag * math.cos(a)
        fz = lift * math.cos(a) + drag * math.sin(a)
        res = {"lift - W cos(gamma)": lift / w - math.cos(gamma),
               "drag + W sin(gamma)": drag / w + math.sin(gamma),
               "pitching moment": (o["Cm"] * qs * r.chord + dz * fx - dx * fz) / (w * r.chord)}
        if self.asym:
            for k, label in (("CY", "side force"), ("Cl", "rolling moment"),
                             ("Cn", "yawing moment")):
                if k in o:
                    res[label] = o[k] * qs / w
        return res, o


def _nlp(model: TrimModel, asymmetric: bool, hessian: str) -> _TrimNLP:
    key = ("trim", asymmetric, hessian)
    if key not in model.cache:
        model.cache[key] = _TrimNLP(model, asymmetric, hessian)
    return model.cache[key]


def _describe(nlp: _TrimNLP, u, res, fixed=()):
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


def solve_trim(model: TrimModel, speed: float, flight_path_angle: float = 0.0,
               asymmetric: bool = False, fixed: dict | None = None, x0: dict | None = None,
               hessian: str = "limited-memory", tol: float = 1e-6, mass: float | None = None,
               cg=None, max_starts: int | None = None,
               max_iter: int | None = None) -> TrimResult:
    """Least-power steady flight at ``speed`` [m/s] on ``flight_path_angle`` [rad].

    ``fixed`` pins decision variables (``tilt_deg``, ``rpm_hover``, ...; names as in the result's
    controls for the asymmetric problem). ``x0`` gives an initial guess in the same names.
    ``mass`` [kg] and ``cg`` [m, (3,)] override the aircraft file's (the NLP takes them as
    parameters, so a mass / cg sweep reuses one compiled solver). ``max_starts`` limits how many
    initial guesses are tried (``x0`` first, then hover-, transition- and cruise-like ones) and
    ``max_iter`` caps IPOPT's iterations per start (default 200).
    Infeasible requests and speeds outside the trusted box come back as a status, never raise.
    """
    fixed = dict(fixed or {})
    ac = model.aircraft
    m_kg = ac.mass.mass if mass is None else float(mass)
    cg_v = np.asarray(ac.mass.cg if cg is None else cg, dtype=float)
    d = np.asarray(ac.reference.point) - cg_v
    mass_props = (m_kg * G, float(d[0]), float(d[2]))
    gamma_deg = math.degrees(flight_path_angle)
    lo_v, hi_v = model.box["speed"]
    nlp = _nlp(model, asymmetric, hessian)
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
                         tol=tol, mass=mass, cg=cg)
        if sym.ok:
            xs = sym.inputs
            starts.insert(0, np.array([xs[1], xs[2], xs[3], xs[4], xs[5], xs[6], xs[7]]))
    if x0:
        starts.insert(0, np.array([x0.get(n, s) for n, s in zip(nlp.names, starts[0])]))
    lams = [lam0 if (x0 and k == 0) else None for k in range(len(starts))]
    best = None
    iters = 0
    t_total = 0.0
    for start, lam in list(zip(starts, lams))[:max_starts]:
        u, st, dt = nlp.solve(speed, flight_path_angle, fixed, start, mass_props, lam, max_iter)
        iters += int(st.get("iter_count", 0))
        t_total += dt
        x = nlp.inputs(u, speed)
        res, out = nlp.residuals(x, flight_path_angle, mass_props)
        ok = st.get("success", False) and max(abs(v) for v in res.values()) < tol
        cand = (ok, -out["power"] if ok else -max(abs(v) for v in res.values()), u, x, res, out,
                st)
        if best is None or (cand[0], cand[1]) > (best[0], best[1]):
            best = cand
        if ok and x0:
            break  # a warm start that works is kept (corridor sweeps)
    ok, _, u, x, res, out, st = best
    multipliers = st.get("lam")
    active, worst = _describe(nlp, u, res, fixed)
    if ok:
        status = "trimmed"
        msg = f"trimmed: IPOPT {st.get('return_status')}; residuals below {tol:g}"
        limit = ""
    else:
        status = "infeasible" if st.get("return_status") in (
            "Infeasible_Problem_Detected", "Restoration_Failed", "Local_Infeasibility",
            "Solve_Succeeded", "Solved_To_Acceptable_Level",
            "Maximum_Iterations_Exceeded") else "failed"
        limits = sorted({_LIMIT_NAMES[a.split()[0]] for a in active})
        limit = ", ".join(limits) or "no bound active (no trim found)"
        msg = (f"{status}: no steady flight within the trusted box (IPOPT "
               f"{st.get('return_status')}); closest point leaves '{worst}' at "
               f"{res[worst]:+.3g} (of weight)" + (f", with {', '.join(active)}" if active else "")
               + ".")
    return TrimResult(speed=float(speed), flight_path_angle_deg=gamma_deg, status=status,
                      message=msg, inputs=x, controls=controls_dict(model, x),
                      power_W=float(out["power"]), residuals=res, outputs=out,
                      iterations=iters, time_s=t_total, active_bounds=active, limit=limit,
                      multipliers=multipliers)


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

    def to_csv(self, path):
        lines = ["speed_mps,tilt_deg,feasible,power_W,alpha_deg,rpm_tilt,rpm_hover,elevator_deg,"
                 "limit"]
        for i, t in enumerate(self.tilts):
            for j, v in enumerate(self.speeds):
                lines.append(f"{v:g},{t:g},{int(self.feasible[i, j])},{self.power_W[i, j]:.6g},"
                             f"{self.alpha_deg[i, j]:.6g},{self.rpm_tilt[i, j]:.6g},"
                             f"{self.rpm_hover[i, j]:.6g},{self.elevator_deg[i, j]:.6g},"
                             f"\"{self.limit[i, j]}\"")
        with open(path, "w", encoding="utf-8") as fh:
            fh.write("\n".join(lines) + "\n")


def corridor(model: TrimModel, speeds, tilts, hover_rotors: bool = True,
             progress: bool = True) -> CorridorResult:
    """Trimmed level flight on a (tilt, speed) grid: :func:`solve_trim` point by point with the
    model's one compiled trim NLP, warm-started from the neighbouring speed along each tilt row
    (plus one cold guess where that fails).

    ``hover_rotors=False`` keeps the hover rotors stopped (the wing-borne corridor).
    """
    from tqdm.auto import tqdm

    speeds = np.asarray(speeds, dtype=float)
    tilts = np.asarray(tilts, dtype=float)
    shape = (len(tilts), len(speeds))
    feas = np.zeros(shape, bool)
    arrays = {k: np.full(shape, np.nan) for k in ("power", "alpha", "rpm_t", "rpm_h", "elev")}
    limit = np.full(shape, "", dtype=object)
    t0 = time.perf_counter()
    bar = tqdm(total=feas.size, desc=f"corridor {model.name}", disable=not progress)
    for i, tilt in enumerate(tilts):
        warm = None
        for j, v in enumerate(speeds):
            fixed = {"tilt_deg": float(tilt)}
            if not hover_rotors:
                fixed["rpm_hover"] = float(max(0.0, model.box["rpm_hover"][0]))
            # warm start from the neighbour, plus one cold guess if that fails
            # (capped at 60 iterations warm, 100 cold: a feasible trim converges in far fewer,
            # and an infeasible cell would otherwise spend IPOPT's full budget on every start)
            r = solve_trim(model, float(v), fixed=fixed, x0=warm,
                           max_starts=2 if warm else None, max_iter=60 if warm else 100)
            if r.ok:
                feas[i, j] = True
                x = r.inputs
                warm = {"alpha_deg": x[1], "rpm_tilt": x[2], "tilt_deg": x[4],
                        "elevator_deg": x[6], "rpm_hover": x[7], "_multipliers": r.multipliers}
                for key, val in zip(("power", "alpha", "rpm_t", "rpm_h", "elev"),
                                    (r.power_W, x[1], x[2], x[7], x[6])):
                    arrays[key][i, j] = val
            else:
                limit[i, j] = r.limit or r.status
            bar.update()
    bar.close()
    return CorridorResult(speeds, tilts, feas, arrays["power"], arrays["alpha"], arrays["rpm_t"],
                          arrays["rpm_h"], arrays["elev"], limit.astype(str),
                          time.perf_counter() - t0)

