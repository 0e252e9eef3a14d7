"""Training through the physics with optax, cross-validation, ensembles, saving and loading.

Loss: mean squared error of the normalised outputs (normalisation from the training rows only).
Full-batch Adam with a cosine learning-rate decay; early stopping on a held-out slice of the
training rows (the validation split is never seen); the parameters of the best early-stopping
loss are kept. PIML-A's transfer network is first fitted to the propeller solver's own induced
velocities on ``pretrain_points`` Latin-hypercube inputs in the training box (the physics costs
nothing to evaluate there), so training starts from the low-fidelity answer instead of from noise.

Saved models are a folder with ``weights.npz`` (arrays only, loaded with ``allow_pickle=False``)
and ``model.json`` (format version, architecture, normalisation, aircraft hash, training record);
nothing executes on load.
"""

from __future__ import annotations

import dataclasses
import hashlib
import io
import json
import time
import zipfile
from dataclasses import asdict, dataclass, field
from pathlib import Path

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optax

from .aircraft import load_aircraft
from .data import DataError, Dataset, ModelFileError
from .files import check_outputs, staged
from .model import InputError, LowFidelityModel, require_float64
from .paper import PAPER_INPUTS, paper_operating_point
from .surrogates import (
    KINDS,
    LowFiGP,
    Normaliser,
    PimlA,
    PimlB,
    Surrogate,
    SurrogateConfig,
    build,
    propeller_stats,
)

__all__ = ["TrainConfig", "History", "train", "save_model", "load_model", "ModelFileError",
           "Ensemble", "rmse", "kfold", "MODEL_FORMAT", "load_meta", "is_ensemble",
           "select_regularisation", "CV_GRID", "train_on_dataset", "Trained",
           "load_any"]

MODEL_FORMAT = 2  # 2: model.json carries a sha256 of its own content
# 3: model.json records the physics' options ("physics": in-plane force, BEMT stations), written
# only where they differ from the defaults, so a reader that knows only version 2 refuses the
# file instead of loading it onto the default physics; both versions are read
PHYSICS_FORMAT = 3
# 4: a PIML-A with a recalibration of its physics outputs (weights.npz holds
# param.calibration), so a reader that predates it refuses the file instead of predicting
# without it; files of versions 2 and 3 load with no recalibration, as they were trained
CALIBRATION_FORMAT = 4
# 5: a lowfi-gp (a Gaussian-process discrepancy of the physics), which a reader that predates the
# kind refuses by its format instead of by an unknown kind
GP_FORMAT = 5
READABLE_FORMATS = (MODEL_FORMAT, PHYSICS_FORMAT, CALIBRATION_FORMAT, GP_FORMAT)
DEFAULT_PHYSICS = {"inplane_force": False, "n_stations": 16}
# AdamW weight decay by kind, chosen by 3-fold cross-validation on the bundled trim data's
# training rows (ANN: 150 x 4 at 1e-4 / 1e-2 / 0.1 / 1 / 3 / 10 gave held-out losses 0.211 /
# 0.202 / 0.204 / 0.193 / 0.186 / 0.192; PIML-A: benchmarks/select_regularisation.py)
DEFAULT_WEIGHT_DECAY = {"ann": 3.0, "piml-a": 1e-4, "piml-b": 1e-4, "lowfi": 0.0}


@dataclass
class TrainConfig:
    steps: int = 2000
    learning_rate: float = 3e-3
    final_learning_rate: float = 3e-5
    patience: int = 500  # steps without early-stopping improvement before stopping
    eval_every: int = 10
    early_stop_fraction: float = 0.15
    pretrain_steps: int = 1500
    pretrain_points: int = 500
    seed: int = 0
    time_budget_s: float | None = None
    # regularisation (recorded in model.json with the rest of this config)
    # decoupled (AdamW) decay of every network weight; None: the kind's default below
    weight_decay: float | None = None
    # PIML-A: penalty on the mean square of the output correction and of the transfer values'
    # departure from their pretrained (physics) values, both in normalised units, so that the
    # networks leave the physics alone where the data do not ask for a change
    correction_penalty: float = 1e-1  # (with 3 x 64 PIML-A: selected by 3-fold CV, see above)
    # ... applied also at this many of the pretraining Latin-hypercube points, away from the data
    anchor_points: int = 256
    # PIML-A / PIML-B: outputs whose learned model does worse than the bare physics on the
    # held-out training rows come from the physics (never worse than its own physics)
    physics_gate: bool = True


@dataclass
class History:
    step: list = field(default_factory=list)
    train_loss: list = field(default_factory=list)
    stop_loss: list = field(default_factory=list)
    best_step: int = 0
    best_stop_loss: float = float("inf")
    stopped: str = ""
    time_s: float = 0.0
    pretrain_loss: float | None = None
    train_loss_at_best: float | None = None  # fit loss (no penalty) at the selected step
    config: dict = field(default_factory=dict)  # the TrainConfig that produced it
    gate: list = field(default_factory=list)  # per output: 1 learned, 0 physics
    gate_evidence: dict = field(default_factory=dict)  # held-out MSE, learned and physics
    cv: dict = field(default_factory=dict)  # cross-validated selection, when asked for

    def to_json(self) -> dict:
        return asdict(self)


