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

The parameters the trim NLP takes work with any model (the low-fidelity one or a surrogate):
``mass`` [kg], ``cg_x`` and ``cg_z`` [m], ``speed`` [m/s] and ``flight_path_angle`` [rad]. With
the low-fidelity model, a surface's geometry too: ``surface.NAME.span_scale``, ``chord_scale``,
``twist_offset_deg``, ``sweep_deg`` and ``dihedral_deg`` (the first three as in
:mod:`vtol_aero.variants`; the lattice is rebuilt inside the derivative,
:class:`vtol_aero.lattice.LatticeBuilder`). A surrogate learned the aircraft it was trained on;
its geometry is not a parameter of it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from .model import TrimModel
from .trim_point import G, TrimResult, trim_nlp

__all__ = ["Sensitivity", "sensitivity", "SENSITIVITY_PARAMETERS", "GEOMETRY_PARAMETERS",
           "geometric_parameter"]

# parameter -> (index in the NLP's parameter vector, d(NLP parameter) / d(user parameter))
SENSITIVITY_PARAMETERS = {"speed": (0, 1.0), "flight_path_angle": (1, 1.0), "mass": (2, G),
                          "cg_x": (3, -1.0), "cg_z": (4, -1.0)}
# Newton steps that polish IPOPT's KKT point before it is differentiated (see sensitivity)
_POLISH_STEPS = 2
_UNITS = {"speed": "m/s", "flight_path_angle": "rad", "mass": "kg", "cg_x": "m", "cg_z": "m"}
# geometric parameters of the low-fidelity model: surface.NAME.<leaf> -> (LatticeBuilder.planform
# keyword, value in the file, d(keyword) / d(parameter), unit)
GEOMETRY_PARAMETERS = {"span_scale": ("span_scale", 1.0, 1.0, "1"),
                       "chord_scale": ("chord_scale", 1.0, 1.0, "1"),
                       "twist_offset_deg": ("twist_offset", 0.0, math.pi / 180, "deg"),
                       "sweep_deg": ("sweep", 0.0, math.pi / 180, "deg"),
                       "dihedral_deg": ("dihedral", 0.0, math.pi / 180, "deg")}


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


def _kkt_function(u, p, f, g, power_kw):
    """A CasADi function of (u, p, lambda) giving the KKT derivatives of min f s.t. g = 0."""
    lam = ca.MX.sym("lam", g.shape[0])
    lag = f + ca.dot(lam, g)
    grad_u = ca.gradient(lag, u)
    return ca.Function(
        "trim_kkt_derivatives", [u, p, lam],
        [ca.jacobian(lag, p), ca.jacobian(grad_u, u), ca.jacobian(g, u),
         ca.jacobian(grad_u, p), ca.jacobian(g, p), ca.jacobian(f, u), ca.jacobian(f, p),
         ca.jacobian(power_kw, u), ca.jacobian(power_kw, p), g])


def _functions(nlp):
    """The KKT derivative function of the NLP's own parameters, built once per NLP."""
    if None not in nlp.sensitivity_functions:
        d = nlp.problem
        nlp.sensitivity_functions[None] = _kkt_function(d["x"], d["p"], d["f"], d["g"],
                                                        nlp.power_kw)
    return nlp.sensitivity_functions[None]


def _geometric_functions(nlp, parameter: str):
    """The derivatives with respect to a geometric parameter s that the KKT system needs, as a
    CasADi function of (u, p, s, lambda): d L/ds, d(grad_u L)/ds, dg/ds, df/ds, d(power)/ds. The
    model enters as y(x, s) = y(x) + (s - s0) y_s(x), with y_s = dy/ds at the file's geometry
    (a JAX forward derivative through the rebuilt lattice): exact in value, first and mixed
    derivatives at s0, which is all these need, and no second derivative through the lattice
    is ever compiled."""
    if parameter not in nlp.sensitivity_functions:
        u = ca.MX.sym("u", len(nlp.names))
        p = ca.MX.sym("p", 6)  # the NLP's parameters
        s = ca.MX.sym("s")  # the geometric one
        ys, s0 = _geometric_slope(nlp.model, parameter)
        f8 = nlp.model_function
        g, power, reg = nlp.equations(lambda x8: f8(x8) + (s - s0) * ys(x8), u, p)
        lam = ca.MX.sym("lam", g.shape[0])
        f = power + reg
        lag = f + ca.dot(lam, g)
        nlp.sensitivity_functions[parameter] = ca.Function(
            "trim_geometric_derivatives", [u, p, s, lam],
            [ca.jacobian(lag, s), ca.jacobian(ca.gradient(lag, u), s), ca.jacobian(g, s),
             ca.jacobian(f, s), ca.jacobian(power, s)])
    return nlp.sensitivity_functions[parameter]


