"""AVL files in and out, section mean lines, and the lattice against AVL itself (optvl).

AVL (Drela & Youngren) is the reference lifting-surface code this lattice follows; the ``optvl``
package (test extra) is AVL compiled with a Python interface, so the references below are
computed by AVL at test time on the very file our model reads.
"""

import math
import warnings
from pathlib import Path

import numpy as np
import pytest
from conftest import wing_dict

import vtol_aero
from vtol_aero.aircraft import AircraftFileError, AvlImportNote, parse_aircraft
from vtol_aero.airfoils import Airfoil, naca4_camber, naca4_slope, read_coordinates
from vtol_aero.avl import (
    aircraft_toml,
    avl_derivatives,
    read_avl,
    read_avl_mass,
    write_avl,
    write_avl_mass,
)
from vtol_aero.avl import derivatives as _derivatives

DATA = Path(__file__).parent / "data"
REFEREE = DATA / "referee.avl"

HEADER = """test
0.0
0 0 0.0
2.0 0.5 4.0
0.1 0.0 0.0
"""


def _write(tmp_path, text, name="plane.avl"):
    p = tmp_path / name
    p.write_text(text)
    return p


def _load(path):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", AvlImportNote)
        return vtol_aero.load_aircraft(path)


# --------------------------------------------------------------------------------------------
# reading AVL files
# --------------------------------------------------------------------------------------------
def test_import_applies_scale_translate_angle_and_duplicate(tmp_path):
    p = _write(tmp_path, HEADER + """SURFACE
Wing
4 1.0
YDUPLICATE
0.0
SCALE
2.0 1.0 0.5
TRANSLATE
0.1 0.0 0.2
ANGLE
1.5
SECTION
0.0 0.0 0.0 0.5 2.0 5 1.0
CONTROL
flap 1.0 0.7 0. 0. 0. 1
SECTION
0.1 1.0 0.2 0.4 0.0 7 1.0
CONTROL
flap 1.0 0.7 0. 0. 0. 1
CONTROL
aileron 2.0 0.8 0. 0. 0. -1
SECTION
0.2 2.0 0.4 0.3 -1.0
CONTROL
aileron 2.0 0.8 0. 0. 0. -1
""")
    ac = _load(p)
    (srf,) = ac.surfaces
    # avl_doc.txt: section points are scaled, then translated; chords scale with Xscale; ANGLE
    # adds to every section's incidence
    np.testing.assert_allclose([s.le for s in srf.sections],
                               [[0.1, 0.0, 0.2], [0.3, 1.0, 0.3], [0.5, 2.0, 0.4]])
    np.testing.assert_allclose([s.chord for s in srf.sections], [1.0, 0.8, 0.6])
    np.testing.assert_allclose(np.degrees([s.twist for s in srf.sections]), [3.5, 1.5, 0.5])
    assert srf.mirror and srf.panels_span == 12 and srf.panels_chord == 4  # Nspan 5 + 7
    # controls act between the sections that declare them: the fraction of the semispan is
    # the y-z arc length, here |(1.0, 0.1)| of |(1.0, 0.1)| + |(1.0, 0.1)|, i.e. one half
    flap, aileron = srf.controls
    assert (flap.name, flap.span, flap.hinge, flap.mirror_sign) == ("flap", (0.0, 0.5), 0.7, 1.0)
    assert aileron.span == (0.5, 1.0) and aileron.gain == 2.0 and aileron.mirror_sign == -1.0


def test_mass_file_gives_total_mass_cg_and_inertia_about_it(tmp_path):
    m = _write(tmp_path, """# two point masses on a line and a plate, in grams and centimetres
Lunit = 0.01 m
Munit = 0.001 kg
rho = 0.001225
*   1.    1.    1.    1.    1.    1.    1.
+   0.    0.    0.    0.    0.    0.    0.
 1000.  -50.  0.  0.                  ! 1 kg at x = -0.5 m
 1000.   50.  0.  0.                  ! 1 kg at x = +0.5 m
 2000.    0.  0.  0.   2e5  4e5  6e5  ! 2 kg at the middle, own inertia [g cm^2]
""", "plane.mass")
    out = read_avl_mass(m)
    assert out["lunit"] == 0.01
    assert out["mass"]["mass"] == pytest.approx(4.0)
    np.testing.assert_allclose(out["mass"]["cg"], [0.0, 0.0, 0.0], atol=1e-12)
    # parallel axes: the two end masses add m d^2 = 2 x 1 x 0.5^2 about y and z, none about x;
    # the plate's own (2, 4, 6) 1e5 g cm^2 are (0.02, 0.04, 0.06) kg m^2
    np.testing.assert_allclose(out["mass"]["inertia"], [0.02, 0.5 + 0.04, 0.5 + 0.06])
    assert out["air"]["density"] == pytest.approx(1.225)  # g/cm^3 -> kg/m^3


