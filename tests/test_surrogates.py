"""Surrogates and training through the physics (issue 3, sections 3-4)."""

import dataclasses
import json

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.test_util import check_grads

from vtol_aero.cli import main
from vtol_aero.data import ModelFileError, bundled
from vtol_aero.surrogates import SurrogateConfig, build
from vtol_aero.training import Ensemble, TrainConfig, load_model, rmse, save_model, train

SMALL = dict(width=16, depth=2, correction_width=8, correction_depth=1)


@pytest.fixture(scope="module")
def data():
    ds = bundled("paper")
    tr = ds.part("train")
    return tr.inputs[:24], tr.columns(("CL", "Cm", "power"))[:24]


def _loss(sur, x, y):
    pred = jax.vmap(sur)(x)
    return jnp.mean((sur.y_norm(pred) - sur.y_norm(y)) ** 2)


@pytest.mark.parametrize("kind", ["ann", pytest.param("piml-a", marks=pytest.mark.slow),
                                  pytest.param("piml-b", marks=pytest.mark.slow)])
def test_gradient_through_the_physics_matches_finite_differences(default_model, data, kind):
    x, y = data
    cfg = SurrogateConfig(kind=kind, outputs=("CL", "Cm", "power"), **SMALL)
    sur = build(cfg, x, y, model=default_model, key=jax.random.PRNGKey(1))
    params, static = eqx.partition(sur, sur.trainable())
    leaves, treedef = jax.tree.flatten(params)
    rng = np.random.default_rng(0)
    direction = jax.tree.unflatten(treedef, [jnp.asarray(rng.normal(size=np.shape(p)))
                                             for p in leaves])

    @jax.jit  # compiled once: run eagerly, the physics is dispatched op by op
    def f(eps):  # loss along a random direction in parameter space
        p = jax.tree.map(lambda a, d: a + eps * d, params, direction)
        return _loss(eqx.combine(p, static), jnp.asarray(x[:4]), jnp.asarray(y[:4]))

    check_grads(f, (0.0,), order=1, modes=["fwd", "rev"], eps=1e-5, atol=1e-5, rtol=1e-4)


# PIML-B can move only what the induced velocities reach (the blown wing; not the solver's power),
# so its loss falls little: the paper's finding that PIML-B stays close to the low-fidelity model
@pytest.mark.parametrize("kind, factor", [
    ("ann", 0.7), pytest.param("piml-b", 0.999, marks=pytest.mark.slow), ("piml-a", 0.7)])
def test_training_reduces_the_loss(default_model, data, kind, factor):
    x, y = data
    cfg = SurrogateConfig(kind=kind, outputs=("CL", "Cm", "power"), **SMALL)
    tc = TrainConfig(steps=60, eval_every=5, patience=1000, pretrain_steps=200,
                     pretrain_points=64, early_stop_fraction=0.0)
    sur0 = build(cfg, x, y, model=default_model, key=jax.random.PRNGKey(0))
    sur, hist = train(cfg, x, y, model=default_model, tc=tc, progress=False)
    assert hist.train_loss[-1] < factor * hist.train_loss[0]
    if kind == "ann":  # same initialisation: the trained net fits its training rows better
        assert np.all(rmse(sur, x, y) < rmse(sur0, x, y))


@pytest.mark.parametrize("kind", ["lowfi", "ann", pytest.param("piml-a", marks=pytest.mark.slow),
                                  pytest.param("piml-b", marks=pytest.mark.slow)])
def test_saved_model_predicts_identically(tmp_path, default_model, data, kind):
    x, y = data
    cfg = SurrogateConfig(kind=kind, outputs=("CL", "Cm", "power"), **SMALL)
    if kind in ("lowfi", "ann"):
        sur, hist = train(cfg, x, y, model=default_model, progress=False,
                          tc=TrainConfig(steps=3))
    else:
        # what training leaves in a physics-infused model, without compiling a training step
        # (about 20 s a kind; test_training_reduces_the_loss trains them): every trainable
        # array moved off its initial value and a physics gate that mixes both sources
        from vtol_aero.training import History

        sur = build(cfg, x, y, model=default_model, key=jax.random.PRNGKey(3))
        params, static = eqx.partition(sur, sur.trainable())
        rng = np.random.default_rng(3)
        params = jax.tree.map(lambda a: a + 0.05 * rng.normal(size=np.shape(a)), params)
        sur = dataclasses.replace(eqx.combine(params, static), gate=(1.0, 0.0, 1.0))
        hist = History(step=[0, 1], train_loss=[1.0, 0.5], stop_loss=[1.0, 0.6],
                       gate=[1.0, 0.0, 1.0], config=dataclasses.asdict(TrainConfig()))
    save_model(sur, tmp_path / kind, hist)
    back = load_model(tmp_path / kind)
    np.testing.assert_array_equal(np.asarray(sur.batch(x[:5])), np.asarray(back.batch(x[:5])))
    assert getattr(back, "gate", ()) == getattr(sur, "gate", ())


