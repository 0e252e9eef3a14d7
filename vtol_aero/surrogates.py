"""Surrogates on the paper's 8 inputs: low-fidelity, ANN, PIML-A and PIML-B (one interface).

Every surrogate is an ``equinox.Module`` whose ``__call__(x)`` maps one input vector (8,) in user
units (``vtol_aero.paper.PAPER_INPUTS``) to its outputs (k,) (``output_names``, by default
``CL CD CY Cl Cm Cn power`` with coefficients on q_ref). It is a pure JAX function of its inputs
and parameters: ``jax.jit``, ``jax.vmap`` and ``jax.jacfwd`` apply.

* ``LowFiSurrogate``: the physics core as it is.
* ``ANN``: a plain network (paper: 4 hidden layers of 150).
* ``PimlA``: a transfer network maps the inputs to speed', alpha', elevator' and the disk-averaged
  axial and tangential induced velocities of the starboard, port and (shared) hover rotors; these
  replace the propeller solver. Rotor thrust and torque then follow from blade-element theory at
  that inflow (``vtol_aero.bemt.blade_element_loads``: uniform axial inflow, free-vortex swirl,
  the blade's own section polar, no iteration; within about 2 % of the solver when fed the
  solver's own averages), the airframe stage runs on them, and output-correction layers adjust
  its outputs (paper: 6 hidden layers of 200).
* ``PimlB``: the propeller solver stays; a network corrects its induced velocities before the
  airframe stage; no output correction.
* ``LowFiGP``: the physics core plus a Gaussian-process discrepancy per output, fitted to the
  training rows by maximum marginal likelihood (Kennedy and O'Hagan 2001; ``vtol_aero.gp``);
  no network.

Networks see inputs normalised with the training data's mean and spread; their outputs are
scaled so that an untrained (zero) output means "no change" and one unit is one training-data
standard deviation.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .bemt import blade_element_loads
from .model import COEFFICIENTS, LowFidelityModel, OperatingPoint, RotorState
from .paper import OUTPUTS, PAPER_INPUTS, paper_indices, paper_operating_point

__all__ = ["SurrogateConfig", "Surrogate", "LowFiSurrogate", "ANN", "PimlA", "PimlB", "LowFiGP",
           "build", "KINDS", "Normaliser"]

KINDS = ("lowfi", "ann", "piml-a", "piml-b", "lowfi-gp")
ACTIVATIONS = {"tanh": jnp.tanh, "relu": jax.nn.relu, "gelu": jax.nn.gelu,
               "softplus": jax.nn.softplus, "silu": jax.nn.silu}
# (width, depth) of the main network by kind; PIML-A's chosen by cross-validation (see above)
DEFAULT_NETWORK = {"ann": (150, 4), "piml-b": (200, 6), "piml-a": (64, 3)}
TRANSFER = ("speed", "alpha", "elevator", "va_star", "vt_star", "va_port", "vt_port", "va_hover",
            "vt_hover")


@dataclass(frozen=True)
class SurrogateConfig:
    """Architecture. The defaults are the paper's, except PIML-A's transfer network: 3 x 64, the
    setting that 3-fold cross-validation on the bundled trim data's training rows selected over
    the paper's 6 x 200 (``benchmarks/select_regularisation.py``; pass width=200, depth=6 for
    the paper's)."""

    kind: str = "piml-a"
    outputs: tuple[str, ...] = OUTPUTS
    width: int | None = None  # PIML-A 64, PIML-B 200 (paper: 200), ANN 150 (paper)
    depth: int | None = None  # hidden layers: PIML-A 3, PIML-B 6 (paper: 6), ANN 4 (paper)
    activation: str = "tanh"
    correction_width: int = 64  # PIML-A's output-correction layers
    correction_depth: int = 2
    extra: dict = field(default_factory=dict)

    def resolved(self) -> SurrogateConfig:
        from .model import InputError

        if self.kind not in KINDS:
            raise InputError(f"surrogate kind {self.kind!r}: expected one of {list(KINDS)}.")
        if self.activation not in ACTIVATIONS:
            raise InputError(f"activation {self.activation!r}: expected one of "
                             f"{list(ACTIVATIONS)}.")
        bad = [o for o in self.outputs if o not in OUTPUTS]
        if bad or not self.outputs:
            raise InputError(f"outputs {list(self.outputs)}: expected a non-empty subset of "
                             f"{list(OUTPUTS)}.")
        width, depth = DEFAULT_NETWORK.get(self.kind, (200, 6))
        return SurrogateConfig(
            kind=self.kind, outputs=tuple(self.outputs),
            width=self.width or width, depth=self.depth or depth,
            activation=self.activation, correction_width=self.correction_width,
            correction_depth=self.correction_depth, extra=dict(self.extra))

    def to_json(self) -> dict:
        return {"kind": self.kind, "outputs": list(self.outputs), "width": self.width,
                "depth": self.depth, "activation": self.activation,
                "correction_width": self.correction_width,
                "correction_depth": self.correction_depth}


