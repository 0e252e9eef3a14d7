"""The command line, run as a user would (subprocess)."""

import json
import math
import subprocess
import sys

import numpy as np
import pytest

import vtol_aero

CLI = [sys.executable, "-m", "vtol_aero.cli"]


def run(*args):
    return subprocess.run(CLI + list(args), capture_output=True, text=True, timeout=300)


def test_evaluate_json_is_consistent_with_the_python_api():
    r = run("evaluate", "--speed", "30", "--alpha-deg", "3", "--rpm", "tilt=6000",
            "--deflect-deg", "elevator=2", "--json")
    assert r.returncode == 0, r.stderr
    d = json.loads(r.stdout)
    for key in ("forces_wind_N", "moments_body_N_m", "coefficients", "coefficients_ref",
                "power_W", "rotors"):
        assert key in d
    assert set(d["rotors"]["star"]) >= {"thrust_N", "torque_N_m", "power_W",
                                        "induced_axial_mps", "induced_tangential_mps"}
    loads = vtol_aero.LowFidelityModel().evaluate(speed=30.0, alpha_deg=3.0, rpm={"tilt": 6000},
                                                   deflect_deg={"elevator": 2.0})
    assert d["forces_wind_N"]["lift"] == pytest.approx(float(loads.force_wind[0]), rel=1e-12)
    # lift on q: the coefficient the JSON reports is the force over q S
    q = 0.5 * 1.225 * 30.0**2
    assert d["coefficients"]["CL"] == pytest.approx(d["forces_wind_N"]["lift"] / (q * 0.9))


@pytest.mark.slow  # three CLI runs; the fast tier checks evaluate --json above
def test_evaluate_json_gives_the_span_loading():
    # props off: the strips' normal forces add up to the lattice's lift (the in-plane
    # Kutta-Joukowski and profile-drag parts tilt it by alpha, hence the tolerance)
    r = run("evaluate", "--speed", "20", "--alpha-deg", "4", "--json")
    d = json.loads(r.stdout)
    q = 0.5 * 1.225 * 20.0**2
    flat = [s for s in d["strips"] if s["surface"] != "fin"]
    normal = sum(s["cl_freestream"] * q * s["chord_m"] * s["width_m"] for s in flat)
    assert normal * np.cos(np.radians(4.0)) == pytest.approx(d["forces_wind_N"]["lift"], rel=0.02)
    assert all(s["speed_ratio"] == pytest.approx(1.0) for s in d["strips"])  # no slipstream
    assert all(s["c_cl_m"] == pytest.approx(s["chord_m"] * s["cl_local"]) for s in d["strips"])
    # tilt rotors on: blown strips are faster than the freestream, but no faster than the fully
    # developed slipstream of the disk's induced velocities (momentum theory: the axial one
    # doubles far downstream, V + va (1 + x / sqrt(x^2 + R^2)), and so does the swirl)
    r = run("evaluate", "--speed", "20", "--alpha-deg", "4", "--rpm", "tilt=8000", "--json")
    d = json.loads(r.stdout)
    va = d["rotors"]["star"]["induced_axial_mps"]
    vt = d["rotors"]["star"]["induced_tangential_mps"]
    ratios = np.array([s["speed_ratio"] for s in d["strips"]])
    assert 1.05 < ratios.max() <= np.hypot(20.0 + 2 * va, 2 * vt) / 20.0 + 1e-6
    assert np.sum(ratios > 1.01) < len(ratios) / 2  # only the strips behind the disks
    # the text table names the strip nearest its cl_max
    text = run("evaluate", "--speed", "20", "--alpha-deg", "4", "--rpm", "tilt=8000").stdout
    peak = max(d["strips"], key=lambda s: s["cl_over_cl_max"])
    assert f"on {peak['surface']} at y = {peak['center_m'][1]:+.3f} m" in text