def _loss_terms(sur: Surrogate, x, y, aux):
    """(fit loss, regularisation penalty): mean squared error of the normalised outputs and,
    for PIML-A, the mean square of the correction network's output and of the transfer values'
    departure from their pretrained values ``aux`` (normalised units; the recalibration is free)."""
    if isinstance(sur, PimlB):
        pred = jax.vmap(sur.from_rotors)(x, aux)
        return jnp.mean((sur.y_norm(pred) - sur.y_norm(y)) ** 2), 0.0
    if isinstance(sur, PimlA):
        z_phys = sur.y_norm(jax.vmap(sur.physics_outputs)(x))
        c_net = jax.vmap(sur.network_term)(x, z_phys)
        c = jax.vmap(sur.calibration_term)(z_phys) + c_net
        fit = jnp.mean((z_phys + c - sur.y_norm(y)) ** 2)
        pen = jnp.mean(c_net**2)  # the recalibration is not held to zero
        if aux is not None:
            t = jax.vmap(lambda xi: sur.transfer(sur.x_norm(xi)))(x)
            pen = pen + jnp.mean((t - aux) ** 2)
        return fit, pen
    pred = jax.vmap(sur)(x)
    return jnp.mean((sur.y_norm(pred) - sur.y_norm(y)) ** 2), 0.0


def _loss_fn(sur: Surrogate, x, y, aux):
    return _loss_terms(sur, x, y, aux)[0]


def _aux(sur: Surrogate, x):
    """What the loss needs that does not depend on the parameters (PIML-B: the solver; PIML-A:
    the pretrained transfer network's outputs, the anchor of its penalty)."""
    if isinstance(sur, PimlB):
        m = sur.model
        return jax.jit(jax.vmap(lambda xi: m.propeller(paper_operating_point(m, xi))[0]))(x)
    if isinstance(sur, PimlA):
        net, xn = sur.transfer, sur.x_norm
        return jax.jit(jax.vmap(lambda xi: net(xn(xi))))(x)
    return None


def _physics_gate(sur: Surrogate, xs, ys, aux_s):
    """Per output: 1 where the learned model beats the bare physics on the held-out rows
    ``xs``, ``ys`` (training rows never fitted), else 0; with the evidence."""
    if not isinstance(sur, (PimlA, PimlB)) or len(xs) == 0:
        return (), {}
    if isinstance(sur, PimlB):
        learned = jax.vmap(sur.from_rotors)(xs, aux_s)
    else:
        learned = jax.jit(jax.vmap(lambda xi: sur.learned(xi)))(xs)
    phys = jax.jit(jax.vmap(lambda xi: sur.lowfi_outputs(xi)))(xs)
    zt = sur.y_norm(ys)
    e_l = np.asarray(jnp.mean((sur.y_norm(learned) - zt) ** 2, axis=0))
    e_p = np.asarray(jnp.mean((sur.y_norm(phys) - zt) ** 2, axis=0))
    gate = tuple(1.0 if a <= b else 0.0 for a, b in zip(e_l, e_p))
    evidence = {o: {"learned_mse": float(a), "physics_mse": float(b)}
                for o, a, b in zip(sur.output_names, e_l, e_p)}
    return gate, evidence


def _pretrain(sur: PimlA, x_box_lo, x_box_hi, tc: TrainConfig, progress: bool):
    """Fit the transfer net to (0, 0, 0, solver va/vt) so PIML-A starts at the physics."""
    from scipy.stats import qmc

    rng_seed = tc.seed + 1000
    u = qmc.LatinHypercube(d=8, seed=rng_seed).random(tc.pretrain_points)
    x = jnp.asarray(x_box_lo + u * (x_box_hi - x_box_lo))
    v = propeller_stats(sur.model, np.asarray(x))  # (m, 6)
    target = jnp.concatenate([jnp.zeros((x.shape[0], 3)), jnp.asarray(v)], axis=1)
    target_z = target / sur.t_norm.std

    params, static = eqx.partition(sur.transfer, eqx.is_array)
    opt = optax.adam(optax.cosine_decay_schedule(3e-3, tc.pretrain_steps, 0.01))
    state = opt.init(params)

    @eqx.filter_jit
    def step(params, state):
        def loss(p):
            net = eqx.combine(p, static)
            return jnp.mean((jax.vmap(net)(sur.x_norm(x)) - target_z) ** 2)
        val, g = eqx.filter_value_and_grad(loss)(params)
        upd, state = opt.update(g, state, params)
        return eqx.apply_updates(params, upd), state, val

    from tqdm.auto import tqdm
    val = jnp.inf
    for _ in tqdm(range(tc.pretrain_steps), desc="PIML-A transfer warm start", leave=False,
                  disable=not progress):
        params, state, val = step(params, state)
    return eqx.tree_at(lambda m: m.transfer, sur, eqx.combine(params, static)), float(val), x


def _anchors(sur: PimlA, xa):
    """The physics prior away from the data: at anchor inputs ``xa`` (Latin-hypercube points of
    the training box), the pretrained transfer values and the physics outputs they give (both
    normalised), computed once. The penalty keeps the transfer network at those values and the
    correction network at zero there, so where no data ask for a change PIML-A stays with its
    physics instead of offering the optimiser a hole to fall into."""
    net, xn = sur.transfer, sur.x_norm
    t0 = jax.jit(jax.vmap(lambda xi: net(xn(xi))))(xa)
    z0 = sur.y_norm(jax.jit(jax.vmap(lambda xi: sur.physics_outputs(xi)))(xa))
    return xa, t0, z0


def _calibrate(sur: PimlA, x, y):
    """Start PIML-A's recalibration at the least-squares line, per output, from its physics
    outputs to the data on the fitted rows (normalised units), so that early stopping, which
    often picks a step in the first hundred, does not stop it half way."""
    z_p = np.asarray(sur.y_norm(jax.jit(jax.vmap(sur.physics_outputs))(x)))
    z_t = np.asarray(sur.y_norm(y))
    cal = np.zeros((2, z_p.shape[1]))
    for j in range(z_p.shape[1]):
        a = np.stack([z_p[:, j], np.ones(len(z_p))], axis=1)
        cal[:, j] = np.linalg.lstsq(a, z_t[:, j] - z_p[:, j], rcond=None)[0]
    return eqx.tree_at(lambda m: m.calibration, sur, jnp.asarray(cal))


