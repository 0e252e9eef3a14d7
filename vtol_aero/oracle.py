"""Oracles: the model a dataset came from, asked again at the points an optimiser chose.

An optimum of a surrogate is only an answer if it holds on the data's source. An oracle evaluates
the "true" outputs for a batch of inputs in the dataset's format (the paper's 8 inputs,
``vtol_aero.paper.PAPER_INPUTS``; outputs ``CL CD CY Cl Cm Cn`` on q_ref and ``power`` [W]), and
says, row by row, whether it could. Two ship:

* :class:`ReferenceOracle`: ``vtol_aero.reference.ReferenceModel``, the source of the bundled data
  (a row whose BEMT or decambering iteration did not converge comes back ``not_converged``);
* :class:`CommandOracle`: an external program, for users with CFD or a comprehensive rotorcraft
  code. It is run as ``CMD INPUTS.csv OUTPUTS.csv`` (or with ``{inputs}`` and ``{outputs}`` in the
  command where the paths should go); it reads the inputs CSV (the dataset format's input
  columns, ``docs/oracle.md``) and writes one row of outputs per input row, in order, with an
  optional ``status`` column. A program that fails, hangs past ``timeout_s`` or writes too few
  rows costs only the rows it did not return: those come back with a status and a message, the
  rest are kept.
"""

from __future__ import annotations

import csv
import io
import shlex
import shutil
import subprocess
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .data import BEMT_TOL, DECAMBER_TOL, UNITS, DataError, parse_column_name
from .paper import OUTPUTS, PAPER_INPUTS

__all__ = ["OracleResult", "OracleError", "ReferenceOracle", "CommandOracle", "make_oracle"]


class OracleError(DataError):
    """An oracle whose answer cannot be used at all (no output columns, not a CSV)."""


@dataclass
class OracleResult:
    inputs: np.ndarray  # (m, 8)
    outputs: np.ndarray  # (m, k) in ``output_names`` order; NaN where status != "ok"
    output_names: tuple[str, ...]
    status: np.ndarray  # (m,) "ok", "not_converged", "failed", "timeout", "missing"
    message: str = ""
    time_s: float = 0.0
    source: str = ""
    extra: dict = field(default_factory=dict)

    @property
    def ok(self) -> np.ndarray:
        return self.status == "ok"

    def row(self, i: int) -> dict[str, float]:
        return dict(zip(self.output_names, map(float, self.outputs[i])))


class ReferenceOracle:
    """The bundled data's source, ``vtol_aero.reference.ReferenceModel``, on ``aircraft``.

    Rows are evaluated in padded chunks of ``chunk`` (default :data:`vtol_aero.reference.CHUNK`,
    as the data generator) so that one compilation (about 10 s on one core) serves every call;
    then about 0.1 s a row (docs/oracle.md)."""

    output_names = OUTPUTS

    def __init__(self, aircraft="default", chunk: int | None = None, progress: bool = True):
        from .reference import CHUNK

        self.aircraft = aircraft
        self.chunk = CHUNK if chunk is None else int(chunk)
        self.progress = progress
        self._f = None
        self.name = "reference"

    def __call__(self, x) -> OracleResult:
        from tqdm.auto import tqdm

        from .reference import reference_paper_function

        x = _check_inputs(x)
        t0 = time.perf_counter()
        if self._f is None:
            self._f = reference_paper_function(self.aircraft)
        m = len(x)
        ys, bs, ds = [], [], []
        bar = tqdm(total=m, desc="reference oracle", unit="row", disable=not self.progress,
                   leave=False)
        for i in range(0, m, self.chunk):
            c = x[i:i + self.chunk]
            pad = self.chunk - len(c)
            y, b, d = self._f(np.concatenate([c, np.repeat(c[-1:], pad, axis=0)]) if pad else c)
            ys.append(y[:len(c)])
            bs.append(b[:len(c)])
            ds.append(d[:len(c)])
            bar.update(len(c))
        bar.close()
        y = np.concatenate(ys) if ys else np.zeros((0, len(OUTPUTS)))
        b = np.concatenate(bs) if bs else np.zeros(0)
        d = np.concatenate(ds) if ds else np.zeros(0)
        good = np.all(np.isfinite(y), axis=1) & (b < BEMT_TOL) & (d < DECAMBER_TOL)
        status = np.where(good, "ok", "not_converged").astype(str)
        y = np.where(good[:, None], y, np.nan)
        n_bad = int(np.sum(~good))
        msg = f"{m} rows, {m - n_bad} converged" + (
            f", {n_bad} not converged (BEMT or decambering iteration)" if n_bad else "")
        return OracleResult(x, y, OUTPUTS, status, msg, time.perf_counter() - t0,
                            "reference model", {"bemt_residual": b, "decamber_residual": d})