def test_a_mass_file_beside_the_avl_file_sets_units_and_mass(tmp_path):
    text = HEADER + """SURFACE
W
4 1.0 8 1.0
YDUPLICATE
0.0
SECTION
0.0 0.0 0.0 50.0 0.0
SECTION
0.0 200.0 0.0 50.0 0.0
"""
    p = _write(tmp_path, text)
    _write(tmp_path, "Lunit = 0.01 m\nMunit = 1.0 kg\n 3.0 10.0 0.0 0.0\n", "plane.mass")
    ac = _load(p)
    assert ac.surfaces[0].sections[1].le[1] == pytest.approx(2.0)  # 200 cm
    assert ac.reference.area == pytest.approx(2.0e-4)  # Sref 2.0 in cm^2
    assert ac.mass.mass == 3.0 and ac.mass.cg[0] == pytest.approx(0.1)


@pytest.mark.parametrize("body, line, words", [
    ("SURFACE\nW\n4 1.0 8 1.0\nSECTION\n0 0 0 1 0\nAFILE\nmissing.dat\nSECTION\n0 1 0 1 0\n",
     12, ["AFILE", "missing.dat", "not found"]),
    ("SURFACE\nW\n4 1.0 8 1.0\nSECTION\n0 0 0 1 0\nNACA\n23012\nSECTION\n0 1 0 1 0\n",
     12, ["NACA", "23012", "4-digit"]),
    ("SURFACE\nW\n4 1.0 8 1.0\nYDUPLICATE\n1.0\nSECTION\n0 0 0 1 0\nSECTION\n0 1 0 1 0\n",
     10, ["YDUPLICATE", "Y = 0"]),
    ("SURFACE\nW\n4 1.0 8 1.0\nSEKTION\n0 0 0 1 0\n", 9, ["SEKTION", "keyword"]),
    ("SURFACE\nW\n4 1.0 8 1.0\nSECTION\n0 0 0 1\n", 10, ["Xle Yle Zle Chord Ainc"]),
    ("SURFACE\nW\n4 1.0 8 1.0\nSECTION\n0 0 0 1 0\n", 6, ["1 SECTION", "two sections"]),
    ("SURFACE\nW\n4 1.0 8 1.0\nSECTION\n0 0 0 1 0\nCONTROL\nail 1 0.7 0 0 0 -1\nSECTION\n"
     "0 1 0 1 0\nCONTROL\nail 2 0.7 0 0 0 -1\n", 16, ["gain", "varies"]),
])
def test_malformed_avl_files_name_the_line_and_the_fix(tmp_path, body, line, words):
    p = _write(tmp_path, HEADER + body)
    with pytest.raises(AircraftFileError) as err:
        read_avl(p)
    msg = str(err.value)
    assert f"line {line}:" in msg and "Fix:" in msg, msg
    for w in words:
        assert w in msg, msg


def test_ground_plane_is_refused_and_skipped_keywords_are_noted(tmp_path):
    with pytest.raises(AircraftFileError, match="line 3: iZsym = 1"):
        read_avl(_write(tmp_path, "t\n0.0\n0 1 -0.5\n1 1 1\n0 0 0\n"))
    p = _write(tmp_path, HEADER.replace("0.0\n0 0", "0.3\n0 0") + """BODY
Fuse
10 1.0
BFIL
fuse.dat
SURFACE
W
4 1.0 8 1.0
INDEX
1
NOWAKE
SECTION
0 0 0 1 0
SECTION
0 1 0 1 0
""")
    imported = read_avl(p)
    for word, n in (("Mach 0.3", 2), ("BODY 'Fuse'", 6)):
        assert any(word in x and f"line {n}" in x for x in imported.notes), (word, imported.notes)
    # NOWAKE is read: the surface's strips carry no net circulation (test_vlm, test_avl_sample_737)
    assert imported.data["surface"][0]["wake"] is False
    assert "NOWAKE" in write_avl(_load(p))
    # a leading-edge control (AVL's slat, Xhinge < 0) is left out with a note; the rest stays
    p = _write(tmp_path, HEADER + "SURFACE\nW\n4 1.0 8 1.0\nSECTION\n0 0 0 1 0\nCONTROL\n"
               "slat -1 -0.1 0 0 0 1\nCONTROL\nflap 1 0.7 0 0 0 1\nSECTION\n0 1 0 1 0\n"
               "CONTROL\nslat -1 -0.1 0 0 0 1\nCONTROL\nflap 1 0.7 0 0 0 1\n", "slat.avl")
    imported = read_avl(p)
    assert [c["name"] for c in imported.data["surface"][0]["control"]] == ["flap"]
    assert any("slat" in x and "line 12" in x and "leading-edge" in x
               for x in imported.notes), imported.notes


