"""The CasADi bridge and the trim / corridor problems (issue 4)."""

import gc
import json
import math

import casadi as ca
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import vtol_aero
from trim import CorridorResult, TrimModel, corridor, jax_function, solve_trim
from trim.bridge import registry_size
from vtol_aero.cli import main

G = 9.80665


def _mlp_params(seed=0, sizes=(3, 6, 5, 2)):
    rng = np.random.default_rng(seed)
    return [(rng.normal(size=(b, a)) / np.sqrt(a), rng.normal(size=b) * 0.1)
            for a, b in zip(sizes[:-1], sizes[1:])]


def _mlp_jax(params):
    def f(x):
        for i, (w, b) in enumerate(params):
            x = jnp.asarray(w) @ x + jnp.asarray(b)
            if i < len(params) - 1:
                x = jnp.tanh(x)
        return x
    return f


def _mlp_casadi(params, x):
    for i, (w, b) in enumerate(params):
        x = ca.mtimes(ca.DM(w), x) + ca.DM(b)
        if i < len(params) - 1:
            x = ca.tanh(x)
    return x


def test_bridged_ann_matches_native_casadi_values_jacobian_hessian():
    params = _mlp_params()
    f = jax_function(_mlp_jax(params), 3)
    x = ca.MX.sym("x", 3)
    xs = ca.SX.sym("x", 3)
    w = ca.DM([0.7, -1.3])
    bridged = ca.Function("b", [x], [f(x), ca.jacobian(f(x), x), ca.hessian(ca.dot(w, f(x)), x)[0]])
    native_y = _mlp_casadi(params, xs)
    native = ca.Function("n", [xs], [native_y, ca.jacobian(native_y, xs),
                                     ca.hessian(ca.dot(w, native_y), xs)[0]])
    p = [0.3, -0.8, 1.1]
    for a, b in zip(bridged(p), native(p)):
        np.testing.assert_allclose(a.full(), b.full(), rtol=1e-12, atol=1e-12)
    # and against central finite differences of the JAX function itself
    jf = jax.jit(_mlp_jax(params))
    h = 1e-6
    fd = np.stack([(np.asarray(jf(jnp.array(p) + h * e)) - np.asarray(jf(jnp.array(p) - h * e)))
                   / (2 * h) for e in np.eye(3)], axis=1)
    np.testing.assert_allclose(bridged(p)[1].full(), fd, rtol=1e-6, atol=1e-8)


def test_speculating_bridge_serves_the_jacobian_from_its_value_call():
    # the value and Jacobian of a speculating bridge equal the plain bridge's (and native
    # CasADi's, above); asking for the Jacobian at the point just evaluated computes nothing
    params = _mlp_params(3)
    plain = jax_function(_mlp_jax(params), 3)
    spec = jax_function(_mlp_jax(params), 3, speculate=True)
    x = ca.MX.sym("x", 3)
    fs = [ca.Function(f"v{i}", [x], [f(x)]) for i, f in enumerate((plain, spec))]
    js = [ca.Function(f"j{i}", [x], [ca.jacobian(f(x), x)]) for i, f in enumerate((plain, spec))]
    p = [0.2, 0.9, -0.4]
    np.testing.assert_array_equal(fs[0](p).full(), fs[1](p).full())
    np.testing.assert_array_equal(js[0](p).full(), js[1](p).full())
    assert spec.usage()["evaluations"] == {"value": 0, "jacobian": 1, "hessian": 0}
    assert plain.usage()["evaluations"] == {"value": 1, "jacobian": 1, "hessian": 0}


def test_a_speculating_bridge_shared_by_threads_gives_each_thread_its_own_point():
    # solvers that share one bridged function may run side by side (solve_trim's starts): each
    # thread asks for values and Jacobians at its own points and must get JAX's at those points,
    # not the last point another thread asked about
    import threading

    params = _mlp_params(4)
    jf = _mlp_jax(params)
    spec = jax_function(jf, 3, speculate=True)
    x = ca.MX.sym("x", 3)
    value = ca.Function("tv", [x], [spec(x)])
    jac = ca.Function("tj", [x], [ca.jacobian(spec(x), x)])
    rng = np.random.default_rng(7)
    points = [rng.normal(size=(200, 3)) for _ in range(3)]
    bad = []
    barrier = threading.Barrier(len(points))

    def run(ps):
        barrier.wait()  # all threads in the loop together
        for p in ps:
            v, j = value(p).full().ravel(), jac(p).full()
            if not (np.allclose(v, np.asarray(jf(jnp.array(p))), rtol=1e-12, atol=1e-14)
                    and np.allclose(j, np.asarray(jax.jacfwd(jf)(jnp.array(p))), rtol=1e-12,
                                    atol=1e-14)):
                bad.append(p)

    threads = [threading.Thread(target=run, args=(ps,)) for ps in points]
    [t.start() for t in threads]
    [t.join() for t in threads]
    assert not bad
    # no call lost from the counters: three times what one thread's points cost on their own
    alone = jax_function(jf, 3, speculate=True)
    va, ja = ca.Function("av", [x], [alone(x)]), ca.Function("aj", [x], [ca.jacobian(alone(x), x)])
    for p in points[0]:
        va(p), ja(p)
    assert spec.usage()["calls"] == {k: 3 * n for k, n in alone.usage()["calls"].items()}
    # and each thread's Jacobian came from its own value call: one evaluation per point, as alone
    assert spec.usage()["evaluations"] == {"value": 0, "jacobian": 600, "hessian": 0}


def test_bridge_is_float64_and_refuses_float32_outputs():
    f = jax_function(lambda x: jnp.stack([x[0] * (1 + 1e-12)]), 1)
    assert f(1.0).full().dtype == np.float64 and float(f(1.0)) - 1.0 == pytest.approx(1e-12)
    with pytest.raises(TypeError, match="float64"):
        jax_function(lambda x: x.astype(jnp.float32), 2)
    # with the output count stated (no probe trace), the first evaluation checks the same
    with pytest.raises(TypeError, match="float64"):
        jax_function(lambda x: x.astype(jnp.float32), 2, n_out=2)
    with pytest.raises(ValueError, match="n_out=3"):
        jax_function(lambda x: 2.0 * x, 2, n_out=3)
    g = jax_function(lambda x: jnp.stack([x[0] * x[1], x[0] - x[1]]), 2, n_out=2)
    np.testing.assert_allclose(np.asarray(g([3.0, 2.0]).full()).ravel(), [6.0, 1.0], rtol=0,
                               atol=0)