class Normaliser(eqx.Module):
    mean: jax.Array
    std: jax.Array

    @staticmethod
    def fit(x, floor: float = 1e-8) -> Normaliser:
        x = np.asarray(x, dtype=float)
        std = x.std(axis=0)
        # a constant column (hover RPM fixed at 5000 in the paper's data) maps to 0
        return Normaliser(jnp.asarray(x.mean(axis=0)), jnp.asarray(np.where(std > floor, std,
                                                                             1.0)))

    def __call__(self, x):
        return (x - self.mean) / self.std

    def inverse(self, z):
        return self.mean + self.std * z


def _mlp(n_in, n_out, width, depth, activation, key, zero_last=False):
    def make(k):
        return eqx.nn.MLP(n_in, n_out, width, depth, activation=ACTIVATIONS[activation], key=k)

    if key is None:
        # a skeleton whose arrays a saved model replaces: shapes only, zeros, no random draws
        # (each eager draw compiles on its own: about 1.4 s of every load of a PIML-A), and
        # numpy zeros (jnp.zeros compiles a broadcast per shape: 9 of them, 0.25 s a load)
        shapes = eqx.filter_eval_shape(make, jax.random.PRNGKey(0))
        return jax.tree.map(lambda a: np.zeros(a.shape, a.dtype)
                            if isinstance(a, jax.ShapeDtypeStruct) else a, shapes)
    net = make(key)
    if zero_last:  # starts as "no correction"
        last = net.layers[-1]
        net = eqx.tree_at(lambda m: (m.layers[-1].weight, m.layers[-1].bias), net,
                          (jnp.zeros_like(last.weight), jnp.zeros_like(last.bias)))
    return net


def _outputs(loads, power, names):
    idx = [COEFFICIENTS.index(o) if o != "power" else -1 for o in names]
    return jnp.stack([power if i < 0 else loads.coefficients_ref[i] for i in idx])


class Surrogate(eqx.Module):
    """Common fields: input and output normalisation (from training data only)."""

    x_norm: Normaliser
    y_norm: Normaliser
    config: SurrogateConfig = eqx.field(static=True)

    @property
    def kind(self) -> str:
        return self.config.kind

    @property
    def output_names(self) -> tuple[str, ...]:
        return self.config.outputs

    @property
    def input_names(self) -> tuple[str, ...]:
        return PAPER_INPUTS

    def physics(self):
        return None

    def trainable(self):
        """The pytree of parameters that training updates (a filter over this module)."""
        return jax.tree.map(lambda _: False, self)

    def batch(self, x):
        """Outputs at rows x (m, 8), in one compiled call."""
        return batched(self, jnp.asarray(x, dtype=float))

    def learned_split(self):
        """``(f, p)`` with ``f(x, p) == self(x)``: this surrogate as a function of its learned
        arrays ``p`` (a tuple: weights, calibration, normalisers); the physics stays a constant of
        ``f``.
        A program compiled from ``f`` takes ``p`` as an argument, so it is the same program for
        every surrogate of the same structure (another training seed): JAX's persistent
        compilation cache then serves them all from one compile."""
        spec = jax.tree.map(eqx.is_array, self)
        if isinstance(getattr(self, "model", None), LowFidelityModel):
            spec = eqx.tree_at(lambda m: m.model, spec,
                               replace=jax.tree.map(lambda _: False, self.model))
        arrays, static = eqx.partition(self, spec)
        # a flat tuple of arrays, which a compiled call flattens in C++; the partitioned module
        # itself would be flattened in Python at every call, through every (None) field of the
        # physics. Measured in one process: PIML-A's point + Jacobian within 2 % of the program
        # with the weights as constants
        leaves, treedef = jax.tree.flatten(arrays)

        def f(x, p):
            return eqx.combine(jax.tree.unflatten(treedef, p), static)(x)

        return f, tuple(leaves)


