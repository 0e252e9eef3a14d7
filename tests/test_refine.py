"""trim.refine and the discrepancy it fits.

The loop is tested on an analytic point-mass aircraft (wing lift and drag, two tilting rotors and
four lifting rotors, momentum-free thrust ~ rpm^2 and power ~ rpm^3): cheap to compile, trimmable
at every speed in the box. The "oracle" is the same algebra with other coefficients (lift slope,
zero-lift angle, drag, pitching moment and power changed by 8-20 %), so the base model's trims
fail on it by several per cent of the weight, and every claim the loop makes is checked here by
re-trimming the refined model from scratch and re-evaluating on the oracle with
:func:`trim.verify.verify_trims`, code the loop does not use to decide.
"""

from __future__ import annotations

import json
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import BOX, OUT, toy

import trim
from trim.refine import CHECKPOINT, load_checkpoint, refine
from trim.verify import verify_schedule, verify_trims
from vtol_aero.aircraft import load_aircraft
from vtol_aero.discrepancy import fit_discrepancy
from vtol_aero.oracle import OracleResult

BASE = dict(slope=4.5, a0=0.05, cd0=0.03, cm0=0.02, power=1.0)
TRUTH = dict(slope=4.0, a0=0.04, cd0=0.036, cm0=0.024, power=1.08)
SPEEDS = [0.0, 15.0, 30.0, 45.0]


class ToyOracle:
    name = "toy truth"
    output_names = OUT

    def __init__(self, fail_if=None):
        self.f = jax.jit(jax.vmap(toy(**TRUTH)))
        self.calls = 0
        self.rows = 0
        self.fail_if = fail_if  # rows (m, 8) -> bool (m,): answered "not_converged"

    def __call__(self, x):
        self.calls += 1
        self.rows += len(x)
        y = np.array(self.f(jnp.asarray(x)))
        st = np.array(["ok"] * len(x), dtype=object)
        if self.fail_if is not None:
            bad = self.fail_if(x)
            st[bad] = "not_converged"
            y[bad] = np.nan
        return OracleResult(np.asarray(x), y, OUT, st.astype(str), f"{len(x)} rows", 0.0, "toy")


@pytest.fixture(scope="module")
def aircraft():
    return load_aircraft("default")


def base_model(ac):
    return trim.TrimModel("toy", toy(**BASE), OUT, dict(BOX), ac)


def _check(model, oracle, tol=0.01, power_tol=0.03):
    results = [trim.solve_trim(model, v) for v in SPEEDS]
    return verify_trims(model, results, oracle, tol, power_tol)


def test_refine_makes_every_trim_hold_on_the_oracle(aircraft, tmp_path):
    before = _check(base_model(aircraft), ToyOracle())
    assert not before.holds  # the base model is wrong by several per cent on the oracle
    assert max(p.worst for p in before.points if math.isfinite(p.worst)) > 0.03
    oracle = ToyOracle()
    res = refine(base_model(aircraft), oracle, SPEEDS, budget=30, folder=tmp_path,
                 progress=False, say=None)
    assert res.status == "converged", res.message
    assert len(res.row_round) <= 30 and oracle.rows == len(res.row_round)
    # re-trimmed from scratch and re-evaluated on the oracle: every trim holds
    after = _check(res.model, ToyOracle())
    assert after.holds, after.table()
    assert all(p.worst <= 0.01 and abs(p.power_error) <= 0.03 for p in after.points)
    # and they are the trims the loop reported
    for p, q in zip(after.points, res.verification.points):
        np.testing.assert_allclose(p.inputs, q.inputs, atol=1e-6)
    # the checkpoint holds every row the oracle answered, in order
    x, names, y, st, rd = load_checkpoint(tmp_path)
    np.testing.assert_array_equal(x, res.rows.inputs)
    assert list(rd) == list(res.row_round)


class Interrupted(ToyOracle):
    """The toy truth, interrupted (Ctrl-C) when asked for its batch number ``at`` (from 0)."""

    def __init__(self, at):
        super().__init__()
        self.at = at

    def __call__(self, x):
        if self.calls == self.at:
            raise KeyboardInterrupt
        return super().__call__(x)