def test_hover_json_has_null_freestream_coefficients():
    r = run("evaluate", "--speed", "0", "--rpm", "hover=4000", "--json")
    d = json.loads(r.stdout)
    assert d["coefficients"]["CL"] is None and d["coefficients_ref"]["CL"] > 0


def test_view_writes_a_png(tmp_path):
    out = tmp_path / "g.png"
    r = run("view", "--speed", "20", "--rpm", "tilt=7000", "--tilt-deg", "tilt=30", "-o",
            str(out))
    assert r.returncode == 0, r.stderr
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # every section's polar with its source (the default aircraft's are hand-set)
    rows = [ln for ln in r.stdout.splitlines() if ln.endswith("the file's numbers")]
    assert len(rows) == 6 and rows[0].split()[:2] == ["wing", "0"]


@pytest.mark.parametrize("args, words", [
    (("evaluate", "--rpm", "hover=-5"), "negative"),
    (("evaluate", "--rpm", "hover"), "NAME=NUMBER"),
    (("evaluate", "nope.toml"), "no such file"),
    (("corridor", "--verify", "reference", "--tol", "0"), "--tol 0: expected a fraction > 0"),
])
def test_user_errors_are_one_line_without_traceback(args, words):
    r = run(*args)
    assert r.returncode == 2
    assert words in r.stderr and "Traceback" not in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1


def test_every_command_has_help_with_examples_and_docs_cli_md_is_current():
    import argparse
    from pathlib import Path

    from vtol_aero.cli import build_parser, cli_reference

    parser = build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    leaves = []
    for name, p in sub.choices.items():
        inner = [a for a in p._actions if isinstance(a, argparse._SubParsersAction)]
        leaves += list(inner[0].choices.items()) if inner else [(name, p)]
    assert len(leaves) >= 10
    for name, p in leaves:
        assert "examples:" in p.format_help(), f"vtol-aero {name} --help has no examples"
    doc = Path(__file__).parent.parent / "docs" / "cli.md"
    assert doc.read_text().strip() == cli_reference().strip(), (
        "docs/cli.md is stale: python -m vtol_aero.cli --markdown > docs/cli.md")


def test_compiled_programs_are_kept_between_runs_unless_turned_off(tmp_path, monkeypatch):
    # the second run of a command reads its compiled model from the user's cache folder: the
    # folder gets JAX's entries, and the run that compiles from it gives bit-identical numbers;
    # VTOL_AERO_CACHE=off makes no folder
    import os

    from vtol_aero.cli import compile_cache

    saved_dir = os.environ.get("JAX_COMPILATION_CACHE_DIR", "")
    monkeypatch.delenv("JAX_COMPILATION_CACHE_DIR", raising=False)
    monkeypatch.delenv("JAX_COMPILATION_CACHE_MAX_SIZE", raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "off"))
    monkeypatch.setenv("VTOL_AERO_CACHE", "off")
    assert compile_cache() is None and not (tmp_path / "off").exists()
    env = {k: v for k, v in os.environ.items() if k != "VTOL_AERO_CACHE"}
    env["XDG_CACHE_HOME"] = str(tmp_path / "on")
    # every program kept, however fast it compiled (the suite's compiles take well under JAX's
    # 1 s default threshold; a user's, at XLA's default level, take longer)
    env["JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"] = "0"
    args = CLI + ["evaluate", "--speed", "30", "--alpha-deg", "3", "--rpm", "tilt=6000", "--json"]

    def evaluate():
        r = subprocess.run(args, capture_output=True, text=True, timeout=300, env=env)
        assert r.returncode == 0, r.stderr
        return json.loads(r.stdout)

    # an entry left without its access-time file (written by a process with no size limit)
    # used to make every later write fail: the cache gives it one and keeps the limit for the
    # worker processes it starts
    stale = tmp_path / "on" / "vtol-aero" / "jax"
    stale.mkdir(parents=True)
    (stale / "jit_old-0123-cache").write_bytes(b"x")
    monkeypatch.delenv("VTOL_AERO_CACHE")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "on"))
    import jax

    saved_size = jax.config.jax_compilation_cache_max_size
    saved_min = jax.config.jax_persistent_cache_min_compile_time_secs
    # the threshold a worker reads from the environment: the CLI's 0.1 s unless one is given
    monkeypatch.setenv("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0")  # restored after
    monkeypatch.delenv("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS")
    try:
        assert compile_cache() == str(stale)
        assert (stale / "jit_old-0123-atime").is_file()
        assert os.environ["JAX_COMPILATION_CACHE_MAX_SIZE"] == str(2 * 1024**3)
        assert os.environ["JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"] == "0.1"
        assert jax.config.jax_persistent_cache_min_compile_time_secs == 0.1
        monkeypatch.setenv("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0.3")
        compile_cache()
        assert jax.config.jax_persistent_cache_min_compile_time_secs == 0.3
    finally:  # this process goes back to the test session's own cache
        monkeypatch.setenv("JAX_COMPILATION_CACHE_DIR", saved_dir)
        jax.config.update("jax_compilation_cache_dir", saved_dir)
        jax.config.update("jax_compilation_cache_max_size", saved_size)
        jax.config.update("jax_persistent_cache_min_compile_time_secs", saved_min)
    first = evaluate()
    entries = sorted((tmp_path / "on" / "vtol-aero" / "jax").glob("*-cache"))
    assert len(entries) > 1
    assert all(e.with_name(e.name[:-6] + "-atime").is_file() for e in entries)
    assert evaluate() == first