def test_batched_callback_is_block_diagonal_and_matches_single():
    params = _mlp_params(1)
    g = _mlp_jax(params)
    n_pts = 4
    fb = jax_function(g, 3, batch=n_pts)
    x = ca.MX.sym("x", 3 * n_pts)
    jac = ca.Function("j", [x], [ca.jacobian(fb(x), x)])
    p = np.random.default_rng(2).normal(size=3 * n_pts)
    J = jac(p)
    assert J.sparsity().nnz() == n_pts * 2 * 3
    single = jax.jacfwd(g)
    for i in range(n_pts):
        np.testing.assert_allclose(J.full()[2 * i:2 * i + 2, 3 * i:3 * i + 3],
                                   np.asarray(single(jnp.asarray(p[3 * i:3 * i + 3]))),
                                   rtol=1e-12, atol=1e-14)


def test_chunked_batches_match_jax_and_share_one_compiled_program():
    # a batch evaluated in blocks of 4 points (the last one padded) gives JAX's own values,
    # block-diagonal Jacobian and Hessian at every N; every callback of the same function runs
    # one compiled program per level, whatever its N
    def f(x):
        return jnp.stack([jnp.sin(x[0]) * x[1], x[0] ** 2 + x[1] * x[2]])

    rng = np.random.default_rng(5)
    kernels = []
    for n_pts in (3, 4, 10):
        cb = jax_function(f, 3, batch=n_pts, chunk=4, name=f"chunked_{n_pts}")
        kernels.append(cb.k)
        x = rng.normal(size=3 * n_pts)
        xm = ca.MX.sym("x", 3 * n_pts)
        y = cb(xm)
        jac = ca.Function("first", [xm], [ca.jacobian(y, xm)])
        hes = ca.Function("second", [xm], [ca.hessian(y[2 * n_pts - 1], xm)[0]])
        pts = x.reshape(n_pts, 3)
        want_j = np.zeros((2 * n_pts, 3 * n_pts))
        for i, p in enumerate(pts):
            want_j[2 * i:2 * i + 2, 3 * i:3 * i + 3] = np.asarray(jax.jacfwd(f)(p))
        want_h = np.zeros((3 * n_pts, 3 * n_pts))
        last = slice(3 * n_pts - 3, 3 * n_pts)
        want_h[last, last] = np.asarray(jax.hessian(lambda p: f(p)[1])(pts[-1]))
        want_y = np.concatenate([np.asarray(f(p)) for p in pts])
        assert np.allclose(np.asarray(cb(x)).ravel(), want_y, rtol=1e-13, atol=1e-15)
        assert np.allclose(np.asarray(jac(x)), want_j, rtol=1e-13, atol=1e-15)
        assert np.allclose(np.asarray(hes(x)), want_h, rtol=1e-13, atol=1e-15)
    k = kernels[0]
    assert all(kk.jac is k.jac and kk.hes is k.hes for kk in kernels)
    assert k.jac._cache_size() == 1 and k.hes._cache_size() == 1 and k.f._cache_size() == 1


@pytest.mark.parametrize("hessian", ["exact", "limited-memory"])
def test_ipopt_solves_through_the_bridge_and_survives_garbage_collection(hessian):
    def build():  # nothing of the bridge is referenced from outside this function
        f = jax_function(lambda z: jnp.stack([z[0] ** 2 + jnp.sin(z[1])]), 2)
        z = ca.MX.sym("z", 2)
        nlp = {"x": z, "f": (z[0] - 1) ** 2 + (z[1] - 2) ** 2, "g": f(z)}
        return ca.nlpsol("s", "ipopt", nlp, {"ipopt.print_level": 0, "print_time": 0,
                                              "ipopt.sb": "yes",
                                              "ipopt.hessian_approximation": hessian})

    n0 = registry_size()
    solver = build()
    gc.collect()
    sol = solver(x0=[0.5, 0.5], lbg=0.5, ubg=0.5)
    assert solver.stats()["success"]
    z = sol["x"].full().ravel()
    assert z[0] ** 2 + math.sin(z[1]) == pytest.approx(0.5, abs=1e-7)
    assert registry_size() > n0  # the bridge kept its callbacks


@pytest.fixture(scope="session")  # its compiled NLPs serve every test of this process
def lowfi():
    return TrimModel.lowfi()


def test_hover_trim_thrust_equals_weight(lowfi):
    r = solve_trim(lowfi, 0.0)
    assert r.ok, r.message
    assert max(abs(v) for v in r.residuals.values()) < 1e-6
    # independent re-evaluation with the names `vtol-aero evaluate` takes
    m = vtol_aero.LowFidelityModel("default")
    c = r.controls
    loads = m.evaluate(speed=0.0, alpha_deg=c["alpha_deg"], rpm=c["rpm"], tilt_deg=c["tilt_deg"],
                       deflect_deg=c["deflect_deg"])
    axes = np.asarray(m.rotor_axes(m.operating_point(speed=0.0, tilt_deg=c["tilt_deg"]).tilt))
    vertical_thrust = float(np.sum(np.asarray(loads.rotors.thrust) * axes[:, 2]))
    assert vertical_thrust == pytest.approx(m.aircraft.weight, rel=1e-5)  # hover: T = W


def test_cruise_trim_lift_equals_weight_and_matches_hand_arithmetic(lowfi):
    r = solve_trim(lowfi, 30.0, fixed={"tilt_deg": 0.0, "rpm_hover": 0.0})
    assert r.ok, r.message
    ac = lowfi.aircraft
    q = 0.5 * ac.air.density * 30.0**2
    cl_needed = ac.weight / (q * ac.reference.area)  # level flight: L = W
    m = vtol_aero.LowFidelityModel("default")
    c = r.controls
    loads = m.evaluate(speed=30.0, alpha_deg=c["alpha_deg"], rpm=c["rpm"],
                       tilt_deg=c["tilt_deg"], deflect_deg=c["deflect_deg"])
    assert float(loads.coefficients[0]) == pytest.approx(cl_needed, rel=1e-5)
    assert abs(float(loads.force_wind[1])) < 1e-4 * ac.weight  # thrust balances drag
    assert abs(float(loads.moment_body[1])) < 1e-4 * ac.weight * ac.reference.chord