def test_resume_asks_the_oracle_for_nothing_it_already_answered(aircraft, tmp_path):
    first = Interrupted(2)
    with pytest.raises(KeyboardInterrupt):
        refine(base_model(aircraft), first, SPEEDS, budget=30, folder=tmp_path,
               progress=False, say=None)
    asked = len(load_checkpoint(tmp_path)[0])
    assert asked == first.rows > 0
    second = ToyOracle()
    res = refine(base_model(aircraft), second, SPEEDS, budget=30, folder=tmp_path, resume=True,
                 progress=False, say=None)
    full = ToyOracle()
    ref = refine(base_model(aircraft), full, SPEEDS, budget=30, progress=False, say=None)
    assert res.status == ref.status == "converged"
    assert second.rows == full.rows - asked  # only the rows that had not come back
    np.testing.assert_array_equal(res.rows.inputs, ref.rows.inputs)
    assert (tmp_path / CHECKPOINT).is_file()


def test_oracle_failures_and_budget_end_with_a_status(aircraft):
    # the oracle cannot answer at 30 m/s: that speed is given up by name, the rest hold
    res = refine(base_model(aircraft), ToyOracle(lambda x: np.abs(x[:, 0] - 30.0) < 1e-9),
                 SPEEDS, budget=40, progress=False, say=None)
    assert res.status == "incomplete", res.message
    state = {t.speed: t.state for t in res.tracks}
    assert state[30.0] == "oracle failed" and "30" in res.message
    assert all(state[v] == "holds" for v in (0.0, 15.0, 45.0))
    # a budget of one round: the loop stops there and says so
    res = refine(base_model(aircraft), ToyOracle(), SPEEDS, budget=4, progress=False, say=None)
    assert res.status == "budget spent" and len(res.row_round) == 4
    assert "budget" in res.message


def test_refine_with_a_transition_makes_every_node_of_a_fresh_schedule_hold(aircraft):
    # the claim is checked with verify_schedule, node by node, on a schedule solved afresh from
    # the refined model (at another node count), code the loop does not use to decide
    v_final = 30.0
    base = base_model(aircraft)
    before = trim.transition(base, v_final=v_final, nodes=15, progress=False)
    assert before.ok, before.message
    worst_before = max(p.worst for p in verify_schedule(base, before, ToyOracle()).points)
    assert worst_before > 0.02  # the base model's schedule is wrong on the oracle
    oracle = ToyOracle()
    res = refine(base, oracle, [15.0, 30.0], budget=60, transition=v_final,
                 transition_nodes=10, node_rows=4, progress=False, say=None)
    assert res.schedule.state == "holds", res.message
    assert res.status == "converged" and "transition to 30 m/s: holds" in res.message
    assert oracle.rows == len(res.row_round) <= 60
    after = trim.transition(res.model, v_final=v_final, nodes=15, progress=False)
    assert after.ok, after.message
    ver = verify_schedule(res.model, after, ToyOracle())
    assert max(p.worst for p in ver.points) <= 0.02, ver.table()
    with pytest.raises(ValueError, match="at least 3 nodes"):
        refine(base, ToyOracle(), [15.0], transition=v_final, transition_nodes=2)


def test_a_verification_carries_to_a_moved_trim_exactly_when_the_truth_still_holds(aircraft):
    """Where the oracle differs from the model by a constant, the first-order estimate of
    ``_carries`` is exact: it must say "still holds" exactly when the oracle's own residuals at
    the moved point (computed here directly) are within the tolerance, and never beyond CARRY."""
    from types import SimpleNamespace

    from trim.refine import CARRY, _carries
    from trim.trim_point import mass_properties, trim_residuals
    from trim.verify import force_residuals

    model = base_model(aircraft)
    mp = mass_properties(aircraft)
    x0 = np.asarray(trim.solve_trim(model, 30.0).inputs, dtype=float)
    y0 = np.array([model.outputs_at(x0)[k] for k in OUT])
    offset = np.array([0.004, 0.0, 0.0, 0.0])  # a constant lift error of the model

    def truth(x):  # the oracle's worst residual, from its outputs at x
        y = np.array([model.outputs_at(x)[k] for k in OUT]) + offset
        return max(abs(v) for v in force_residuals(
            trim_residuals(aircraft, dict(zip(OUT, y)), x, 0.0, mp)).values())

    rows = SimpleNamespace(x=x0[None, :], y=(y0 + offset)[None, :])
    assert 0.002 < truth(x0) < 0.01  # the verified row holds within 1 %
    width = BOX["alpha_deg"][1] - BOX["alpha_deg"][0]
    seen = set()
    for d_box in (-0.009, -0.004, -0.001, 0.001, 0.004, 0.009):
        x = x0.copy()
        x[1] += d_box * width
        verdict = _carries(model, x, 0, rows, OUT, aircraft, mp, 0.01, 0.03)
        assert verdict == (truth(x) <= 0.01), (d_box, truth(x))
        seen.add(verdict)
    assert seen == {True, False}  # the moves above span both answers
    x = x0.copy()
    x[1] += 1.5 * CARRY * width  # too far for a first-order estimate, whatever it says
    assert not _carries(model, x, 0, rows, OUT, aircraft, mp, 1.0, 1.0)