def test_component_index_groups_surfaces_into_one_component(tmp_path):
    # AVL's COMPONENT (or INDEX) n: surfaces that share it see each other's vortices without
    # the finite core put between components (avl_doc.txt); vtol-aero's `component` is the same
    wing = "SURFACE\n{name}\n4 1.0 4 1.0\n{index}SECTION\n0 {y0} 0 1 0\nSECTION\n0 {y1} 0 1 0\n"
    text = HEADER + wing.format(name="In", index="INDEX\n1\n", y0=0, y1=1) + wing.format(
        name="Out", index="COMPONENT\n1\n", y0=1, y1=2) + wing.format(
        name="Tail", index="", y0=0, y1=0.5).replace("0 0 0 1 0\nSECTION\n0 0.5",
                                                      "3 0 0 1 0\nSECTION\n3 0.5")
    surfaces = {s.name: s for s in _load(_write(tmp_path, text)).surfaces}
    assert surfaces["In"].component == surfaces["Out"].component
    assert surfaces["Tail"].component not in (surfaces["In"].component, "")
    # and back out: the shared component is one COMPONENT index, the tail has none
    again = {s.name: s for s in _load(_write(tmp_path, write_avl(_load(_write(
        tmp_path, text))), "again.avl")).surfaces}
    assert again["In"].component == again["Out"].component != again["Tail"].component


# a stab whose 60 %-chord hinge line is swept by 28 deg, its elevator's hinge vectors at the
# two sections {hv} and {hv2}
SWEPT_STAB = HEADER + """SURFACE
Stab
6 1.0 16 1.0
YDUPLICATE
0.0
SECTION
0.0 0.0 0.0 0.6 0.0
CONTROL
elevator 1.0 0.6 {hv} 1.0
SECTION
1.2 2.0 0.0 0.4 0.0
CONTROL
elevator 1.0 0.6 {hv2} 1.0
"""


def test_hinge_vector_is_a_gain_factor_of_the_hinge_lines_sweep(tmp_path):
    # AVL's XYZhvec = (0, 1, 0) on a stab whose 60 %-chord hinge line is swept by L: the
    # deflection turns the normals about y, so the streamwise tilt is the full deflection where
    # a turn about the hinge line gives cos(L) of it (test_swept_hinge_turns_the_flow_by_cos_
    # sweep): the control's gain is 1 / cos(L), noted
    text = SWEPT_STAB
    imported = read_avl(_write(tmp_path, text.format(hv="0 1 0", hv2="0 2 0")))
    (ctl,) = imported.data["surface"][0]["control"]
    hinge_root, hinge_tip = np.array([0.6 * 0.6, 0.0]), np.array([1.2 + 0.6 * 0.4, 2.0])
    sweep = math.atan2(*(hinge_tip - hinge_root))
    assert ctl["gain"] == pytest.approx(1.0 / math.cos(sweep), rel=1e-12)
    assert any("hinge vector" in n and "line 14" in n for n in imported.notes), imported.notes
    with pytest.raises(AircraftFileError, match="line 18: .*hinge vector.*changes along"):
        read_avl(_write(tmp_path, text.format(hv="0 1 0", hv2="0 0 0"), "b.avl"))
    with pytest.raises(AircraftFileError, match="line 14: .*more than 60 deg.*Fix:"):
        read_avl(_write(tmp_path, text.format(hv="1 0.2 0", hv2="1 0.2 0"), "c.avl"))


@pytest.mark.slow  # the fast tier keeps the referee aircraft and the round trip
def test_imported_toml_loads_as_the_avl_file_does(tmp_path):
    imported = read_avl(REFEREE)
    out = tmp_path / "referee.toml"
    out.write_text(aircraft_toml(imported.data, out, imported.notes))
    from_toml = vtol_aero.LowFidelityModel(vtol_aero.load_aircraft(out))
    from_avl = vtol_aero.LowFidelityModel(_load(REFEREE))
    a, b = _derivatives(from_toml), _derivatives(from_avl)
    for k in a:
        assert a[k] == pytest.approx(b[k], rel=1e-12, abs=1e-15), k


def test_default_aircraft_survives_export_and_import(tmp_path):
    ac = vtol_aero.load_aircraft("default")
    write_avl(ac, tmp_path / "d.avl")
    write_avl_mass(ac, tmp_path / "d.mass")
    back = _load(tmp_path / "d.avl")
    assert back.mass.mass == ac.mass.mass
    np.testing.assert_allclose(back.mass.inertia, ac.mass.inertia)
    # the rotors stay behind: props off, the lattice is the same (a linear model: two incidences,
    # a sideslip and a deflection pin every coefficient and derivative)
    points = dict(speed=np.full(3, 20.0), alpha_deg=np.array([0.0, 5.0, 2.0]),
                  beta_deg=np.array([0.0, 0.0, 3.0]),
                  deflect_deg={"elevator": np.array([0.0, 0.0, 4.0])})
    a = vtol_aero.LowFidelityModel(ac).evaluate(**points).coefficients
    b = vtol_aero.LowFidelityModel(back).evaluate(**points).coefficients
    np.testing.assert_allclose(b, a, rtol=1e-9, atol=1e-12)