def geometric_parameter(parameter: str):
    """(surface, leaf) of ``surface.NAME.<leaf>`` with a leaf of GEOMETRY_PARAMETERS, else None."""
    from vtol_aero.variants import canonical

    parts = canonical(parameter).split(".")
    if len(parts) == 3 and parts[0] == "surface" and parts[2] in GEOMETRY_PARAMETERS:
        return parts[1], parts[2]
    return None


def _geometric_slope(model: TrimModel, parameter: str):
    """(dy/ds as a CasADi function of the 8 inputs, s at the file's geometry): the low-fidelity
    model's outputs differentiated in the geometric parameter s, through its lattice rebuilt
    from the changed sections in JAX."""
    import jax
    import jax.numpy as jnp

    from vtol_aero.lattice import LatticeBuilder
    from vtol_aero.model import LowFidelityModel
    from vtol_aero.paper import OUTPUTS, paper_function

    from .bridge import jax_function

    surface, leaf = geometric_parameter(parameter)
    kw, s0, per, _ = GEOMETRY_PARAMETERS[leaf]
    inplane = len(model.origin) > 2 and bool(model.origin[2])  # TrimModel.lowfi's option
    lowfi = LowFidelityModel(model.aircraft, inplane_force=inplane)
    b = LatticeBuilder(model.aircraft)
    idx = jnp.asarray([OUTPUTS.index(o) for o in model.outputs])

    # the lattice and its derivative in s, once: the lattice does not depend on the inputs, so
    # the slope is the model's derivative along that tangent (the chain rule, the same numbers
    # to round-off) and its program holds no influence matrix or factorisation to differentiate
    # (on the default aircraft it compiled in 13 s against 19.5 s with the rebuild inside)
    vl0, dvl = jax.jit(lambda s: jax.jvp(
        lambda s: b.lattice(b.planform(surface, **{kw: s * per})), (s,),
        (jnp.asarray(1.0),)))(jnp.asarray(s0, dtype=float))

    def slope(x):
        return jax.jvp(lambda vl: paper_function(lowfi.with_lattice(vl))(x)[idx], (vl0,),
                       (dvl,))[1]

    # speculate: the KKT derivatives ask for the slope's value and its Jacobian at the same
    # point, and the Jacobian's pass gives both, so only that program is compiled
    return jax_function(slope, 8, name=f"{model.name}_{surface}_{leaf}_slope",
                        speculate=True), s0


