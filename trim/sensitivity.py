"""Design gradients through trim: how the least-power trim moves with a parameter of its NLP.

At a trim (a local optimum of ``min P(u; p)`` subject to ``g(u; p) = 0`` and bounds on ``u``),
IPOPT's multipliers ``lambda`` make the Lagrangian ``L = P + lambda' g`` stationary in the free
controls. Two results of the implicit function theorem on these KKT conditions follow
(Fiacco 1976; Nocedal & Wright, *Numerical Optimization*, 2nd ed., sec. 12.8):

- the optimal objective's derivative is the Lagrangian's partial derivative, ``dJ*/dp = dL/dp``
  (the envelope theorem: no second derivative needed); the objective is the power plus a tiny
  regularisation of alpha and the elevator, so the power's own slope comes from the next item,
  and the two are checked against each other;
- the controls' derivatives solve the KKT system restricted to the controls not at a bound::

      [ H_FF  A_F' ] [ du_F    ]     [ d2L/du_F dp ]
      [ A_F   0    ] [ dlambda ] = - [ dg/dp       ]

  with ``H`` the Hessian of the Lagrangian and ``A`` the constraints' Jacobian in the controls.
  Controls at a bound stay there (a strictly active bound does not move for a small change).

The parameters are those the trim NLP takes, so this works with any model (the low-fidelity one
or a surrogate): ``mass`` [kg], ``cg_x`` and ``cg_z`` [m], ``speed`` [m/s] and
``flight_path_angle`` [rad]. A geometric parameter (a span, a chord) is not an NLP parameter; its
derivative needs the lattice built in JAX (not yet; see docs/optimisation.md).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from .model import TrimModel
from .trim_point import G, TrimResult, trim_nlp

__all__ = ["Sensitivity", "sensitivity", "SENSITIVITY_PARAMETERS"]

# parameter -> (index in the NLP's parameter vector, d(NLP parameter) / d(user parameter))
SENSITIVITY_PARAMETERS = {"speed": (0, 1.0), "flight_path_angle": (1, 1.0), "mass": (2, G),
                          "cg_x": (3, -1.0), "cg_z": (4, -1.0)}
_UNITS = {"speed": "m/s", "flight_path_angle": "rad", "mass": "kg", "cg_x": "m", "cg_z": "m"}


@dataclass
class Sensitivity:
    parameter: str
    unit: str
    power_W: float  # d(trimmed power) / d(parameter) [W per unit]
    controls: dict  # control name -> d(control) / d(parameter) [its unit per unit]
    at_bounds: list = field(default_factory=list)  # controls held at a bound (derivative 0)
    # the envelope theorem's slope of the objective (power plus its tiny regularisation), in W:
    # a check on power_W, which comes through the controls' derivatives
    objective_W: float = math.nan
    status: str = "ok"  # or "degenerate": no derivative here (see message)
    message: str = ""

    @property
    def ok(self) -> bool:
        return self.status == "ok"

    def __str__(self) -> str:
        if not self.ok:
            return f"d(power)/d({self.parameter}): {self.message}"
        ctl = ", ".join(f"d{k} = {v:+.4g}" for k, v in self.controls.items())
        held = f" (at a bound: {', '.join(self.at_bounds)})" if self.at_bounds else ""
        return (f"d(power)/d({self.parameter}) = {self.power_W:+.5g} W per {self.unit}; per "
                f"{self.unit}: {ctl}{held}")


def _functions(nlp):
    """CasADi functions of (u, p, lambda) for the KKT derivatives, built once per NLP."""
    if nlp.sensitivity_functions is None:
        d = nlp.problem
        u, p, f, g = d["x"], d["p"], d["f"], d["g"]
        lam = ca.MX.sym("lam", g.shape[0])
        lag = f + ca.dot(lam, g)
        grad_u = ca.gradient(lag, u)
        nlp.sensitivity_functions = ca.Function(
            "trim_kkt_derivatives", [u, p, lam],
            [ca.jacobian(lag, p), ca.jacobian(grad_u, u), ca.jacobian(g, u),
             ca.jacobian(grad_u, p), ca.jacobian(g, p), ca.jacobian(f, u), ca.jacobian(f, p),
             ca.jacobian(nlp.power_kw, u), ca.jacobian(nlp.power_kw, p)])
    return nlp.sensitivity_functions


def sensitivity(model: TrimModel, result: TrimResult, parameter: str,
                bound_tol: float = 1e-4) -> Sensitivity:
    """Derivatives of the trimmed power and controls of ``result`` (from :func:`solve_trim` with
    ``model``) with respect to ``parameter``: one of ``mass``, ``cg_x``, ``cg_z``, ``speed``,
    ``flight_path_angle``. Controls within ``bound_tol`` (a fraction of their range) of a bound
    are held there. Where the derivative does not exist (a trim on an edge of the feasible set)
    the result has ``status = "degenerate"``, NaN slopes and a message. Raises ValueError for a
    result without a trim or an unknown parameter."""
    if parameter not in SENSITIVITY_PARAMETERS:
        raise ValueError(f"sensitivity: parameter {parameter!r}; expected one of "
                         f"{list(SENSITIVITY_PARAMETERS)} (the trim NLP's parameters). A "
                         "geometric parameter needs the lattice built in JAX (not yet).")
    if not result.ok:
        raise ValueError(f"sensitivity: the result at {result.speed:g} m/s is "
                         f"{result.status!r}; a derivative needs a trim. Fix: pass a trimmed "
                         "result.")
    if result.multipliers is None or result.mass_props is None:
        raise ValueError("sensitivity: the result carries no multipliers or mass properties. "
                         "Fix: pass a result of trim.solve_trim.")
    nlp = trim_nlp(model, result.asymmetric, "limited-memory", False)
    idx, scale = SENSITIVITY_PARAMETERS[parameter]
    x = np.asarray(result.inputs, dtype=float)
    u = np.array([(x[nlp.map[n][0]] - nlp.lo[j]) / nlp.width[j] for j, n in enumerate(nlp.names)])
    p = np.array([result.speed, math.radians(result.flight_path_angle_deg), *result.mass_props,
                  0.0])
    lam = np.asarray(result.multipliers[1], dtype=float)[: nlp.n_g]
    lp, h, a, lup, gp, fu, fp, pu, pp = (
        np.asarray(v.full() if hasattr(v, "full") else v, dtype=float)
        for v in _functions(nlp)(u, p, lam))
    # free controls: not at a bound and not fixed (a zero-width range)
    free = np.array([nlp.width[j] > 0 and nlp.hi[j] > nlp.lo[j] and bound_tol < u[j]
                     < 1 - bound_tol for j in range(len(u))])
    nf, ng = int(free.sum()), a.shape[0]
    du = np.zeros(len(u))
    solved = nf == 0
    if nf:
        kkt = np.block([[h[np.ix_(free, free)], a[:, free].T], [a[:, free], np.zeros((ng, ng))]])
        rhs = -np.r_[lup[free, idx], gp[:, idx]]
        sol, *_ = np.linalg.lstsq(kkt, rhs, rcond=None)
        du[free] = sol[:nf]
        solved = np.linalg.norm(kkt @ sol - rhs) <= 1e-8 * max(np.linalg.norm(rhs), 1e-12) + 1e-12
    # The objective is the power in kW plus a tiny regularisation of alpha and the elevator.
    # The envelope theorem gives the objective's slope; the controls' derivatives give it too,
    # and the power's own slope (what is reported): d P / d p = P_u du/dp + P_p.
    d_objective = lp[0, idx] * scale
    through = (fu[0] @ du + fp[0, idx]) * scale
    dpower = 1000.0 * (pu[0] @ du + pp[0, idx]) * scale
    controls = {n: float(nlp.width[j] * du[j] * scale) for j, n in enumerate(nlp.names)}
    held = [n for j, n in enumerate(nlp.names) if not free[j] and nlp.hi[j] > nlp.lo[j]]
    # Where the free controls cannot move every trim equation (in hover, alpha and the elevator
    # act on nothing, and a stopped rotor's tilt does nothing), the multipliers are not unique
    # and the KKT system may have no solution: the trim sits on a kink or an edge of the
    # feasible set, and the derivative does not exist (or is one-sided). The two ways to the
    # power's slope, the envelope theorem and the controls' derivatives, then disagree.
    agree = abs(d_objective - through) <= 1e-4 * max(abs(d_objective), abs(through)) + 1e-9
    if not (solved and agree):
        rank = int(np.linalg.matrix_rank(a[:, free])) if nf else 0
        return Sensitivity(parameter, _UNITS[parameter], math.nan,
                           {n: math.nan for n in nlp.names}, held, math.nan,
                           status="degenerate",
                           message=f"no derivative at this trim: the free controls "
                                   f"{[n for j, n in enumerate(nlp.names) if free[j]]} move "
                                   f"{rank} of the {ng} trim equations independently (the "
                                   "trim lies on an edge or kink of the feasible set, where "
                                   "the derivative is one-sided or does not exist). Fix: use "
                                   "a one-sided difference of two trims.")
    return Sensitivity(parameter, _UNITS[parameter], float(dpower), controls, held,
                       float(1000.0 * d_objective))