def _valley(f, depth=0.01):
    """``f`` with a drag valley in the hover rotors' speed: CD lower by up to ``depth`` (at 300
    RPM), as the reference model's stopped-rotor drag blend has one (docs/reference_model.md)."""
    def g(x):
        n = x[7] / 300.0
        return f(x).at[1].add(-depth * n * jnp.exp(1.0 - n))
    return g


class ValleyOracle(ToyOracle):
    name = "toy truth with a drag valley"

    def __init__(self):
        super().__init__()
        self.f = jax.jit(jax.vmap(_valley(toy(**TRUTH))))


@pytest.mark.slow  # two refines and their checks: about 10 s
def test_slopes_make_the_refined_trims_least_power_on_the_oracle_too(aircraft):
    # the oracle's least-power trims, from trimming the oracle's own function directly: at 45 m/s
    # they spin the hover rotors slowly (the valley), where the base model keeps them still
    speeds = [15.0, 30.0, 45.0]
    truth = trim.TrimModel("truth", _valley(toy(**TRUTH)), OUT, dict(BOX), aircraft)
    best = {v: trim.solve_trim(truth, v) for v in speeds}
    assert all(r.ok for r in best.values())
    gaps, used = {}, {}
    for slopes in (0.0, 0.02):
        oracle = ValleyOracle()
        res = refine(base_model(aircraft), oracle, speeds, budget=60, slopes=slopes,
                     progress=False, say=None)
        assert res.status == "converged", res.message
        after = verify_trims(res.model, [trim.solve_trim(res.model, v) for v in speeds],
                             ValleyOracle(), 0.01, 0.03)
        assert after.holds, after.table()  # re-trimmed from scratch, every trim holds
        gaps[slopes] = [p.power_oracle_W / best[v].power_W - 1
                        for v, p in zip(speeds, after.points)]
        assert oracle.rows == len(res.row_round) <= 60
        used[slopes] = oracle.rows
    # values alone make the trims hold but not least power: 45 m/s costs several per cent more
    assert gaps[0.0][2] > 0.03
    # the slopes' rows correct the model's slopes too: every trim within 1 % of the least power,
    # for rows asked beside the verified trims
    assert max(abs(g) for g in gaps[0.02]) < 0.01, gaps
    assert used[0.02] > used[0.0]


def test_discrepancy_interpolates_its_rows_and_is_zero_beyond_its_speed_support():
    rng = np.random.default_rng(3)
    lo = np.array([v[0] for v in BOX.values()])
    width = np.array([v[1] - v[0] for v in BOX.values()])
    x = lo + rng.uniform(size=(12, 8)) * width
    x[:, 0] = np.repeat([10.0, 20.0, 30.0], 4)
    r = rng.normal(size=(12, 2))
    disc, rec = fit_discrepancy(x, r, lo, width, np.array([1.0, 2.0]), speed_support=4.0)
    got = np.asarray(jax.vmap(disc)(jnp.asarray(x)))
    np.testing.assert_allclose(got, r, atol=1e-6)  # exact at its rows (interpolation)
    far = x.copy()
    far[:, 0] += 5.0  # beyond the Wendland support of 4 m/s: exactly nothing
    assert np.all(np.asarray(jax.vmap(disc)(jnp.asarray(far[:8]))) == 0.0)
    assert [g["rows"] for g in rec["groups"]] == [4, 4, 4]
    # gradients are finite and match central differences (incl. on a row, where |dv| = 0)
    g = np.asarray(jax.jacfwd(disc)(jnp.asarray(x[0])))
    h = 1e-4 * width
    for j in range(8):
        e = np.zeros(8)
        e[j] = h[j]
        fd = (np.asarray(disc(jnp.asarray(x[0] + e))) - np.asarray(disc(jnp.asarray(x[0] - e))))
        np.testing.assert_allclose(g[:, j] * 2 * h[j], fd, rtol=1e-4, atol=1e-8)


