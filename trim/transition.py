"""Hover-to-cruise transition by direct collocation (trapezoidal), solved by IPOPT.

Point-mass longitudinal dynamics in the vertical plane. The states are the horizontal and
vertical velocity (u, w) [m/s], the altitude h [m] and the distance x [m]. The flight-path angle
is gamma = atan2(w, u + eps), which is the true angle once the speed exceeds eps = 0.5 m/s; in
hover the wind axes are the body axes rotated by alpha, as in the model. The model's lift L and
drag D (thrust included) give::

    m du/dt = -D cos(gamma) - L sin(gamma)
    m dw/dt = -D sin(gamma) + L cos(gamma) - W
    dh/dt = w,   dx/dt = u

The controls at each node are alpha, tilt-rotor RPM, tilt, elevator and hover-rotor RPM, inside
the model's trusted box. The pitching moment about the cg is zero at every node (trimmed). The
constraints are acceleration magnitude <= a_max, a tilt-rate limit, an altitude band, rest at
the start, and steady level flight at the final speed with the hover rotors stopped (where the
box allows 0 RPM).

Objectives:
- ``"energy"`` (default): the integral of shaft power;
- ``"time"``: the final time;
- ``"mix"``: energy / E_ref + weight * time / T_ref.

The model is evaluated at all nodes at once through the batched bridge. The initial guess comes
from a transition corridor when one is given (the least-power tilt at each speed), otherwise from
trim points along a linear speed ramp.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from vtol_aero.files import write_text

from .model import TrimModel
from .trim_point import mass_properties, solve_trim, trim_residuals

__all__ = ["TransitionResult", "transition"]

G = 9.80665
_EPS = 0.5
LBFGS_HISTORY = 100
COARSE_NODES = 20  # transition(): the mesh-refinement stage's node count
# transition(): the iterations a full solve gets before mesh refinement takes over (converged
# default PIML-A solves at 60 nodes take 65-150)
DIRECT_MAX_ITER = 300
# IPOPT from a previous solution: keep it where it is (IPOPT's defaults push every variable 1 %
# into its bounds and start the barrier at 0.1, which undoes an optimum's active set). On two
# default PIML-A seeds at 60 nodes from their 20-node optima: 103 -> 51 and 456 (not converged)
# -> 118 iterations
START_OPTIONS = {"mu_init": 1e-3, "bound_push": 1e-6, "bound_frac": 1e-6}
# the pitch balance's exact-penalty (elastic) weights, per unit of W c averaged over the nodes,
# on the objective's scale: the first for every solve, the second once more from the same start
# where the first leaves a residual above PITCH_TOL
PITCH_PENALTIES = (100.0, 1e4)
PITCH_TOL = 1e-5  # largest pitching moment about the cg that counts as balanced [W c]


@dataclass
class TransitionResult:
    status: str  # "optimal", "failed", "infeasible"
    message: str
    time: np.ndarray  # (N,) [s]
    u: np.ndarray
    w: np.ndarray
    h: np.ndarray
    x: np.ndarray
    inputs: np.ndarray  # (N, 8) model inputs per node
    power_W: np.ndarray
    energy_J: float
    duration_s: float
    iterations: int = 0
    solve_time_s: float = 0.0
    defects: float = float("nan")  # largest dynamics residual, recomputed outside the optimiser
    max_accel_g: float = float("nan")
    extra: dict = field(default_factory=dict)
    # largest pitching moment about the cg over the nodes, recomputed by the model [W c]
    pitch_residual: float = float("nan")

    @property
    def ok(self) -> bool:
        return self.status == "optimal"

    def to_csv(self, path):
        cols = ["time_s", "u_mps", "w_mps", "h_m", "x_m", "speed_mps", "alpha_deg", "rpm_star",
                "rpm_port", "tilt_star_deg", "tilt_port_deg", "elevator_deg", "rpm_hover",
                "power_W", "status"]
        lines = [",".join(cols)]
        for k in range(len(self.time)):
            x = self.inputs[k]
            lines.append(",".join(f"{v:.6g}" for v in (
                self.time[k], self.u[k], self.w[k], self.h[k], self.x[k], x[0], x[1], x[2], x[3],
                x[4], x[5], x[6], x[7], self.power_W[k])) + f",{self.status}")
        write_text(path, "\n".join(lines) + "\n")


_NODE_OUTPUTS = ("CL", "CD", "Cm", "power")
# the model's 8 inputs from a node's 6 (speed, alpha, tilt-rotor RPM, tilt, elevator, hover RPM):
# the tilt rotors share RPM and tilt, as in the symmetric trim
_SPREAD = np.array([[1, 0, 0, 0, 0, 0], [0, 1, 0, 0, 0, 0], [0, 0, 1, 0, 0, 0], [0, 0, 1, 0, 0, 0],
                    [0, 0, 0, 1, 0, 0], [0, 0, 0, 1, 0, 0], [0, 0, 0, 0, 1, 0], [0, 0, 0, 0, 0, 1]],
                   dtype=float)


NODE_CHUNK = 20  # the node function's compiled block of nodes (see _node_function)


def _node_function(model: TrimModel, n: int):
    """The model at n nodes as one CasADi function of the nodes' 6 inputs, giving only what the
    dynamics need (CL, CD, Cm, power). Six input directions instead of eight make its Jacobian,
    the solve's main cost, a quarter cheaper.

    One JAX function per model, evaluated in blocks of :data:`NODE_CHUNK` nodes: every node
    count (a mesh refinement's 20 and 60 nodes, refine's rounds) runs the same compiled program,
    so the model compiles once, not once per node count. It speculates (the Jacobian with every
    new value): IPOPT asks for the derivatives at nearly every point it evaluates here, so the
    value alone is never compiled."""
    import jax.numpy as jnp

    from .bridge import jax_function

    key = ("transition nodes", n)
    if key not in model.cache:
        if "transition node" not in model.cache:
            idx = jnp.array([model.outputs.index(k) for k in _NODE_OUTPUTS])
            spread = jnp.asarray(_SPREAD)
            pfun = model.pfun

            def node(z, p):
                return pfun(spread @ z, p)[idx]

            model.cache["transition node"] = node
        model.cache[key] = jax_function(
            model.cache["transition node"], 6, batch=n, name=f"{model.name}_transition",
            params=model.params, speculate=True, chunk=NODE_CHUNK,
            persist=model.trace_key and f"{model.trace_key}\ntransition node",
            n_out=len(_NODE_OUTPUTS))
    return model.cache[key]


def _guess(model: TrimModel, n: int, v_final: float, duration: float):
    """Controls along a constant-acceleration speed ramp from quasi-steady trims.

    A steady climb angle with sin(gamma) = a / g asks the model for net forward force m a (and
    lift W cos(gamma), within 1 % of W for a <= 0.15 g), so each trim is nearly the accelerating
    flight the ramp needs. The last point is level, steady, with the hover rotors stopped."""
    a = v_final / duration
    gam = math.asin(min(a / G, 0.5))
    speeds = np.linspace(0.0, v_final, 8)
    ctl = []
    warm = None
    for k, v in enumerate(speeds):
        last = k == len(speeds) - 1
        fixed = {"rpm_hover": max(0.0, model.box["rpm_hover"][0])} if last else None
        r = solve_trim(model, float(v), 0.0 if last else gam, fixed=fixed, x0=warm)
        x = r.inputs
        ctl.append([x[1], x[2], x[4], x[6], x[7]])
        if r.ok:
            warm = {"alpha_deg": x[1], "rpm_tilt": x[2], "tilt_deg": x[4], "elevator_deg": x[6],
                    "rpm_hover": x[7]}
    ctl = np.array(ctl)
    t = np.linspace(0, 1, n)
    ramp = t * v_final
    return ramp, np.stack([np.interp(ramp, speeds, ctl[:, j]) for j in range(5)], axis=1)


def _guess_from_corridor(corr, n: int, v_final: float):
    """Controls along a speed ramp from a corridor: at each of its speeds the least-power
    feasible tilt (speeds with none take the nearest speed's), interpolated to the nodes."""
    cols = []
    for j, v in enumerate(corr.speeds):
        if v > v_final + 1e-9 or not corr.feasible[:, j].any():
            continue
        i = int(np.nanargmin(np.where(corr.feasible[:, j], corr.power_W[:, j], np.inf)))
        cols.append((v, corr.alpha_deg[i, j], corr.rpm_tilt[i, j], corr.tilts[i],
                     corr.elevator_deg[i, j], corr.rpm_hover[i, j]))
    if len(cols) < 2:
        return None
    c = np.array(cols)
    ramp = np.linspace(0, 1, n) * v_final
    return ramp, np.stack([np.interp(ramp, c[:, 0], c[:, j]) for j in range(1, 6)], axis=1)


def _resample(rows, m: int):
    """Rows (n, k) given at n equally spaced nodes, linearly interpolated to m nodes."""
    tau0, tau = np.linspace(0, 1, len(rows)), np.linspace(0, 1, m)
    return np.stack([np.interp(tau, tau0, rows[:, j]) for j in range(rows.shape[1])], axis=1)


def transition(model: TrimModel, v_final: float = 35.0, nodes: int = 60,
               objective: str = "energy", time_weight: float = 1.0, max_accel_g: float = 0.3,
               tilt_rate_deg_s: float = 15.0, altitude_band_m: float = 2.0,
               duration_bounds=(5.0, 120.0), hessian: str = "limited-memory",
               corridor=None, max_time_s: float | None = None,
               ipopt_options: dict | None = None, progress: bool = True,
               coarse_nodes: int | None = COARSE_NODES,
               start: TransitionResult | None = None,
               pitch_penalty: float | None = PITCH_PENALTIES[0],
               control_box=None) -> TransitionResult:
    """Optimal transition from hover to level flight at ``v_final`` [m/s].

    ``corridor`` (a :class:`~trim.corridor_map.CorridorResult` of the same model) gives the initial
    guess: the least-power trimmed tilt at each speed. Without one, the guess comes from trims
    along a constant-acceleration ramp. ``start`` (a previous result, any node count) gives it
    instead: its states, controls and duration interpolated to these nodes.

    With more than ``coarse_nodes`` nodes, a full solve that does not converge within
    :data:`DIRECT_MAX_ITER` iterations is followed by mesh refinement: the problem is solved on
    ``coarse_nodes`` nodes from the same guess, and that optimum, interpolated, starts the full
    problem again (a coarse problem is cheaper per iteration and, on the surrogates measured,
    converges where the full one from a crude guess does not). ``result.extra["stages"]``
    records each stage. ``coarse_nodes=None`` solves the full problem once, with IPOPT's
    iteration limit.

    The pitch balance about the cg is elastic: each node's moment may exceed zero by a slack
    that the objective charges ``pitch_penalty`` per unit of W c (an exact penalty: where the
    weight exceeds the balance's multipliers, a schedule that trims in pitch is the same
    optimum). Where a residual above :data:`PITCH_TOL` is left, the problem is solved again from
    the same start with the weight of ``PITCH_PENALTIES[-1]``; a residual left after that comes
    back as ``infeasible``, naming the nodes and the controls at their limits, with the
    least-violation schedule. ``pitch_penalty=None`` poses the balance as a hard equality
    instead (the form that stalled on the in-plane force's moment, docs/blown_wing.md).

    ``control_box`` = (lo, hi), arrays (nodes, 8) in the model's input units, bounds each node's
    controls inside the model's box, and the inner nodes' forward speed by the speed column (a
    trust region about a previous schedule: what :func:`trim.refine.refine` uses; the port
    columns are ignored).

    ``max_time_s`` caps IPOPT's wall time (over all the solves); a solve that reaches it comes
    back as ``failed`` with IPOPT's status. ``ipopt_options`` are passed to IPOPT over the
    defaults (e.g. ``{"max_iter": 3000}``)."""
    call = dict(locals())  # this call's arguments (a re-solve at a larger pitch penalty)
    if objective not in ("energy", "time", "mix"):
        raise ValueError(f"transition: objective {objective!r}; expected 'energy', 'time' or "
                         "'mix'.")
    lo_v, hi_v = model.box["speed"]
    if not lo_v <= v_final <= hi_v or lo_v > 0:
        return TransitionResult("infeasible", f"final speed {v_final:g} m/s or hover (0 m/s) "
                                f"lies outside the trusted speed range [{lo_v:g}, {hi_v:g}] "
                                "m/s; not solved.", *(np.zeros(0),) * 5, np.zeros((0, 8)),
                                np.zeros(0), math.nan, math.nan)
    n = int(nodes)
    if start is None and coarse_nodes and n > int(coarse_nodes):
        kw = dict(v_final=v_final, objective=objective, time_weight=time_weight,
                  max_accel_g=max_accel_g, tilt_rate_deg_s=tilt_rate_deg_s,
                  altitude_band_m=altitude_band_m, duration_bounds=duration_bounds,
                  hessian=hessian, progress=progress, coarse_nodes=None,
                  pitch_penalty=pitch_penalty, control_box=control_box)
        t_begin = time.perf_counter()

        def left():  # IPOPT seconds left of max_time_s (None: no cap)
            spent = sum(r.solve_time_s for _, r in tries)
            return None if max_time_s is None else max_time_s - spent

        def time_left():
            return left() is None or left() > 1.0

        tries = []
        capped = {"max_iter": DIRECT_MAX_ITER, **(ipopt_options or {})}
        tries.append(("direct", transition(model, nodes=n, corridor=corridor,
                                           max_time_s=max_time_s, ipopt_options=capped, **kw)))
        if not tries[-1][1].ok and time_left():
            kw_c = dict(kw, control_box=None if control_box is None else tuple(
                _resample(np.asarray(b, dtype=float), int(coarse_nodes)) for b in control_box))
            coarse = transition(model, nodes=int(coarse_nodes), corridor=corridor,
                                max_time_s=left(), ipopt_options=ipopt_options, **kw_c)
            tries.append(("coarse", coarse))
            if coarse.ok and time_left():
                tries.append(("from coarse", transition(model, nodes=n, start=coarse,
                                                        max_time_s=left(),
                                                        ipopt_options=ipopt_options, **kw)))
        res = tries[-1][1] if len(tries[-1][1].time) == n else tries[0][1]
        res.extra["stages"] = [{"stage": name, "nodes": len(r.time), "status": r.status,
                                "iterations": r.iterations, "solve_s": r.solve_time_s}
                               for name, r in tries]
        res.extra["total_s"] = time.perf_counter() - t_begin
        res.iterations = sum(r.iterations for _, r in tries)
        res.solve_time_s = sum(r.solve_time_s for _, r in tries)
        return res
    ac = model.aircraft
    mass, w_n = ac.mass.mass, ac.weight
    r = ac.reference
    qs = 0.5 * ac.air.density * r.speed**2 * r.area
    dcg = np.asarray(r.point) - np.asarray(ac.mass.cg)
    lo, hi = model.lo, model.hi
    # control vector per node: alpha, rpm_tilt, tilt, elevator, rpm_hover (box-scaled to [0, 1])
    c_idx = [1, 2, 4, 6, 7]
    c_lo = np.array([lo[1], max(lo[2], lo[3]), max(lo[4], lo[5]), lo[6], lo[7]])
    c_hi = np.array([hi[1], min(hi[2], hi[3]), min(hi[4], hi[5]), hi[6], hi[7]])
    c_w = np.where(c_hi > c_lo, c_hi - c_lo, 1.0)
    opti = ca.Opti()
    U = opti.variable(5, n)  # scaled controls
    S = opti.variable(4, n)  # u/V_f, w/5, h/5, x/1000
    T = opti.variable()
    sc = np.array([max(v_final, 1.0), 5.0, 5.0, 1000.0])
    st = [S[i, :] * sc[i] for i in range(4)]
    u, w, h, xpos = st
    ctl = [c_lo[j] + c_w[j] * U[j, :] for j in range(5)]
    speed = ca.sqrt(u**2 + w**2 + 1e-6)
    gam = ca.atan2(w, u + _EPS)
    t_start = time.perf_counter()
    f = _node_function(model, n)
    t_built = time.perf_counter()
    z = ca.vertcat(speed, *ctl)  # (6, n): what the model sees at each node
    y = ca.reshape(f(ca.vec(z)), len(_NODE_OUTPUTS), n)
    o = {k: y[i, :] for i, k in enumerate(_NODE_OUTPUTS)}
    lift, drag = o["CL"] * qs, o["CD"] * qs
    du = (-drag * ca.cos(gam) - lift * ca.sin(gam)) / mass
    dw = (-drag * ca.sin(gam) + lift * ca.cos(gam) - w_n) / mass
    alpha = ctl[0] * math.pi / 180
    fx = -lift * ca.sin(alpha) + drag * ca.cos(alpha)
    fz = lift * ca.cos(alpha) + drag * ca.sin(alpha)
    m_cg = (o["Cm"] * qs * r.chord + dcg[2] * fx - dcg[0] * fz) / (w_n * r.chord)
    power = o["power"]
    dt = T / (n - 1)
    rates = [du, dw, w, u]
    for i in range(4):
        opti.subject_to((st[i][1:] - st[i][:-1]) / sc[i]
                        == dt / 2 * (rates[i][1:] + rates[i][:-1]) / sc[i])
    if pitch_penalty is None:
        opti.subject_to(m_cg == 0)
        pitch_cost = 0.0
    else:
        s_pitch = opti.variable(1, n)
        opti.subject_to(opti.bounded(-s_pitch, m_cg, s_pitch))
        opti.subject_to(s_pitch >= 0)
        pitch_cost = float(pitch_penalty) * ca.sum2(s_pitch) / n
    opti.subject_to((du**2 + dw**2) / G**2 <= max_accel_g**2)
    tilt_rate = (ctl[2][1:] - ctl[2][:-1]) / dt
    opti.subject_to(opti.bounded(-tilt_rate_deg_s, tilt_rate, tilt_rate_deg_s))
    opti.subject_to(opti.bounded(-altitude_band_m / 5.0, S[2, :], altitude_band_m / 5.0))
    if control_box is None:
        opti.subject_to(opti.bounded(0, ca.vec(U), 1))
    else:
        b_lo, b_hi = (np.asarray(b, dtype=float) for b in control_box)
        if b_lo.shape != (n, 8) or b_hi.shape != (n, 8):
            raise ValueError(f"transition: control_box of shapes {b_lo.shape}, {b_hi.shape}; "
                             f"expected two ({n}, 8) arrays (one row of inputs per node).")
        u_lo = ((b_lo[:, c_idx] - c_lo) / c_w).T.clip(0, 1)  # (5, n), scaled like U
        u_hi = ((b_hi[:, c_idx] - c_lo) / c_w).T.clip(0, 1)
        opti.subject_to(opti.bounded(u_lo, U, np.maximum(u_hi, u_lo)))
        if n > 2:  # the inner nodes' forward speed too (the end nodes are pinned below)
            v_lo, v_hi = b_lo[1:-1, 0] / sc[0], np.maximum(b_hi[1:-1, 0], b_lo[1:-1, 0]) / sc[0]
            opti.subject_to(opti.bounded(v_lo.reshape(1, -1), S[0, 1:-1], v_hi.reshape(1, -1)))
    opti.subject_to(S[0, 0] == 0)
    opti.subject_to(S[1, 0] == 0)
    opti.subject_to(S[2, 0] == 0)
    opti.subject_to(S[3, 0] == 0)
    opti.subject_to(u[n - 1] == v_final)
    opti.subject_to(w[n - 1] == 0)
    opti.subject_to(du[n - 1] == 0)
    opti.subject_to(dw[n - 1] == 0)
    opti.subject_to(S[0, :] >= 0)  # no flying backwards
    if lo[7] <= 0.0:
        opti.subject_to(U[4, n - 1] == (0.0 - c_lo[4]) / c_w[4])
    opti.subject_to(opti.bounded(duration_bounds[0], T, duration_bounds[1]))
    energy = dt / 2 * ca.sum2(power[:-1] + power[1:])
    e_ref = w_n * v_final * 10.0  # J, a scale
    t_ref = v_final / (0.15 * G)
    if objective == "energy":
        J = energy / e_ref
    elif objective == "time":
        J = T / t_ref
    else:
        J = energy / e_ref + time_weight * T / t_ref
    reg = 1e-4 * ca.sumsqr(U[:, 1:] - U[:, :-1])
    opti.minimize(J + reg + pitch_cost)
    # initial guess: a constant-acceleration ramp at the trimmed controls
    t_guess = min(max(v_final / (0.4 * max_accel_g * G), duration_bounds[0]), duration_bounds[1])
    t_g = time.perf_counter()
    if start is not None and len(start.time) >= 2:
        # a previous solution, interpolated to these nodes
        t_guess = float(np.clip(start.duration_s, *duration_bounds))
        states = _resample(np.stack([start.u, start.w, start.h, start.x], axis=1), n)
        for i in range(4):
            opti.set_initial(S[i, :], states[:, i] / sc[i])
        cg = _resample(np.asarray(start.inputs)[:, c_idx], n)
    else:
        guess = _guess_from_corridor(corridor, n, v_final) if corridor is not None else None
        ramp, cg = guess if guess is not None else _guess(model, n, v_final, t_guess)
        tt = np.linspace(0, t_guess, n)
        opti.set_initial(S[0, :], ramp / sc[0])
        opti.set_initial(S[1, :], 0.0)
        opti.set_initial(S[2, :], 0.0)
        opti.set_initial(S[3, :], np.cumsum(np.r_[0, np.diff(tt) * 0.5 * (ramp[1:] + ramp[:-1])])
                         / sc[3])
    t_guess_s = time.perf_counter() - t_g
    opti.set_initial(T, t_guess)
    opti.set_initial(U, ((cg - c_lo) / c_w).T.clip(0, 1))
    opti.solver("ipopt", {"print_time": 0, "error_on_fail": False},
                {"print_level": 0, "sb": "yes", "hessian_approximation": hessian,
                 # a long L-BFGS memory: 276 -> 84 iterations at 60 nodes (benchmarks/
                 # bench_transition.py); IPOPT's default keeps 6 pairs
                 "limited_memory_max_history": LBFGS_HISTORY,
                 "max_iter": 1500, "tol": 1e-6,
                 **({"max_wall_time": float(max_time_s)} if max_time_s else {}),
                 **(START_OPTIONS if start is not None else {}),
                 **(ipopt_options or {})})
    t0 = time.perf_counter()
    used0 = f.usage()
    try:
        val = opti.solve_limited().value
    except RuntimeError as exc:
        text = str(exc)
        if "No such IPOPT option" in text or "Invalid options" in text:
            raise ValueError(f"transition: IPOPT refused ipopt_options={ipopt_options!r} "
                             f"({text.strip().splitlines()[-1].split(': ', 1)[-1]}). Fix: check "
                             "the names and values against IPOPT's option list "
                             "(https://coin-or.github.io/Ipopt/OPTIONS.html).") from None
        val = opti.debug.value  # IPOPT gave up (e.g. infeasible): report the last iterate
    dt_solve = time.perf_counter() - t0
    used1 = f.usage()
    stats = opti.stats()
    model_s = sum(used1["seconds"].values()) - sum(used0["seconds"].values())
    timing = {"build_s": t_built - t_start, "guess_s": t_guess_s, "solve_s": dt_solve,
              "model_s": model_s, "ipopt_and_casadi_s": dt_solve - model_s,
              "model_calls": {k: used1["calls"][k] - used0["calls"][k] for k in used1["calls"]},
              "model_evaluations": {k: used1["evaluations"][k] - used0["evaluations"][k]
                                    for k in used1["evaluations"]}}
    ok = stats.get("success", False)
    Tn = float(val(T))
    Uv = np.atleast_2d(val(U))
    Sv = np.atleast_2d(val(S)) * sc[:, None]
    ctl_v = c_lo[:, None] + c_w[:, None] * Uv
    inp = np.zeros((n, 8))
    inp[:, 0] = np.sqrt(Sv[0] ** 2 + Sv[1] ** 2 + 1e-6)
    for j, i in enumerate(c_idx):
        inp[:, i] = ctl_v[j]
    inp[:, 3] = inp[:, 2]
    inp[:, 5] = inp[:, 4]
    inp = np.clip(inp, lo, hi)
    # recompute the dynamics with the model, outside the optimiser
    outs = np.array([list(model.outputs_at(inp[k]).values()) for k in range(n)])  # one a node
    oi = {k: outs[:, i] for i, k in enumerate(model.outputs)}
    L, D = oi["CL"] * qs, oi["CD"] * qs
    g_ = np.arctan2(Sv[1], Sv[0] + _EPS)
    a_u = (-D * np.cos(g_) - L * np.sin(g_)) / mass
    a_w = (-D * np.sin(g_) + L * np.cos(g_) - w_n) / mass
    h_step = Tn / (n - 1)
    defect = max(
        np.max(np.abs(np.diff(Sv[0]) - h_step / 2 * (a_u[1:] + a_u[:-1]))),
        np.max(np.abs(np.diff(Sv[1]) - h_step / 2 * (a_w[1:] + a_w[:-1]))))
    # the pitch balance at each node, by the trim equations' own residual (trim.trim_point)
    props = mass_properties(ac)
    pitch = np.abs([trim_residuals(ac, dict(zip(model.outputs, outs[k])), inp[k], 0.0,
                                   props)["pitching moment"] for k in range(n)])
    p = oi["power"]
    energy_v = float(h_step / 2 * np.sum(p[1:] + p[:-1]))
    status = "optimal" if ok else "failed"
    msg = (f"{status}: IPOPT {stats.get('return_status')} after {stats.get('iter_count')} "
           f"iterations; {Tn:.1f} s, {energy_v / 1000:.1f} kJ; largest dynamics defect "
           f"{defect:.2e} m/s")
    res = TransitionResult(status, msg, np.linspace(0, Tn, n), Sv[0], Sv[1], Sv[2], Sv[3], inp,
                           p, energy_v, Tn, int(stats.get("iter_count", 0)), dt_solve,
                           float(defect), float(np.max(np.hypot(a_u, a_w)) / G),
                           extra={"timing": timing}, pitch_residual=float(np.max(pitch)))
    if not ok or pitch_penalty is None or res.pitch_residual <= PITCH_TOL:
        return res
    if pitch_penalty < PITCH_PENALTIES[-1]:
        left = None if max_time_s is None else max_time_s - dt_solve
        if left is None or left > 1.0:
            # from this solve's own start, not from its result: a least-cost compromise at the
            # low weight can sit where the balance cannot be restored nearby (one of ten
            # default PIML-A seeds at 40 and 60 nodes: "infeasible" from there, optimal in 92
            # iterations from the guess)
            again = transition(**{**call, "pitch_penalty": PITCH_PENALTIES[-1],
                                  "coarse_nodes": None, "max_time_s": left})
            again.iterations += res.iterations
            again.solve_time_s += res.solve_time_s
            again.extra["pitch_stages"] = [
                {"pitch_penalty": pitch_penalty, "iterations": res.iterations,
                 "pitch_residual": res.pitch_residual},
                {"pitch_penalty": PITCH_PENALTIES[-1], "iterations": again.iterations
                 - res.iterations, "pitch_residual": again.pitch_residual}]
            return again
    res.status = "infeasible"
    res.message = _pitch_message(model, res, pitch) + " " + msg.split(": ", 1)[1]
    return res


def _pitch_message(model: TrimModel, res: TransitionResult, pitch) -> str:
    """Where the least-violation schedule leaves the pitch balance, and what is at its limits."""
    bad = np.flatnonzero(pitch > PITCH_TOL)
    k = int(np.argmax(pitch))
    lo, hi = model.lo, model.hi
    names = {1: ("alpha", " deg"), 2: ("tilt-rotor RPM", ""), 4: ("tilt", " deg"),
             6: ("elevator", " deg"), 7: ("hover-rotor RPM", "")}
    limits = [f"{name} at {res.inputs[k, i]:.0f}" if not unit else
              f"{name} at {res.inputs[k, i]:+.1f}{unit}"
              for i, (name, unit) in names.items()
              if hi[i] > lo[i] and min(res.inputs[k, i] - lo[i], hi[i] - res.inputs[k, i])
              <= 1e-4 * (hi[i] - lo[i])]
    shown = bad[:6]
    where = ", ".join(f"{res.time[j]:.1f} s ({res.inputs[j, 0]:.1f} m/s)" for j in shown)
    return (f"infeasible: the pitch balance cannot be held at {len(bad)} of {len(pitch)} nodes "
            f"(t = {where}{', ...' if len(bad) > len(shown) else ''}): the moment about the cg "
            f"is up to {100 * pitch[k]:.2g} % of W c, at {res.time[k]:.1f} s"
            + (f", with {', '.join(limits)} (box limits)" if limits else "")
            + ". This is the least-violation schedule. Fix: move the cg, give the model more "
            "pitch authority (a wider elevator or alpha range in its trusted box), or lower "
            "--max-accel-g.")
