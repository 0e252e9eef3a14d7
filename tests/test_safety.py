"""Nothing lost, nothing silent (issue 11): one test per class of failure a careful user hits.

Each reproduction is the one in the issue. The CLI contract (README, docs/cli.md): bad input
exits 2 with one line on stderr and no traceback; no command destroys a file it did not write;
an interrupted save or demo leaves the previous result loadable.
"""

import hashlib
import json
import os
import time
import warnings

import jax
import numpy as np
import pytest

import vtol_aero
from vtol_aero.aircraft import AircraftFileError, GeometryWarning, load_aircraft
from vtol_aero.cli import build_parser, main
from vtol_aero.data import ModelFileError, bundled, load_dataset, save_dataset
from vtol_aero.files import OutputError
from vtol_aero.model import InputError, PrecisionError
from vtol_aero.surrogates import SurrogateConfig
from vtol_aero.training import TrainConfig, load_any, load_model, save_model, train

SMALL = dict(width=8, depth=1)


def run_cli(capsys, *argv, limit_s=30.0):
    """In-process CLI run: (exit code, stderr); a one-line error and no traceback on exit 2."""
    t0 = time.perf_counter()
    code = main([str(a) for a in argv])
    err = capsys.readouterr().err
    assert time.perf_counter() - t0 < limit_s, f"{argv}: took over {limit_s} s to answer"
    if code == 2:
        lines = [ln for ln in err.splitlines() if ln.startswith("vtol-aero: error:")]
        assert len(lines) == 1 and "Traceback" not in err, err
    return code, err


@pytest.fixture(scope="module")
def tiny_ann():
    ds = bundled("paper").part("train")
    x, y = ds.inputs[:20], ds.columns(("CL", "CD", "Cm", "power"))[:20]
    cfg = SurrogateConfig(kind="ann", outputs=("CL", "CD", "Cm", "power"), **SMALL)
    sur, hist = train(cfg, x, y, progress=False, tc=TrainConfig(steps=3))
    return sur, hist


def _box():
    from vtol_aero.paper import PAPER_BOUNDS

    return {k: list(v) for k, v in PAPER_BOUNDS.items()}


# ------------------------------------------------------------------------------ data loss
def test_demo_never_deletes_a_folder_it_did_not_write(tmp_path, capsys):
    # the reproduction: a user's folder with a file named run.json and a models/ tree
    x = tmp_path / "X"
    (x / "models" / "fit").mkdir(parents=True)
    (x / "run.json").write_text("{}")
    (x / "models" / "fit" / "weights.npz").write_text("d")
    code, err = run_cli(capsys, "demo", "--quick", "-o", x)
    assert code == 2 and "not an unchanged previous demo" in err
    assert (x / "models" / "fit" / "weights.npz").read_text() == "d"
    assert (x / "run.json").read_text() == "{}"


def test_an_interrupted_demo_leaves_the_previous_one_whole(tmp_path):
    from vtol_aero import demo

    out = tmp_path / "demo"
    calls = []

    def fake_step(argv):  # each step writes one file where the real one would
        calls.append(argv)
        target = argv[argv.index("-o") + 1] if "-o" in argv else argv[argv.index("--out") + 1] \
            if "--out" in argv else None
        if target:
            p = os.path.join(target, "x.txt") if "." not in os.path.basename(target) else target
            os.makedirs(os.path.dirname(p), exist_ok=True)
            with open(p, "w") as fh:
                fh.write("run 1" if len(calls) < 20 else "run 2")
        return 0

    assert demo.run_demo(out, quick=True, run=fake_step) == 0
    before = {p.relative_to(out): p.read_bytes() for p in out.rglob("*") if p.is_file()}
    assert demo.is_previous_demo(out) and len(before) > 5

    def interrupted(argv):
        fake_step(argv)
        if len(calls) > 12:
            raise KeyboardInterrupt
        return 0

    with pytest.raises(KeyboardInterrupt):
        demo.run_demo(out, quick=True, run=interrupted)
    after = {p.relative_to(out): p.read_bytes() for p in out.rglob("*") if p.is_file()}
    assert after == before  # the previous demo, byte for byte
    assert sorted(p.name for p in tmp_path.iterdir()) == ["demo"]  # no staging folder left
    # and a user's edit makes it someone else's folder: refused, untouched
    (out / "notes.txt").write_text("mine")
    with pytest.raises(InputError, match="not an unchanged previous demo"):
        demo.run_demo(out, quick=True, run=fake_step)


