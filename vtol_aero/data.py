"""Sparse high-fidelity datasets: the CSV format, its validation, and Latin-hypercube generation.

Format (``docs/data_format.md``): ``#`` header lines carry provenance and the declared bounds, then
one CSV header row whose columns are ``name [unit]``, then one row per sample::

    # vtol-aero dataset, format 1
    # source: SYNTHETIC ...
    # bound: speed = 0 45
    speed [m/s],alpha_deg [deg],...,CL [-],...,power [W],status,split

Inputs are the paper's eight (``vtol_aero.paper.PAPER_INPUTS``); outputs any of ``CL CD CY Cl Cm
Cn`` (on the fixed q_ref basis, finite in hover) and ``power``. ``status`` is ``ok``,
``not_converged`` or ``outlier`` (rows are kept, never dropped silently); ``split`` is ``train``,
``validation`` or ``-``. User data need only the input and output columns; the rest is optional.
"""

from __future__ import annotations

import csv
import io
import math
from dataclasses import dataclass, field, replace
from importlib import resources
from pathlib import Path

import numpy as np

from .files import write_text
from .paper import OUTPUTS, PAPER_BOUNDS, PAPER_INPUTS

__all__ = ["Dataset", "DataError", "load_dataset", "save_dataset", "generate", "UNITS",
           "bundled", "BUNDLED", "TRIM_BOUNDS", "split_usable"]

FORMAT_VERSION = 1
UNITS = {"speed": "m/s", "alpha_deg": "deg", "rpm_star": "rpm", "rpm_port": "rpm",
         "tilt_star_deg": "deg", "tilt_port_deg": "deg", "elevator_deg": "deg",
         "rpm_hover": "rpm", "CL": "-", "CD": "-", "CY": "-", "Cl": "-", "Cm": "-", "Cn": "-",
         "power": "W"}
STATUSES = ("ok", "not_converged", "outlier")
SPLITS = ("train", "validation", "-")
# the trim dataset also samples the hover rotors, so a surrogate can trim hover to cruise
TRIM_BOUNDS = dict(PAPER_BOUNDS, rpm_hover=(0.0, 6000.0))
BUNDLED = {"paper": "paper_protocol.csv", "trim": "trim_dataset.csv"}
DECAMBER_TOL = 0.05  # largest strip lift mismatch of the reference model's coupling
BEMT_TOL = 1e-6
OUTLIER_Z = 8.0  # robust z-score (median / 1.4826 MAD) beyond which a converged row is an outlier


class DataError(ValueError):
    """A dataset that cannot be used: what is wrong, where, and how to fix it."""


class ModelFileError(ValueError):
    """A saved model that cannot be loaded: what is wrong and how to fix it (raised by
    ``vtol_aero.training.load_model``; defined here so the CLI need not import optax)."""


