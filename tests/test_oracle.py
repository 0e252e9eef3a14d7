"""Oracles and the verification of optima on the data's source (issue 10, part 1)."""

import json
import math
import sys
from pathlib import Path

import numpy as np
import pytest

from vtol_aero.oracle import CommandOracle, OracleError, ReferenceOracle, make_oracle
from vtol_aero.paper import OUTPUTS

DOCS = Path(__file__).parent.parent / "docs"
X = np.array([[20.0, 2.0, 6000, 6000, 30, 30, 0.0, 3000.0],
              [35.0, 1.0, 6500, 6500, 0, 0, -2.0, 0.0],
              [5.0, 0.0, 7000, 7000, 90, 90, 0.0, 4500.0]])


def _script(tmp_path, body):
    p = tmp_path / "oracle.py"
    p.write_text("import sys, time\ninp, out = sys.argv[1], sys.argv[2]\n"
                 "rows = [l for l in open(inp) if not l.startswith('#')][1:]\n" + body)
    return f"{sys.executable} {p}"


HEAD = "'CL [-],CD [-],CY [-],Cl [-],Cm [-],Cn [-],power [W],status\\n'"


def test_command_oracle_reads_what_the_program_wrote(tmp_path):
    # the program echoes inputs into outputs, so each value is known independently
    cmd = _script(tmp_path, f"fh = open(out, 'w'); fh.write({HEAD})\n"
                  "for i, r in enumerate(rows):\n"
                  "    v = [float(a) for a in r.split(',')]\n"
                  "    fh.write(','.join(str(v[0] + k) for k in range(7)) + ',ok\\n')\n")
    res = CommandOracle(cmd)(X)
    assert list(res.status) == ["ok"] * 3
    np.testing.assert_allclose(res.outputs, X[:, :1] + np.arange(7))
    assert res.output_names == OUTPUTS


def test_a_failing_or_hanging_oracle_keeps_the_rows_it_returned(tmp_path):
    # writes the first row, then fails: one row kept, two failed, a message with its stderr
    partial = (f"fh = open(out, 'w'); fh.write({HEAD}); fh.write('1,2,3,4,5,6,7,ok\\n'); "
               "fh.flush()\n")
    res = CommandOracle(_script(tmp_path, partial + "sys.exit('solver diverged')\n"))(X)
    assert list(res.status) == ["ok", "failed", "failed"]
    assert res.outputs[0, 6] == 7.0 and np.isnan(res.outputs[1]).all()
    assert "status 1" in res.message and "solver diverged" in res.message
    res = CommandOracle(_script(tmp_path, partial + "time.sleep(30)\n"), timeout_s=1.0)(X)
    assert list(res.status) == ["ok", "timeout", "timeout"] and "timeout" in res.message
    # a row the program marks as not converged keeps its status
    res = CommandOracle(_script(tmp_path, f"open(out, 'w').write({HEAD} + "
                                          "'1,2,3,4,5,6,7,not_converged\\n' * 3)\n"))(X)
    assert list(res.status) == ["not_converged"] * 3


def test_a_malformed_or_missing_oracle_is_a_clear_error(tmp_path):
    with pytest.raises(OracleError, match="expected"):
        CommandOracle(_script(tmp_path, "open(out, 'w').write('a,b\\n1,2\\n')\n"))(X)
    with pytest.raises(OracleError, match="not found"):
        CommandOracle("/nonexistent/solver")(X)
    with pytest.raises(OracleError, match="expected 'reference'"):
        make_oracle("refrence")


@pytest.fixture(scope="module")
def reference():
    return ReferenceOracle(progress=False)  # compiled once (about 20 s) for this module


@pytest.mark.slow
def test_the_example_oracle_equals_the_reference_oracle(reference):
    # docs/example_oracle.py (the documented protocol) against the in-process reference model
    a = reference(X)
    b = CommandOracle(f"{sys.executable} {DOCS / 'example_oracle.py'}")(X)
    assert list(a.status) == list(b.status)
    ok = a.ok
    np.testing.assert_allclose(a.outputs[ok], b.outputs[ok], rtol=1e-8, atol=1e-12)