def test_saving_a_model_refuses_to_overwrite_and_is_atomic(tmp_path, tiny_ann, monkeypatch):
    from vtol_aero import training

    sur, hist = tiny_ann
    d = save_model(sur, tmp_path / "m", hist, extra={"trusted_box": _box()})
    first = {p.name: p.read_bytes() for p in d.iterdir()}
    with pytest.raises(OutputError, match="exists"):
        save_model(sur, d, hist)

    def broken(model, folder, *a):  # fails after the weights, before model.json
        (folder / "weights.npz").write_bytes(b"partial")
        raise OSError("disk full")

    monkeypatch.setattr(training, "_write_model", broken)
    with pytest.raises(OSError, match="disk full"):
        save_model(sur, d, hist, overwrite=True)
    assert {p.name: p.read_bytes() for p in d.iterdir()} == first
    load_model(d)  # still loadable
    assert sorted(p.name for p in tmp_path.iterdir()) == ["m"]  # no staging folder left


def test_train_checks_its_output_folder_before_training(tmp_path, capsys):
    (tmp_path / "m").mkdir()
    (tmp_path / "m" / "mine.txt").write_text("keep")
    code, err = run_cli(capsys, "train", "--model", "ann", "--data", "paper", "--out",
                        tmp_path / "m", limit_s=5)
    assert code == 2 and "--force" in err
    assert (tmp_path / "m" / "mine.txt").read_text() == "keep"


def test_train_refuses_a_negative_pretraining_before_any_work(tmp_path, capsys):
    code, err = run_cli(capsys, "train", "--model", "piml-a", "--data", "trim", "--out",
                        tmp_path / "m", "--pretrain-steps", "-5", limit_s=5)
    assert code == 2 and "--pretrain-steps -5" in err and "expected 0 or more" in err
    assert not (tmp_path / "m").exists()


def test_one_folder_holds_one_model(tmp_path, tiny_ann):
    sur, hist = tiny_ann
    ens = save_model([sur, sur], tmp_path / "e", [hist, hist])
    assert len(load_any(ens).members) == 2
    # a single model's files dropped into an ensemble's folder: refused, not silently chosen
    single = save_model(sur, tmp_path / "s", hist)
    for f in single.iterdir():
        (ens / f.name).write_bytes(f.read_bytes())
    with pytest.raises(ModelFileError, match="both an ensemble"):
        load_any(ens)


def test_output_paths_are_checked_before_the_work(tmp_path, capsys, monkeypatch):
    code, err = run_cli(capsys, "trim", "--speed", "20", "--out", "/nonexistent/t.csv",
                        limit_s=5)
    assert code == 2 and "does not exist" in err
    # --json writes no trim.csv unasked
    monkeypatch.chdir(tmp_path)
    code, _ = run_cli(capsys, "trim", "--speed", "30", "--json", limit_s=120)
    assert code in (0, 1) and not (tmp_path / "trim.csv").exists()
    (tmp_path / "c.csv").write_text("mine")
    code, err = run_cli(capsys, "corridor", "-o", tmp_path / "c.png", limit_s=5)
    assert code == 2 and "c.csv" in err and (tmp_path / "c.csv").read_text() == "mine"


def test_a_failed_schedule_is_marked_in_every_file(tmp_path):
    from trim.transition import TransitionResult

    n = 4
    res = TransitionResult(status="failed", message="IPOPT Maximum_CpuTime_Exceeded",
                           time=np.linspace(0, 3, n), u=np.ones(n), w=np.zeros(n),
                           h=np.zeros(n), x=np.zeros(n), inputs=np.zeros((n, 8)),
                           power_W=np.ones(n), energy_J=3.0, duration_s=3.0)
    res.to_csv(tmp_path / "t.csv")
    rows = (tmp_path / "t.csv").read_text().splitlines()
    assert rows[0].split(",")[-1] == "status"
    assert all(r.split(",")[-1] == "failed" for r in rows[1:])
    from trim.plots import plot_transition

    plot_transition(res, tmp_path / "t.png")
    assert (tmp_path / "t.png").stat().st_size > 0


# ------------------------------------------------------------------------------ integrity
def _rehash(folder):
    """What someone who edits model.json and fixes its hash must do: sha256 of the canonical
    JSON without the hash field (the format documented in docs/surrogates.md)."""
    meta = json.loads((folder / "model.json").read_text())
    body = {k: v for k, v in meta.items() if k != "sha256"}
    meta["sha256"] = hashlib.sha256(json.dumps(body, sort_keys=True).encode()).hexdigest()
    (folder / "model.json").write_text(json.dumps(meta))