def _anchor_penalty(sur: PimlA, anchors):
    xa, t0, z0 = anchors
    xz = jax.vmap(sur.x_norm)(xa)
    t = jax.vmap(sur.transfer)(xz)
    c = jax.vmap(sur.correction)(jnp.concatenate([xz, z0], axis=1))
    return jnp.mean(c**2) + jnp.mean((t - t0) ** 2)


def train(config: SurrogateConfig | str, x, y, model: LowFidelityModel | None = None,
          tc: TrainConfig | None = None, progress: bool = True) -> tuple[Surrogate, History]:
    """Train one surrogate on rows x (m, 8), y (m, k) (outputs in ``config.outputs`` order)."""
    from tqdm.auto import tqdm

    require_float64("train")
    cfg = SurrogateConfig(kind=config) if isinstance(config, str) else config
    cfg = cfg.resolved()
    tc = tc or TrainConfig()
    x = np.asarray(x, dtype=float)
    y = np.asarray(y, dtype=float)
    if x.ndim != 2 or x.shape[1] != 8 or y.shape != (x.shape[0], len(cfg.outputs)):
        raise ValueError(f"train: x has shape {x.shape} and y {y.shape}; expected (m, 8) and "
                         f"(m, {len(cfg.outputs)}) for outputs {list(cfg.outputs)}.")
    if cfg.kind == "lowfi-gp":
        return _train_gp(cfg, x, y, model, tc, progress)
    rng = np.random.default_rng(tc.seed)
    m = x.shape[0]
    n_stop = max(1, int(round(tc.early_stop_fraction * m))) if m >= 8 else 0
    perm = rng.permutation(m)
    i_stop, i_fit = perm[:n_stop], perm[n_stop:]
    key = jax.random.PRNGKey(tc.seed)
    sur = build(cfg, x[i_fit], y[i_fit], model=model, key=key)
    if tc.weight_decay is None:
        tc = dataclasses.replace(tc, weight_decay=DEFAULT_WEIGHT_DECAY[cfg.kind])
    hist = History(config=asdict(tc))
    t0 = time.perf_counter()
    if cfg.kind == "lowfi":
        hist.stopped = "no parameters"
        return sur, hist
    anchors = None
    if isinstance(sur, PimlA) and tc.pretrain_steps > 0:
        sur, hist.pretrain_loss, xp = _pretrain(sur, x.min(axis=0), x.max(axis=0), tc,
                                                progress)
        if tc.anchor_points and tc.correction_penalty:
            anchors = _anchors(sur, xp[:tc.anchor_points])

    xf, yf = jnp.asarray(x[i_fit]), jnp.asarray(y[i_fit])
    xs, ys = jnp.asarray(x[i_stop]), jnp.asarray(y[i_stop])
    if isinstance(sur, PimlA):
        sur = _calibrate(sur, xf, yf)
    aux_f, aux_s = _aux(sur, xf), (_aux(sur, xs) if n_stop else None)
    params, static = eqx.partition(sur, sur.trainable())
    sched = optax.cosine_decay_schedule(tc.learning_rate, tc.steps,
                                        tc.final_learning_rate / tc.learning_rate)
    opt = optax.adamw(sched, weight_decay=tc.weight_decay)
    state = opt.init(params)
    lam = tc.correction_penalty

    @eqx.filter_jit
    def step(params, state):
        def loss(p):
            s = eqx.combine(p, static)
            fit, pen = _loss_terms(s, xf, yf, aux_f)
            if anchors is not None:
                pen = pen + _anchor_penalty(s, anchors)
            return fit + lam * pen, fit
        (_, val), g = eqx.filter_value_and_grad(loss, has_aux=True)(params)
        upd, state = opt.update(g, state, params)
        return eqx.apply_updates(params, upd), state, val

    @eqx.filter_jit
    def stop_loss(params):
        return _loss_fn(eqx.combine(params, static), xs, ys, aux_s)

    best = params
    since = 0
    bar = tqdm(range(tc.steps), desc=f"train {cfg.kind}", disable=not progress)
    for it in bar:
        params, state, val = step(params, state)
        if it % tc.eval_every == 0 or it == tc.steps - 1:
            sl = float(stop_loss(params)) if n_stop else float(val)
            hist.step.append(it)
            hist.train_loss.append(float(val))
            hist.stop_loss.append(sl)
            if sl < hist.best_stop_loss:
                hist.best_stop_loss, hist.best_step, best = sl, it, params
                hist.train_loss_at_best = float(val)
                since = 0
            else:
                since += tc.eval_every
            bar.set_postfix(loss=f"{float(val):.3g}", stop=f"{sl:.3g}")
            if since >= tc.patience:
                hist.stopped = f"early stop at step {it} (best {hist.best_step})"
                break
            if tc.time_budget_s and time.perf_counter() - t0 > tc.time_budget_s:
                hist.stopped = f"time budget {tc.time_budget_s:g} s at step {it}"
                break
    bar.close()
    hist.stopped = hist.stopped or f"all {tc.steps} steps (best {hist.best_step})"
    sur = eqx.combine(best, static)
    if tc.physics_gate and n_stop:
        gate, hist.gate_evidence = _physics_gate(sur, xs, ys, aux_s)
        if gate:
            sur = dataclasses.replace(sur, gate=gate)
            hist.gate = list(gate)
    hist.time_s = time.perf_counter() - t0
    return sur, hist


