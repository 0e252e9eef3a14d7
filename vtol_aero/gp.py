"""Gaussian-process discrepancy of the physics: the ``lowfi-gp`` surrogate's fit.

Kennedy and O'Hagan's (2001) multi-fidelity form with the scale fixed at one:

    y_j(x) = lowfi_j(x) + delta_j(x),   delta_j ~ GP(m_j, s_j^2 exp(-|(u - u')/l_j|^2 / 2))

per output ``j``, where ``u`` is the inputs normalised with the training rows' mean and spread
and ``l_j`` (8,) are one length per input (automatic relevance determination). The mean
``m_j``, signal ``s_j``, lengths and a noise ``n_j`` (a nugget: the residual that no smooth
function of the inputs explains) are chosen by maximising the log marginal likelihood of the
training rows (Rasmussen and Williams 2006, eq. 2.30), with gradients from JAX and scipy's
L-BFGS-B, from two starting lengths. Nothing but the training rows is used: no held-out slice,
no validation rows. The fitted model is the posterior mean; its predictive standard deviation
(the posterior's plus the noise) is what the trim commands report as the model's spread.

An output whose leave-one-out error (closed form: ``e_i = w_i / (K^-1)_ii``, Rippa 1999) is not
below the bare physics' error on the same rows comes from the physics alone (its gate is 0).
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
from scipy.optimize import minimize

__all__ = ["fit_gp", "kernel", "LOG_BOUNDS", "MAX_ROWS"]

# the fit holds (n, n, 8) distances and its gradient, and the model K^-1 per output (k, n, n):
# at 2000 rows and 7 outputs about 0.25 GB each; beyond that a network is the better tool
MAX_ROWS = 2000

# bounds of the log hyperparameters: lengths (normalised inputs, whose spread is 1), signal and
# noise (both in units of the residual's spread)
LOG_BOUNDS = {"length": (math.log(0.05), math.log(100.0)), "signal": (math.log(1e-2),
              math.log(1e2)), "noise": (math.log(1e-3), math.log(1.0))}
START_LENGTHS = (1.0, 3.0)
JITTER = 1e-8  # relative to the signal variance, on the diagonal


def kernel(u, v, inv_length, signal2):
    """Squared-exponential kernel between rows u (m, 8) and v (n, 8): (m, n)."""
    d = (u[:, None, :] - v[None, :, :]) * inv_length
    return signal2 * jnp.exp(-0.5 * jnp.sum(d * d, axis=-1))


def _gram(u, theta):
    inv_l = jnp.exp(-theta[:8])
    s2, n2 = jnp.exp(2 * theta[8]), jnp.exp(2 * theta[9])
    return kernel(u, u, inv_l, s2) + (n2 + JITTER * s2) * jnp.eye(u.shape[0])


@jax.jit
def _nll(theta, u, z):
    """Negative log marginal likelihood of z (n,) at rows u (n, 8), mean z's own mean."""
    k = _gram(u, theta)
    chol = jnp.linalg.cholesky(k)
    r = z - theta[10]
    a = jax.scipy.linalg.cho_solve((chol, True), r)
    return 0.5 * r @ a + jnp.sum(jnp.log(jnp.diag(chol))) + 0.5 * z.shape[0] * math.log(
        2 * math.pi)


_nll_grad = jax.jit(jax.value_and_grad(_nll))


def _fit_one(u, z) -> tuple[np.ndarray, float, str]:
    """The hyperparameters (11,) of one output's residual z (normalised), its negative log
    marginal likelihood, and the optimiser's message."""
    lb = [LOG_BOUNDS["length"]] * 8 + [LOG_BOUNDS["signal"], LOG_BOUNDS["noise"], (-10, 10)]
    best = None
    for ell in START_LENGTHS:
        th0 = np.r_[np.full(8, math.log(ell)), 0.0, math.log(0.05), float(np.mean(z))]

        def f(th):
            v, g = _nll_grad(jnp.asarray(th), u, z)
            v = float(v)
            if not math.isfinite(v):  # a Gram matrix that lost definiteness: step back
                return 1e30, np.zeros_like(th)
            return v, np.asarray(g)

        res = minimize(f, th0, jac=True, method="L-BFGS-B", bounds=lb,
                       options={"maxiter": 300})
        if best is None or res.fun < best.fun:
            best = res
    return np.asarray(best.x), float(best.fun), str(best.message)


def fit_gp(u, residual, names, progress: bool = False) -> dict:
    """Fit one GP per output to ``residual`` (n, k) (data minus physics, normalised per output)
    at normalised inputs ``u`` (n, 8). Returns the arrays of the ``lowfi-gp`` surrogate
    (``inv_length`` (k, 8), ``signal2`` (k,), ``mean`` (k,), ``weights`` (n, k), ``k_inv``
    (k, n, n), ``noise2`` (k,)), the leave-one-out errors (n, k) in the same units and a record
    per output."""
    from tqdm.auto import tqdm

    u = jnp.asarray(u, dtype=float)
    r = np.asarray(residual, dtype=float)
    n, k = r.shape
    inv_l, s2, mean, n2 = np.zeros((k, 8)), np.zeros(k), np.zeros(k), np.zeros(k)
    w, kinv, loo = np.zeros((n, k)), np.zeros((k, n, n)), np.zeros((n, k))
    record = {}
    for j in tqdm(range(k), desc="lowfi-gp: marginal likelihood", disable=not progress,
                  leave=False):
        th, nll, msg = _fit_one(u, jnp.asarray(r[:, j]))
        gram = np.asarray(_gram(u, jnp.asarray(th)))
        # the inverse by its Cholesky factor: the weights and the leave-one-out errors need it
        ci = np.linalg.inv(np.linalg.cholesky(gram))
        kinv[j] = ci.T @ ci
        inv_l[j], s2[j], mean[j] = np.exp(-th[:8]), math.exp(2 * th[8]), th[10]
        n2[j] = math.exp(2 * th[9])
        w[:, j] = kinv[j] @ (r[:, j] - mean[j])
        loo[:, j] = w[:, j] / np.diag(kinv[j])
        record[names[j]] = {"lengths": [float(v) for v in np.exp(th[:8])],
                            "signal": float(math.exp(th[8])), "noise": float(math.exp(th[9])),
                            "mean": float(th[10]), "neg_log_marginal_likelihood": nll,
                            "optimiser": msg}
    return {"inv_length": inv_l, "signal2": s2, "mean": mean, "weights": w, "k_inv": kinv,
            "noise2": n2, "loo": loo, "record": record}