def sensitivity(model: TrimModel, result: TrimResult, parameter: str,
                bound_tol: float = 1e-4) -> Sensitivity:
    """Derivatives of the trimmed power and controls of ``result`` (from :func:`solve_trim` with
    ``model``) with respect to ``parameter``: one of ``mass``, ``cg_x``, ``cg_z``, ``speed``,
    ``flight_path_angle``, or with the low-fidelity model ``surface.NAME.span_scale``,
    ``chord_scale``, ``twist_offset_deg``, ``sweep_deg``, ``dihedral_deg``. Controls within
    ``bound_tol`` (a fraction of their range) of a bound are held there. Where the derivative
    does not exist (a trim on an edge of the feasible set) the result has ``status =
    "degenerate"``, NaN slopes and a message. Raises ValueError for a result without a trim or
    an unknown parameter."""
    geo = geometric_parameter(parameter)
    if parameter not in SENSITIVITY_PARAMETERS and geo is None:
        raise ValueError(f"sensitivity: parameter {parameter!r}; expected one of "
                         f"{list(SENSITIVITY_PARAMETERS)} (the trim NLP's parameters) or, with "
                         "the low-fidelity model, surface.NAME." + "|".join(GEOMETRY_PARAMETERS)
                         + ".")
    if geo is not None:
        if not (model.origin and model.origin[0] == "lowfi"):
            raise ValueError(f"sensitivity: {parameter!r} is the aircraft's geometry; the "
                             f"{model.name} model learned one aircraft and has no geometry to "
                             "change. Fix: use the low-fidelity model (trim.TrimModel.lowfi), "
                             "or mass and cg, which any model has.")
        names = [s.name for s in model.aircraft.surfaces]
        if geo[0] not in names:
            raise ValueError(f"sensitivity: {parameter!r}: no surface {geo[0]!r}; the aircraft "
                             f"has {names}.")
    if not result.ok:
        raise ValueError(f"sensitivity: the result at {result.speed:g} m/s is "
                         f"{result.status!r}; a derivative needs a trim. Fix: pass a trimmed "
                         "result.")
    if not result.converged:
        raise ValueError(f"sensitivity: the trim at {result.speed:g} m/s is not converged "
                         "(IPOPT stopped at its iteration limit), so its multipliers are not "
                         "a KKT point's and the derivative would be wrong. Fix: solve it again "
                         "with a larger max_iter.")
    if result.multipliers is None or result.mass_props is None:
        raise ValueError("sensitivity: the result carries no multipliers or mass properties. "
                         "Fix: pass a result of trim.solve_trim.")
    nlp = trim_nlp(model, result.asymmetric, "limited-memory", False)
    x = np.asarray(result.inputs, dtype=float)
    u = np.array([(x[nlp.map[n][0]] - nlp.lo[j]) / nlp.width[j] for j, n in enumerate(nlp.names)])
    p = np.array([result.speed, math.radians(result.flight_path_angle_deg), *result.mass_props,
                  0.0])
    lam = np.asarray(result.multipliers[1], dtype=float)[: nlp.n_g]

    def run(fn, *args):
        return [np.asarray(v.full() if hasattr(v, "full") else v, dtype=float)
                for v in fn(*args)]

    kkt = _functions(nlp)
    lp, h, a, lup, gp, fu, fp, pu, pp, g = run(kkt, u, p, lam)
    # free controls: not at a bound and not fixed (a zero-width range)
    free = np.array([nlp.width[j] > 0 and nlp.hi[j] > nlp.lo[j] and bound_tol < u[j]
                     < 1 - bound_tol for j in range(len(u))])
    # IPOPT stops within its tolerance of the KKT point, and where a multiplier is small next to
    # the others (the pitch balance's), that leaves it 1e-4 off: as far as the envelope
    # theorem's check below allows. Newton steps on the KKT conditions in the free controls
    # polish the point and its multipliers (quadratically; the trim moves by about 1e-8).
    for _ in range(_POLISH_STEPS):
        nf = int(free.sum())
        if not nf or np.linalg.matrix_rank(a[:, free]) < a.shape[0]:
            break  # no unique multipliers: the degenerate case, reported below
        ng = a.shape[0]
        kkt_matrix = np.block([[h[np.ix_(free, free)], a[:, free].T],
                               [a[:, free], np.zeros((ng, ng))]])
        rhs = -np.r_[fu[0, free] + lam @ a[:, free], g.ravel()]
        try:
            step = np.linalg.solve(kkt_matrix, rhs)
        except np.linalg.LinAlgError:
            break  # a singular KKT matrix: reported below as it stands
        if not np.all(np.isfinite(step)) or np.max(np.abs(step[:nf])) > 1e-4:
            break  # not near a KKT point: keep IPOPT's
        u = u.copy()
        u[free] += step[:nf]
        lam = lam + step[nf:]
        lp, h, a, lup, gp, fu, fp, pu, pp, g = run(kkt, u, p, lam)
    if geo is None:
        idx, scale = SENSITIVITY_PARAMETERS[parameter]
        unit = _UNITS[parameter]
    else:  # the geometric parameter's columns, appended as parameter 6
        _, value, _, unit = GEOMETRY_PARAMETERS[geo[1]]
        cols = run(_geometric_functions(nlp, f"surface.{geo[0]}.{geo[1]}"), u, p, value, lam)
        lp, lup, gp, fp, pp = (np.concatenate([m, c.reshape(m.shape[0], 1)], axis=1)
                               for m, c in zip((lp, lup, gp, fp, pp), cols, strict=True))
        idx, scale = 6, 1.0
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
        return Sensitivity(parameter, unit, math.nan,
                           {n: math.nan for n in nlp.names}, held, math.nan,
                           status="degenerate",
                           message=f"no derivative at this trim: the free controls "
                                   f"{[n for j, n in enumerate(nlp.names) if free[j]]} move "
                                   f"{rank} of the {ng} trim equations independently (the "
                                   "trim lies on an edge or kink of the feasible set, where "
                                   "the derivative is one-sided or does not exist). Fix: use "
                                   "a one-sided difference of two trims.")
    return Sensitivity(parameter, unit, float(dpower), controls, held,
                       float(1000.0 * d_objective))
