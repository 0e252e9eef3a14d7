"""The Gaussian-process discrepancy surrogate ``lowfi-gp`` (vtol_aero.gp, surrogates.LowFiGP)."""

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import trim
from vtol_aero.data import bundled
from vtol_aero.gp import LOG_BOUNDS, _nll, fit_gp
from vtol_aero.model import InputError
from vtol_aero.surrogates import SurrogateConfig
from vtol_aero.training import (
    GP_FORMAT,
    TrainConfig,
    load_model,
    save_model,
    train,
    train_on_dataset,
)


def _rows(n, seed):
    rng = np.random.default_rng(seed)
    u = rng.uniform(-1.5, 1.5, size=(n, 8))
    z = np.stack([np.sin(2 * u[:, 0]) + 0.3 * u[:, 1], np.cos(u[:, 2]) * u[:, 3]], axis=1)
    return u, z


def test_leave_one_out_errors_are_those_of_refits_without_the_row():
    """The closed-form leave-one-out error (Rippa 1999) against the posterior mean computed
    again, by plain numpy, from the other rows with the same hyperparameters."""
    u, z = _rows(30, 0)
    fit = fit_gp(u, z, ("a", "b"))
    for j in range(2):
        inv_l, s2, m = fit["inv_length"][j], fit["signal2"][j], fit["mean"][j]
        rec = fit["record"]["ab"[j]]
        n2 = rec["noise"] ** 2
        for i in (0, 7, 29):
            keep = np.arange(30) != i
            d = (u[keep][:, None, :] - u[keep][None, :, :]) * inv_l
            k = s2 * np.exp(-0.5 * (d**2).sum(-1)) + (n2 + 1e-8 * s2) * np.eye(29)
            kv = s2 * np.exp(-0.5 * (((u[keep] - u[i]) * inv_l) ** 2).sum(-1))
            pred = m + kv @ np.linalg.solve(k, z[keep, j] - m)
            np.testing.assert_allclose(fit["loo"][i, j], z[i, j] - pred, rtol=1e-6,
                                       atol=1e-9)


def test_the_hyperparameters_maximise_the_marginal_likelihood():
    """Each hyperparameter that is not at a bound: a step either way does not raise the
    likelihood (a local optimum of what the fit claims to maximise)."""
    u, z = _rows(40, 1)
    fit = fit_gp(u, z, ("a", "b"))
    for j, name in enumerate("ab"):
        rec = fit["record"][name]
        th = np.r_[np.log(rec["lengths"]), np.log(rec["signal"]), np.log(rec["noise"]),
                   rec["mean"]]
        f0 = float(_nll(jnp.asarray(th), jnp.asarray(u), jnp.asarray(z[:, j])))
        assert f0 == pytest.approx(rec["neg_log_marginal_likelihood"], rel=1e-9)
        bounds = [LOG_BOUNDS["length"]] * 8 + [LOG_BOUNDS["signal"], LOG_BOUNDS["noise"],
                                                (-np.inf, np.inf)]
        interior = [q for q in range(11) if bounds[q][0] + 0.05 < th[q] < bounds[q][1] - 0.05]
        assert len(interior) >= 3
        for q in interior:
            for h in (-0.05, 0.05):
                t = th.copy()
                t[q] += h
                f = float(_nll(jnp.asarray(t), jnp.asarray(u), jnp.asarray(z[:, j])))
                assert f >= f0 - 1e-6 * abs(f0), (name, q, h)


@pytest.fixture(scope="module")
def known(default_model):
    """Rows of the paper data with outputs = the physics + a known discrepancy of alpha alone
    (CL, Cm) and a constant (power)."""
    ds = bundled("paper")
    x = ds.part("train").inputs[:40]
    outs = ("CL", "CD", "Cm", "power")
    lowfi = train(SurrogateConfig(kind="lowfi", outputs=outs), x, np.zeros((40, 4)),
                  model=default_model, progress=False)[0]

    def g(xs):
        a = np.asarray(xs)[:, 1] / 15.0
        return np.stack([0.1 * a**2, 0.002 * a, 0.02 * a, np.full(len(a), 150.0)], axis=1)

    y = np.asarray(lowfi.batch(x)) + g(x)
    sur, hist = train(SurrogateConfig(kind="lowfi-gp", outputs=outs), x, y,
                      model=default_model, progress=False)
    return sur, hist, lowfi, g, ds.part("validation").inputs[:12]