def _train_gp(cfg: SurrogateConfig, x, y, model, tc: TrainConfig, progress: bool):
    """A ``lowfi-gp`` on every training row (:mod:`vtol_aero.gp`): the hyperparameters by
    maximum marginal likelihood; the physics gate and the history's losses from the
    leave-one-out errors, all in the outputs' normalised units. ``tc``'s network settings do
    not apply; its ``physics_gate`` does."""
    from .gp import MAX_ROWS, fit_gp

    if x.shape[0] > MAX_ROWS:
        raise InputError(f"lowfi-gp: {x.shape[0]} training rows; it takes at most {MAX_ROWS} "
                         "(its fit and its file grow with the square of the rows: K^-1 per "
                         "output). Fix: train PIML-A or the ANN on this many rows, or give "
                         f"lowfi-gp a subset of at most {MAX_ROWS}.")
    t0 = time.perf_counter()
    hist = History(config=asdict(tc))
    sur = build(cfg, x, y, model=model)
    xj = jnp.asarray(x)
    phys = np.asarray(jax.jit(jax.vmap(sur.lowfi_outputs))(xj))
    r = y - phys
    tn = Normaliser.fit(r)
    mean, std = np.asarray(tn.mean), np.asarray(tn.std)
    u = np.asarray(jax.vmap(sur.x_norm)(xj))
    fit = fit_gp(u, (r - mean) / std, cfg.outputs, progress)
    ys = np.asarray(sur.y_norm.std)
    e_loo = np.mean((fit["loo"] * std / ys) ** 2, axis=0)  # left-out rows, normalised
    e_phys = np.mean((r / ys) ** 2, axis=0)
    gate = tuple(1.0 if a <= b else 0.0 for a, b in zip(e_loo, e_phys)) if tc.physics_gate \
        else ()
    sur = eqx.tree_at(lambda m: (m.t_norm, m.centres, m.inv_length, m.signal2, m.mean,
                                 m.weights, m.k_inv, m.noise2), sur,
                      (tn, jnp.asarray(u), *(jnp.asarray(fit[k]) for k in (
                          "inv_length", "signal2", "mean", "weights", "k_inv", "noise2"))))
    sur = dataclasses.replace(sur, gate=gate)
    fitted = (np.asarray(jax.jit(jax.vmap(sur))(xj)) - y) / ys
    kept = np.asarray(gate) if gate else np.ones(len(cfg.outputs))
    # "held-out" is the leave-one-out error of the outputs the process gives (the physics'
    # own error where the gate keeps the physics), "training" the fitted rows' error
    hist.best_stop_loss = float(np.mean(np.where(kept > 0, e_loo, e_phys)))
    hist.train_loss_at_best = float(np.mean(fitted**2))
    hist.gate = list(gate)
    hist.gate_evidence = {o: {"learned_mse": float(a), "physics_mse": float(b),
                              "learned_is": "leave-one-out"}
                          for o, a, b in zip(cfg.outputs, e_loo, e_phys)}
    hist.cv = {"gp": fit["record"]}
    hist.stopped = "maximum marginal likelihood per output"
    hist.time_s = time.perf_counter() - t0
    return sur, hist


def rmse(sur: Surrogate, x, y) -> np.ndarray:
    """Root-mean-square error per output on rows x, y."""
    pred = np.asarray(sur.batch(x))  # compiled once per model structure, not per call
    return np.sqrt(np.mean((pred - np.asarray(y)) ** 2, axis=0))


class Ensemble:
    """Several surrogates of one kind trained from different seeds: mean and spread."""

    def __init__(self, members: list[Surrogate]):
        if not members:
            raise ValueError("Ensemble: no members.")
        self.members = members
        self._f = [jax.jit(jax.vmap(m)) for m in members]

    def __call__(self, x):
        """The members' mean at one input (8,): a pure JAX function, like a surrogate."""
        return sum(m(x) for m in self.members) / len(self.members)

    def predict(self, x):
        p = np.stack([np.asarray(f(jnp.asarray(x, dtype=float))) for f in self._f])
        return p.mean(axis=0), p.std(axis=0, ddof=1) if len(self.members) > 1 else 0 * p[0]

    def spread(self, x) -> np.ndarray:
        """Standard deviation of the members' outputs at rows x (m, 8)."""
        return self.predict(x)[1]

    def coverage(self, x, y, k: float = 2.0) -> np.ndarray:
        """Fraction of rows per output whose true value lies within mean +- k spread."""
        mu, sd = self.predict(x)
        return np.mean(np.abs(np.asarray(y) - mu) <= k * sd, axis=0)


def kfold(ds: Dataset, kind: str, k: int = 5, seeds=(0, 1, 2), outputs=None, tc=None,
          model=None, progress=True) -> np.ndarray:
    """RMSE per output over k folds of the usable rows x seeds: array (len(seeds), k, n_out)."""
    usable = ds.usable
    outputs = tuple(outputs or usable.output_names)
    x, y = usable.inputs, usable.columns(outputs)
    out = np.zeros((len(seeds), k, len(outputs)))
    for si, seed in enumerate(seeds):
        folds = np.array_split(np.random.default_rng(seed).permutation(len(x)), k)
        for fi, test in enumerate(folds):
            fit = np.setdiff1d(np.arange(len(x)), test)
            base = tc or TrainConfig()
            tcs = TrainConfig(**{**asdict(base), "seed": seed})
            sur, _ = train(SurrogateConfig(kind=kind, outputs=outputs), x[fit], y[fit],
                           model=model, tc=tcs, progress=progress)
            out[si, fi] = rmse(sur, x[test], y[test])
    return out