# --------------------------------------------------------------------------------------------
# mean lines
# --------------------------------------------------------------------------------------------
def _naca4_outline(code, n=81):
    """A NACA 4-digit outline with its thickness (Abbott & von Doenhoff sec. 6.4) laid off
    vertically from the mean line, so the mean of the two surfaces at any x is the mean line
    exactly and the nose is the mean line's leading edge (0, 0)."""
    t = int(code[2:]) / 100
    x = 0.5 * (1 - np.cos(np.linspace(0.0, np.pi, n)))
    yt = 5 * t * (0.2969 * np.sqrt(x) - 0.1260 * x - 0.3516 * x**2 + 0.2843 * x**3
                  - 0.1015 * x**4)  # the closed-trailing-edge coefficient
    yc = naca4_camber(code, x)
    upper, lower = np.stack([x, yc + yt], 1), np.stack([x, yc - yt], 1)
    return np.concatenate([upper[::-1], lower[1:]])


@pytest.mark.parametrize("fmt", ["selig", "lednicer"])
def test_mean_line_from_coordinates_is_the_naca_mean_line(tmp_path, fmt):
    xy = _naca4_outline("4412")
    p = tmp_path / "naca4412.dat"
    if fmt == "selig":
        p.write_text("NACA 4412\n" + "\n".join(f"{a:.6f} {b:.6f}" for a, b in xy))
    else:
        up, lo = xy[:81][::-1], xy[80:]
        p.write_text("NACA 4412\n81. 81.\n\n" + "\n".join(f"{a:.6f} {b:.6f}" for a, b in up)
                     + "\n\n" + "\n".join(f"{a:.6f} {b:.6f}" for a, b in lo))
    af = Airfoil.from_coordinates(read_coordinates(p), "naca4412.dat")
    x = np.linspace(0.05, 0.95, 19)
    np.testing.assert_allclose(af.height(x), naca4_camber("4412", x), atol=2e-4)
    # the slope away from the kink of the NACA mean line at x = p = 0.4 (its second derivative
    # jumps there, and the interpolant rounds the corner)
    far = np.abs(x - 0.4) > 0.08
    np.testing.assert_allclose(af.slope(x[far]), naca4_slope("4412", x[far]), atol=0.01)


def test_bad_coordinate_files_say_line_and_fix(tmp_path):
    p = tmp_path / "bad.dat"
    p.write_text("name\n1.0 0.0\n0.5 zero\n")
    with pytest.raises(ValueError, match=r"line 3.*two numbers"):
        read_coordinates(p)
    p.write_text("name\n1.0 0.0\n0.0 0.0\n")
    with pytest.raises(ValueError, match="at least 5"):
        read_coordinates(p)


# --------------------------------------------------------------------------------------------
# the lattice against analytic limits
# --------------------------------------------------------------------------------------------
def _cl0_and_slope(d):
    m = vtol_aero.LowFidelityModel(parse_aircraft(d))
    r = _derivatives(m)
    return r["CL"], r["CLa"], r


@pytest.mark.slow  # the fast tier keeps the referee aircraft and the round trip
def test_zero_lift_angle_of_camber_is_thin_airfoil_theory():
    # thin-airfoil theory: a parabolic mean line of camber m has alpha_L0 = -2 m, and an
    # untwisted wing of any aspect ratio keeps its sections' zero-lift angle (lifting line);
    # the lumped-vortex panels reproduce it when the slope is taken at the control point
    m = 0.04
    d = wing_dict(span=40.0, panels_chord=6, panels_span=12)
    d["surface"][0]["airfoil"] = {"camber": m}
    cl0, cla, _ = _cl0_and_slope(d)
    assert -cl0 / cla == pytest.approx(-2 * m, rel=0.01)


@pytest.mark.slow  # the fast tier keeps the referee aircraft and the round trip
def test_flap_effectiveness_is_thin_airfoil_theory():
    # a full-span flap of chord fraction cf on a high-aspect-ratio wing: dCL/d delta over dCL/d
    # alpha is the 2-D effectiveness tau = 1 - (theta_f - sin theta_f) / pi with
    # cos theta_f = 2 cf - 1 (Glauert); the hinge at 0.72 lies inside a panel (24 uniform
    # panels), and the lattice converges to tau from below as the panels shrink
    d = wing_dict(span=40.0, panels_chord=24, panels_span=10, spacing="uniform")
    d["surface"][0]["control"] = [{"name": "flap", "hinge": 0.72}]
    _, cla, r = _cl0_and_slope(d)
    th = math.acos(2 * 0.28 - 1)
    tau = 1 - (th - math.sin(th)) / math.pi
    assert r["dCL/dflap"] * 180 / math.pi / cla == pytest.approx(tau, rel=0.02)


@pytest.mark.slow  # the fast tier keeps the referee aircraft and the round trip
def test_swept_hinge_turns_the_flow_by_cos_sweep():
    # a control turns its part of the chord about the hinge line (AVL: XYZhvec = 0); on a hinge
    # swept by L the normal's streamwise tilt is delta cos(L). An incidence change turns the
    # chord in the x-z plane, exactly as alpha does on a planar wing. So an all-moving surface
    # (hinge 0: its hinge line is the 45-deg swept leading edge) gives cos(45 deg) of CL_alpha.
    secs = [{"le": [0.0, 0.0, 0.0], "chord": 1.0}, {"le": [4.0, 4.0, 0.0], "chord": 1.0}]
    d = wing_dict(span=8.0, panels_chord=10, panels_span=20, spacing="uniform", sections=secs)
    d["surface"][0]["control"] = [{"name": "whole", "hinge": 0.0}]
    _, cla, r = _cl0_and_slope(d)
    assert r["dCL/dwhole"] * 180 / math.pi == pytest.approx(cla * math.cos(math.pi / 4),
                                                            rel=1e-6)