@dataclass
class Dataset:
    inputs: np.ndarray  # (n, 8) in the units of UNITS
    outputs: np.ndarray  # (n, k)
    output_names: tuple[str, ...]
    status: np.ndarray  # (n,) str
    split: np.ndarray  # (n,) str
    bounds: dict[str, tuple[float, float]]
    header: dict[str, str] = field(default_factory=dict)
    extra: dict[str, np.ndarray] = field(default_factory=dict)  # diagnostics columns
    source: str = "<memory>"

    input_names: tuple[str, ...] = PAPER_INPUTS

    def __len__(self) -> int:
        return self.inputs.shape[0]

    def select(self, mask) -> Dataset:
        mask = np.asarray(mask)
        return replace(self, inputs=self.inputs[mask], outputs=self.outputs[mask],
                       status=self.status[mask], split=self.split[mask],
                       extra={k: v[mask] for k, v in self.extra.items()})

    @property
    def usable(self) -> Dataset:
        return self.select(self.status == "ok")

    def part(self, name: str) -> Dataset:
        """Usable rows of one split (``train`` or ``validation``)."""
        if name not in ("train", "validation"):
            raise DataError(f"dataset split {name!r}: expected 'train' or 'validation'.")
        return self.select((self.status == "ok") & (self.split == name))

    def training_rows(self) -> Dataset:
        """The rows to train on: the train split; with no split marked, every usable row that is
        not labelled validation. Rows labelled validation are never trained on."""
        tr = self.part("train")
        if len(tr):
            return tr
        usable = self.usable
        unlabelled = usable.select(usable.split == "-")
        if len(unlabelled) == 0 and len(usable):
            raise DataError(f"{self.source}: every usable row is labelled 'validation'; none is "
                            "left to train on. Fix: label training rows 'train' in the split "
                            "column (or '-' for unlabelled rows).")
        return unlabelled

    def trusted_box(self, rows: Dataset | None = None) -> dict[str, list[float]]:
        """The box a model trained on ``rows`` (default :meth:`training_rows`) may be trusted
        in: the declared sampling bounds, narrowed to the rows' range on each input where the
        rows stop more than 5 % of the range short of them."""
        rows = self.training_rows() if rows is None else rows
        box = {}
        for i, k in enumerate(self.input_names):
            lo, hi = float(rows.inputs[:, i].min()), float(rows.inputs[:, i].max())
            dlo, dhi = self.bounds.get(k, (lo, hi))
            span = max(dhi - dlo, 1e-12)
            box[k] = [dlo if lo - dlo < 0.05 * span else lo, dhi if dhi - hi < 0.05 * span else hi]
        return box

    def columns(self, names) -> np.ndarray:
        idx = []
        for n in names:
            if n not in self.output_names:
                raise DataError(f"{self.source}: no output column '{n}' (has "
                                f"{list(self.output_names)}). Fix: choose outputs the data have.")
            idx.append(self.output_names.index(n))
        return self.outputs[:, idx]


def parse_column_name(col: str) -> tuple[str, str | None]:
    """A CSV header cell 'name [unit]' as (name, unit); (name, None) without a unit."""
    col = col.strip()
    if col.endswith("]") and "[" in col:
        name, unit = col[:-1].split("[", 1)
        return name.strip(), unit.strip()
    return col, None


def load_dataset(path: str | Path, check_bounds: bool = True) -> Dataset:
    """Read and validate a dataset CSV (or ``"paper"`` / ``"trim"`` for the bundled ones).

    Raises
    ------
    DataError
        For a missing file or column, a wrong unit, non-numeric or non-finite values, duplicate
        input rows, values outside the declared bounds, or unknown status / split labels.
    """
    if str(path) in BUNDLED:
        return bundled(str(path))
    p = Path(path)
    if not p.is_file():
        raise DataError(f"{p}: no such file. Fix: give the path of a dataset CSV, or 'paper' / "
                        "'trim' for the bundled synthetic datasets.")
    raw = p.read_bytes()
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        line = raw[:exc.start].count(b"\n") + 1
        raise DataError(f"{p}, line {line}: byte {raw[exc.start:exc.start + 1]!r} is not UTF-8 "
                        "text. Fix: save the file as UTF-8 (comments included).") from None
    return _parse(text, str(p), check_bounds)


def bundled(name: str = "paper") -> Dataset:
    """One of the bundled synthetic datasets: ``"paper"`` (paper protocol) or ``"trim"``."""
    if name not in BUNDLED:
        raise DataError(f"bundled dataset {name!r}: expected one of {list(BUNDLED)}.")
    text = resources.files("vtol_aero").joinpath("data", BUNDLED[name]).read_text("utf-8")
    return _parse(text, name, True)


