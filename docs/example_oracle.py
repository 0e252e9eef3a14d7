"""A tiny external oracle for `vtol-aero verify --oracle "python docs/example_oracle.py"`.

vtol-aero runs it as ``python docs/example_oracle.py INPUTS.csv OUTPUTS.csv``. It reads the input
rows (columns ``speed [m/s], alpha_deg [deg], rpm_star [rpm], rpm_port [rpm], tilt_star_deg
[deg], tilt_port_deg [deg], elevator_deg [deg], rpm_hover [rpm]``; ``#`` lines are comments) and
writes one row of outputs per input row, in the same order: ``CL CD CY Cl Cm Cn`` (on q_ref, body
axes about the reference point, as in docs/data_format.md) and ``power [W]``, plus a ``status``
column (``ok``, or any other word for a row it could not compute).

Replace ``solve`` with a call to your CFD or comprehensive rotorcraft code. Here it is the
reference model itself, so the oracle is the bundled data's source.
"""

import csv
import sys

OUTPUTS = ["CL", "CD", "CY", "Cl", "Cm", "Cn", "power"]


def solve(rows):
    """Outputs for a list of 8-input rows: a list of (7 numbers, status)."""
    import numpy as np

    from vtol_aero.reference import reference_paper_function

    y, bemt, decamber = reference_paper_function("default")(np.array(rows))
    return [(list(yi), "ok" if b < 1e-6 and d < 0.05 else "not_converged")
            for yi, b, d in zip(y, bemt, decamber)]


def main(inputs_csv, outputs_csv):
    with open(inputs_csv, newline="") as fh:
        lines = [ln for ln in fh if not ln.startswith("#")]
    reader = csv.reader(lines)
    next(reader)  # header: the eight inputs with their units
    rows = [[float(v) for v in r] for r in reader if r]
    with open(outputs_csv, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow([f"{o} [{'W' if o == 'power' else '-'}]" for o in OUTPUTS] + ["status"])
        for values, status in solve(rows):
            w.writerow([f"{v:.10g}" for v in values] + [status])
            fh.flush()  # rows written so far are kept even if the run is stopped


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2])