# --------------------------------------------------------------------------------------------
# AVL itself as the referee (optvl, a test extra)
# --------------------------------------------------------------------------------------------
def _avl(path):
    pytest.importorskip("optvl")
    return avl_derivatives(path)


# the targets: 2 % on lift slopes, 4 % on moment and control derivatives and span
# efficiency (e: Trefftz plane, alpha = 0; before its strips were seen as AVL's TPFORC sees them,
# 2026-12-22, Vanilla's was 9.6 % and the 737's 4.7 % above AVL's)
TOLERANCE = {"CL": 0.02, "CLa": 0.02, "Cm": 0.04, "Cma": 0.04, "CYb": 0.04, "Cnb": 0.04,
             "dCL/delevator": 0.04, "dCm/delevator": 0.04, "dCl/daileron": 0.04,
             "dCY/drudder": 0.04, "dCn/drudder": 0.04, "e": 0.04}


def test_referee_aircraft_agrees_with_avl():
    avl = _avl(REFEREE)
    ours = _derivatives(vtol_aero.LowFidelityModel(_load(REFEREE)))
    bad = {k: (ours[k], avl[k]) for k, tol in TOLERANCE.items()
           if abs(ours[k] - avl[k]) > tol * abs(avl[k])}
    assert not bad, bad


@pytest.mark.slow  # the fast tier keeps the referee aircraft and the round trip
def test_tapered_washout_and_camber_agree_with_avl(tmp_path):
    # a 2:1 taper twisted +2 to -2 deg: the lofted (chord-weighted) incidence; with NACA 2412
    # sections the camber's zero-lift CL, both at alpha = 0
    text = HEADER + """SURFACE
Wing
8 1.0 24 1.0
YDUPLICATE
0.0
SECTION
0.0 0.0 0.0 0.8 2.0
{af}SECTION
0.1 1.5 0.0 0.4 -2.0
{af}"""
    for af in ("", "NACA\n2412\n"):
        p = _write(tmp_path, text.format(af=af), f"taper{len(af)}.avl")
        avl = _avl(p)
        ours = _derivatives(vtol_aero.LowFidelityModel(_load(p)))
        assert ours["CL"] == pytest.approx(avl["CL"], rel=0.01)
        assert ours["CLa"] == pytest.approx(avl["CLa"], rel=0.01)


@pytest.mark.slow  # the fast tier keeps the referee aircraft and the round trip
def test_default_aircraft_agrees_with_avl_in_sideslip(tmp_path):
    """The default aircraft's lifting surfaces (export-avl) against AVL on the same file, props
    off: CY_beta and Cn_beta within the issue's 4 %. CY is AVL's stability-axis side force (along
    body y): compared as the model's wind-axis side force instead, whose beta derivative also
    carries the drag turned by beta, it was 7.8 % off."""
    path = tmp_path / "default.avl"
    write_avl(vtol_aero.load_aircraft("default"), path)
    avl = _avl(path)
    ours = _derivatives(vtol_aero.LowFidelityModel(_load(path)))
    for k in ("CYb", "Cnb", "CLa", "Cma"):
        assert ours[k] == pytest.approx(avl[k], rel=TOLERANCE[k]), k


@pytest.mark.slow  # the fast tier keeps the referee aircraft and the round trip
def test_hinge_vector_changes_the_elevator_as_it_does_in_avl(tmp_path):
    # the same swept stab with its elevator turned about the hinge line (XYZhvec 0 0 0) and
    # about y (0 1 0): AVL's own ratio of the two dCL/delevator and dCm/delevator is the
    # reference for the gain factor of test_hinge_vector_is_a_gain_factor_of_the_hinge_lines_sweep
    text = SWEPT_STAB
    got = {}
    for hv in ("0 0 0", "0 1 0"):
        p = _write(tmp_path, text.format(hv=hv, hv2=hv), f"stab{hv[2]}.avl")
        got[hv] = (_avl(p), _derivatives(vtol_aero.LowFidelityModel(_load(p))))
    for k in ("dCL/delevator", "dCm/delevator"):
        avl_ratio = got["0 1 0"][0][k] / got["0 0 0"][0][k]
        assert avl_ratio > 1.1  # the axis matters here: 1/cos of the hinge's 28 deg sweep
        assert got["0 1 0"][1][k] / got["0 0 0"][1][k] == pytest.approx(avl_ratio, rel=1e-6)