# a small grid of regularisation settings for :func:`select_regularisation` (``--cv K``)
CV_GRID = {
    "piml-a": ({"width": 64, "depth": 3, "weight_decay": 1e-4, "correction_penalty": 1e-1},
               {"width": 64, "depth": 3, "weight_decay": 1e-2, "correction_penalty": 1e-1},
               {"width": 64, "depth": 3, "weight_decay": 1e-4, "correction_penalty": 1e-2},
               {"width": 200, "depth": 6, "weight_decay": 1e-4, "correction_penalty": 1e-1}),
    "piml-b": ({"width": 64, "depth": 3, "weight_decay": 1e-4},
               {"width": 200, "depth": 6, "weight_decay": 1e-4},
               {"width": 200, "depth": 6, "weight_decay": 1e-2}),
    "ann": ({"width": 150, "depth": 4, "weight_decay": 1e-4},
            {"width": 150, "depth": 4, "weight_decay": 3.0},
            {"width": 64, "depth": 2, "weight_decay": 1.0},
            {"width": 150, "depth": 4, "weight_decay": 10.0}),
}


def select_regularisation(config: SurrogateConfig, x, y, k: int = 3, grid=None,
                          tc: TrainConfig | None = None, model=None, progress=True):
    """k-fold cross-validation on the rows x, y (training rows only) over ``grid`` (dicts of
    ``width``, ``depth`` and TrainConfig fields). Returns (config, TrainConfig, record): the
    setting with the least held-out loss (mean squared error of the normalised outputs over
    the folds) and the table of every setting, for model.json."""
    from tqdm.auto import tqdm

    x, y = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
    grid = grid or CV_GRID.get(config.kind)
    if not grid:
        from .model import InputError

        raise InputError(f"cross-validation: nothing to choose for a {config.kind!r} model. "
                         "Fix: drop --cv.")
    if k < 2 or k > len(x) // 4:
        from .model import InputError

        raise InputError(f"cross-validation: {k} folds for {len(x)} rows; expected 2 to "
                         f"{max(2, len(x) // 4)} (at least 4 rows a fold).")
    base = tc or TrainConfig()
    folds = np.array_split(np.random.default_rng(base.seed).permutation(len(x)), k)
    table = []
    bar = tqdm(total=len(grid) * k, desc=f"{k}-fold CV", disable=not progress)
    for setting in grid:
        arch = {a: setting[a] for a in ("width", "depth") if a in setting}
        cfg = dataclasses.replace(config, **arch)
        tcs = dataclasses.replace(base, **{f: v for f, v in setting.items() if f not in arch})
        losses = []
        for test in folds:
            fit = np.setdiff1d(np.arange(len(x)), test)
            sur, _ = train(cfg, x[fit], y[fit], model=model, tc=tcs, progress=False)
            z = (np.asarray(sur.batch(x[test])) - y[test]) / np.asarray(sur.y_norm.std)
            losses.append(float(np.mean(z**2)))
            bar.update()
        table.append({**setting, "cv_loss": float(np.mean(losses)), "fold_losses": losses})
    bar.close()
    best = min(table, key=lambda r: r["cv_loss"])
    arch = {a: best[a] for a in ("width", "depth") if a in best}
    tc_best = dataclasses.replace(base, **{f: best[f] for f in best
                                           if f not in arch and f not in ("cv_loss",
                                                                          "fold_losses")})
    return (dataclasses.replace(config, **arch), tc_best,
            {"folds": k, "table": table, "selected": {f: v for f, v in best.items()
                                                       if f != "fold_losses"}})


# ------------------------------------------------------------------------------ save / load
def _leaves(sur: Surrogate):
    params = eqx.filter(sur, sur.trainable())
    norms = (sur.x_norm, sur.y_norm) + ((sur.t_norm,) if hasattr(sur, "t_norm") else ())
    flat = {}
    for path, leaf in jax.tree_util.tree_leaves_with_path(params):
        if leaf is not None:
            flat["param" + jax.tree_util.keystr(path)] = np.asarray(leaf)
    for name, n in zip(("x_norm", "y_norm", "t_norm"), norms):
        flat[f"{name}.mean"] = np.asarray(n.mean)
        flat[f"{name}.std"] = np.asarray(n.std)
    return flat


def _meta_digest(meta: dict) -> str:
    """sha256 of model.json's content without its own hash (canonical JSON)."""
    body = {k: v for k, v in meta.items() if k != "sha256"}
    return hashlib.sha256(json.dumps(body, sort_keys=True)
                          .encode("utf-8")).hexdigest()


def physics_options(model: LowFidelityModel | None) -> dict:
    """The low-fidelity model's options that a saved surrogate must be rebuilt with."""
    if model is None:
        return dict(DEFAULT_PHYSICS)
    n_st = (DEFAULT_PHYSICS["n_stations"] if model.rotor_params is None
            else int(model.rotor_params.r.shape[1]))
    return {"inplane_force": bool(model.inplane), "n_stations": n_st}


def _format_version(sur: Surrogate, options: dict) -> int:
    """The oldest format that describes ``sur`` fully (older readers can then still load it)."""
    if isinstance(sur, LowFiGP):
        return GP_FORMAT
    cal = getattr(sur, "calibration", None)
    if cal is not None and np.any(np.asarray(cal) != 0.0):
        return CALIBRATION_FORMAT
    return MODEL_FORMAT if options == DEFAULT_PHYSICS else PHYSICS_FORMAT


