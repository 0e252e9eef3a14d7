"""``vtol-aero demo --smoke`` (the quick demo's steps with the least work): every artefact
exists and the report's numbers are the CSVs' (issue 5). The CSV numbers are recomputed here
with numpy, independently of the report code."""

import csv
import json
from html.parser import HTMLParser

import numpy as np
import pytest

from vtol_aero.cli import main
from vtol_aero.demo import BUDGETS


class _Tables(HTMLParser):
    """Cell texts of every <table id=...>."""

    def __init__(self):
        super().__init__()
        self.tables, self._id, self._row, self._cell = {}, None, None, None

    def handle_starttag(self, tag, attrs):
        if tag == "table":
            self._id = dict(attrs).get("id")
            self.tables[self._id] = []
        elif tag == "tr" and self._id:
            self._row = []
        elif tag in ("td", "th") and self._row is not None:
            self._cell = ""

    def handle_endtag(self, tag):
        if tag in ("td", "th") and self._cell is not None:
            self._row.append(self._cell.strip())
            self._cell = None
        elif tag == "tr" and self._row is not None:
            self.tables[self._id].append(self._row)
            self._row = None
        elif tag == "table":
            self._id = None

    def handle_data(self, data):
        if self._cell is not None:
            self._cell += data


def _num(text):
    return np.nan if text in ("-", "closed") else float(text)


def _csv(path):
    """Columns of a CSV (numbers as float arrays; quoted text, commas and all, as strings)."""
    with open(path, newline="") as fh:
        rows = list(csv.DictReader(fh))
    out = {}
    for k in rows[0]:
        vals = [r[k] for r in rows]
        try:
            out[k] = np.array([float(v) for v in vals])
        except ValueError:
            out[k] = np.array(vals)
    return out