@pytest.mark.slow  # the fast tier keeps the referee aircraft and the round trip
def test_a_wing_in_two_surfaces_of_one_component_agrees_with_avl(tmp_path):
    # a dihedral break as AVL's samples write it (supra.avl: inner and outer wing, INDEX 1 on
    # both): the inner tip's and the outer root's trailing legs coincide and cancel when the two
    # surfaces are one component. Before COMPONENT/INDEX was read, each was its own component,
    # with a core between them, and the break lost lift: 12.6 % of CL on the Supra sample
    surface = """SURFACE
{name}
6 1.0 10 1.0
INDEX
1
YDUPLICATE
0.0
TRANSLATE
{t}
SECTION
0.0 0.0 0.0 {c0} 0.0
SECTION
0.05 {span} {dz} {c1} 0.0
"""
    text = HEADER.replace("2.0 0.5 4.0", "3.2 0.8 4.0") + surface.format(
        name="Inner", t="0 0 0", c0=0.9, c1=0.8, span=1.0, dz=0.02) + surface.format(
        name="Outer", t="0.05 1.0 0.02", c0=0.8, c1=0.5, span=1.0, dz=0.15)
    p = _write(tmp_path, text)
    avl, ours = _avl(p), _derivatives(vtol_aero.LowFidelityModel(_load(p)))
    for k in ("CLa", "Cma", "CYb"):
        assert ours[k] == pytest.approx(avl[k], rel=TOLERANCE[k]), (k, ours[k], avl[k])


SAMPLES = DATA / "avl_samples"  # AVL's own sample aircraft, re-typed (see each file's header)


@pytest.mark.slow  # the fast tier keeps the referee aircraft and the round trip
@pytest.mark.parametrize("sample", [
    # the fin's root on the tail plane and both in the wing root's plane: issue 14's junction
    "vanilla.avl",
    # a wing in two surfaces of one component (INDEX 1), each with AVL's sine spacings (Sspace
    # -2.9, a blend, and -2.0) and a 7-panel cosine chord; before these were read as AVL means
    # them (2026-12-22) CL was 12.6 % low, then Cm_alpha 5.7 % and Cm 21 % off
    "supra.avl",
])
def test_avl_sample_agrees_with_avl(sample):
    avl = _avl(SAMPLES / sample)
    ours = _derivatives(vtol_aero.LowFidelityModel(_load(SAMPLES / sample)))
    bad = {k: (ours[k], avl[k]) for k, tol in TOLERANCE.items()
           if abs(ours[k] - avl[k]) > tol * abs(avl[k])}
    assert not bad, bad


@pytest.mark.slow  # the fast tier keeps the referee aircraft and the round trip
def test_chordwise_spacings_place_vortices_and_control_points_as_avl(tmp_path):
    # the Supra's wing alone (7 chordwise panels, a flap at 75 % chord, NACA 2408) with AVL's
    # Cspace 1 (cosine), 2, -2 and 1.5: its Cm about Xref and Cm per degree of flap, small
    # numbers that hang on where the vortices and control points sit along the chord. With
    # vortex and control points at a quarter and three quarters of cosine-spaced panels (before
    # 2026-12-22) they were 17 % and 9.8 % from AVL's at Cspace 1
    text = (SAMPLES / "supra.avl").read_text()
    wing = text[:text.index("SURFACE\nStab")]
    for cs in ("1.0", "2.0", "-2.0", "1.5"):
        p = _write(tmp_path, wing.replace("7 1.0 8 -2.9", f"7 {cs} 8 -2.9").replace(
            "7 1.0 18 -2.0", f"7 {cs} 18 -2.0"), f"supra_wing{cs}.avl")
        avl, ours = _avl(p), _derivatives(vtol_aero.LowFidelityModel(_load(p)))
        for k in ("Cm", "dCm/dflap", "CL", "dCL/dflap"):
            assert ours[k] == pytest.approx(avl[k], rel=0.01), (cs, k, ours[k], avl[k])


@pytest.mark.slow  # the fast tier keeps the referee aircraft and the round trip
def test_sine_spacing_and_its_blends_are_avls(tmp_path):
    # AVL's Sspace 2 (sine, bunched at the root), -2 (at the tip) and blends on a tapered,
    # twisted wing with dihedral: AVL's own lift slope differs by 3.5 % between +2 and -2, and
    # ours must follow it, not take one spacing for both
    got = {}
    for sp in ("2.0", "-2.0", "1.5", "-2.5"):
        text = HEADER.replace("2.0 0.5 4.0", "3.0 0.75 4.0") + f"""SURFACE
Wing
6 1.0 12 {sp}
YDUPLICATE
0.0
SECTION
0.0 0.0 0.0 1.0 2.0
SECTION
0.4 2.0 0.3 0.5 -1.0
"""
        p = _write(tmp_path, text, f"sine{sp}.avl")
        got[sp] = (_avl(p), _derivatives(vtol_aero.LowFidelityModel(_load(p))))
    for sp, (avl, ours) in got.items():
        for k in ("CL", "CLa", "Cma"):
            assert ours[k] == pytest.approx(avl[k], rel=0.005), (sp, k, ours[k], avl[k])
    assert got["2.0"][0]["CLa"] / got["-2.0"][0]["CLa"] > 1.03