def test_piml_a_recalibration_starts_at_least_squares_and_is_free_of_the_penalty(
        default_model, data):
    # data that are an exact affine map of PIML-A's physics outputs, output by output (what the
    # recalibration can represent), are reproduced by its least-squares start to round-off, with
    # the networks untouched, through both the model's path and the training loss's; and the
    # correction penalty does not see the recalibration (only the correction network)
    from vtol_aero.training import _calibrate, _loss_terms

    x, y = data
    cfg = SurrogateConfig(kind="piml-a", outputs=("CL", "Cm", "power"), **SMALL)
    sur = build(cfg, x, y, model=default_model, key=jax.random.PRNGKey(2))
    y_p = np.asarray(jax.jit(jax.vmap(sur.physics_outputs))(x))
    y_t = y_p * np.array([1.3, 0.8, 1.1]) + np.array([0.05, -0.02, 300.0])
    cal = _calibrate(sur, x, y_t)
    assert np.abs(np.asarray(cal.calibration)).max() > 0.1
    err = np.abs(np.asarray(jax.jit(jax.vmap(cal.learned))(x)) - y_t).max(axis=0)
    assert np.all(err < 1e-9 * np.abs(y_t).max(axis=0)), err
    fit, pen = eqx.filter_jit(_loss_terms)(cal, x, y_t, None)
    assert float(fit) < 1e-18 and float(pen) == 0.0


def test_a_recalibrated_piml_a_is_format_4_and_older_files_load_without_one(
        tmp_path, default_model, data):
    import hashlib
    import io

    from test_safety import _rehash

    x, y = data
    cfg = SurrogateConfig(kind="piml-a", outputs=("CL", "Cm", "power"), **SMALL)
    sur = build(cfg, x, y, model=default_model, key=jax.random.PRNGKey(2))
    # no recalibration: the format older readers know, and it loads with none
    d2 = save_model(sur, tmp_path / "plain")
    assert json.loads((d2 / "model.json").read_text())["format_version"] == 2
    assert not np.any(np.asarray(load_model(d2).calibration))
    # with one: version 4, so a reader that predates it refuses the file
    cal = sur.calibration.at[1].set(0.5).at[0, 2].set(-0.1)
    d4 = save_model(eqx.tree_at(lambda m: m.calibration, sur, cal), tmp_path / "cal")
    meta = json.loads((d4 / "model.json").read_text())
    assert meta["format_version"] == 4
    np.testing.assert_array_equal(np.asarray(load_model(d4).calibration), np.asarray(cal))
    # a version-4 file without its recalibration is refused, not read as "none"
    with np.load(d4 / "weights.npz") as z:
        arrays = {k: z[k] for k in z.files if k != "param.calibration"}
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    (d4 / "weights.npz").write_bytes(buf.getvalue())
    meta["weights_sha256"] = hashlib.sha256(buf.getvalue()).hexdigest()
    (d4 / "model.json").write_text(json.dumps(meta))
    _rehash(d4)
    with pytest.raises(ModelFileError, match="calibration"):
        load_model(d4)


def test_a_model_of_the_inplane_physics_loads_onto_that_physics(tmp_path, data):
    # the physics' options are part of the model: loaded onto the default physics instead, the
    # same weights would predict other numbers without a word (that the option changes the
    # loads: tests/test_validation.py; that a loaded model predicts identically: above)
    from test_safety import _rehash

    from vtol_aero import LowFidelityModel

    x, y = data
    physics = LowFidelityModel("default", inplane_force=True, n_stations=12)
    sur, hist = train(SurrogateConfig(kind="lowfi", outputs=("CL", "Cm", "power")), x, y,
                      model=physics, progress=False)
    d = save_model(sur, tmp_path / "m", hist)
    meta = json.loads((d / "model.json").read_text())
    # a version 2 reader refuses it rather than loading it onto its default physics
    assert meta["format_version"] == 3
    assert meta["physics"] == {"inplane_force": True, "n_stations": 12}
    back = load_model(d).physics()
    assert back.inplane and back.rotor_params.r.shape == physics.rotor_params.r.shape
    # default physics: format 2 and no record, as before
    d2 = save_model(build(SurrogateConfig(kind="lowfi", outputs=("CL", "Cm", "power")), x, y),
                    tmp_path / "m2")
    assert json.loads((d2 / "model.json").read_text())["format_version"] == 2
    assert not load_model(d2).physics().inplane
    # a physics record that is not one is refused, even with a consistent hash
    meta["physics"] = {"inplane_force": "yes", "n_stations": 12}
    (d / "model.json").write_text(json.dumps(meta))
    _rehash(d)
    with pytest.raises(ModelFileError, match="physics"):
        load_model(d)


