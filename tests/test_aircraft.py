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


# ---- variants: the file's numbers addressed by path (what `vtol-aero sweep` changes) ----------
def test_variants_change_the_numbers_the_path_names():
    import numpy as np

    from vtol_aero.variants import aircraft_variant, design_value, trim_parameter

    assert design_value(DEFAULT, "mass") == DEFAULT["mass"]["mass"]
    assert design_value(DEFAULT, "rotor.tilt.radius") == DEFAULT["rotor"][4]["diameter"] / 2
    assert design_value(DEFAULT, "air.density") == 1.225  # the format's default (ISA)
    assert trim_parameter("cg_x") == ("cg", 0) and trim_parameter("mass.mass") == ("mass", None)
    assert trim_parameter("surface.wing.span_scale") is None
    ac = aircraft_variant("default", {"surface.wing.span_scale": 1.2, "rotor.tilt.radius": 0.2,
                                      "rotor.tilt.pitch_offset_deg": 2.0,
                                      "surface.htail.control.elevator.hinge": 0.7})
    base = vtol_aero.load_aircraft("default")
    wing = ac.surfaces[0]
    # the mirrored wing stretches about y = 0: the tip section at 1.5 m goes to 1.8 m
    assert [float(s.le[1]) for s in wing.sections] == pytest.approx([0.0, 1.8])
    assert [s.chord for s in wing.sections] == [s.chord for s in base.surfaces[0].sections]
    assert (ac.reference.area, ac.reference.span) == (base.reference.area, base.reference.span)
    for r, r0 in zip(ac.rotors, base.rotors):
        if r.group == "tilt":  # every rotor of the group; the hub radius keeps its ratio
            assert r.diameter == pytest.approx(0.4)
            assert r.hub_radius / r.diameter == pytest.approx(r0.hub_radius / r0.diameter)
            assert np.degrees(r.twist - r0.twist) == pytest.approx(np.full(4, 2.0))
        else:
            assert r.diameter == r0.diameter
    assert ac.surfaces[1].controls[0].hinge == pytest.approx(0.7)
    assert "span_scale = 1.2" in ac.name


@pytest.mark.parametrize("path, words", [
    ("surface.wingx.span_scale", ["no surface named 'wingx'", "'wing'", "'htail'"]),
    ("rotor.tilt.foo", ["no key 'foo'", "diameter"]),
    ("mass.cg[5]", ["cg[5] does not exist"]),
    ("surface.wing.section[1].le", ["not a number", "le[0]"]),
    ("surface.wing", ["expected surface.NAME.KEY"]),
    ("x..y", ["cannot read the part ''"]),
])
def test_bad_design_paths_say_what_exists(path, words):
    from vtol_aero.variants import DesignPathError, design_value

    with pytest.raises(DesignPathError) as e:
        design_value(DEFAULT, path)
    for w in words:
        assert w in str(e.value)


def test_a_variant_outside_the_format_is_refused_with_the_key():
    from vtol_aero.variants import DesignPathError, aircraft_variant

    with pytest.raises(AircraftFileError, match=r"chord.*positive.*chord_scale = -1"):
        aircraft_variant("default", {"surface.wing.chord_scale": -1.0})
    with pytest.raises(DesignPathError, match="whole number"):
        aircraft_variant("default", {"surface.wing.panels_span": 3.5})
    assert aircraft_variant("default", {"surface.wing.panels_span": 8}).surfaces[0].panels_span \
        == 8
