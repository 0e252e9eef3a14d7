"""Dataset CSV format, validation and generation (issue 3, section 2)."""

import dataclasses

import numpy as np
import pytest

from vtol_aero.data import (
    DataError,
    bundled,
    generate,
    load_dataset,
    save_dataset,
    split_usable,
)
from vtol_aero.paper import PAPER_INPUTS


def test_bundled_paper_dataset_follows_the_protocol():
    ds = bundled("paper")
    assert len(ds) == 100  # the paper drew 100 Latin-hypercube samples
    assert "SYNTHETIC" in ds.header["source"]
    ok = ds.status == "ok"
    n_train = int(np.sum(ok & (ds.split == "train")))
    n_val = int(np.sum(ok & (ds.split == "validation")))
    if ok.sum() >= 87:  # the paper's 70 train / 17 validation rows (of its 87 usable)
        assert (n_train, n_val) == (70, 17)
    else:  # fewer usable rows: every one in a split, in the paper's proportion
        assert n_train + n_val == int(ok.sum())
        assert n_val == pytest.approx(ok.sum() * 17 / 87, abs=1)
    assert set(ds.status) <= {"ok", "not_converged", "outlier"}
    assert np.all(ds.inputs[:, PAPER_INPUTS.index("rpm_hover")] == 5000.0)


def test_bundled_trim_dataset_samples_hover_rpm():
    ds = bundled("trim")
    assert "SYNTHETIC" in ds.header["source"]
    rpm = ds.inputs[:, PAPER_INPUTS.index("rpm_hover")]
    assert rpm.min() < 300 and rpm.max() > 5700


def test_round_trip(tmp_path):
    ds = bundled("paper")
    save_dataset(ds, tmp_path / "d.csv")
    back = load_dataset(tmp_path / "d.csv")
    np.testing.assert_allclose(back.inputs, ds.inputs, rtol=1e-9)
    np.testing.assert_allclose(back.outputs[ds.status == "ok"],
                               ds.outputs[ds.status == "ok"], rtol=1e-9)
    assert list(back.status) == list(ds.status) and list(back.split) == list(ds.split)


def _write(tmp_path, text):
    p = tmp_path / "bad.csv"
    p.write_text(text)
    return p


HEAD = ",".join(f"{k} [{u}]" for k, u in zip(
    PAPER_INPUTS, ["m/s", "deg", "rpm", "rpm", "deg", "deg", "deg", "rpm"])) + ",CL [-]"
ROW = "10,2,5000,5000,10,10,0,5000,0.5"


@pytest.mark.parametrize("text, words", [
    (HEAD.replace("speed [m/s],", "") + "\n" + ROW.split(",", 1)[1], ["missing", "speed"]),
    (HEAD + "\n" + ROW.replace("0.5", "nan"), ["CL", "finite"]),
    (HEAD + "\n" + ROW + "\n" + ROW, ["appear", "duplicate"]),
    ("# bound: speed = 0 5\n" + HEAD + "\n" + ROW, ["outside", "bound"]),
    (HEAD.replace("[m/s]", "[km/h]") + "\n" + ROW, ["km/h", "m/s"]),
    (HEAD + "\n" + ROW.replace("10,2", "ten,2"), ["not a number"]),
    (HEAD.replace(",CL [-]", "") + "\n" + ROW.rsplit(",", 1)[0], ["no output"]),
])
def test_bad_csv_is_refused_with_a_clear_message(tmp_path, text, words):
    with pytest.raises(DataError) as e:
        load_dataset(_write(tmp_path, text))
    msg = str(e.value)
    assert "bad.csv" in msg and all(w in msg for w in words)


def test_missing_file_message(tmp_path):
    with pytest.raises(DataError, match="no such file"):
        load_dataset(tmp_path / "nope.csv")


def test_split_keeps_paper_counts_when_possible():
    status = np.array(["ok"] * 90 + ["not_converged"] * 10)
    s = split_usable(status, seed=3)
    assert np.sum(s == "train") == 70 and np.sum(s == "validation") == 17
    assert np.all(s[90:] == "-")


@pytest.mark.slow
def test_generate_is_a_latin_hypercube_and_reproducible():
    b = {"speed": (0.0, 40.0), "rpm_hover": (0.0, 6000.0)}
    a = generate(6, bounds=b, seed=7, progress=False)
    c = generate(6, bounds=b, seed=7, progress=False)
    np.testing.assert_array_equal(a.inputs, c.inputs)
    np.testing.assert_array_equal(a.outputs, c.outputs)
    # Latin hypercube: in every input, each of the n equal strata holds exactly one sample
    lo = np.array([a.bounds[k][0] for k in PAPER_INPUTS])
    hi = np.array([a.bounds[k][1] for k in PAPER_INPUTS])
    strata = np.floor((a.inputs - lo) / (hi - lo) * 6).astype(int)
    for j in range(len(PAPER_INPUTS)):
        assert sorted(strata[:, j]) == list(range(6))
    assert set(a.status) <= {"ok", "not_converged", "outlier"}
    assert np.all(np.isfinite(a.outputs[a.status == "ok"]))


def test_trusted_box_narrows_only_where_the_training_rows_stop_short():
    """Dataset.trusted_box: a declared bound stays where the rows come within 5 % of the range of
    it, and moves to the rows' extreme where they stop further short (rows built by hand)."""
    ds = bundled("paper")
    tr = ds.training_rows()
    x = tr.inputs.copy()
    lo, hi = ds.bounds["speed"]
    x[:, 0] = np.linspace(lo + 0.2 * (hi - lo), hi - 0.01 * (hi - lo), len(x))  # short at lo
    box = ds.trusted_box(dataclasses.replace(tr, inputs=x))
    assert box["speed"] == [pytest.approx(lo + 0.2 * (hi - lo)), hi]
    assert box["alpha_deg"] == list(ds.bounds["alpha_deg"])
    # rows labelled validation are never trained on; an all-validation set is refused
    val = ds.select(ds.split == "validation")
    with pytest.raises(DataError, match="labelled 'validation'"):
        val.training_rows()