def test_span_spacing_names_numbers_and_bad_values():
    # AVL's SPACER (avl_doc.txt: "intermediate values ... a linear combination of the
    # corresponding integer values"): 2.5 is half sine, half uniform; sine is bunched at 0
    from vtol_aero.lattice import _spaced

    u = np.linspace(0.0, 1.0, 11)
    sine = 1.0 - np.cos(0.5 * np.pi * u)
    np.testing.assert_allclose(_spaced(u, 2.5), 0.5 * sine + 0.5 * u, rtol=0, atol=1e-15)
    np.testing.assert_allclose(_spaced(u, "-sine"), 1.0 - sine[::-1], rtol=0, atol=1e-15)
    np.testing.assert_array_equal(_spaced(u, "cosine"), _spaced(u, 1.0))
    d = wing_dict(span=4.0, panels_span=8)
    for key in ("spacing_span", "spacing_chord"):
        for bad in ("sinus", 3.5, True):
            d["surface"][0][key] = bad
            with pytest.raises(AircraftFileError, match=f"{key}.*AVL's spacing number"):
                parse_aircraft(d)
        d["surface"][0][key] = -2.9
        assert getattr(parse_aircraft(d).surfaces[0], key) == -2.9


@pytest.mark.slow  # the fast tier keeps the referee aircraft and the round trip
def test_avl_sample_737_agrees_with_avl():
    # nine surfaces of one component (wing, stab, fin, a flat three-surface fuselage); its slats
    # are left out (leading-edge controls, noted). Its lower fuselage surface is NOWAKE: before
    # it was read (2026-12-22), that surface shed a wake here and CY_beta was 20 %, Cn_beta 31 %
    # from AVL's; its Cm and Cm per degree of flap were 60 and 14 % off until its strips were
    # laid out as AVL's (2026-12-22: section Nspan, stretched edges, stations before SCALE)
    tol = dict(TOLERANCE, **{"dCL/dflap": 0.04, "dCm/dflap": 0.04})
    path = SAMPLES / "b737.avl"
    avl, ours = _avl(path), _derivatives(vtol_aero.LowFidelityModel(_load(path)))
    bad = {k: (ours[k], avl[k]) for k, t in tol.items() if abs(ours[k] - avl[k]) > t * abs(
        avl[k])}
    assert not bad, bad


@pytest.mark.slow  # the fast tier keeps the referee aircraft and the round trip
def test_claf_moves_the_control_point_where_the_camber_is_sampled(tmp_path):
    # AVL's CLAF scales a section's lift slope by moving its control points aft of the bound
    # vortices; the camber's slope is taken at the moved points too. A NACA 4412 wing with
    # 2 deg incidence and CLAF 1.15 (uniform chord, where the moved point is exactly AVL's):
    # sampled at the unmoved points (before 2026-12-22), its CL was 3.6 % below AVL's
    header = HEADER.replace("2.0 0.5 4.0", "8.0 1.0 8.0").replace("0.1 0.0 0.0", "0.25 0.0 0.0")
    text = header + """SURFACE
Wing
6 0.0 16 1.0
YDUPLICATE
0.0
SECTION
0.0 0.0 0.0 1.0 2.0
NACA
4412
CLAF
{claf}
SECTION
0.0 4.0 0.0 1.0 2.0
NACA
4412
CLAF
{claf}
"""
    for claf in ("1.0", "1.15"):
        p = _write(tmp_path, text.format(claf=claf), f"claf{claf}.avl")
        avl, ours = _avl(p), _derivatives(vtol_aero.LowFidelityModel(_load(p)))
        for k in ("CL", "CLa", "Cm"):
            assert ours[k] == pytest.approx(avl[k], rel=TOLERANCE[k]), (claf, k, ours[k], avl[k])


@pytest.mark.slow  # the fast tier keeps the referee aircraft and the round trip
@pytest.mark.parametrize("sample", ["b737.avl", "supra.avl"])
def test_strips_sit_where_avl_puts_them(sample):
    # AVL's own strip stations (optvl's get_strip_forces: each strip's leading edge at its
    # control station) for surfaces laid out three ways: the surface's Nspan stretched between
    # sections (MAKESURF's "fudge"), over the arc before SCALE (the 737's wing, the Supra's), and
    # each section's own Nspan Sspace (the 737's fuselage surfaces). Until 2026-12-22 only the
    # nearest edge moved onto a section and the sections' Nspan were summed over the surface:
    # the 737's Cm was 60 % from AVL's, 2 % now
    optvl = pytest.importorskip("optvl")
    from vtol_aero.lattice import build_lattice_geometry

    path = SAMPLES / sample
    geom = build_lattice_geometry(_load(path))
    s = optvl.OVLSolver(geo_file=str(path), debug=False)
    s.set_constraint("alpha", "alpha", 0.0)
    s.execute_run()
    strips = s.get_strip_forces()
    first = np.array([np.flatnonzero(geom.strip == j)[0] for j in range(geom.n_strips)])
    station = geom.cp[first]  # every panel of a strip has its control point at its station
    for i, name in enumerate(geom.surface_names):
        ours = station[(geom.strip_surface == i) & (station[:, 1] >= -1e-12)]
        avl = strips[name]
        order = np.argsort(ours[:, 1] + ours[:, 2])  # along the span (y, or z for a fin)
        theirs = np.stack([avl["Y LE"], avl["Z LE"]], axis=1)
        theirs = theirs[np.argsort(theirs[:, 0] + theirs[:, 1])]
        np.testing.assert_allclose(ours[order][:, 1:], theirs, rtol=0, atol=1e-5 * 113.0,
                                   err_msg=name)