@pytest.mark.slow  # the physics on 40 rows, compiled twice: about 17 s
def test_a_known_discrepancy_is_recovered_and_far_away_the_prior_remains(known):
    sur, hist, lowfi, g, xv = known
    err = np.asarray(sur.batch(xv)) - np.asarray(lowfi.batch(xv)) - g(xv)
    # the alpha-only terms to a tenth of their range over the box, the constant to 1 W
    assert np.max(np.abs(err[:, 0])) < 0.01
    assert np.max(np.abs(err[:, 1])) < 4e-4
    assert np.max(np.abs(err[:, 2])) < 0.004
    assert np.max(np.abs(err[:, 3])) < 1.0
    # the physics gate keeps every output (each is far better than the physics alone)
    assert hist.gate == [1.0] * 4
    # far from every row the kernel vanishes: the discrepancy is the process's mean and the
    # spread its prior standard deviation with the noise (analytic limit)
    far = jnp.full(8, 1e6)
    tn = sur.t_norm
    prior = np.asarray(tn.std * jnp.sqrt(sur.signal2 + sur.noise2))
    np.testing.assert_allclose(sur.discrepancy(far), tn.mean + tn.std * sur.mean, rtol=1e-12)
    np.testing.assert_allclose(sur.predictive_std(far), prior, rtol=1e-12)
    # near the rows the spread is smaller, and never below the noise
    sd_row = np.asarray(sur.predictive_std(jnp.asarray(xv[0])))
    assert np.all(sd_row < prior)
    assert np.all(sd_row >= np.asarray(tn.std * jnp.sqrt(sur.noise2)) * (1 - 1e-12))
    # a trim model reports that spread at its points
    model = trim.TrimModel.from_surrogate(sur, bundled("paper").bounds)
    np.testing.assert_allclose(np.asarray(model.spread(xv[:3])),
                               np.asarray(jax.vmap(sur.predictive_std)(jnp.asarray(xv[:3]))))


@pytest.mark.slow  # shares the fixture above
def test_a_saved_lowfi_gp_loads_identically_as_format_5(known, tmp_path):
    sur, hist, _, _, xv = known
    save_model(sur, tmp_path / "gp", hist)
    meta = json.loads((tmp_path / "gp" / "model.json").read_text())
    assert meta["format_version"] == GP_FORMAT
    back = load_model(tmp_path / "gp")
    np.testing.assert_array_equal(np.asarray(sur.batch(xv)), np.asarray(back.batch(xv)))
    assert back.gate == sur.gate


def test_a_lowfi_gp_ensemble_or_cross_validation_is_refused():
    ds = bundled("paper")
    for kw in ({"ensemble": 2}, {"cv": 3}):
        with pytest.raises(InputError, match="ensemble = 1 and no cv"):
            train_on_dataset("lowfi-gp", ds, TrainConfig(), **kw, progress=False)


def test_a_lowfi_gp_of_more_rows_than_it_takes_is_refused_before_any_work():
    from vtol_aero.gp import MAX_ROWS

    n = MAX_ROWS + 1
    with pytest.raises(InputError, match=f"{n} training rows; it takes at most {MAX_ROWS}"):
        train(SurrogateConfig(kind="lowfi-gp", outputs=("CL", "CD", "Cm", "power")),
              np.zeros((n, 8)), np.zeros((n, 4)), progress=False)


def test_train_refuses_network_options_for_a_lowfi_gp_and_writes_nothing(tmp_path, capsys):
    """--steps, --width, --seed and the like set how a network trains; a Gaussian process
    would ignore them silently, so the command names them and stops before any work."""
    from vtol_aero.cli import main

    out = tmp_path / "gp"
    code = main(["train", "--model", "lowfi-gp", "--data", "paper", "--out", str(out),
                 "--steps", "300", "--width", "32", "--quiet"])
    err = capsys.readouterr().err
    assert code == 2
    assert "--steps 300" in err and "--width 32" in err and "Fix:" in err
    assert not out.exists()