def test_starts_side_by_side_give_the_trims_of_starts_one_after_another(lowfi):
    # solve_trim runs its starts on threads where it may use several cores; every start is the
    # same IPOPT run either way, so the chosen trim, its power, the iterations and the other
    # local optima are identical to the serial solve's
    for speed, kw in ((0.0, {}), (24.0, {}), (5.0, {"fixed": {"tilt_deg": 0.0,
                                                           "rpm_hover": 0.0}})):
        one = solve_trim(lowfi, speed, threads=1, **kw)
        side = solve_trim(lowfi, speed, threads=3, **kw)
        assert (one.status, one.power_W, one.iterations) == (side.status, side.power_W,
                                                             side.iterations)
        np.testing.assert_array_equal(one.inputs, side.inputs)
        assert len(one.alternatives) == len(side.alternatives)
        for (xa, pa), (xb, pb) in zip(one.alternatives, side.alternatives):
            np.testing.assert_array_equal(xa, xb)
            assert pa == pb


@pytest.mark.parametrize("speed", [3.0, 20.0, 40.0])
def test_the_sqp_method_and_ipopt_find_the_same_least_power_trim(speed):
    # two independent solvers (CasADi's SQP method, which solve_trim tries first, and IPOPT
    # alone) on the analytic aircraft reach the same trim, each balanced to its tolerance, and
    # the SQP method's multipliers give the same design slope as IPOPT's KKT point
    from conftest import BOX, OUT, toy

    from trim.sensitivity import sensitivity

    model = TrimModel("toy", toy(slope=4.5, a0=0.05, cd0=0.03, cm0=0.02, power=1.0), OUT,
                      dict(BOX), vtol_aero.load_aircraft("default"))
    auto, ipopt = solve_trim(model, speed), solve_trim(model, speed, solver="ipopt")
    assert auto.ok and ipopt.ok, (auto.message, ipopt.message)
    assert auto.message.startswith("trimmed: SQP") and ipopt.message.startswith("trimmed: IPOPT")
    assert max(abs(v) for v in auto.residuals.values()) < 1e-6
    assert auto.power_W == pytest.approx(ipopt.power_W, rel=1e-7)
    # the same controls, to 1e-3 of each one's range (hover-rotor RPM near 0 costs its cube:
    # nearly flat there, so the two stop up to ~1 RPM apart)
    span = np.ptp(np.array(list(BOX.values())), axis=1)
    assert np.all(np.abs(auto.inputs - ipopt.inputs) <= 1e-3 * span), (auto.inputs, ipopt.inputs)
    if not auto.active_bounds:
        s_a, s_i = sensitivity(model, auto, "mass"), sensitivity(model, ipopt, "mass")
        assert s_a.power_W == pytest.approx(s_i.power_W, rel=1e-5)
    with pytest.raises(ValueError, match="solver 'snopt'; expected 'auto'"):
        solve_trim(model, speed, solver="snopt")


def test_requests_outside_the_box_or_infeasible_return_a_status(lowfi):
    r = solve_trim(lowfi, 80.0)
    assert r.status == "outside_trusted_box" and "80" in r.message
    r = solve_trim(lowfi, 5.0, fixed={"tilt_deg": 0.0, "rpm_hover": 0.0})
    assert r.status in ("infeasible", "failed") and not r.ok
    assert "alpha" in r.limit


def test_a_start_cut_short_by_the_iteration_limit_is_a_trim_exactly_where_it_trims(lowfi):
    # IPOPT stopped at max_iter has judged nothing: the point is a trim if the trim equations,
    # recomputed here from the model's outputs, hold within the tolerance (not proven least
    # power: converged False), and otherwise the start failed; never "infeasible", which would
    # claim that no trim exists (the reference model at 10 m/s had one with residuals of 1e-10
    # after 200 iterations, and was reported to have none)
    from trim.trim_point import trim_residuals
    from trim.verify import force_residuals

    r = solve_trim(lowfi, 30.0)
    assert r.ok and r.converged
    x0 = dict(zip(("alpha_deg", "rpm_tilt", "tilt_deg", "elevator_deg", "rpm_hover"),
                  r.inputs[[1, 2, 4, 6, 7]]))
    seen = set()
    for k in (1, 2, 3):
        q = solve_trim(lowfi, 30.0, x0=x0, max_iter=k)
        res = force_residuals(trim_residuals(lowfi.aircraft, lowfi.outputs_at(q.inputs),
                                             q.inputs, 0.0, q.mass_props))
        trims = max(abs(v) for v in res.values()) < 1e-6
        assert q.status == ("trimmed" if trims else "failed"), (k, q.message)
        assert not q.converged
        assert ("not proven" in q.message) if trims else ("none shown not to exist" in q.message)
        assert q.to_dict()["converged"] is False
        seen.add(q.status)
    assert seen == {"trimmed", "failed"}  # both cases were exercised
    with pytest.raises(ValueError, match="not converged"):
        from trim import sensitivity

        sensitivity(lowfi, solve_trim(lowfi, 30.0, x0=x0, max_iter=1), "mass")


def test_corridor_closed_by_stall_at_low_speed_and_thrust_at_high_speed(lowfi):
    res = corridor(lowfi, [5.0, 30.0, 45.0], [0.0, 90.0], hover_rotors=False, progress=False)
    assert res.feasible[0, 1] and res.feasible[0, 2]  # wing-borne cruise at tilt 0
    assert not res.feasible[0, 0] and "alpha" in res.limit[0, 0]  # stall at 5 m/s
    assert not res.feasible[1, 2] and "thrust" in res.limit[1, 2]  # rotors up at 45 m/s
    for _tilt, lo, hi in res.speed_range():
        assert math.isnan(lo) or lo <= hi