@eqx.filter_jit
def batched(model, x):
    """``vmap(model)(x)`` compiled once per model structure and row count; its arrays are
    arguments. (Run eagerly, vmap dispatches the physics op by op: the low-fidelity model took
    13.6 s for 5 rows that way, against 2.7 s to compile and 5 ms to run.)"""
    return jax.vmap(model)(x)


class LowFiSurrogate(Surrogate):
    model: LowFidelityModel

    def __call__(self, x):
        op = paper_operating_point(self.model, x)
        loads = self.model(op)
        return _outputs(loads, loads.power, self.output_names)

    def physics(self):
        return self.model


class ANN(Surrogate):
    net: eqx.nn.MLP

    def __call__(self, x):
        return self.y_norm.inverse(self.net(self.x_norm(x)))

    def trainable(self):
        f = jax.tree.map(lambda _: False, self)
        return eqx.tree_at(lambda m: m.net, f, replace=jax.tree.map(eqx.is_array, self.net))


class _Physics(Surrogate):
    model: LowFidelityModel
    t_norm: Normaliser  # scale of the transfer / correction outputs

    def physics(self):
        return self.model

    def lowfi_outputs(self, x):
        """The bare low-fidelity model's outputs (its own physics, no learning)."""
        loads = self.model(paper_operating_point(self.model, x))
        return _outputs(loads, loads.power, self.output_names)

    def _gated(self, x, y):
        """Outputs whose learned correction did not beat the physics on held-out training rows
        (``gate`` 0) come from the bare low-fidelity model instead."""
        gate = getattr(self, "gate", ())
        if not gate or all(g == 1.0 for g in gate):
            return y
        g = jnp.asarray(gate, dtype=float)
        return g * y + (1.0 - g) * self.lowfi_outputs(x)

    def _groups(self):
        i_s, i_p, hover, i_e = paper_indices(self.model)
        n_r = self.model.n_rotors
        sel = np.zeros((3, n_r))
        sel[0, i_s] = 1.0
        sel[1, i_p] = 1.0
        sel[2, hover] = 1.0
        return jnp.asarray(sel), i_e  # (group, rotor) one-hot map


class PimlA(_Physics):
    transfer: eqx.nn.MLP
    correction: eqx.nn.MLP
    # (2, k): per output, scale - 1 and offset of an affine recalibration of the normalised
    # physics outputs (zeros: none). Unlike the correction network it is not held to zero by the
    # correction penalty: a physics output with a systematic error over the whole box (the
    # low-fidelity rotor's power, which ignores edgewise flow) gets it removed everywhere, not
    # only near the rows (Kennedy and O'Hagan's scale-and-discrepancy form, 2000)
    calibration: jax.Array
    gate: tuple = eqx.field(static=True, default=())  # per output: 1 learned, 0 physics

    def transfer_values(self, x):
        """The transfer parameters (9,) in physical units [m/s, rad, rad, m/s x 6]."""
        op = paper_operating_point(self.model, x)
        sel, i_e = self._groups()
        base = jnp.concatenate([jnp.stack([op.speed, op.alpha, op.deflection[i_e]]),
                                jnp.zeros(6)])
        return base + self.t_norm.inverse(self.transfer(self.x_norm(x)))

    def physics_outputs(self, x):
        """Outputs of the physics on the transfer parameters, before output correction."""
        m = self.model
        op = paper_operating_point(m, x)
        t = self.transfer_values(x)
        sel, i_e = self._groups()
        speed = jnp.sqrt(t[0] ** 2 + 1e-6)  # speed' >= 0, smooth
        op2 = OperatingPoint(speed, t[1], op.beta, op.omega, op.tilt,
                             op.deflection.at[i_e].set(t[2]))
        va = jnp.array([t[3], t[5], t[7]]) @ sel
        vt = jnp.array([t[4], t[6], t[8]]) @ sel
        # blade-element theory at the predicted inflow (no solver iteration)
        axes = m.rotor_axes(op2.tilt)
        v_ax = -axes @ m.freestream(op2)
        thrust, torque = jax.vmap(blade_element_loads, in_axes=(0, 0, 0, 0, 0, None))(
            m.rotor_params, op.omega, v_ax, va, vt, m.air)
        spinning = op.omega / (op.omega + 1.0)  # a stopped rotor leaves no slipstream
        # the in-plane force at the same inflow (disk-mean swirl), as the physics computes it
        gain = m.inplane_gain(op2, axes, v_ax, va, vt) if m.inplane else None
        loads = m.airframe(op2, RotorState(thrust, torque, va * spinning, vt * spinning, gain))
        return _outputs(loads, loads.power, self.output_names)

    def calibration_term(self, z_phys):
        """The affine recalibration of the normalised physics outputs ``z_phys``."""
        return self.calibration[0] * z_phys + self.calibration[1]

    def network_term(self, x, z_phys):
        """The correction network's part of the output correction (normalised units)."""
        return self.correction(jnp.concatenate([self.x_norm(x), z_phys]))

    def correction_term(self, x, y_phys):
        """The output correction in normalised units (0: the physics is left alone):
        recalibration plus network."""
        z = self.y_norm(y_phys)
        return self.calibration_term(z) + self.network_term(x, z)

    def learned(self, x):
        """Outputs before the physics gate: physics on the transfer values, corrected."""
        y = self.physics_outputs(x)
        return self.y_norm.inverse(self.y_norm(y) + self.correction_term(x, y))

    def __call__(self, x):
        return self._gated(x, self.learned(x))

    def trainable(self):
        f = jax.tree.map(lambda _: False, self)
        return eqx.tree_at(lambda m: (m.transfer, m.correction, m.calibration), f,
                           replace=(jax.tree.map(eqx.is_array, self.transfer),
                                    jax.tree.map(eqx.is_array, self.correction), True))