def _parse(text: str, source: str, check_bounds: bool) -> Dataset:
    header: dict[str, str] = {}
    bounds: dict[str, tuple[float, float]] = {}
    body = []
    for i, line in enumerate(text.splitlines(), 1):
        if line.startswith("#"):
            content = line[1:].strip()
            if content.startswith("bound:"):
                try:
                    name, rng = content[len("bound:"):].split("=")
                    lo, hi = (float(v) for v in rng.split())
                except ValueError:
                    raise DataError(f"{source}: line {i}: bad bound {content!r}. Fix: write "
                                    "'# bound: speed = 0 45'.") from None
                bounds[name.strip()] = (lo, hi)
            elif ":" in content:
                k, v = content.split(":", 1)
                header[k.strip()] = v.strip()
        elif line.strip():
            body.append(line)
    if not body:
        raise DataError(f"{source}: no header row and no data. Fix: see docs/data_format.md.")
    rows = list(csv.reader(io.StringIO("\n".join(body))))
    cols = [parse_column_name(c) for c in rows[0]]
    names = [c[0] for c in cols]
    dup = {n for n in names if names.count(n) > 1}
    if dup:
        raise DataError(f"{source}: column '{sorted(dup)[0]}' appears twice. Fix: keep one.")
    missing = [n for n in PAPER_INPUTS if n not in names]
    if missing:
        raise DataError(f"{source}: missing input column '{missing[0]} [{UNITS[missing[0]]}]' "
                        f"(inputs are {', '.join(PAPER_INPUTS)}). Fix: add the column.")
    out_names = tuple(n for n in names if n in OUTPUTS)
    if not out_names:
        raise DataError(f"{source}: no output columns; expected some of {list(OUTPUTS)}. Fix: "
                        "add e.g. 'CL [-]'.")
    for name, unit in cols:
        if name in UNITS and unit is not None and unit != UNITS[name]:
            raise DataError(f"{source}: column '{name}' is in [{unit}], expected "
                            f"[{UNITS[name]}]. Fix: convert the column to {UNITS[name]}.")
    data = rows[1:]
    n = len(data)
    if n == 0:
        raise DataError(f"{source}: no data rows.")

    def numeric(name):
        j = names.index(name)
        out = np.empty(n)
        for r, row in enumerate(data):
            try:
                out[r] = float(row[j])
            except (ValueError, IndexError):
                raise DataError(f"{source}: row {r + 1}, column '{name}': "
                                f"{row[j] if j < len(row) else 'nothing'!r} is not a number. "
                                "Fix: give a number in every input and output cell.") from None
            if not math.isfinite(out[r]):
                raise DataError(f"{source}: row {r + 1}, column '{name}' is {row[j]!r}. Fix: "
                                "remove the row or mark it status = not_converged.")
        return out

    def labels(name, allowed, default):
        if name not in names:
            return np.array([default] * n)
        j = names.index(name)
        v = np.array([row[j].strip() if j < len(row) else "" for row in data])
        bad = [x for x in v if x not in allowed]
        if bad:
            raise DataError(f"{source}: column '{name}' has {bad[0]!r}; expected one of "
                            f"{list(allowed)}.")
        return v

    status = labels("status", STATUSES, "ok")
    split = labels("split", SPLITS, "-")
    inputs = np.stack([numeric(k) for k in PAPER_INPUTS], axis=1)
    ok = status == "ok"
    outputs = np.empty((n, len(out_names)))
    for k, name in enumerate(out_names):
        j = names.index(name)
        for r, row in enumerate(data):
            try:
                outputs[r, k] = float(row[j])
            except (ValueError, IndexError):
                outputs[r, k] = np.nan
        bad = ok & ~np.isfinite(outputs[:, k])
        if np.any(bad):
            r = int(np.flatnonzero(bad)[0])
            raise DataError(f"{source}: row {r + 1}, column '{name}' is not a finite number but "
                            "the row's status is ok. Fix: give the value, or set status = "
                            "not_converged.")
    extra = {}
    for name in names:
        if name not in PAPER_INPUTS and name not in out_names and name not in ("status",
                                                                                 "split"):
            try:
                extra[name] = np.array([float(row[names.index(name)]) for row in data])
            except ValueError:
                pass
    key = np.round(inputs, 9)
    _, first, counts = np.unique(key, axis=0, return_index=True, return_counts=True)
    if np.any(counts > 1):
        r = int(first[np.argmax(counts > 1)])
        raise DataError(f"{source}: row {r + 1}'s inputs appear {int(counts.max())} times. Fix: "
                        "remove the duplicate rows.")
    if not bounds:
        bounds = {k: (float(inputs[:, i].min()), float(inputs[:, i].max()))
                  for i, k in enumerate(PAPER_INPUTS)}
    if check_bounds:
        for i, k in enumerate(PAPER_INPUTS):
            if k not in bounds:
                continue
            lo, hi = bounds[k]
            out = (inputs[:, i] < lo - 1e-9) | (inputs[:, i] > hi + 1e-9)
            if np.any(out):
                r = int(np.flatnonzero(out)[0])
                raise DataError(f"{source}: row {r + 1}: {k} = {inputs[r, i]:g} lies outside the "
                                f"declared bound [{lo:g}, {hi:g}]. Fix: correct the value or the "
                                f"'# bound: {k} = lo hi' line.")
    return Dataset(inputs=inputs, outputs=outputs, output_names=out_names, status=status,
                   split=split, bounds=bounds, header=header, extra=extra, source=source)