def _write_model(sur: Surrogate, folder: Path, history, extra, aircraft) -> None:
    """Write one model's files into ``folder`` (a new, empty staging folder)."""
    from . import __version__

    buf = io.BytesIO()
    np.savez(buf, **_leaves(sur))
    weights = buf.getvalue()
    phys = sur.physics()
    ac = aircraft or (phys.aircraft if phys is not None else None)
    options = physics_options(phys)
    meta = {
        "format": "vtol-aero surrogate",
        "format_version": _format_version(sur, options),
        "vtol_aero_version": __version__, "config": sur.config.to_json(),
        "inputs": list(PAPER_INPUTS), "outputs": list(sur.output_names),
        "aircraft": {"source": ac.source, "sha256": ac.sha256} if ac else None,
        "weights_sha256": hashlib.sha256(weights).hexdigest(),
        "physics_gate": list(getattr(sur, "gate", ())),
        **({} if options == DEFAULT_PHYSICS else {"physics": options}),
        "history": history.to_json() if history else None,
        **(extra or {}),
    }
    meta["sha256"] = _meta_digest(meta)
    (folder / "weights.npz").write_bytes(weights)
    (folder / "model.json").write_text(json.dumps(meta, indent=1),
                                       encoding="utf-8")
    if history and history.step:
        rows = ["step,train_loss,early_stop_loss"] + [
            f"{s},{a:.6g},{b:.6g}" for s, a, b in zip(history.step, history.train_loss,
                                                     history.stop_loss)]
        (folder / "history.csv").write_text("\n".join(rows) + "\n", encoding="utf-8")


@dataclass
class Trained:
    """What :func:`train_on_dataset` returns: the members (one per seed), their histories and
    what each records in its model.json (the data's source, rows and header, the trusted box,
    the seed, the command)."""

    members: list
    histories: list
    extras: list
    aircraft: object

    @property
    def surrogate(self):
        """The model to predict with: the only member, or an :class:`Ensemble` of them."""
        return self.members[0] if len(self.members) == 1 else Ensemble(self.members)

    def save(self, folder, overwrite: bool = False) -> Path:
        """:func:`save_model` of the member (one) or the ensemble (several)."""
        if len(self.members) == 1:
            return save_model(self.members[0], folder, self.histories[0], self.extras[0],
                              aircraft=self.aircraft, overwrite=overwrite)
        return save_model(self.members, folder, self.histories, self.extras,
                          aircraft=self.aircraft, overwrite=overwrite)


def train_on_dataset(config: SurrogateConfig | str, dataset: Dataset,
                     tc: TrainConfig | None = None, ensemble: int = 1, cv: int = 0,
                     aircraft="default", progress: bool = True, say=None,
                     command: str | None = None, inplane_force: bool = False) -> Trained:
    """Train ``config`` (a :class:`SurrogateConfig`, or a kind: then it predicts every output
    of the dataset) on the dataset's training rows (:meth:`Dataset.training_rows`), as
    ``vtol-aero train`` does: ``ensemble`` members from seeds ``tc.seed``, ``tc.seed + 1``, ...;
    with ``cv`` >= 2 the regularisation is chosen first by ``cv``-fold cross-validation on those
    rows (:func:`select_regularisation`). ``say(msg)`` hears one line per member. The result
    carries what a trim of the saved model needs (the trusted box) and saves with
    :meth:`Trained.save`. ``inplane_force``: the physics with the rotors' in-plane force (see
    :class:`vtol_aero.model.LowFidelityModel`), recorded in the saved model."""
    if ensemble < 1:
        raise ValueError(f"ensemble = {ensemble}: expected at least 1 member.")
    cfg = (SurrogateConfig(kind=config, outputs=tuple(dataset.output_names))
           if isinstance(config, str) else config)
    tc = tc or TrainConfig()
    if cfg.kind == "lowfi-gp" and (ensemble > 1 or cv):
        raise InputError(f"lowfi-gp with ensemble = {ensemble} and cv = {cv}: a Gaussian "
                         "process has no seed and chooses its own settings (by marginal "
                         "likelihood), so members would be identical and there is nothing to "
                         "cross-validate; its spread is its predictive standard deviation. Fix: "
                         "train it with ensemble = 1 and no cv.")
    tr = dataset.training_rows()
    if len(tr) < 4:
        raise DataError(f"{dataset.source}: only {len(tr)} usable training rows; expected at "
                        "least 4.")
    y = tr.columns(cfg.outputs)
    model = LowFidelityModel(aircraft, inplane_force=inplane_force)
    box = dataset.trusted_box(tr)
    record = None
    if cv:
        cfg, tc, record = select_regularisation(cfg, tr.inputs, y, k=cv, model=model,
                                                progress=progress, tc=tc)
        if say:
            sel = ", ".join(f"{k} {v:g}" for k, v in record["selected"].items() if k != "cv_loss")
            say(f"{cv}-fold CV selected {sel} (held-out loss "
                f"{record['selected']['cv_loss']:.4g})")
    members, hists, extras = [], [], []
    for k in range(ensemble):
        seed = tc.seed + k
        sur, hist = train(cfg, tr.inputs, y, model=model, tc=dataclasses.replace(tc, seed=seed),
                          progress=progress)
        if record:
            hist.cv = record
        members.append(sur)
        hists.append(hist)
        extras.append({"data": {"source": dataset.source, "rows": len(tr),
                                "header": dataset.header},
                       "trusted_box": box, "seed": seed,
                       **({"command": command} if command else {})})
        if say:
            seeded = "" if cfg.kind == "lowfi-gp" else f", seed {seed}"  # a GP draws nothing
            say(f"trained {cfg.kind}{seeded}, {hist.stopped}, {hist.time_s:.0f} s")
    return Trained(members, hists, extras, model.aircraft)