class PimlB(_Physics):
    net: eqx.nn.MLP
    gate: tuple = eqx.field(static=True, default=())  # per output: 1 learned, 0 physics

    def rotor_state(self, x):
        """The propeller solver's RotorState with the network's induced-velocity correction."""
        m = self.model
        op = paper_operating_point(m, x)
        rs, _ = m.propeller(op)
        return self.corrected(x, rs)

    def corrected(self, x, rs: RotorState) -> RotorState:
        sel, _ = self._groups()
        d = self.t_norm.inverse(self.net(self.x_norm(x)))  # (6,) va, vt per group
        return rs._replace(va=rs.va + jnp.array([d[0], d[2], d[4]]) @ sel,
                           vt=rs.vt + jnp.array([d[1], d[3], d[5]]) @ sel)

    def from_rotors(self, x, rs: RotorState):
        """Outputs given the propeller solver's (uncorrected) state: lets training precompute
        the solver, which does not depend on the parameters."""
        m = self.model
        op = paper_operating_point(m, x)
        loads = m.airframe(op, self.corrected(x, rs))
        return _outputs(loads, loads.power, self.output_names)

    def learned(self, x):
        m = self.model
        rs, _ = m.propeller(paper_operating_point(m, x))
        return self.from_rotors(x, rs)

    def __call__(self, x):
        return self._gated(x, self.learned(x))

    def trainable(self):
        f = jax.tree.map(lambda _: False, self)
        return eqx.tree_at(lambda m: m.net, f, replace=jax.tree.map(eqx.is_array, self.net))


def propeller_stats(model: LowFidelityModel, x):
    """The solver's induced velocities at inputs x (m, 8): (m, 6) [m/s], (va, vt) at the
    starboard tilt rotor, the port tilt rotor and the first hover rotor."""
    i_s, i_p, hover, _ = paper_indices(model)

    @jax.jit
    def rs(xi):
        r, _ = model.propeller(paper_operating_point(model, xi))
        return jnp.stack([r.va[i_s], r.vt[i_s], r.va[i_p], r.vt[i_p], r.va[hover[0]],
                          r.vt[hover[0]]])

    v = np.asarray(jax.vmap(rs)(jnp.asarray(x)))
    return v


