"""vtol-aero's vortex lattice against AVL itself, run on the same .avl files (props off).

AVL 3.x comes from the ``optvl`` package (AVL compiled with a Python interface; part of the test
extra: ``pip install -e ".[test]"``). For each case the script writes nothing but prints one
markdown table per case: each derivative from both codes and their difference. Targets (issue
14): 2 % on lift slopes, 4 % on moment and control derivatives.

    python benchmarks/avl_referee.py                 # the cases below
    python benchmarks/avl_referee.py plane.avl ...   # your own files (AFILE paths as in AVL)

Cases: ``tests/data/referee.avl`` (a swept, tapered wing with dihedral, washout, NACA 2412 and
ailerons; a tail 0.12 m below the fin root with an elevator; a fin with a rudder), the same with
the tail plane 0.06 m lower and on the fin root in the wing's plane (the junction case), the
wing alone, the default aircraft's lifting surfaces exported with ``vtol-aero export-avl``, and
three of AVL's own sample aircraft (``tests/data/avl_samples``: Vanilla, the Supra glider and
the 737-800, re-typed with NACA sections for the airfoil files they name).
Span efficiency ``e`` is from the Trefftz plane at alpha = 0 in both codes (AVL's
CLff^2 / (pi AR CDff)), for the whole aircraft: every surface's wake.
"""

from __future__ import annotations

import sys
import tempfile
import warnings
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import vtol_aero  # noqa: E402
from vtol_aero.aircraft import AvlImportNote  # noqa: E402
from vtol_aero.avl import avl_derivatives, derivatives, write_avl  # noqa: E402

TARGET = {"CL": 0.02, "CLa": 0.02}  # everything else: 4 %


def table(path: Path, title: str) -> list[str]:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", AvlImportNote)
        ours = derivatives(vtol_aero.LowFidelityModel(vtol_aero.load_aircraft(path)))
    avl = avl_derivatives(path)
    rows = [f"### {title}", "", "| quantity | AVL | vtol-aero | difference | target |",
            "|---|---:|---:|---:|---:|"]
    for k, v in ours.items():
        if k not in avl or abs(avl[k]) < 1e-4 * max(1.0, abs(avl.get("CLa", 1.0))) / 57.3:
            continue  # zero by symmetry in both, or AVL does not report it
        if k.startswith("dCD"):
            continue
        rel = (v - avl[k]) / abs(avl[k])
        tol = TARGET.get(k, 0.04)
        mark = "" if abs(rel) <= tol else " (over)"
        rows.append(f"| {k} | {avl[k]:.5g} | {v:.5g} | {100 * rel:+.1f} %{mark} | "
                    f"{100 * tol:.0f} % |")
    return rows + [""]


def main(paths: list[str]) -> None:
    cases: list[tuple[Path, str]] = []
    tmp = Path(tempfile.mkdtemp(prefix="avl_referee_"))
    if paths:
        cases = [(Path(p), p) for p in paths]
    else:
        ref = ROOT / "tests" / "data" / "referee.avl"
        cases.append((ref, "tests/data/referee.avl: tail 0.12 m below the fin root"))
        for dz, what in (("-0.06", "tail 0.06 m below the wing and fin root"),
                         ("0.0", "tail plane on the fin root and in the wing root's plane")):
            p = tmp / f"referee_{dz}.avl"
            p.write_text(ref.read_text().replace("1.9 0.0 -0.12", f"1.9 0.0 {dz}"))
            cases.append((p, f"referee, {what}"))
        text = ref.read_text()
        p = tmp / "referee_wing.avl"
        p.write_text(text[:text.index("#\nSURFACE\nTail")])
        cases.append((p, "referee wing alone (span efficiency of one lifting surface)"))
        p = tmp / "default.avl"
        write_avl(vtol_aero.load_aircraft("default"), p)
        cases.append((p, "default aircraft (vtol-aero export-avl), props off"))
        samples = ROOT / "tests" / "data" / "avl_samples"
        cases.append((samples / "vanilla.avl", "AVL's sample Vanilla (sections as NACA 2412)"))
        cases.append((samples / "supra.avl", "AVL's sample Supra (sections as NACA 2408)"))
        cases.append((samples / "b737.avl", "AVL's sample 737-800 (NACA 2412, Mach 0, slats "
                      "left out)"))
    out = []
    for path, title in cases:
        out += table(path, title)
    print("\n".join(out))


if __name__ == "__main__":
    main(sys.argv[1:])