@pytest.mark.slow
def test_demo_writes_every_artefact_and_the_report_matches_the_csvs(tmp_path):
    out = tmp_path / "demo"
    assert main(["demo", "--smoke", "-o", str(out), "--workers", "1"]) == 0
    n_verify = len(BUDGETS["smoke"]["verify_speeds"].split(","))
    for f in ("report.html", "run.json", "geometry.png", "comparison/rmse.png",
              "comparison/scatter.png", "comparison/convergence.png", "comparison/rmse.csv",
              "trim_lowfi.csv", "trim_piml-a.csv", "corridor.png", "corridor.csv",
              "corridor_wingborne.png", "corridor_wingborne.csv",
              "transition.png", "transition.csv", "verify.csv", "verify.png",
              "models/piml-a/model.json",
              "models/piml-b/weights.npz", "models/ann/model.json"):
        assert (out / f).is_file() and (out / f).stat().st_size > 0, f
    run = json.loads((out / "run.json").read_text())
    assert run["seed"] == 0 and run["mode"] == "smoke" and "jax" in run["versions"]
    assert run["command"].startswith("vtol-aero demo --smoke")
    assert all(s["exit_code"] in (0, 1) and not s["error"] for s in run["steps"])
    report = (out / "report.html").read_text()
    assert "Smoke mode" in report and "SYNTHETIC" in report
    p = _Tables()
    p.feed(report)
    t = p.tables
    # surrogate comparison: the RMSE table is rmse.csv, to the 4 digits shown
    with open(out / "comparison" / "rmse.csv") as fh:
        header, *rows = [line.strip().split(",") for line in fh if line.strip()]
    assert t["rmse"][0] == header
    for shown, row in zip(t["rmse"][1:], rows, strict=True):
        assert shown[0] == row[0]
        assert np.allclose([_num(v) for v in shown[1:]], [float(v) for v in row[1:]], rtol=1e-3)
    # trims: one row per model and speed, power as in the CSVs
    trims = [_csv(out / "trim_lowfi.csv"), _csv(out / "trim_piml-a.csv")]
    powers = np.concatenate([np.atleast_1d(c["power_W"]) for c in trims])
    shown = np.array([_num(r[3]) for r in t["trim"][1:]])
    assert len(shown) == 6 and np.allclose(shown, powers, rtol=1e-3, equal_nan=True)
    lowfi = trims[0]
    assert lowfi["status"][0] == "trimmed"  # the low-fidelity model hovers (tilt rotors off)
    # corridors: the speed range per tilt, every rotor free and wing-borne, recomputed from
    # the CSVs
    c = _csv(out / "corridor.csv")
    cw = _csv(out / "corridor_wingborne.csv")
    assert (cw["rpm_hover"][cw["feasible"] == 1] == 0).all()  # the hover rotors stopped
    assert t["corridor"][0][3].startswith("wing-borne")
    for row in t["corridor"][1:]:
        for cc, cols in ((c, row[1:3]), (cw, row[3:5])):
            sel = (cc["tilt_deg"] == float(row[0])) & (cc["feasible"] == 1)
            lo, hi = (cc["speed_mps"][sel].min(), cc["speed_mps"][sel].max()) if sel.any() else (
                np.nan, np.nan)
            assert np.allclose([_num(v) for v in cols], [lo, hi], equal_nan=True)
        # stopping rotors removes options: a wing-borne trim is a free one with 0 hover RPM,
        # so the wing-borne range starts no lower than the free one
        if row[3] != "closed":
            assert row[1] != "closed" and _num(row[3]) >= _num(row[1]) - 1e-9
    # verification: the verified models' trims on the reference model, as in verify.csv; a
    # verdict of 'holds' means every residual within 0.02 and power within 5 % (recomputed here)
    v = _csv(out / "verify.csv")
    assert set(v["model"]) == set(BUDGETS["smoke"]["verify_models"])
    n_models = len(BUDGETS["smoke"]["verify_models"])
    assert len(t["verify"]) - 1 == len(v["model"]) == n_models * n_verify
    for shown, k in zip(t["verify"][1:], range(len(v["model"])), strict=True):
        assert shown[2] == v["verdict"][k]
        if v["verdict"][k] in ("holds", "fails"):
            res = np.abs([v["lift_residual"][k], v["drag_residual"][k], v["pitch_residual"][k]])
            perr = abs(v["power_pred_W"][k] / v["power_oracle_W"][k] - 1.0)
            assert (v["verdict"][k] == "holds") == bool(res.max() <= 0.02 and perr <= 0.05)
    # refine: its verify.csv is the report's table; 'holds' = within 1 % and 3 % (recomputed)
    rv = _csv(out / "refine" / "verify.csv")
    assert (out / "refine" / "model" / "refined.json").is_file()
    assert len(t["refine"]) - 1 == len(np.atleast_1d(rv["verdict"])) == n_verify
    for shown, k in zip(t["refine"][1:], range(n_verify), strict=True):
        verdict = np.atleast_1d(rv["verdict"])[k]
        assert shown[4] == verdict
        if verdict in ("holds", "fails"):
            worst = np.atleast_1d(rv["worst_residual"])[k]
            perr = abs(np.atleast_1d(rv["power_error"])[k])
            assert (verdict == "holds") == bool(worst <= 0.01 and perr <= 0.03)
    # transition: duration and energy = the trapezoidal integral of the CSV's power
    tr = _csv(out / "transition.csv")
    energy_kj = np.trapezoid(tr["power_W"], tr["time_s"]) / 1000.0
    shown = [float(v) for v in t["transition"][1]]
    assert shown[0] == pytest.approx(tr["time_s"][-1], rel=1e-3)
    assert shown[1] == pytest.approx(energy_kj, rel=1e-3)
    assert shown[3] == pytest.approx(35.0, abs=0.01)


def test_demo_refuses_a_folder_that_holds_other_files(tmp_path, capsys):
    (tmp_path / "notes.txt").write_text("mine")
    assert main(["demo", "--quick", "-o", str(tmp_path)]) == 2
    assert "not an unchanged previous demo" in capsys.readouterr().err
    assert (tmp_path / "notes.txt").read_text() == "mine"  # nothing of the user's touched