class LowFiGP(_Physics):
    """The low-fidelity model plus, per output, the posterior mean of a Gaussian process fitted
    to the training rows' residuals (data minus physics). ``t_norm`` normalises the residuals;
    ``centres`` are the training rows' normalised inputs. See :mod:`vtol_aero.gp`."""

    centres: jax.Array  # (n, 8)
    inv_length: jax.Array  # (k, 8) one over each input's length
    signal2: jax.Array  # (k,) signal variance (normalised residual units)
    mean: jax.Array  # (k,) the process's constant mean
    weights: jax.Array  # (n, k) K^-1 (z - mean) per output
    k_inv: jax.Array  # (k, n, n) for the posterior variance
    noise2: jax.Array  # (k,) the fitted noise variance (normalised residual units)
    gate: tuple = eqx.field(static=True, default=())  # per output: 1 learned, 0 physics

    def _kv(self, x):
        d = (self.x_norm(x) - self.centres)[None] * self.inv_length[:, None, :]  # (k, n, 8)
        return self.signal2[:, None] * jnp.exp(-0.5 * jnp.sum(d * d, axis=-1))  # (k, n)

    def _g(self):
        return jnp.asarray(self.gate if self.gate else (1.0,) * len(self.output_names))

    def discrepancy(self, x):
        """The learned part alone, in output units (zero where the gate keeps the physics)."""
        z = self.mean + jnp.sum(self._kv(x) * self.weights.T, axis=1)
        return self._g() * self.t_norm.inverse(z)

    def __call__(self, x):
        return self.lowfi_outputs(x) + self.discrepancy(x)

    def predictive_std(self, x):
        """Predictive standard deviation of an output at x, in output units: the process's
        posterior variance there plus its fitted noise (the part of the residual no smooth
        function explained; without it 2 sigma covered 67-90 % of the trim data's validation
        errors, with it 79-94 %). NaN for an output that comes from the physics alone: the
        process says nothing about its error."""
        kv = self._kv(x)
        var = self.signal2 - jnp.einsum("kn,knm,km->k", kv, self.k_inv, kv)
        sd = self.t_norm.std * jnp.sqrt(jnp.maximum(var, 0.0) + self.noise2)
        return jnp.where(self._g() > 0, sd, jnp.nan)

    def trainable(self):
        f = jax.tree.map(lambda _: False, self)
        return eqx.tree_at(lambda m: (m.centres, m.inv_length, m.signal2, m.mean, m.weights,
                                      m.k_inv, m.noise2), f, replace=(True,) * 7)


def build(config: SurrogateConfig, x_train, y_train, model: LowFidelityModel | None = None,
          key=None, induced_spread=None, skeleton: bool = False) -> Surrogate:
    """An untrained surrogate with normalisation fitted to the training data (x (m, 8), y (m, k)).

    ``induced_spread`` (6,) [m/s] skips measuring the solver's induced-velocity spread over the
    training inputs, and ``skeleton=True`` leaves the networks' weights at zero instead of drawing
    them (both for loading, where the saved arrays replace them)."""
    cfg = config.resolved()
    model = model or LowFidelityModel("default")
    x_train = np.asarray(x_train, dtype=float)
    xn = Normaliser.fit(x_train)
    yn = Normaliser.fit(y_train)
    n_out = len(cfg.outputs)
    k1, k2 = (None, None) if skeleton else jax.random.split(
        jax.random.PRNGKey(0) if key is None else key)
    if cfg.kind == "lowfi":
        return LowFiSurrogate(xn, yn, cfg, model)
    if cfg.kind == "ann":
        return ANN(xn, yn, cfg, _mlp(8, n_out, cfg.width, cfg.depth, cfg.activation, k1))
    if cfg.kind == "lowfi-gp":  # zeros: no discrepancy until vtol_aero.gp fits one
        n = x_train.shape[0]
        return LowFiGP(xn, yn, cfg, model, Normaliser(jnp.zeros(n_out), jnp.ones(n_out)),
                       np.zeros((n, 8)), np.zeros((n_out, 8)), np.zeros(n_out),
                       np.zeros(n_out), np.zeros((n, n_out)), np.zeros((n_out, n, n)),
                       np.zeros(n_out))
    if induced_spread is None:
        induced_spread = propeller_stats(model, x_train).std(axis=0)
    spread = np.maximum(np.asarray(induced_spread, dtype=float), 0.5)  # m/s
    if cfg.kind == "piml-b":
        tn = Normaliser(jnp.zeros(6), jnp.asarray(spread))
        return PimlB(xn, yn, cfg, model, tn,
                     _mlp(8, 6, cfg.width, cfg.depth, cfg.activation, k1, zero_last=True))
    scale = np.concatenate([[2.0, np.radians(2.0), np.radians(2.0)], spread])
    tn = Normaliser(jnp.zeros(9), jnp.asarray(scale))
    return PimlA(xn, yn, cfg, model, tn,
                 _mlp(8, 9, cfg.width, cfg.depth, cfg.activation, k1),
                 _mlp(8 + n_out, n_out, cfg.correction_width, cfg.correction_depth,
                      cfg.activation, k2, zero_last=True), jnp.zeros((2, n_out)))