def _lowfi_oracle(folder):
    """An external oracle command's script: the low-fidelity model itself, with its CL raised by
    the command's first argument (``python lowfi_oracle.py DCL INPUTS OUTPUTS``; 0: exact)."""
    oracle = folder / "lowfi_oracle.py"
    oracle.write_text(
        "import sys, numpy as np\n"
        "import vtol_aero\n"
        "from vtol_aero.paper import paper_function\n"
        "f = paper_function(vtol_aero.LowFidelityModel())\n"
        "dcl, inputs, outputs = float(sys.argv[1]), sys.argv[2], sys.argv[3]\n"
        "rows = np.loadtxt(inputs, delimiter=',', comments='#', skiprows=2, ndmin=2)\n"
        "with open(outputs, 'w') as fh:\n"
        "    fh.write('CL,CD,CY,Cl,Cm,Cn,power\\n')\n"
        "    for r in rows:\n"
        "        y = np.array(f(r), dtype=float); y[0] += dcl\n"
        "        fh.write(','.join(repr(float(v)) for v in y) + '\\n')\n")
    return oracle


@pytest.mark.slow
def test_verify_residuals_are_the_trim_equations_on_the_oracle(tmp_path, capsys, reference,
                                                               monkeypatch):
    """`vtol-aero verify` on the low-fidelity model with the low-fidelity model itself as an
    external oracle: the residuals must then be the trim's own (below the solver's 1e-6), and the
    power identical, so every trim holds. With the reference model as the oracle the lift
    residual must equal (L_ref - W) / W computed here from the reference model's CL."""
    from vtol_aero.cli import main

    monkeypatch.chdir(tmp_path)
    oracle = _lowfi_oracle(tmp_path)
    code = main(["verify", "--model", "lowfi", "--speed", "20,35", "--oracle",
                 f"{sys.executable} {oracle} 0", "--json", "--quiet"])
    doc = json.loads(capsys.readouterr().out)
    assert code == 0 and doc["holds"]
    for p in doc["points"]:
        assert p["verdict"] == "holds" and p["worst_residual"] < 1e-6
        assert p["power_error"] == pytest.approx(0.0, abs=1e-9)
    assert not (tmp_path / "verify.csv").exists()  # --json without --out: no CSV written
    # the reference model as the oracle: lift residual from its CL, by hand
    import trim
    from trim.verify import verify_trims

    model = trim.TrimModel.lowfi()
    ver = verify_trims(model, [trim.solve_trim(model, 35.0)], reference)
    p = ver.points[0]
    y = reference(np.array([p.inputs])).outputs[0]
    q_s = 0.5 * 1.225 * 30.0**2 * 0.9  # q_ref S of the default aircraft (docs/default_aircraft)
    w = 25.0 * 9.80665
    assert p.residuals["lift"] == pytest.approx(y[0] * q_s / w - 1.0, abs=1e-9)
    assert p.power_oracle_W == pytest.approx(y[6], rel=1e-9)
    assert math.isfinite(p.power_error)
    ver.to_csv(tmp_path / "v.csv")
    assert (tmp_path / "v.csv").read_text().splitlines()[1].startswith("lowfi,trim,35,")


@pytest.mark.slow
def test_transition_verify_exits_1_exactly_when_a_node_fails_on_the_oracle(tmp_path, capsys,
                                                                           monkeypatch):
    """The low-fidelity model's schedule checked on the low-fidelity model itself (every node
    holds: exit 0) and on the same model with CL raised by 0.2 on q_ref (a lift error far beyond
    2 % of W at every node but hover: exit 1), as `corridor --verify` and `verify` do."""
    from vtol_aero.cli import main

    monkeypatch.chdir(tmp_path)
    oracle = _lowfi_oracle(tmp_path)
    codes = {}
    for dcl in ("0", "0.2"):
        codes[dcl] = main(["transition", "--final-speed", "20", "--nodes", "8", "--guess",
                           "ramp", "--verify", f"{sys.executable} {oracle} {dcl}", "--json",
                           "-o", str(tmp_path / f"tr{dcl}.png")])
        doc = json.loads(capsys.readouterr().out)
        assert doc["status"] == "optimal", doc["message"]
        ver = doc["verification"]
        codes[dcl] = (codes[dcl], ver["holds"])
    assert codes["0"] == (0, True)
    assert codes["0.2"] == (1, False)