class CommandOracle:
    """An external program as the oracle (see the module docstring and ``docs/oracle.md``)."""

    def __init__(self, command: str, timeout_s: float = 3600.0, outputs=OUTPUTS):
        if not command or not command.strip():
            raise OracleError("oracle command is empty. Fix: give the program to run, e.g. "
                              "--oracle 'python my_solver.py'.")
        if not (timeout_s > 0):
            raise OracleError(f"oracle timeout {timeout_s!r}: expected seconds > 0.")
        self.command = command
        self.timeout_s = float(timeout_s)
        self.output_names = tuple(outputs)
        self.name = command

    def _argv(self, inp: Path, out: Path) -> list[str]:
        argv = shlex.split(self.command)
        if any("{inputs}" in a or "{outputs}" in a for a in argv):
            return [a.replace("{inputs}", str(inp)).replace("{outputs}", str(out)) for a in argv]
        return argv + [str(inp), str(out)]

    def __call__(self, x) -> OracleResult:
        x = _check_inputs(x)
        m = len(x)
        t0 = time.perf_counter()
        with tempfile.TemporaryDirectory(prefix="vtol-aero-oracle-") as tmp:
            inp, out = Path(tmp) / "inputs.csv", Path(tmp) / "outputs.csv"
            inp.write_text(inputs_csv(x), encoding="utf-8")
            argv = self._argv(inp, out)
            problem = ""
            try:
                proc = subprocess.run(argv, capture_output=True, text=True,
                                      timeout=self.timeout_s, stdin=subprocess.DEVNULL)
                if proc.returncode != 0:
                    tail = (proc.stderr or proc.stdout).strip().splitlines()[-1:] or [""]
                    problem = (f"exited with status {proc.returncode}"
                               + (f" ({tail[0][:200]})" if tail[0] else ""))
            except subprocess.TimeoutExpired:
                problem = f"timeout: still running after {self.timeout_s:g} s, stopped"
            except FileNotFoundError:
                raise OracleError(f"oracle command {self.command!r}: program {argv[0]!r} not "
                                  "found. Fix: give the full path, or put it on PATH.") from None
            except PermissionError:
                raise OracleError(f"oracle command {self.command!r}: {argv[0]!r} is not "
                                  "executable. Fix: chmod +x it, or run it through its "
                                  "interpreter (python my_solver.py).") from None
            text = out.read_text(encoding="utf-8", errors="replace") if out.is_file() else ""
        y, status, note = _read_outputs(text, m, self.output_names, self.command)
        missing = status == "missing"
        if problem and missing.any():
            status[missing] = "timeout" if problem.startswith("timeout") else "failed"
        n_ok = int(np.sum(status == "ok"))
        msg = f"{self.command!r}: {n_ok} of {m} rows returned"
        if problem:
            msg += f"; {problem}"
        if note:
            msg += f"; {note}"
        return OracleResult(x, y, self.output_names, status, msg, time.perf_counter() - t0,
                            self.command)


def inputs_csv(x) -> str:
    """The inputs CSV an external oracle reads: the dataset format's input columns."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow([f"{k} [{UNITS[k]}]" for k in PAPER_INPUTS])
    for row in np.asarray(x, dtype=float):
        w.writerow([f"{v:.12g}" for v in row])
    return "# vtol-aero oracle inputs, format 1\n" + buf.getvalue()


def _read_outputs(text: str, m: int, names, command: str):
    """Parse an oracle's output CSV: (outputs (m, k), status (m,), note)."""
    y = np.full((m, len(names)), np.nan)
    status = np.array(["missing"] * m, dtype=object)
    lines = [ln for ln in text.splitlines() if ln.strip() and not ln.startswith("#")]
    if not lines:
        return y, status.astype(str), "no output file" if not text else "output file is empty"
    rows = list(csv.reader(lines))
    header = [parse_column_name(c)[0] for c in rows[0]]
    idx = {}
    for n in names:
        if n not in header:
            raise OracleError(f"oracle {command!r}: its output CSV has columns {header}; "
                              f"expected {list(names)} (units in brackets allowed) and "
                              "optionally 'status'. Fix: write those columns (docs/oracle.md).")
        idx[n] = header.index(n)
    i_status = header.index("status") if "status" in header else None
    body = rows[1:]
    note = ""
    if len(body) > m:
        note = f"{len(body) - m} extra rows ignored"
        body = body[:m]
    bad = 0
    for i, r in enumerate(body):
        try:
            vals = [float(r[idx[n]]) for n in names]
        except (ValueError, IndexError):
            status[i] = "failed"
            bad += 1
            continue
        st = r[i_status].strip() if i_status is not None and i_status < len(r) else "ok"
        if st == "ok" and all(np.isfinite(vals)):
            y[i] = vals
            status[i] = "ok"
        else:
            status[i] = st if st and st != "ok" else "failed"
    if bad:
        note = (note + "; " if note else "") + f"{bad} rows not numeric"
    if len(body) < m:
        note = (note + "; " if note else "") + f"{m - len(body)} rows missing"
    return y, status.astype(str), note


def _check_inputs(x) -> np.ndarray:
    x = np.asarray(x, dtype=float)
    if x.ndim == 1:
        x = x[None]
    if x.ndim != 2 or x.shape[1] != len(PAPER_INPUTS):
        raise DataError(f"oracle inputs of shape {x.shape}: expected (m, {len(PAPER_INPUTS)}) "
                        f"rows of {list(PAPER_INPUTS)}.")
    if not np.all(np.isfinite(x)):
        raise DataError("oracle inputs: not finite. Fix: give finite input rows.")
    return x


def make_oracle(spec: str, aircraft="default", timeout_s: float = 3600.0, progress: bool = True):
    """``"reference"`` (the reference model on ``aircraft``), or a command line to run."""
    if spec == "reference":
        return ReferenceOracle(aircraft, progress=progress)
    if spec.isidentifier() and shutil.which(spec) is None:
        raise OracleError(f"--oracle {spec!r}: expected 'reference' or a command line (e.g. "
                          "'python my_solver.py'; it is given the inputs and outputs CSV "
                          "paths).")
    return CommandOracle(spec, timeout_s)