@pytest.mark.parametrize("edit", ["trusted_box", "outputs", "delete_key"])
def test_every_part_of_model_json_is_covered_by_the_hash(tmp_path, tiny_ann, edit):
    from trim import TrimModel

    sur, hist = tiny_ann
    d = save_model(sur, tmp_path / "m", hist, extra={"trusted_box": _box()})
    meta = json.loads((d / "model.json").read_text())
    if edit == "trusted_box":
        meta["trusted_box"]["speed"] = [0, 200]
    elif edit == "outputs":
        meta["outputs"] = meta["outputs"][::-1]
        meta["config"]["outputs"] = meta["config"]["outputs"][::-1]
    else:
        del meta["config"]
    (d / "model.json").write_text(json.dumps(meta))
    with pytest.raises(ModelFileError, match="does not match the sha256"):
        TrimModel.load(d)
    if edit == "delete_key":  # even with the hash made to match: a one-line error
        _rehash(d)
        with pytest.raises(ModelFileError, match="missing or malformed"):
            load_model(d)


def test_a_truncated_weights_file_with_matching_hashes_is_refused(tmp_path, tiny_ann):
    sur, hist = tiny_ann
    d = save_model(sur, tmp_path / "m", hist)
    raw = (d / "weights.npz").read_bytes()[:200]
    (d / "weights.npz").write_bytes(raw)
    meta = json.loads((d / "model.json").read_text())
    meta["weights_sha256"] = hashlib.sha256(raw).hexdigest()
    (d / "model.json").write_text(json.dumps(meta))
    _rehash(d)
    with pytest.raises(ModelFileError, match="unreadable"):
        load_model(d)


# ------------------------------------------------------------------------------ tracebacks
def _toml(tmp_path, text, name="a.toml"):
    p = tmp_path / name
    p.write_text(text)
    return p


WING = """
[reference]
area = 1.0
chord = 0.5
span = 2.0
point = [0.1, 0.0, 0.0]
speed = 20.0
[mass]
mass = 5.0
cg = [0.1, 0.0, 0.0]
inertia = [1.0, 1.0, 1.0]
[[surface]]
name = "wing"
mirror = true
{panels}
[[surface.section]]
le = [0.0, 0.0, 0.0]
chord = 0.5
[[surface.section]]
le = {tip}
chord = 0.5
{rotor}
"""
ROTOR = """
[[rotor]]
name = "r"
hub = {hub}
axis = [-1.0, 0.0, 0.0]
diameter = 0.3
blades = 2
r_over_R = [0.2, 1.0]
chord_over_R = [0.15, 0.1]
twist_deg = [30.0, 10.0]
spin = "ccw"
hub_radius = 0.02
[rotor.section]
cl0 = 0.5
cl_alpha = 5.8
cl_min = -0.3
cl_max = 1.2
cd0 = 0.03
cd2 = 0.05
cl_cd0 = 0.5
re_ref = 7e4
re_exp = -0.7
"""


@pytest.mark.parametrize("case, words", [
    (["transition", "--nodes", "1"], "--nodes 1"),
    (["corridor", "--speeds", "0:45:1e-9"], "points"),
    (["transition", "--final-speed", "200"], "outside"),
    (["transition", "--nodes", "100000", "--guess", "ramp"], "GiB"),
    (["evaluate", "--speed", "1e6", "--alpha-deg", "2", "--rpm", "tilt=6000"], "Mach"),
    (["refine", "--model", "lowfi", "--data", "trim", "--out", "r"], "model folder"),
    (["refine", "--model", ".", "--data", "trim", "--out", "r", "--budget", "0"], "--budget"),
    (["refine", "--model", ".", "--data", "trim", "--out", "r", "--slopes", "0.9"], "--slopes"),
    (["refine", "--model", ".", "--data", "trim", "--out", "r", "--resume"], "--resume"),
])
def test_bad_requests_exit_2_in_seconds(capsys, case, words):
    code, err = run_cli(capsys, *case, limit_s=10)
    assert code == 2 and words in err