def test_bad_model_files_are_refused(tmp_path, default_model, data):
    x, y = data
    cfg = SurrogateConfig(kind="ann", outputs=("CL", "Cm", "power"), **SMALL)
    sur, _ = train(cfg, x, y, model=default_model, progress=False, tc=TrainConfig(steps=2))
    d = save_model(sur, tmp_path / "m")
    w = (d / "weights.npz").read_bytes()
    (d / "weights.npz").write_bytes(w[:-20] + bytes(20))
    with pytest.raises(ModelFileError, match="do not match the hash"):
        load_model(d)
    d2 = save_model(sur, tmp_path / "m2", aircraft=default_model.aircraft)
    other = dataclasses.replace(default_model.aircraft, sha256="0" * 64, source="other.toml")
    with pytest.raises(ModelFileError, match="trained on aircraft"):
        load_model(d2, other)
    meta = json.loads((d2 / "model.json").read_text())
    meta["aircraft"]["sha256"] = "0" * 64  # an edit is caught by model.json's own hash
    (d2 / "model.json").write_text(json.dumps(meta))
    with pytest.raises(ModelFileError, match="does not match the sha256"):
        load_model(d2)
    (d2 / "model.json").write_text("{not json")
    with pytest.raises(ModelFileError, match="not valid JSON"):
        load_model(d2)
    with pytest.raises(ModelFileError, match="not a saved model"):
        load_model(tmp_path / "nothing")


def test_a_surrogate_as_a_function_of_its_learned_arrays(default_model, data):
    # f(x, p) is the surrogate itself; the physics is not among p; two PIML-A of different
    # weights (another seed) lower to one program, so one compile serves both
    x, y = data
    cfg = SurrogateConfig(kind="piml-a", outputs=("CL", "Cm", "power"), **SMALL)
    a = build(cfg, x, y, model=default_model, key=jax.random.PRNGKey(1))
    b = build(cfg, x, y, model=default_model, key=jax.random.PRNGKey(2))
    b = eqx.tree_at(lambda m: m.correction, b, jax.tree.map(  # a nonzero correction too
        lambda w: w + 0.01 if eqx.is_array(w) else w, b.correction))
    fa, pa = a.learned_split()
    fb, pb = b.learned_split()
    learned = jax.tree.leaves(eqx.filter((a.x_norm, a.y_norm, a.t_norm, a.transfer,
                                          a.correction, a.calibration), eqx.is_array))
    assert [np.shape(v) for v in pa] == [np.shape(v) for v in learned]
    for sur, f, p in ((a, fa, pa), (b, fb, pb)):
        for row in x[:3]:
            assert np.allclose(np.asarray(f(jnp.asarray(row), p)), np.asarray(sur(row)),
                               rtol=1e-14, atol=1e-14)
    assert not np.allclose(np.asarray(fa(x[0], pa)), np.asarray(fb(x[0], pb)))
    lower = [jax.jit(f).lower(jnp.asarray(x[0]), p).as_text() for f, p in ((fa, pa), (fb, pb))]
    assert lower[0] == lower[1]


def test_training_is_reproducible_from_its_seed(default_model, data):
    # issue 5: a run is reproducible from its seed; another seed gives another network
    x, y = data
    cfg = SurrogateConfig(kind="ann", outputs=("CL", "Cm", "power"), **SMALL)

    def weights(seed):
        sur = train(cfg, x, y, model=default_model, progress=False,
                    tc=TrainConfig(steps=30, seed=seed))[0]
        return [np.asarray(a) for a in jax.tree_util.tree_leaves(eqx.filter(sur, eqx.is_array))]

    a, b, c = weights(3), weights(3), weights(4)
    assert all(np.array_equal(u, v) for u, v in zip(a, b, strict=True))
    assert not all(np.array_equal(u, v) for u, v in zip(a, c, strict=True))


def test_ensemble_spread_and_coverage(default_model, data):
    x, y = data
    cfg = SurrogateConfig(kind="ann", outputs=("CL", "Cm", "power"), **SMALL)
    members = [train(cfg, x, y, model=default_model, progress=False,
                     tc=TrainConfig(steps=40, seed=s))[0] for s in range(3)]
    ens = Ensemble(members)
    mu, sd = ens.predict(x)
    assert np.all(sd > 0)
    cov = ens.coverage(x, y)
    assert np.all((cov >= 0) & (cov <= 1))