def test_an_updated_model_trims_as_one_built_afresh_and_compiles_nothing(aircraft):
    # refine hands its solvers each round's discrepancy (padded to fixed shapes) instead of
    # compiling a new model: the padded function equals the unpadded one (value and gradient),
    # and the updated model's trim is the trim of a model built from scratch (its own compile)
    from trim.bridge import registry_size
    from vtol_aero.discrepancy import Refined

    base = toy(**BASE)
    truth = jax.vmap(toy(**TRUTH))
    rng = np.random.default_rng(7)
    lo = np.array([v[0] for v in BOX.values()])
    width = np.array([v[1] - v[0] for v in BOX.values()])

    def disc(n):
        x = lo + rng.uniform(size=(n, 8)) * width
        x[:, 0] = 30.0 + rng.uniform(-2, 2, size=n)
        x[:, 7] = 0.0
        r = np.asarray(truth(jnp.asarray(x))) - np.asarray(jax.vmap(base)(jnp.asarray(x)))
        return fit_discrepancy(x, r, lo, width, np.ones(4), speed_support=10.0)[0]

    d1, d2 = disc(3), disc(6)
    p2 = d2.padded(8)
    assert p2.centres.shape == (8, 8) and p2.rows == d2.rows == 6
    x = jnp.asarray(lo + rng.uniform(size=(5, 8)) * width).at[:, 0].set(30.0)
    np.testing.assert_allclose(np.asarray(jax.vmap(p2)(x)), np.asarray(jax.vmap(d2)(x)),
                               rtol=1e-12, atol=1e-14)  # zeros added: rounding only
    np.testing.assert_allclose(np.asarray(jax.jacfwd(p2)(x[0])),
                               np.asarray(jax.jacfwd(d2)(x[0])), rtol=1e-12, atol=1e-15)
    m = trim.TrimModel("toy", Refined(base, d1.padded(8), OUT), OUT, dict(BOX), aircraft)
    first = trim.solve_trim(m, 30.0)
    solvers, callbacks = dict(m.cache), registry_size()
    assert m.update(Refined(base, p2, OUT))
    updated = trim.solve_trim(m, 30.0)
    assert registry_size() == callbacks and m.cache == solvers  # nothing new was built
    fresh = trim.solve_trim(trim.TrimModel("new", Refined(base, d2, OUT), OUT, dict(BOX),
                                           aircraft), 30.0)
    assert first.ok and updated.ok and fresh.ok
    assert abs(updated.power_W / first.power_W - 1) > 1e-3  # the update changed the model
    np.testing.assert_allclose(updated.inputs, fresh.inputs, rtol=1e-7, atol=1e-7)
    assert updated.power_W == pytest.approx(fresh.power_W, rel=1e-9)
    # other shapes, or another base model, are refused and change nothing
    assert not m.update(Refined(base, d2.padded(16), OUT))
    assert not m.update(Refined(toy(**TRUTH), p2, OUT))
    assert trim.solve_trim(m, 30.0).power_W == pytest.approx(updated.power_W, rel=1e-12)


def test_a_refined_model_is_ordinary_files_that_load_and_are_checked(tmp_path):
    from vtol_aero.data import ModelFileError
    from vtol_aero.discrepancy import Refined, load_refined, save_refined
    from vtol_aero.files import OutputError
    from vtol_aero.surrogates import SurrogateConfig
    from vtol_aero.training import TrainConfig, load_any, save_model, train

    rng = np.random.default_rng(0)
    lo = np.array([v[0] for v in BOX.values()])
    width = np.array([v[1] - v[0] for v in BOX.values()])
    x = lo + rng.uniform(size=(40, 8)) * width
    outputs = ("CL", "CD", "Cm", "power")
    y = rng.normal(size=(40, 4))
    sur, hist = train(SurrogateConfig(kind="ann", outputs=outputs, width=8, depth=1), x, y,
                      progress=False, tc=TrainConfig(steps=3))
    base = save_model(sur, tmp_path / "base", hist, extra={"trusted_box": BOX})
    r = rng.normal(size=(6, 4))
    disc, _ = fit_discrepancy(x[:6], r, lo, width, np.ones(4))
    folder = save_refined(tmp_path / "ref", base, disc, outputs)
    with pytest.raises(OutputError, match="exists"):
        save_refined(folder, base, disc, outputs)
    back = load_any(folder)
    assert isinstance(back, Refined) and back.output_names == outputs
    base_y = np.asarray(jax.vmap(sur)(jnp.asarray(x[:6])))
    np.testing.assert_allclose(np.asarray(jax.vmap(back)(jnp.asarray(x[:6]))), base_y + r,
                               atol=1e-6)
    tm = trim.TrimModel.load(folder)
    assert tm.box == {k: tuple(v) for k, v in BOX.items()}
    np.testing.assert_allclose(list(tm.outputs_at(x[0]).values()), base_y[0] + r[0], atol=1e-6)
    # every part is covered by a hash
    meta = (folder / "refined.json").read_text()
    (folder / "refined.json").write_text(meta.replace('"rows": 6', '"rows": 5'))
    with pytest.raises(ModelFileError, match="sha256"):
        load_refined(folder)
    (folder / "refined.json").write_text(meta)
    raw = (folder / "discrepancy.npz").read_bytes()
    (folder / "discrepancy.npz").write_bytes(raw[:-10])
    with pytest.raises(ModelFileError, match="hash"):
        load_refined(folder)
    (folder / "discrepancy.npz").write_bytes(raw)
    (folder / "base" / "model.json").write_text("{}")
    with pytest.raises(ModelFileError, match="base model"):
        load_refined(folder)