def test_corridor_continuation_finds_the_cells_that_every_cold_start_finds(lowfi):
    # the reference is each cell solved alone from every cold guess (no continuation); the
    # corridor's rows continue from cell to cell and from the row below, and walk back from the
    # feasible side: it must call the same cells feasible, at no more power. Wing-borne, so the
    # rows open with cells that stall (continued from each other's least-violation points), the
    # first trim of a row is found from a least-violation point and walked back from, and the
    # rotors-up row has no trim at any speed
    speeds, tilts = [4.0, 8.0, 12.0, 20.0, 30.0, 45.0], [0.0, 40.0, 90.0]
    res = corridor(lowfi, speeds, tilts, hover_rotors=False, progress=False)
    for i, t in enumerate(tilts):
        for j, v in enumerate(speeds):
            alone = solve_trim(lowfi, v, fixed={"tilt_deg": t, "rpm_hover": 0.0}, elastic=True,
                               max_iter=100)
            assert res.feasible[i, j] == alone.ok, (t, v, alone.message)
            if alone.ok:
                assert res.power_W[i, j] <= alone.power_W * (1 + 1e-4), (t, v)
    assert 4 <= res.feasible.sum() < res.feasible.size  # both kinds of cell are exercised


@pytest.mark.slow  # the fast tier keeps a cheaper check of the same module
def test_elastic_corridor_agrees_with_plain_ipopt_and_with_worker_processes(lowfi, tmp_path):
    # the reference is IPOPT on the plain equality-constrained NLP (restoration phase and all):
    # the elastic form must find the same cells feasible, at no more power (the problem is not
    # convex: on this grid the plain NLP lands in a worse, hover-rotors-on optimum at 25-45
    # m/s and tilt 45 deg, so equality is not expected everywhere)
    speeds, tilts = [5.0, 15.0, 25.0, 35.0, 45.0], [0.0, 45.0, 90.0]
    el = corridor(lowfi, speeds, tilts, progress=False)
    plain = corridor(lowfi, speeds, tilts, progress=False, elastic=False)
    assert (el.feasible == plain.feasible).all()
    both = el.feasible
    assert both.sum() >= 5
    assert (el.power_W[both] <= plain.power_W[both] * (1 + 1e-4)).all()
    assert np.isclose(el.power_W[both], plain.power_W[both], rtol=1e-4).mean() >= 0.75
    # rows shared by two spawned processes give the same table as one process
    par = corridor(lowfi, speeds, tilts, progress=False, workers=2)
    assert (par.feasible == el.feasible).all()
    assert np.allclose(par.power_W[both], el.power_W[both], rtol=1e-6)
    assert (par.limit == el.limit).all()
    el.to_csv(tmp_path / "c.csv")  # what 'vtol-aero transition --corridor' reads back
    back = CorridorResult.from_csv(tmp_path / "c.csv")
    assert (back.feasible == el.feasible).all() and (back.limit == el.limit).all()
    assert np.allclose(back.power_W[both], el.power_W[both], rtol=1e-5)