def test_bad_files_exit_2_with_one_line(tmp_path, capsys):
    deep = _toml(tmp_path, "a = " + "[" * 2000 + "]" * 2000 + "\n", "deep.toml")
    assert run_cli(capsys, "evaluate", deep)[0] == 2
    flat = _toml(tmp_path, WING.format(panels="", tip="[0.4, 0.0, 0.0]", rotor=""), "x.toml")
    code, err = run_cli(capsys, "evaluate", flat)
    assert code == 2 and "span" in err
    ds = bundled("paper")
    p = tmp_path / "d.csv"
    save_dataset(ds, p)
    raw = p.read_bytes()
    p.write_bytes(raw.replace(b"# source", b"# \xe9 source", 1))
    code, err = run_cli(capsys, "data", "check", p)
    assert code == 2 and "line 2" in err and "UTF-8" in err


def test_negative_numbers_in_scientific_notation_are_numbers():
    # what a trim's JSON prints must go back into vtol-aero evaluate
    for text in ("-1.5e-13", "-2E+3", "-inf", "-1_000"):
        args = build_parser().parse_args(["evaluate", "--alpha-deg", text])
        assert args.alpha_deg == float(text)


# ------------------------------------------------------------------------------ resources
def test_lattice_size_is_limited_by_its_memory(tmp_path):
    big = _toml(tmp_path, WING.format(panels="panels_chord = 64\npanels_span = 400",
                                      tip="[0.0, 1.0, 0.0]", rotor=""))
    with pytest.raises(AircraftFileError, match=r"GB"):
        load_aircraft(big)


def test_workers_are_capped_at_the_cores(capsys):
    from vtol_aero.cli import _workers

    cores = len(os.sched_getaffinity(0))
    assert _workers("1000") == cores
    assert "using" in capsys.readouterr().err


# ------------------------------------------------------------------------------ silent answers
def test_stall_is_flagged_in_the_json(capsys):
    # alpha 20 deg: past the NACA 2412 wing's stall (cl_max 1.35 near 16 deg; the linear
    # lattice goes on to cl ~ 1.8 there), so the flag must be raised
    code = main(["evaluate", "--speed", "20", "--alpha-deg", "20", "--rpm", "tilt=6000",
                 "--json"])
    d = json.loads(capsys.readouterr().out)
    assert code == 0 and d["stalled_strips"] > 0
    assert d["stalled_strips"] == sum(s["past_cl_max"] for s in d["strips"])
    assert any("stall" in n for n in d["validity_notes"])
    # attached flow at cruise: no note (the lattice's section cl stays under cl_max)
    main(["evaluate", "--speed", "30", "--alpha-deg", "2", "--rpm", "tilt=6000", "--json"])
    assert json.loads(capsys.readouterr().out)["validity_notes"] == []


def test_rows_labelled_validation_are_never_trained_on(tmp_path, capsys):
    ds = bundled("paper")
    ds.split[:] = "validation"
    p = tmp_path / "v.csv"
    save_dataset(ds, p)
    assert len(load_dataset(p).part("train")) == 0
    code, err = run_cli(capsys, "train", "--model", "ann", "--data", p, "--out", tmp_path / "m",
                        limit_s=10)
    assert code == 2 and "validation" in err


def test_a_rotor_hub_inside_the_wing_is_warned_about(tmp_path):
    inside = _toml(tmp_path, WING.format(panels="", tip="[0.0, 1.0, 0.0]",
                                         rotor=ROTOR.format(hub="[0.25, 0.5, 0.0]")))
    with pytest.warns(GeometryWarning, match="inside surface 'wing'"):
        load_aircraft(inside)
    ahead = _toml(tmp_path, WING.format(panels="", tip="[0.0, 1.0, 0.0]",
                                        rotor=ROTOR.format(hub="[-0.3, 0.5, 0.0]")), "b.toml")
    with warnings.catch_warnings():
        warnings.simplefilter("error", GeometryWarning)
        load_aircraft(ahead)
        load_aircraft("default")


def test_float32_is_refused_not_used():
    model = vtol_aero.LowFidelityModel()
    jax.config.update("jax_enable_x64", False)
    try:
        with pytest.raises(PrecisionError, match="jax_enable_x64"):
            model.evaluate(speed=20.0, rpm={"tilt": 6000})
    finally:
        jax.config.update("jax_enable_x64", True)


def test_python_api_refuses_mismatched_shapes_and_strings():
    model = vtol_aero.LowFidelityModel()
    with pytest.raises(InputError, match="shapes differ"):
        model.operating_point(speed=np.ones(2), alpha_deg=np.ones((3, 1)))
    with pytest.raises(InputError, match="not a number"):
        model.operating_point(speed=10.0, rpm={"tilt": "6000"})