def save_model(sur, folder: str | Path, history=None, extra: dict | None = None, aircraft=None,
               overwrite: bool = False) -> Path:
    """Save to ``folder`` (weights.npz + model.json [+ history.csv]); returns the folder.

    ``sur`` is one surrogate, or a list of them (an ensemble: one ``member-K`` folder each, with
    ``history`` and ``extra`` lists to match, and an ``ensemble.json`` naming them). Everything
    is written to a staging folder beside ``folder`` and renamed into place at the end, so an
    interrupted save leaves the previous model whole. An existing ``folder`` is refused unless
    ``overwrite=True``; one folder always holds one model.

    ``model.json`` records a sha256 of its own content and of the weights: the loader refuses a
    folder in which either was changed. ``aircraft`` (default: the physics model's) is recorded
    by hash so the model cannot be loaded against another aircraft; a pure ANN records it too when
    given."""
    folder = Path(folder)
    check_outputs([folder], force=overwrite, flag="--force (API: overwrite=True)", folders=True)
    members = list(sur) if isinstance(sur, (list, tuple)) else None
    with staged(folder) as staging:
        if members is None:
            _write_model(sur, staging, history, extra, aircraft)
        else:
            hist = list(history) if history is not None else [None] * len(members)
            extras = list(extra) if extra is not None else [None] * len(members)
            names = [f"member-{k}" for k in range(len(members))]
            for name, m, h, e in zip(names, members, hist, extras):
                (staging / name).mkdir()
                _write_model(m, staging / name, h, e, aircraft)
            ens = {"format": "vtol-aero ensemble", "format_version": MODEL_FORMAT,
                   "members": {n: json.loads((staging / n / "model.json").read_text(
                       encoding="utf-8"))["sha256"] for n in names}}
            (staging / "ensemble.json").write_text(json.dumps(ens, indent=1), encoding="utf-8")
    return folder


def is_ensemble(folder) -> bool:
    """True for a folder written by :func:`save_model` with a list of members."""
    return (Path(folder) / "ensemble.json").is_file()


def load_meta(folder: str | Path) -> tuple[dict, bytes]:
    """``model.json`` and the weights' bytes of a saved model, after every integrity check."""
    folder = Path(folder)
    meta_p, w_p = folder / "model.json", folder / "weights.npz"
    if is_ensemble(folder) and meta_p.exists():
        raise ModelFileError(f"{folder}: holds both an ensemble (ensemble.json) and a single "
                             "model (model.json). Fix: retrain into a new folder.")
    if not meta_p.is_file() or not w_p.is_file():
        raise ModelFileError(f"{folder}: not a saved model (needs model.json and weights.npz). "
                             "Fix: give a folder written by 'vtol-aero train'.")
    try:
        meta = json.loads(meta_p.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError, RecursionError) as exc:
        raise ModelFileError(f"{meta_p}: not valid JSON ({exc}). Fix: retrain or restore the "
                             "file.") from None
    if not isinstance(meta, dict):
        raise ModelFileError(f"{meta_p}: not a model description (a JSON object). Fix: retrain.")
    if (meta.get("format") != "vtol-aero surrogate"
            or meta.get("format_version") not in READABLE_FORMATS):
        raise ModelFileError(f"{meta_p}: format {meta.get('format')!r} version "
                             f"{meta.get('format_version')!r}; expected 'vtol-aero surrogate' "
                             f"version {' or '.join(map(str, READABLE_FORMATS))}. Fix: retrain "
                             "with this vtol-aero.")
    try:
        ok = meta.get("sha256") == _meta_digest(meta)
    except (TypeError, ValueError):
        ok = False
    if not ok:
        raise ModelFileError(f"{meta_p}: its content does not match the sha256 it records (the "
                             "file was edited or damaged; it holds the trusted box, outputs and "
                             "architecture). Fix: retrain, or restore the folder from a copy.")
    raw = w_p.read_bytes()
    if hashlib.sha256(raw).hexdigest() != meta.get("weights_sha256"):
        raise ModelFileError(f"{w_p}: the weights do not match the hash in model.json (corrupted "
                             "or replaced). Fix: retrain, or restore both files together.")
    return meta, raw