@pytest.mark.slow
def test_cli_train_and_evaluate_model(tmp_path, capsys):
    out = tmp_path / "m"
    assert main(["train", "--model", "piml-b", "--data", "paper", "--out", str(out / "piml-b"),
                 "--steps", "5", "--width", "8", "--depth", "1", "--quiet"]) == 0
    # a second model folder without training (the physics alone): the table takes any mix
    assert main(["train", "--model", "lowfi", "--data", "paper", "--out", str(out / "phys"),
                 "--quiet"]) == 0
    capsys.readouterr()
    assert main(["evaluate-model", str(out / "piml-b"), str(out / "phys"), "--data", "paper",
                 "-o", str(tmp_path / "ev"), "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert set(doc["rmse"]) == {"lowfi", "piml-b", "phys"}
    assert doc["rmse"]["phys"] == pytest.approx(doc["rmse"]["lowfi"], rel=1e-9)
    for f in ("rmse.csv", "rmse.png", "scatter.png", "convergence.png",
              "piml-b_induced_corrections.png"):
        assert (tmp_path / "ev" / f).is_file()
    # a bad dataset is a one-line user error, exit 2
    assert main(["train", "--model", "ann", "--data", str(tmp_path / "none.csv"), "--out",
                 str(out / "x")]) == 2
    assert "no such file" in capsys.readouterr().err


def test_cross_validation_scores_each_setting_on_held_out_folds(data):
    """select_regularisation (vtol-aero train --cv): a weight decay so strong that the network
    collapses to its output bias (AdamW: lr x decay ~ 1 per step) must score as the constant
    predictor that guesses each fold's training mean, computed here with numpy; a plain network
    beats it on these rows and is selected."""
    from vtol_aero.training import select_regularisation

    x, y = data
    cfg = SurrogateConfig(kind="ann", outputs=("CL", "Cm", "power"), **SMALL)
    grid = ({"width": 16, "depth": 2, "weight_decay": 0.0},
            {"width": 16, "depth": 2, "weight_decay": 300.0})
    _, tc, rec = select_regularisation(cfg, x, y, k=2, grid=grid, progress=False,
                                       tc=TrainConfig(steps=300, early_stop_fraction=0.0))
    folds = np.array_split(np.random.default_rng(0).permutation(len(x)), 2)
    const = []
    for test in folds:
        fit = np.setdiff1d(np.arange(len(x)), test)
        mu, sd = y[fit].mean(axis=0), y[fit].std(axis=0)
        const.append(np.mean(((y[test] - mu) / sd) ** 2))
    assert rec["table"][1]["cv_loss"] == pytest.approx(np.mean(const), rel=0.1)
    assert rec["selected"]["weight_decay"] == 0.0 and tc.weight_decay == 0.0


def test_compare_tables_each_model_against_its_own_predictions(default_model, tmp_path):
    """vtol_aero.compare (what 'vtol-aero evaluate-model' prints): the baseline's RMSE is the
    physics evaluated here through the paper interface, an independent path from the lowfi
    surrogate that compare() builds; a network's is its own predictions' RMSE, both computed
    with numpy here. Mismatched outputs and an empty split are clear errors."""
    from vtol_aero.compare import compare
    from vtol_aero.data import DataError
    from vtol_aero.model import InputError
    from vtol_aero.paper import paper_function

    ds = bundled("paper")
    ds = ds.select(np.isin(np.arange(len(ds)), np.flatnonzero(ds.split == "validation")[:6]))
    outputs = ("CL", "Cm", "power")
    x, y = ds.inputs, ds.columns(outputs)
    ann = build(SurrogateConfig(kind="ann", outputs=outputs, **SMALL), x, y,
                model=default_model, key=jax.random.PRNGKey(3))
    cmp = compare({"ann": ann}, ds, split="validation")
    assert list(cmp.rmse) == ["lowfi", "ann"] and cmp.rows == 6
    phys = np.asarray(jax.jit(jax.vmap(paper_function(default_model, outputs)))(x))
    np.testing.assert_allclose(cmp.rmse["lowfi"], np.sqrt(np.mean((phys - y) ** 2, axis=0)),
                               rtol=1e-9)
    own = np.asarray(jax.vmap(ann)(jnp.asarray(x)))
    np.testing.assert_allclose(cmp.rmse["ann"], np.sqrt(np.mean((own - y) ** 2, axis=0)),
                               rtol=1e-9)
    np.testing.assert_allclose(cmp.data_std, y.std(axis=0))
    assert cmp.csv().splitlines()[0] == "model,CL,Cm,power"
    paths = cmp.write(tmp_path)
    assert all(p.is_file() for p in paths) and len(paths) == 4
    other = build(SurrogateConfig(kind="ann", outputs=("CL",), **SMALL), x, y[:, :1],
                  model=default_model)
    with pytest.raises(InputError, match="same outputs"):
        compare({"ann": ann, "other": other}, ds)
    with pytest.raises(DataError, match="no usable rows in split 'train'"):
        compare({"ann": ann}, ds, split="train")