def test_a_process_reuses_a_model_only_while_its_files_are_unchanged(tmp_path):
    # commands run in one process (vtol-aero demo, main() from Python) share the models they
    # built; a folder rewritten since (a retrained model) must never be served from memory
    import argparse
    import os

    from vtol_aero.cli import _trim_model, main

    folder = tmp_path / "phys"
    assert main(["train", "--model", "lowfi", "--data", "paper", "--out", str(folder),
                 "--quiet"]) == 0
    args = argparse.Namespace(model=str(folder), aircraft="default")
    first = _trim_model(args)
    assert _trim_model(args) is first
    meta = folder / "model.json"
    st = meta.stat()
    os.utime(meta, ns=(st.st_atime_ns, st.st_mtime_ns + 1_000_000))
    assert _trim_model(args) is not first


def test_trim_reports_a_models_spread_in_units_of_the_weight():
    # the spread of CL, Cm and power at each trim, as fractions of W (W c) and in W: checked
    # against the aircraft file's numbers by hand (q_ref S / W with W = m g)
    from types import SimpleNamespace

    from vtol_aero.aircraft import load_aircraft
    from vtol_aero.cli import _trim_spread

    ac = load_aircraft("default")
    sd = np.array([0.01, 0.002, 0.003, 0.0, 0.02, 0.0, 50.0])  # CL CD CY Cl Cm Cn power
    model = SimpleNamespace(aircraft=ac, outputs=("CL", "CD", "CY", "Cl", "Cm", "Cn", "power"),
                            spread=lambda x: np.tile(sd, (len(x), 1)))
    ok = SimpleNamespace(ok=True, inputs=np.zeros(8))
    none = SimpleNamespace(ok=False, inputs=np.zeros(8))
    out = _trim_spread(model, [ok, none, ok])
    q_s_over_w = (0.5 * ac.air.density * ac.reference.speed**2 * ac.reference.area
                  / (ac.mass.mass * 9.80665))
    for row in (out[0], out[2]):
        assert row[0] == pytest.approx(0.01 * q_s_over_w, rel=1e-12)
        assert row[1] == pytest.approx(0.02 * q_s_over_w, rel=1e-12)
        assert row[2] == 50.0
    assert all(math.isnan(v) for v in out[1])
    model.spread = None
    assert all(math.isnan(v) for row in _trim_spread(model, [ok]) for v in row)