def load_model(folder: str | Path, aircraft=None) -> Surrogate:
    """Load a saved surrogate. ``aircraft`` defaults to the one it was trained on (its file must
    still hash the same); nothing in the folder is executed."""
    folder = Path(folder)
    meta, raw = load_meta(folder)
    meta_p, w_p = folder / "model.json", folder / "weights.npz"
    try:
        c = meta["config"]
        if c.get("kind") not in KINDS:
            raise ModelFileError(f"{meta_p}: unknown model kind {c.get('kind')!r}.")
        cfg = SurrogateConfig(kind=c["kind"], outputs=tuple(c["outputs"]), width=c["width"],
                              depth=c["depth"], activation=c["activation"],
                              correction_width=c["correction_width"],
                              correction_depth=c["correction_depth"])
        if list(cfg.outputs) != list(meta["outputs"]):
            raise ModelFileError(f"{meta_p}: outputs {meta['outputs']} disagree with the "
                                 f"architecture's {list(cfg.outputs)}. Fix: retrain.")
        rec = meta.get("aircraft")
        if aircraft is None:
            aircraft = rec["source"] if rec else "default"
    except (KeyError, TypeError, AttributeError) as exc:
        raise ModelFileError(f"{meta_p}: missing or malformed entry ({exc!r}). Fix: retrain with "
                             "'vtol-aero train'.") from None
    ac = load_aircraft(aircraft) if not hasattr(aircraft, "sha256") else aircraft
    if rec and ac.sha256 != rec["sha256"]:
        raise ModelFileError(f"{folder}: trained on aircraft {rec['source']} (sha256 "
                             f"{rec['sha256'][:12]}...), but {ac.source} hashes to "
                             f"{ac.sha256[:12]}.... Fix: load it with the aircraft file it was "
                             "trained on, or retrain.")
    try:
        with np.load(io.BytesIO(raw), allow_pickle=False) as z:
            flat = {k: z[k] for k in z.files}
    except (ValueError, OSError, EOFError, KeyError, zipfile.BadZipFile) as exc:
        raise ModelFileError(f"{w_p}: unreadable ({type(exc).__name__}: {exc}). Fix: "
                             "retrain.") from None
    n_out = len(cfg.outputs)
    # a lowfi-gp's arrays have a row per training row: its skeleton takes the saved count
    rows = flat["param.centres"].shape[0] if (
        cfg.kind == "lowfi-gp" and np.ndim(flat.get("param.centres")) == 2) else 2
    dummy_x = np.zeros((rows, 8))
    dummy_y = np.zeros((rows, n_out))
    options = {**DEFAULT_PHYSICS, **(meta.get("physics") or {})}
    if (set(options) != set(DEFAULT_PHYSICS) or not isinstance(options["inplane_force"], bool)
            or not isinstance(options["n_stations"], int) or options["n_stations"] < 2):
        raise ModelFileError(f"{meta_p}: physics {meta.get('physics')!r}; expected "
                             "{'inplane_force': true or false, 'n_stations': an integer >= 2}. "
                             "Fix: retrain.")
    model = LowFidelityModel(ac, n_stations=options["n_stations"],
                             inplane_force=options["inplane_force"])
    skel = build(cfg, dummy_x, dummy_y, model=model, induced_spread=np.ones(6),
                 skeleton=True)
    norms = {}
    for name in ("x_norm", "y_norm", "t_norm"):
        if f"{name}.mean" in flat:
            norms[name] = Normaliser(jnp.asarray(flat[f"{name}.mean"]),
                                     jnp.asarray(flat[f"{name}.std"]))
    for name, n in norms.items():
        skel = eqx.tree_at(lambda s, name=name: getattr(s, name), skel, n)
    params = eqx.filter(skel, skel.trainable())
    paths = jax.tree_util.tree_leaves_with_path(params)
    new = []
    for path, leaf in paths:
        k = "param" + jax.tree_util.keystr(path)
        if (k == "param.calibration" and k not in flat
                and meta.get("format_version") != CALIBRATION_FORMAT):
            flat[k] = np.zeros(np.shape(leaf))  # saved before PIML-A had a recalibration
        if k not in flat or flat[k].shape != np.shape(leaf):
            raise ModelFileError(f"{w_p}: array {k} missing or of the wrong shape for a "
                                 f"{cfg.kind} of this architecture. Fix: retrain.")
        new.append(jnp.asarray(flat[k], dtype=jnp.float64))
    treedef = jax.tree_util.tree_structure(params)
    params = jax.tree_util.tree_unflatten(treedef, new)
    _, static = eqx.partition(skel, skel.trainable())
    sur = eqx.combine(params, static)
    gate = meta.get("physics_gate") or []
    if gate:
        if not hasattr(sur, "gate") or len(gate) != n_out or any(g not in (0, 1) for g in gate):
            raise ModelFileError(f"{meta_p}: physics_gate {gate} does not fit a {cfg.kind} with "
                                 f"{n_out} outputs. Fix: retrain.")
        sur = dataclasses.replace(sur, gate=tuple(float(g) for g in gate))
    return sur


def load_any(folder: str | Path, aircraft=None):
    """A folder written by :func:`save_model`: one surrogate, or an :class:`Ensemble` of the
    members its ``ensemble.json`` names (each checked against the hash recorded there); or one
    written by ``vtol-aero refine``: a :class:`vtol_aero.discrepancy.Refined` model."""
    folder = Path(folder)
    from .discrepancy import Refined, is_refined, load_refined

    if is_refined(folder):  # written by 'vtol-aero refine'
        meta, disc = load_refined(folder)
        base = load_any(folder / "base", aircraft)
        outputs = tuple((base.members[0] if isinstance(base, Ensemble) else base).output_names)
        if list(outputs) != list(meta["outputs"]):
            raise ModelFileError(f"{folder}: refined.json's outputs {meta['outputs']} are not the "
                                 f"base model's {list(outputs)}. Fix: rerun 'vtol-aero refine'.")
        return Refined(base, disc, outputs)
    if not is_ensemble(folder):
        if any(folder.glob("member-*")) and not (folder / "model.json").exists():
            raise ModelFileError(f"{folder}: member-* folders without ensemble.json (not written "
                                 "by this vtol-aero, or damaged). Fix: retrain with "
                                 "'vtol-aero train --ensemble N'.")
        return load_model(folder, aircraft)
    p = folder / "ensemble.json"
    if (folder / "model.json").exists() or (folder / "weights.npz").exists():
        raise ModelFileError(f"{folder}: holds both an ensemble (ensemble.json) and a single "
                             "model (model.json / weights.npz). Fix: retrain into a new folder.")
    try:
        ens = json.loads(p.read_text(encoding="utf-8"))
        members = dict(ens["members"])
    except (json.JSONDecodeError, UnicodeDecodeError, KeyError, TypeError, ValueError) as exc:
        raise ModelFileError(f"{p}: unreadable ({exc!r}). Fix: retrain.") from None
    found = {m.name for m in folder.glob("member-*")}
    if found != set(members) or not members:
        raise ModelFileError(f"{p}: names members {sorted(members)}, the folder holds "
                             f"{sorted(found)}. Fix: retrain into a new folder.")
    out = []
    for name in sorted(members, key=lambda n: int(n.split("-")[1])):
        meta, _ = load_meta(folder / name)
        if meta["sha256"] != members[name]:
            raise ModelFileError(f"{folder / name}: not the member {p} recorded (hash "
                                 "differs). Fix: retrain, or restore the folder from a copy.")
        out.append(load_model(folder / name, aircraft))
    return Ensemble(out)