def save_dataset(ds: Dataset, path: str | Path) -> None:
    """Write ``ds`` in the documented CSV format (header, bounds, every row with its status)."""
    lines = [f"# vtol-aero dataset, format {FORMAT_VERSION}"]
    for k, v in ds.header.items():
        lines.append(f"# {k}: {v}")
    for k in PAPER_INPUTS:
        lo, hi = ds.bounds.get(k, (float(ds.inputs[:, PAPER_INPUTS.index(k)].min()),
                                   float(ds.inputs[:, PAPER_INPUTS.index(k)].max())))
        lines.append(f"# bound: {k} = {lo:.10g} {hi:.10g}")
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    extra = list(ds.extra)
    w.writerow([f"{k} [{UNITS[k]}]" for k in PAPER_INPUTS]
               + [f"{k} [{UNITS[k]}]" for k in ds.output_names] + ["status", "split"] + extra)
    for i in range(len(ds)):
        w.writerow([f"{v:.10g}" for v in ds.inputs[i]] + [f"{v:.10g}" for v in ds.outputs[i]]
                   + [ds.status[i], ds.split[i]] + [f"{ds.extra[k][i]:.3g}" for k in extra])
    write_text(path, "\n".join(lines) + "\n" + buf.getvalue())


def split_usable(status, seed: int, n_train: int = 70, n_validation: int = 17,
                 train_fraction: float | None = None):
    """Seeded train / validation labels over the usable rows, as close to 70 / 17 as they allow
    (keeping the paper's proportion when fewer than 87 rows are usable); with ``train_fraction``
    every usable row is labelled, that fraction of them ``train``."""
    status = np.asarray(status)
    usable = np.flatnonzero(status == "ok")
    m = len(usable)
    if train_fraction is not None:
        nt = int(round(train_fraction * m))
        nv = m - nt
    elif m >= n_train + n_validation:
        nt, nv = n_train, n_validation
    else:
        nv = int(round(m * n_validation / (n_train + n_validation)))
        nt = m - nv
    order = np.random.default_rng(seed).permutation(usable)
    split = np.array(["-"] * len(status), dtype=object)
    split[order[:nt]] = "train"
    split[order[nt:nt + nv]] = "validation"
    return split.astype(str)


def _flag_outliers(outputs, status):
    """Robust z-scores over the converged rows; rows beyond OUTLIER_Z on any output."""
    ok = status == "ok"
    y = outputs[ok]
    med = np.median(y, axis=0)
    mad = 1.4826 * np.median(np.abs(y - med), axis=0)
    z = np.abs(outputs - med) / np.where(mad > 0, mad, np.inf)
    new = status.copy()
    new[ok & np.any(z > OUTLIER_Z, axis=1)] = "outlier"
    return new


def _evaluate_chunk(args):
    """Worker: evaluate the reference model on a chunk of input rows (spawned process safe)."""
    aircraft_path, x = args
    from .reference import reference_paper_function

    f = reference_paper_function(aircraft_path)
    return f(np.asarray(x))