def test_section_strip_counts_lay_out_each_interval(tmp_path):
    # AVL's section Nspan Sspace: each interval gets its own count and spacing (avl_doc.txt)
    text = HEADER + """SURFACE
Wing
4 0.0
SECTION
0.0 0.0 0.0 0.5 0.0 2 0.0
SECTION
0.0 1.0 0.0 0.5 0.0 3 1.0
SECTION
0.0 2.0 0.0 0.5 0.0
"""
    ac = _load(_write(tmp_path, text))
    srf = ac.surfaces[0]
    assert srf.panels_span == 5
    assert srf.interval_spacing == ((2, "uniform"), (3, "cosine"))
    from vtol_aero.lattice import build_lattice_geometry

    geom = build_lattice_geometry(ac)
    first = np.array([np.flatnonzero(geom.strip == j)[0] for j in range(geom.n_strips)])
    edges = np.unique(np.round(np.concatenate([geom.a[first, 1], geom.b[first, 1]]), 12))
    cosine = 1.0 + 0.5 * (1.0 - np.cos(np.pi * np.arange(4) / 3))
    np.testing.assert_allclose(edges, [0.0, 0.5, *cosine], rtol=0, atol=1e-12)
    # the export writes them back per section, and reads in as the same lattice
    again = _load(_write(tmp_path, write_avl(ac), "again.avl"))
    assert again.surfaces[0].interval_spacing == srf.interval_spacing


@pytest.mark.parametrize("change, words", [
    ({"section": 2, "panels_span": 2}, "last section"),
    ({"section": 2, "spacing_span": "sine"}, "beside the section's own panels_span"),
    ({"surface_panels_span": 8}, "on the surface .spaced over all of it. or on each section"),
    ({"drop": 1}, "every section but the last"),
    ({"stations": [0.0, 0.7, 0.5]}, "rising from 0 to 1"),
    ({"stations": [0.0, 1.0]}, "3 numbers"),
])
def test_bad_strip_layouts_say_what_to_fix(change, words):
    d = wing_dict(span=4.0)
    srf = d["surface"][0]
    srf.pop("panels_span", None)
    srf["section"] = [{"le": [0.0, y, 0.0], "chord": 0.5} for y in (0.0, 1.0, 2.0)]
    for sec in srf["section"][:2]:
        sec["panels_span"] = 3
    if "section" in change:
        k = change["section"]
        srf["section"][k].update({x: v for x, v in change.items() if x != "section"})
    if "surface_panels_span" in change:
        srf["panels_span"] = change["surface_panels_span"]
    if "drop" in change:
        del srf["section"][change["drop"]]["panels_span"]
    if "stations" in change:
        for sec in srf["section"]:
            sec.pop("panels_span", None)
        srf["spacing_stations"] = change["stations"]
    with pytest.raises(AircraftFileError, match=words):
        parse_aircraft(d)


def test_too_few_strips_for_the_sections_says_so():
    d = wing_dict(span=4.0, panels_span=2)
    d["surface"][0]["section"] = [{"le": [0.0, y, 0.0], "chord": 0.5} for y in (0, 1, 1.5, 2)]
    from vtol_aero.lattice import build_lattice_geometry

    with pytest.raises(ValueError, match="2 strips cannot give each of its 2 inner sections"):
        build_lattice_geometry(parse_aircraft(d))


def test_scale_keeps_avls_stations_and_the_export_says_it_cannot(tmp_path):
    # SCALE 1 1 0.1 on a wing with a kink up: AVL picks each section's strip edge over the arc
    # of the unscaled coordinates (MAKESURF's YZLEN), so the import keeps those fractions
    text = HEADER + """SURFACE
Wing
4 1.0 8 1.0
SCALE
1.0 1.0 0.1
SECTION
0.0 0.0 0.0 0.5 0.0
SECTION
0.0 1.0 3.0 0.5 0.0
SECTION
0.0 2.0 3.0 0.5 0.0
"""
    ac = _load(_write(tmp_path, text))
    arc = math.hypot(1.0, 3.0)
    np.testing.assert_allclose(ac.surfaces[0].spacing_stations, [0, arc / (arc + 1), 1],
                               rtol=0, atol=1e-12)
    with pytest.warns(UserWarning, match="spacing_stations .* which AVL cannot be told"):
        write_avl(ac)