def test_cli_trim_json_re_evaluates_to_balance(tmp_path, capsys):
    out = tmp_path / "t.csv"
    assert main(["trim", "--speed", "30", "--json", "--out", str(out)]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc[0]["status"] == "trimmed" and out.is_file()
    c = doc[0]["controls"]
    args = ["evaluate", "--speed", "30", "--alpha-deg", str(c["alpha_deg"]), "--json"]
    for k, v in c["rpm"].items():
        args += ["--rpm", f"{k}={v}"]
    for k, v in c["tilt_deg"].items():
        args += ["--tilt-deg", f"{k}={v}"]
    for k, v in c["deflect_deg"].items():
        args += ["--deflect-deg", f"{k}={v}"]
    assert main(args) == 0
    ev = json.loads(capsys.readouterr().out)
    w = 25.0 * G
    assert ev["forces_wind_N"]["lift"] == pytest.approx(w, rel=1e-5)
    assert abs(ev["forces_wind_N"]["drag"]) < 1e-3 and abs(ev["moments_body_N_m"]["pitch"]) < 1e-3


def test_transition_of_an_analytic_aircraft_satisfies_its_dynamics_and_constraints():
    # the fast tier's transition: the same NLP on a model that compiles in a second (the point-
    # mass aircraft of tests/test_refine.py); defects are recomputed from the model's outputs
    from conftest import BOX, OUT, toy

    from trim import transition

    model = TrimModel("toy", toy(slope=4.5, a0=0.05, cd0=0.03, cm0=0.02, power=1.0), OUT,
                      dict(BOX), vtol_aero.load_aircraft("default"))
    r = transition(model, v_final=30.0, nodes=10)
    assert r.ok, r.message
    assert r.defects < 1e-5 and r.max_accel_g <= 0.3 + 1e-6
    assert abs(r.u[0]) < 1e-9 and abs(r.u[-1] - 30.0) < 1e-6
    assert np.all(np.abs(r.h) <= 2.0 + 1e-6) and r.inputs[-1, 7] < 1e-6
    assert r.duration_s > 30.0 / (0.3 * G) - 1e-6


def test_a_transition_inside_a_control_box_stays_in_it_and_costs_no_less():
    # a trust region about the free optimum's controls and speed (refine's): the constrained
    # optimum lies inside it, and, being a restriction of the same problem, costs at least the
    # free optimum
    from conftest import BOX, OUT, toy

    from trim import transition

    model = TrimModel("toy", toy(slope=4.5, a0=0.05, cd0=0.03, cm0=0.02, power=1.0), OUT,
                      dict(BOX), vtol_aero.load_aircraft("default"))
    free = transition(model, v_final=30.0, nodes=10, coarse_nodes=None)
    assert free.ok, free.message
    x0 = free.inputs.copy()
    # alpha held 0.3-1.3 deg below the free optimum's at the inner nodes
    box = (np.tile(model.lo, (10, 1)), np.tile(model.hi, (10, 1)))
    box[0][1:-1, 1] = x0[1:-1, 1] - 1.3
    box[1][1:-1, 1] = x0[1:-1, 1] - 0.3
    tight = transition(model, v_final=30.0, nodes=10, coarse_nodes=None, control_box=box)
    assert tight.ok, tight.message
    assert np.all(tight.inputs[:, 1] >= box[0][:, 1] - 1e-6)
    assert np.all(tight.inputs[:, 1] <= box[1][:, 1] + 1e-6)
    assert tight.energy_J >= free.energy_J * (1 - 1e-6)
    # and the inner nodes' forward speed: held below 90 % of the free optimum's
    box[1][1:-1, 1] = model.hi[1]
    box[1][1:-1, 0] = 0.9 * free.inputs[1:-1, 0]
    slow = transition(model, v_final=30.0, nodes=10, coarse_nodes=None, control_box=box)
    assert slow.ok, slow.message
    assert np.all(slow.u[1:-1] <= box[1][1:-1, 0] + 1e-6)
    assert slow.energy_J >= free.energy_J * (1 - 1e-6)
    with pytest.raises(ValueError, match=r"expected two \(10, 8\) arrays"):
        transition(model, v_final=30.0, nodes=10, coarse_nodes=None,
                   control_box=(x0[:5], x0[:5]))


def test_elastic_pitch_balance_is_exact_where_a_trim_exists():
    # the exact-penalty property: where every node can balance in pitch, the elastic form's
    # optimum is the hard equality's (an independent formulation of the same problem)
    from conftest import BOX, OUT, toy

    from trim import transition

    model = TrimModel("toy", toy(slope=4.5, a0=0.05, cd0=0.03, cm0=0.02, power=1.0), OUT,
                      dict(BOX), vtol_aero.load_aircraft("default"))
    hard = transition(model, v_final=30.0, nodes=16, coarse_nodes=None, pitch_penalty=None)
    soft = transition(model, v_final=30.0, nodes=16, coarse_nodes=None)
    assert hard.ok and soft.ok, (hard.message, soft.message)
    assert soft.pitch_residual < 1e-6 and "pitch_stages" not in soft.extra
    assert soft.energy_J == pytest.approx(hard.energy_J, rel=1e-5)
    assert soft.duration_s == pytest.approx(hard.duration_s, rel=1e-4)


def test_a_pitch_balance_out_of_reach_is_reported_where_it_fails():
    # the analytic aircraft with a nose-up Cm0 of 0.6: in flight its Cm = q S (0.6 - 0.6 alpha +
    # 1.2 elevator) / (q_ref S) cannot reach zero inside the box (at alpha +15 deg and elevator
    # -15 deg it is still 0.6 - 1.8 x 0.262 = 0.13 of q S), while in hover (q = 0) it vanishes
    from conftest import BOX, OUT, toy

    from trim import transition

    ac = vtol_aero.load_aircraft("default")
    model = TrimModel("toy", toy(slope=4.5, a0=0.05, cd0=0.03, cm0=0.6, power=1.0), OUT,
                      dict(BOX), ac)
    r = transition(model, v_final=30.0, nodes=10)
    assert r.status == "infeasible" and not r.ok
    assert [d["pitch_penalty"] for d in r.extra["pitch_stages"]] == [100.0, 1e4]
    # the residual recomputed here from the toy's formula (cg at the reference point)
    assert np.allclose(ac.reference.point, ac.mass.cg)
    q = 0.5 * 1.225 * r.inputs[:, 0] ** 2
    moment = q * 0.9 * (0.6 - 0.6 * np.radians(r.inputs[:, 1]) + 1.2 * np.radians(r.inputs[:, 6]))
    pitch = np.abs(moment * ac.reference.chord) / (ac.weight * ac.reference.chord)
    assert r.pitch_residual == pytest.approx(pitch.max(), rel=1e-9)
    # least violation: where it fails, the elevator sits at its nose-down limit, and the
    # message names the nodes, the moment and that limit
    flying = r.inputs[:, 0] > 1.0
    assert np.all(pitch[flying] > 1e-3) and np.all(r.inputs[flying, 6] < -15.0 + 1e-3)
    assert f"{int(flying.sum())} of 10 nodes" in r.message
    assert "elevator at -15.0 deg" in r.message and "% of W c" in r.message


def test_transition_by_mesh_refinement_reaches_the_direct_optimum(monkeypatch):
    # coarse nodes first, the optimum interpolated to the fine nodes: the same problem as the
    # direct solve (so the same optimum on this smooth aircraft) and an honest record of its
    # stages; a solve started at an optimum stays there; IPOPT options it refuses are named.
    # With the pitch balance a hard equality: in the default elastic form the coarse stage ends
    # in a neighbouring local optimum of this aircraft (36.78 against 36.74 kJ, 14.4 against
    # 16.9 s), so "the same optimum" would not be the claim to check
    import functools
    import sys

    from conftest import BOX, OUT, toy

    from trim import transition

    transition = functools.partial(transition, pitch_penalty=None)
    model = TrimModel("toy", toy(slope=4.5, a0=0.05, cd0=0.03, cm0=0.02, power=1.0), OUT,
                      dict(BOX), vtol_aero.load_aircraft("default"))
    direct = transition(model, v_final=30.0, nodes=16, coarse_nodes=None)
    # a full solve held to 3 iterations fails, and the coarse problem takes over
    staged = transition(model, v_final=30.0, nodes=16, coarse_nodes=8,
                        ipopt_options={"max_iter": 3})
    assert direct.ok, direct.message
    assert [(d["stage"], d["nodes"], d["status"]) for d in staged.extra["stages"]] == [
        ("direct", 16, "failed"), ("coarse", 8, "failed")]
    monkeypatch.setattr(sys.modules["trim.transition"], "DIRECT_MAX_ITER", 3)
    staged = transition(model, v_final=30.0, nodes=16, coarse_nodes=8)
    assert staged.ok, staged.message
    assert [(d["stage"], d["nodes"], d["status"]) for d in staged.extra["stages"]] == [
        ("direct", 16, "failed"), ("coarse", 8, "optimal"), ("from coarse", 16, "optimal")]
    assert staged.energy_J == pytest.approx(direct.energy_J, rel=1e-4)
    assert staged.duration_s == pytest.approx(direct.duration_s, rel=1e-3)
    again = transition(model, v_final=30.0, nodes=16, start=direct)
    assert again.ok and again.energy_J == pytest.approx(direct.energy_J, rel=1e-5)
    with pytest.raises(ValueError, match="No such IPOPT option: mu_stratey"):
        transition(model, v_final=30.0, nodes=8, ipopt_options={"mu_stratey": "adaptive"})


def _central_difference(model, speed, parameter, h):
    """Slope of the trimmed power and controls from two trims at parameter +- h."""
    if parameter == "mass":
        kw = [{"mass": model.aircraft.mass.mass + d} for d in (h, -h)]
        args = [speed, speed]
    elif parameter == "cg_x":
        kw = [{"cg": np.asarray(model.aircraft.mass.cg) + [d, 0.0, 0.0]} for d in (h, -h)]
        args = [speed, speed]
    else:  # speed
        kw, args = [{}, {}], [speed + h, speed - h]
    rp, rm = (solve_trim(model, a, **k) for a, k in zip(args, kw))
    assert rp.ok and rm.ok
    ctl = {n: (rp.inputs[i] - rm.inputs[i]) / (2 * h)
           for n, i in zip(("alpha_deg", "rpm_tilt", "tilt_deg", "elevator_deg", "rpm_hover"),
                           (1, 2, 4, 6, 7))}
    return (rp.power_W - rm.power_W) / (2 * h), ctl


# (the toy's elevator moves 7.9 deg per mm of cg: a small step keeps both trims in its range)
@pytest.mark.parametrize("parameter, h", [("mass", 0.05), ("cg_x", 2e-4), ("speed", 0.05)])
def test_trim_sensitivity_of_an_analytic_aircraft_matches_two_trims(parameter, h):
    # the implicit function theorem on IPOPT's KKT point against a central difference of two
    # trims (an independent computation: two more solves), on the analytic aircraft
    from conftest import BOX, OUT, toy

    from trim.sensitivity import sensitivity

    model = TrimModel("toy", toy(slope=4.5, a0=0.05, cd0=0.03, cm0=0.02, power=1.0), OUT,
                      dict(BOX), vtol_aero.load_aircraft("default"))
    r = solve_trim(model, 3.0)  # low speed: every control inside its range, power ~ 4.6 kW
    assert r.ok and not r.active_bounds
    s = sensitivity(model, r, parameter)
    assert s.ok, s.message
    fd_power, fd_ctl = _central_difference(model, 3.0, parameter, h)
    assert s.power_W == pytest.approx(fd_power, rel=2e-3, abs=1e-3)
    for n, v in fd_ctl.items():
        assert s.controls[n] == pytest.approx(v, rel=5e-3, abs=1e-3 * (1 + abs(v))), n


def test_trim_sensitivity_refuses_what_it_cannot_differentiate():
    from conftest import BOX, OUT, toy

    from trim.sensitivity import sensitivity

    model = TrimModel("toy", toy(slope=4.5, a0=0.05, cd0=0.03, cm0=0.02, power=1.0), OUT,
                      dict(BOX), vtol_aero.load_aircraft("default"))
    r = solve_trim(model, 25.0)
    with pytest.raises(ValueError, match="expected one of"):
        sensitivity(model, r, "wing_span")
    bad = solve_trim(model, 25.0, mass=500.0)  # far too heavy for the box: no trim
    assert not bad.ok
    with pytest.raises(ValueError, match="needs a trim"):
        sensitivity(model, bad, "mass")


@pytest.mark.slow
def test_trim_sensitivity_of_the_low_fidelity_model_matches_two_trims(lowfi):
    from trim.sensitivity import sensitivity

    for speed in (20.0, 35.0):
        r = solve_trim(lowfi, speed)
        for parameter, h in (("mass", 0.05), ("cg_x", 0.002), ("speed", 0.05)):
            s = sensitivity(lowfi, r, parameter)
            assert s.ok, s.message
            fd_power, fd_ctl = _central_difference(lowfi, speed, parameter, h)
            assert s.power_W == pytest.approx(fd_power, rel=1e-2), (speed, parameter)
            for n, v in fd_ctl.items():
                if n not in s.at_bounds:
                    assert s.controls[n] == pytest.approx(v, rel=2e-2, abs=1e-2), (speed, n)
    # a geometric parameter, through the lattice rebuilt in JAX, against two trims of aircraft
    # files changed by vtol_aero.variants and built afresh. The step is small: the tilt rotors'
    # slipstream edges (a blend 5 % of their radius wide) cross wing panels within a centimetre
    # of span, so the slope is local (over 1 % of span the secant is a quarter lower).
    from vtol_aero.variants import aircraft_variant

    h = 1e-4
    s = sensitivity(lowfi, r, "surface.wing.span_scale")
    assert s.ok, s.message
    rp, rm = (solve_trim(TrimModel.lowfi(aircraft_variant(
        "default", {"surface.wing.span_scale": 1 + d})), speed) for d in (h, -h))
    assert rp.ok and rm.ok
    fd = (rp.power_W - rm.power_W) / (2 * h)
    assert abs(fd) > 10.0 and s.power_W == pytest.approx(fd, rel=2e-2)
    assert s.controls["alpha_deg"] == pytest.approx((rp.inputs[1] - rm.inputs[1]) / (2 * h),
                                                    rel=3e-2, abs=1e-3)
    with pytest.raises(ValueError, match="no surface 'flap'"):
        sensitivity(lowfi, r, "surface.flap.span_scale")
    # hover with the cg over the hover rotors' centre: an aft shift has no trim (the tilt
    # rotors sit ahead of the cg), so the derivative does not exist and is not invented
    s = sensitivity(lowfi, solve_trim(lowfi, 0.0), "cg_x")
    assert s.status == "degenerate" and math.isnan(s.power_W) and "one-sided" in s.message


@pytest.mark.slow  # the fast tier solves the same NLP on an analytic aircraft (above)
def test_transition_satisfies_dynamics_and_constraints():
    # the low-fidelity model with the rotors' in-plane force: the case that stalled with the
    # pitch balance as a hard equality (1500 iterations, 107 s, docs/blown_wing.md; 47 and 2 s
    # elastic), because the hover rotors' force pitches the nose up where the elevator has no
    # dynamic pressure. (The default model's transition runs in the CLI test below.)
    from trim import transition

    r = transition(TrimModel.lowfi(inplane_force=True), v_final=20.0, nodes=10)
    assert r.ok, r.message
    assert r.pitch_residual < 1e-5  # the moment about the cg, recomputed by the model [W c]
    assert r.defects < 1e-5  # trapezoidal dynamics recomputed by the model, m/s
    assert r.max_accel_g <= 0.3 + 1e-6
    assert abs(r.u[0]) < 1e-9 and abs(r.u[-1] - 20.0) < 1e-6
    assert np.all(np.abs(r.h) <= 2.0 + 1e-6)  # altitude band
    assert r.inputs[-1, 7] < 1e-6  # hover rotors stopped at the end
    tilt_rate = np.abs(np.diff(r.inputs[:, 4])) / np.diff(r.time)
    assert np.all(tilt_rate <= 15.0 + 1e-6)
    assert r.energy_J > 0 and r.duration_s > 20.0 / (0.3 * G) - 1e-6  # at most 0.3 g on average


@pytest.mark.slow
def test_sweep_on_dask_matches_this_process():
    from dask.distributed import Client, LocalCluster

    from trim.sweep import sweep

    grid = {"mass": [24.0, 26.0]}
    local = sweep(grid, speeds=[30.0], workers=1, progress=False)  # in this process
    with LocalCluster(n_workers=1, threads_per_worker=1, processes=True,
                      dashboard_address=None) as cluster, Client(cluster) as client:
        remote = sweep(grid, speeds=[30.0], client=client, progress=False)
    assert len(local) == len(remote) == 2
    for a, b in zip(local, remote):
        assert a["mass"] == b["mass"] and a["status"] == b["status"] == "trimmed"
        assert a["power_W"] == pytest.approx(b["power_W"], rel=1e-9)
    # heavier aircraft, more power (hand arithmetic: induced + profile power rise with weight)
    assert local[1]["power_W"] > local[0]["power_W"]
    bad = sweep({"mass": [25.0]}, speeds=[30.0], model="/nonexistent", progress=False)
    assert bad[0]["status"] == "error" and "nonexistent" in bad[0]["message"]


@pytest.mark.parametrize("args, words", [
    (["--param", "surface.wingx.span_scale=1"], "no surface named 'wingx'"),
    (["--param", "mass=heavy"], "comma-separated numbers"),
    (["--param", "mass"], "PATH=VALUES"),
    (["--param", "mass=20", "--param", "mass.mass=25"], "given twice"),
    (["--param", "surface.wing.chord_scale=-1,1"], "positive"),
    (["--model", "/nonexistent", "--param", "surface.wing.span_scale=1.1"],
     "does not know geometry"),
])
def test_sweep_refuses_bad_parameters_before_any_work(args, words, tmp_path, capsys):
    out = tmp_path / "s.csv"
    assert main(["sweep", *args, "-o", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert words in err and "Traceback" not in err
    assert not out.exists()


def test_sweep_slopes_match_the_neighbouring_grid_points(monkeypatch, tmp_path):
    # the sweep's slope column (implicit function theorem at each trim) against the central
    # difference of its own neighbouring rows, on the analytic aircraft (placed in the sweep's
    # model cache under a name, so no physics compiles)
    from conftest import BOX, OUT, toy

    from trim import sweep as sweep_mod

    model = TrimModel("toy", toy(slope=4.5, a0=0.05, cd0=0.03, cm0=0.02, power=1.0), OUT,
                      dict(BOX), vtol_aero.load_aircraft("default"))
    monkeypatch.setitem(sweep_mod._CACHE, ("toy-model", "default", ()), model)
    rows = sweep_mod.sweep({"mass": [24.9, 25.0, 25.1]}, speeds=[3.0], model="toy-model",
                           progress=False, slopes=True)
    assert [r["status"] for r in rows] == ["trimmed"] * 3
    fd = (rows[2]["power_W"] - rows[0]["power_W"]) / 0.2
    assert rows[1]["dpower_W/d(mass)"] == pytest.approx(fd, rel=1e-3)
    sweep_mod.rows_to_csv(rows, tmp_path / "s.csv")
    header = (tmp_path / "s.csv").read_text().splitlines()[0].split(",")
    assert header[0] == "mass" and header[-1] == "dpower_W/d(mass)"


@pytest.mark.slow
def test_cli_sweep_of_mass_and_span_follows_momentum_and_lifting_line_theory(tmp_path, capsys):
    out = tmp_path / "sweep.csv"
    args = ["sweep", "--param", "mass=20,30", "--param", "surface.wing.span_scale=0.8,1.25",
            "--speeds", "0,20", "-o", str(out), "--workers", "2", "--json", "--quiet"]
    assert main(args) == 0
    rows = json.loads(capsys.readouterr().out)
    saved = csv_rows(out)  # the CSV holds what was printed
    assert [(r["mass"], r["speed"], r["status"]) for r in saved] == [
        (r["mass"], r["speed"], r["status"]) for r in rows]
    assert [r["power_W"] for r in saved] == pytest.approx([r["power_W"] for r in rows],
                                                          rel=1e-7)
    assert (tmp_path / "sweep.png").read_bytes()[:4] == b"\x89PNG"
    assert len(rows) == 8 and all(r["status"] == "trimmed" for r in rows)
    p = {(r["mass"], r["surface.wing.span_scale"], r["speed"]): r["power_W"] for r in rows}
    for s in (0.8, 1.25):
        # hover: ideal power T^1.5 / sqrt(2 rho A) at a constant figure of merit, so the power
        # ratio is (30/20)^1.5 = 1.84 (the figure of merit drifts a little with thrust)
        assert p[30.0, s, 0.0] / p[20.0, s, 0.0] == pytest.approx(1.5**1.5, rel=0.05)
    for m in (20.0, 30.0):
        # at 20 m/s induced drag ~ W^2 / (q pi b^2 e): a longer wing needs less power
        assert p[m, 1.25, 20.0] < p[m, 0.8, 20.0]
    assert main(args) == 2  # the files exist: refused without --force
    assert "--force" in capsys.readouterr().err


def csv_rows(path):
    import csv

    with open(path) as f:
        rows = list(csv.DictReader(f))
    num = ("mass", "surface.wing.span_scale", "speed", "power_W", "alpha_deg", "rpm_tilt",
           "tilt_deg", "elevator_deg", "rpm_hover")
    return [{k: float(v) if k in num else v for k, v in r.items()} for r in rows]


def test_trim_with_a_saved_surrogate_stays_in_its_training_box(tmp_path):
    out = tmp_path / "ann"
    assert main(["train", "--model", "ann", "--data", "trim", "--out", str(out), "--steps",
                 "200", "--quiet"]) == 0
    model = TrimModel.load(out)
    meta = json.loads((out / "model.json").read_text())
    box = meta["trusted_box"]
    r = solve_trim(model, 20.0)
    assert r.status in ("trimmed", "infeasible", "failed")
    for i, k in enumerate(["speed", "alpha_deg", "rpm_star", "rpm_port", "tilt_star_deg",
                           "tilt_port_deg", "elevator_deg", "rpm_hover"]):
        assert box[k][0] - 1e-9 <= r.inputs[i] <= box[k][1] + 1e-9
    far = solve_trim(model, box["speed"][1] + 5.0)
    assert far.status == "outside_trusted_box"


def test_a_saved_model_trims_the_same_bits_from_its_kept_traced_programs(tmp_path):
    from vtol_aero import exported

    out = tmp_path / "ann"
    assert main(["train", "--model", "ann", "--data", "trim", "--out", str(out), "--steps",
                 "50", "--quiet", "--seed", "3"]) == 0
    before = exported.folder()
    try:
        exported.enable(None)
        plain = solve_trim(TrimModel.load(out), 12.0)  # traced in this process, nothing kept
        kept = tmp_path / "traces"
        exported.enable(kept)
        first = TrimModel.load(out)  # traces, and keeps the programs
        assert first.trace_key and first.trace_key == TrimModel.load(out).trace_key
        r1 = solve_trim(first, 12.0)
        files = {q.name: q.stat().st_mtime_ns for q in kept.glob("*.jaxexport")}
        assert files
        r2 = solve_trim(TrimModel.load(out), 12.0)  # a new model object: loads them
        assert {q.name: q.stat().st_mtime_ns for q in kept.glob("*.jaxexport")} == files
    finally:
        exported.enable(before)
    for r in (r1, r2):
        assert r.status == plain.status
        np.testing.assert_array_equal(r.inputs, plain.inputs)
        assert r.power_W == plain.power_W


def test_asymmetric_trim_balances_lateral_loads(lowfi):
    r = solve_trim(lowfi, 30.0, asymmetric=True, fixed={"rpm_hover": 0.0})
    assert r.ok, r.message
    assert {"side force", "rolling moment", "yawing moment"} <= set(r.residuals)
    assert max(abs(v) for v in r.residuals.values()) < 1e-6
    sym = solve_trim(lowfi, 30.0, fixed={"rpm_hover": 0.0})
    # the aircraft is mirror-symmetric: the asymmetric optimum needs no more power
    assert r.power_W <= sym.power_W * (1 + 1e-4)
    # and a pin on one side is the mirror image of the same pin on the other: the trims (solved
    # by IPOPT, as the symmetric trim is no longer feasible) swap their sides
    a, b = (solve_trim(lowfi, 30.0, asymmetric=True, fixed={"rpm_hover": 0.0, side: 6500.0})
            for side in ("rpm_star", "rpm_port"))
    assert a.ok and b.ok, (a.message, b.message)
    assert a.power_W == pytest.approx(b.power_W, rel=1e-6)
    np.testing.assert_allclose(a.inputs[[2, 3, 4, 5]], b.inputs[[3, 2, 5, 4]], rtol=1e-5,
                               atol=1e-4)


@pytest.mark.slow  # the fast tier keeps a cheaper check of the same module
def test_cli_transition_from_a_corridor_guess_writes_plot_and_csv(tmp_path, capsys):
    out = tmp_path / "tr.png"
    code = main(["transition", "--final-speed", "20", "--nodes", "10", "--json", "-o", str(out)])
    doc = json.loads(capsys.readouterr().out)
    assert code == 0 and doc["status"] == "optimal", doc["message"]
    assert out.stat().st_size > 10_000
    rows = np.genfromtxt(tmp_path / "tr.csv", delimiter=",", names=True)
    assert rows["speed_mps"][0] < 1.0 and rows["speed_mps"][-1] == pytest.approx(20.0, abs=1e-3)
    # energy in the JSON = trapezoidal integral of the CSV's power over its time column
    assert np.trapezoid(rows["power_W"], rows["time_s"]) == pytest.approx(doc["energy_J"],
                                                                          rel=1e-4)
    assert main(["corridor", "--workers", "0"]) == 2
    assert "--workers '0'" in capsys.readouterr().err
    (tmp_path / "bad.csv").write_text("speed_mps,tilt_deg\n0,0\n")
    assert main(["transition", "--corridor", str(tmp_path / "bad.csv")]) == 2
    err = capsys.readouterr().err
    assert "not a corridor CSV" in err and "Traceback" not in err


@pytest.mark.parametrize("buffers", [True, False])
def test_bridge_values_and_derivatives_match_jax_on_both_evaluation_paths(buffers, monkeypatch):
    # The callbacks evaluate on CasADi's buffers (eval_buffer); a CasADi that does not call it
    # gets the DM path (eval). Either way the values, the Jacobian and the Hessian are JAX's own.
    from trim.bridge import JaxCallback

    if not buffers:
        monkeypatch.setattr(JaxCallback, "has_eval_buffer", lambda self: False)

    def f(x):
        return jnp.stack([jnp.sin(x[0]) * x[1], x[0] ** 2 + x[1] * x[2]])

    cb = jax_function(f, 3, batch=2, name=f"paths_{buffers}")
    x = np.array([0.3, -0.2, 0.5, 1.1, 0.4, -0.7])
    xm = ca.MX.sym("x", 6)
    jac = ca.Function("first", [xm], [ca.jacobian(cb(xm), xm)])
    hes = ca.Function("second", [xm], [ca.hessian(cb(xm)[1], xm)[0]])
    pts = x.reshape(2, 3)
    want_y = np.concatenate([np.asarray(f(p)) for p in pts])
    want_j = np.zeros((4, 6))
    want_h = np.zeros((6, 6))
    for i, p in enumerate(pts):
        want_j[2 * i:2 * i + 2, 3 * i:3 * i + 3] = np.asarray(jax.jacfwd(f)(p))
    want_h[0:3, 0:3] = np.asarray(jax.hessian(lambda p: f(p)[1])(pts[0]))
    assert np.allclose(np.asarray(cb(x)).ravel(), want_y, rtol=1e-13, atol=1e-15)
    assert np.allclose(np.asarray(jac(x)), want_j, rtol=1e-13, atol=1e-15)
    assert np.allclose(np.asarray(hes(x)), want_h, rtol=1e-13, atol=1e-15)