@pytest.mark.slow
def test_refine_command_writes_files_every_command_reads_and_resumes(tmp_path, capsys):
    import json

    from vtol_aero.cli import main
    from vtol_aero.data import load_dataset

    base = tmp_path / "lowfi"
    assert main(["train", "--model", "lowfi", "--data", "trim", "--out", str(base),
                 "--quiet"]) == 0
    out = tmp_path / "r"
    argv = ["refine", "--model", str(base), "--data", "trim", "--speed", "30", "--budget", "3",
            "--max-rounds", "3", "--out", str(out), "--json", "--quiet"]

    def refine_cli(*extra):
        code = main([*argv, *extra])
        out = capsys.readouterr()
        return code, out.out, out.err

    code, stdout, _ = refine_cli()
    first = json.loads(stdout)
    assert code == (0 if first["status"] == "converged" else 1)
    assert 1 <= first["oracle_rows"] <= 3
    for f in ("model/refined.json", "data.csv", "verify.csv", "refine.png", "refine.json",
              "oracle_rows.csv"):
        assert (out / f).is_file(), f
    ds = load_dataset(out / "data.csv")
    assert len(ds) == len(load_dataset("trim")) + first["oracle_rows"]
    assert np.sum(ds.extra["refine_round"] >= 0) == first["oracle_rows"]
    # the refined model is an ordinary model folder: verify re-trims it and gets the same answer
    assert main(["verify", "--model", str(out / "model"), "--speed", "30", "--tol", "0.01",
                 "--power-tol", "0.03", "--json", "--quiet"]) in (0, 1)
    again = json.loads(capsys.readouterr().out)["points"][0]
    mine = first["verification"]["points"][0]
    if mine["verdict"] == "holds":
        assert again["verdict"] == "holds"
        assert again["worst_residual"] == pytest.approx(mine["worst_residual"], abs=1e-6)
    # an existing result is refused; --resume replays it from the checkpoint, no oracle row
    code, _, err = refine_cli()
    assert code == 2 and "exists" in err
    code, stdout, _ = refine_cli("--resume")
    resumed = json.loads(stdout)
    assert resumed["oracle_rows"] == first["oracle_rows"]
    assert sum(r["reused"] for r in resumed["rounds"]) == first["oracle_rows"]
    assert sum(r["oracle_time_s"] for r in resumed["rounds"]) == 0.0


def test_corridor_edge_cells_are_the_trimmed_cells_beside_a_closed_one():
    from trim.verify import corridor_cells

    class Grid:  # rows: tilts, columns: speeds
        feasible = np.array([[0, 1, 1, 1],
                             [0, 0, 1, 1],
                             [1, 1, 1, 1]], dtype=bool)

    # by hand: every trimmed cell with a closed neighbour along a row or a column
    assert corridor_cells(Grid(), "edge") == [(0, 1), (1, 2), (2, 0), (2, 1)]
    assert len(corridor_cells(Grid(), "all")) == 9
    with pytest.raises(ValueError, match="'edge' or 'all'"):
        corridor_cells(Grid(), "inner")


