"""The paper's input interface on the default aircraft (Oddiraju et al., AIAA Aviation 2023).

Inputs, in user units and in this order (hover-rotor RPM is an optional 8th, default 5000 as in the
paper's data)::

    speed [m/s], alpha [deg], rpm_star, rpm_port [RPM], tilt_star, tilt_port [deg], elevator [deg],
    rpm_hover [RPM]

:func:`paper_function` returns a pure, jittable map from that vector to the chosen outputs, so
``jax.jacfwd`` of it is the Jacobian with respect to the paper's inputs.
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp

from .model import COEFFICIENTS, RPM_TO_RAD_S, InputError, LowFidelityModel, OperatingPoint

__all__ = ["PAPER_INPUTS", "PAPER_OUTPUTS", "OUTPUTS", "PAPER_BOUNDS", "paper_operating_point",
           "paper_function", "paper_indices", "PaperIndices"]

PAPER_INPUTS = ("speed", "alpha_deg", "rpm_star", "rpm_port", "tilt_star_deg", "tilt_port_deg",
                "elevator_deg", "rpm_hover")
PAPER_OUTPUTS = ("CL", "CD", "Cl", "Cm")
OUTPUTS = COEFFICIENTS + ("power",)
# the paper's sampling box (Table 1); rpm_hover fixed at 5000 there
PAPER_BOUNDS = {"speed": (0.0, 45.0), "alpha_deg": (-15.0, 15.0), "rpm_star": (4000.0, 10000.0),
                "rpm_port": (4000.0, 10000.0), "tilt_star_deg": (0.0, 110.0),
                "tilt_port_deg": (0.0, 110.0), "elevator_deg": (-15.0, 15.0),
                "rpm_hover": (5000.0, 5000.0)}
DEFAULT_HOVER_RPM = 5000.0


class PaperIndices(NamedTuple):
    """Where the paper's inputs land in a model's rotor and control arrays."""

    star: int  # the starboard tilt rotor
    port: int  # the port tilt rotor
    hover: list[int]  # the rotors of group 'hover'
    elevator: int  # the control 'elevator'


def paper_indices(model: LowFidelityModel) -> PaperIndices:
    """The rotor and control indices of the paper's inputs on ``model``'s aircraft; a clear error
    when the aircraft lacks the rotors 'star' and 'port', the group 'hover' or the control
    'elevator'."""
    ac = model.aircraft
    names = ac.rotor_names
    missing = [n for n in ("star", "port") if n not in names]
    if missing or "hover" not in ac.groups or "elevator" not in ac.control_names:
        raise InputError(
            f"paper interface: aircraft '{ac.name}' lacks "
            f"{missing or ('group hover' if 'hover' not in ac.groups else 'control elevator')}. "
            "Expected rotors 'star' and 'port', a rotor group 'hover' and a control 'elevator' "
            "(as on the default aircraft). Fix: use the general operating_point() interface.")
    hover = [names.index(n) for n in ac.groups["hover"]]
    return PaperIndices(names.index("star"), names.index("port"), hover,
                        ac.control_names.index("elevator"))


def paper_operating_point(model: LowFidelityModel, x) -> OperatingPoint:
    """Map a (7,) or (8,) input vector in user units to an :class:`OperatingPoint` (pure JAX)."""
    x = jnp.asarray(x, dtype=float)
    if x.shape[-1] not in (7, 8):
        raise InputError(f"paper interface: got an input vector of length {x.shape[-1]}, expected "
                         f"7 or 8 ({', '.join(PAPER_INPUTS)}). Fix: pass them in that order.")
    i_s, i_p, hover, i_e = paper_indices(model)
    rpm_hover = x[7] if x.shape[-1] == 8 else DEFAULT_HOVER_RPM
    n_r = model.n_rotors
    omega = jnp.zeros(n_r).at[i_s].set(x[2]).at[i_p].set(x[3])
    omega = omega.at[jnp.array(hover)].set(rpm_hover) * RPM_TO_RAD_S
    tilt = jnp.zeros(n_r).at[i_s].set(jnp.deg2rad(x[4])).at[i_p].set(jnp.deg2rad(x[5]))
    defl = jnp.zeros(model.n_controls).at[i_e].set(jnp.deg2rad(x[6]))
    return OperatingPoint(x[0], jnp.deg2rad(x[1]), jnp.asarray(0.0), omega, tilt, defl)


def paper_function(model: LowFidelityModel, outputs=OUTPUTS, basis: str = "ref"):
    """A pure function ``f(x) -> y`` from the paper's inputs to ``outputs``.

    ``basis="ref"`` gives coefficients on the fixed q_ref (finite in hover, the default);
    ``"freestream"`` on 1/2 rho V^2 (NaN at V = 0). ``"power"`` is total shaft power [W].
    """
    if basis not in ("ref", "freestream"):
        raise InputError(f"paper interface: basis = {basis!r}, expected 'ref' or 'freestream'.")
    bad = [o for o in outputs if o not in OUTPUTS]
    if bad:
        raise InputError(f"paper interface: unknown output {bad[0]!r}; expected some of "
                         f"{list(OUTPUTS)}.")
    idx = [COEFFICIENTS.index(o) if o != "power" else -1 for o in outputs]
    paper_indices(model)

    def f(x):
        loads = model(paper_operating_point(model, x))
        c = loads.coefficients_ref if basis == "ref" else loads.coefficients
        return jnp.stack([loads.power if i < 0 else c[i] for i in idx])

    return f