def generate(n: int = 100, bounds: dict | None = None, seed: int = 0, aircraft="default",
             workers: int = 1, chunk: int | None = None, progress: bool = True,
             command: str = "", train_fraction: float | None = None) -> Dataset:
    """Latin-hypercube samples over ``bounds`` evaluated by the reference model.

    Every drawn row is kept with a status (``ok``, ``not_converged``, ``outlier``); the usable
    rows get a seeded train / validation split (:func:`split_usable`). Rows are evaluated
    ``chunk`` at a time (default: :data:`vtol_aero.reference.CHUNK`, the oracle's).
    """
    from scipy.stats import qmc
    from tqdm.auto import tqdm

    from . import __version__
    from .reference import CHUNK, reference_paper_function

    chunk = CHUNK if chunk is None else int(chunk)
    if chunk < 1:
        raise DataError(f"chunk: got {chunk}, expected at least 1 row per call.")
    bounds = dict(PAPER_BOUNDS if bounds is None else bounds)
    unknown = [k for k in bounds if k not in PAPER_INPUTS]
    if unknown:
        raise DataError(f"bounds: unknown input '{unknown[0]}'; expected {list(PAPER_INPUTS)}.")
    for k in PAPER_INPUTS:
        bounds.setdefault(k, PAPER_BOUNDS[k])
        lo, hi = bounds[k]
        if not (math.isfinite(lo) and math.isfinite(hi)) or hi < lo:
            raise DataError(f"bounds: {k} = [{lo}, {hi}]: expected finite lo <= hi.")
    if n < 2:
        raise DataError(f"samples: got {n}, expected at least 2.")
    lo = np.array([bounds[k][0] for k in PAPER_INPUTS])
    hi = np.array([bounds[k][1] for k in PAPER_INPUTS])
    u = qmc.LatinHypercube(d=len(PAPER_INPUTS), seed=seed).random(n)
    x = lo + u * (hi - lo)
    pad = (-n) % chunk  # equal chunks: one compilation
    xp = np.concatenate([x, np.repeat(x[-1:], pad, axis=0)]) if pad else x
    chunks = [xp[i:i + chunk] for i in range(0, len(xp), chunk)]
    results = []
    bar = tqdm(total=n, desc="reference model", unit="sample", disable=not progress)
    if workers > 1:
        import multiprocessing as mp
        from concurrent.futures import ProcessPoolExecutor

        with ProcessPoolExecutor(workers, mp_context=mp.get_context("spawn")) as ex:
            for res, c in zip(ex.map(_evaluate_chunk, [(str(aircraft), c) for c in chunks]),
                              chunks):
                results.append(res)
                bar.update(min(len(c), n - bar.n))
    else:
        f = reference_paper_function(aircraft)
        for c in chunks:
            results.append(f(c))
            bar.update(min(len(c), n - bar.n))
    bar.close()
    y = np.concatenate([r[0] for r in results])[:n]
    bemt = np.concatenate([r[1] for r in results])[:n]
    dec = np.concatenate([r[2] for r in results])[:n]
    status = np.where(np.all(np.isfinite(y), axis=1) & (bemt < BEMT_TOL) & (dec < DECAMBER_TOL),
                      "ok", "not_converged").astype(object)
    status = _flag_outliers(y, status.astype(str))
    from .aircraft import load_aircraft

    ac = load_aircraft(aircraft)
    q_ref = 0.5 * ac.air.density * ac.reference.speed**2
    header = {
        "source": "SYNTHETIC - produced by the vtol-aero reference model (vtol_aero.reference), "
                  "not by CHARM, CFD or a wind tunnel",
        "aircraft": f"{ac.source} (sha256 {ac.sha256})",
        "generator": f"vtol-aero {__version__}, Latin hypercube, seed {seed}, {n} samples",
        "coefficients": f"on q_ref = {q_ref:.6g} Pa (speed_ref {ac.reference.speed:g} m/s), "
                        f"S = {ac.reference.area:g} m^2, c = {ac.reference.chord:g} m, "
                        f"b = {ac.reference.span:g} m; body-axis moments about the reference point",
        "usable": f"{int(np.sum(status == 'ok'))} ok, {int(np.sum(status == 'not_converged'))} "
                  f"not converged, {int(np.sum(status == 'outlier'))} outliers",
    }
    if command:
        header["command"] = command
    split = split_usable(status, seed, train_fraction=train_fraction)
    header["split"] = (f"seed {seed}: {int(np.sum(split == 'train'))} train, "
                       f"{int(np.sum(split == 'validation'))} validation")
    return Dataset(inputs=x, outputs=y, output_names=OUTPUTS, status=status, split=split,
                   bounds={k: tuple(map(float, bounds[k])) for k in PAPER_INPUTS}, header=header,
                   extra={"bemt_residual": bemt, "decamber_residual": dec})