def test_a_corridor_verified_on_the_oracle_checks_its_edge_cells_as_trims(aircraft):
    # the toy model's corridor, its edge cells re-evaluated on the toy truth: each cell's residuals
    # are the trim equations of the oracle's own outputs at the cell's state (computed here
    # directly), and on an oracle that is the model itself every cell holds
    from trim.trim_point import mass_properties, trim_residuals
    from trim.verify import force_residuals, verify_corridor

    model = base_model(aircraft)
    corr = trim.corridor(model, [0.0, 15.0, 30.0, 45.0], [0.0, 30.0, 60.0, 90.0],
                         hover_rotors=False, progress=False, workers=1)
    assert 0 < corr.feasible.sum() < corr.feasible.size  # an edge to check
    truth = ToyOracle()
    ver = verify_corridor(model, corr, truth)
    assert truth.calls == 1 and truth.rows == len(ver.points) > 0
    f = jax.jit(jax.vmap(toy(**TRUTH)))
    mp = mass_properties(aircraft)
    for p in ver.points:
        i = list(corr.tilts).index(p.inputs[4])
        j = list(corr.speeds).index(p.inputs[0])
        assert corr.feasible[i, j] and p.kind == "cell"
        o = dict(zip(OUT, np.asarray(f(jnp.asarray(p.inputs[None])))[0]))
        want = force_residuals(trim_residuals(aircraft, o, p.inputs, 0.0, mp))
        for k in ("lift", "drag", "pitch"):
            assert p.residuals[k] == pytest.approx(want[k], abs=1e-12)
        assert p.power_pred_W == pytest.approx(corr.power_W[i, j])
    assert not ver.holds  # the base model is wrong on the truth by several per cent

    class Itself(ToyOracle):
        def __init__(self):
            super().__init__()
            self.f = jax.jit(jax.vmap(toy(**BASE)))

    same = verify_corridor(model, corr, Itself())
    assert same.holds and max(p.worst for p in same.points) < 1e-4, same.table()


def test_refine_with_a_corridor_makes_every_edge_cell_of_a_fresh_corridor_hold(aircraft):
    # checked with verify_corridor on the refined model's corridor computed afresh, code the
    # loop does not use to decide
    from trim.verify import verify_corridor

    grid = ([0.0, 15.0, 30.0, 45.0], [0.0, 30.0, 60.0, 90.0])
    base = base_model(aircraft)
    before = verify_corridor(base, trim.corridor(base, *grid, hover_rotors=False,
                                                 progress=False, workers=1), ToyOracle(),
                             tol=0.01, power_tol=0.03)
    assert before.points and not before.holds
    oracle = ToyOracle()
    res = refine(base, oracle, [15.0, 30.0], budget=60, corridor=grid,
                 corridor_hover_rotors=False, progress=False, say=None)
    assert res.status == "converged", res.message
    assert res.corridor.state == "holds" and "corridor edge: holds" in res.message
    assert oracle.rows == len(res.row_round) <= 60
    fresh = trim.corridor(res.model, *grid, hover_rotors=False, progress=False, workers=1)
    after = verify_corridor(res.model, fresh, ToyOracle(), tol=0.01, power_tol=0.03)
    assert after.points and after.holds, after.table()
    assert json.loads(res.to_json())["corridor"]["state"] == "holds"
    with pytest.raises(ValueError, match="expected at least 2 of each"):
        refine(base, ToyOracle(), [15.0], corridor=([10.0], [0.0, 90.0]), progress=False,
               say=None)


@pytest.mark.slow  # three refines with a corridor each: about 11 s
def test_a_corridor_refine_resumes_without_asking_again(aircraft, tmp_path):
    # interrupted after its first oracle batch, a corridor refine resumed from the checkpoint asks
    # only for the rows that had not come back, and ends where an uninterrupted run ends
    grid = ([0.0, 15.0, 30.0, 45.0], [0.0, 30.0, 60.0, 90.0])
    kw = dict(budget=40, corridor=grid, corridor_hover_rotors=False, progress=False, say=None)

    first = Interrupted(1)
    with pytest.raises(KeyboardInterrupt):
        refine(base_model(aircraft), first, [15.0, 30.0], folder=tmp_path, **kw)
    asked = len(load_checkpoint(tmp_path)[0])
    assert asked == first.rows > 0
    second = ToyOracle()
    res = refine(base_model(aircraft), second, [15.0, 30.0], folder=tmp_path, resume=True, **kw)
    full = ToyOracle()
    ref = refine(base_model(aircraft), full, [15.0, 30.0], **kw)
    assert res.status == ref.status and res.corridor.state == ref.corridor.state
    assert second.rows == full.rows - asked
    np.testing.assert_array_equal(res.rows.inputs, ref.rows.inputs)
