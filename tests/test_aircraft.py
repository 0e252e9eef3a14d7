"""The aircraft file format: valid files load, bad ones are refused with file, key and fix."""

import copy
import tomllib
from importlib import resources

import pytest
from conftest import wing_dict

import vtol_aero
from vtol_aero import AircraftFileError, parse_aircraft

DEFAULT = tomllib.loads(
    resources.files("vtol_aero").joinpath("data/default_aircraft.toml").read_text())


def test_default_aircraft_has_the_paper_layout():
    ac = vtol_aero.load_aircraft("default")
    assert ac.groups["hover"] == ("hover_fr", "hover_fl", "hover_rr", "hover_rl")
    assert ac.tilt_rotor_names == ("star", "port")
    assert ac.control_names == ("elevator",)
    assert ac.sha256 and len(ac.sha256) == 64


def test_plain_wing_and_test_stand_propeller_are_valid():
    parse_aircraft(wing_dict(span=6.0))
    prop = {k: DEFAULT[k] for k in ("reference", "mass")}
    prop["rotor"] = [DEFAULT["rotor"][0]]
    model = vtol_aero.LowFidelityModel(parse_aircraft(prop))
    loads = model.evaluate(speed=0.0, rpm={"hover_fr": 4000.0})
    assert float(loads.force_wind[0]) > 0  # thrust up, no surfaces at all


def _mutate(fn):
    d = copy.deepcopy(DEFAULT)
    fn(d)
    return d


@pytest.mark.parametrize("mutation, words", [
    (lambda d: d["reference"].pop("area"), ["reference.area", "missing"]),
    (lambda d: d["reference"].update(aera=1.0), ["unknown key", "aera", "Allowed"]),
    (lambda d: d["surface"][0]["section"][0].update(chord=-0.3), ["chord", "-0.3", "positive"]),
    (lambda d: d["rotor"][0].update(twist_deg=[1.0, 2.0]), ["twist_deg", "same length"]),
    (lambda d: d["rotor"][0].update(axis=[0.0, 0.0, 0.0]), ["axis", "non-zero"]),
    (lambda d: d["rotor"][4].update(tilt_range_deg=[90.0, 10.0]), ["tilt_range_deg", "min < max"]),
    (lambda d: d["rotor"][0].update(spin="left"), ["spin", "ccw"]),
    (lambda d: d["surface"][0].update(panels_span=0), ["panels_span", "integer"]),
    (lambda d: d["rotor"][1].update(name="hover_fr"), ["hover_fr", "twice"]),
])
def test_bad_files_are_refused_with_key_and_fix(mutation, words):
    with pytest.raises(AircraftFileError) as err:
        parse_aircraft(_mutate(mutation), source="my_aircraft.toml")
    msg = str(err.value)
    assert msg.startswith("my_aircraft.toml") and "Fix:" in msg
    for w in words:
        assert w in msg


def test_unreadable_files(tmp_path):
    with pytest.raises(AircraftFileError, match="no such file"):
        vtol_aero.load_aircraft(tmp_path / "missing.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("[reference\narea = 1")
    with pytest.raises(AircraftFileError, match="not valid TOML"):
        vtol_aero.load_aircraft(bad)
