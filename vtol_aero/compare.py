"""Trained models side by side on a dataset's rows: RMSE per output, predictions, and what the
physics-infused models corrected (what ``vtol-aero evaluate-model`` prints and plots).

>>> from vtol_aero.compare import compare
>>> from vtol_aero.data import load_dataset
>>> cmp = compare({"piml-a": "models/piml-a"}, load_dataset("trim"))   # doctest: +SKIP
>>> print(cmp.table())                                                 # doctest: +SKIP
>>> cmp.write("compare")         # rmse.csv and the figures            # doctest: +SKIP
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .data import DataError, Dataset
from .model import InputError, LowFidelityModel

__all__ = ["Comparison", "compare", "output_names", "INDUCED_LABELS"]

# PIML-B's induced-velocity corrections: axial and swirl at each tilt rotor and the first hover
# rotor
INDUCED_LABELS = ("va star", "va port", "va hover", "vt star", "vt port", "vt hover")


def output_names(model) -> tuple[str, ...]:
    """The outputs a trained model (a surrogate, an ensemble or a refined model) predicts."""
    from .training import Ensemble

    return tuple((model.members[0] if isinstance(model, Ensemble) else model).output_names)


def predict(model, x) -> np.ndarray:
    """A trained model's predictions at rows x (n, 8): an ensemble's mean, else the model."""
    import jax
    import jax.numpy as jnp

    from .training import Ensemble

    if isinstance(model, Ensemble):
        return np.asarray(model.predict(x)[0])
    return np.asarray(jax.jit(jax.vmap(model))(jnp.asarray(x, dtype=float)))


@dataclass
class Comparison:
    """Models on the same rows. ``rmse[name]`` and ``data_std`` are (k,) arrays in ``outputs``
    order; ``predictions[name]`` and ``truth`` are (n, k). ``output_corrections[name]`` (PIML-A):
    (prediction - its physics' prediction) / data_std, (n, k). ``induced_corrections[name]``
    (PIML-B): corrected - uncorrected induced velocity [m/s], (n, 6) in ``INDUCED_LABELS``
    order. ``histories[name]``: the training history saved with the model (or None)."""

    source: str
    split: str
    outputs: tuple[str, ...]
    inputs: np.ndarray
    truth: np.ndarray
    predictions: dict[str, np.ndarray]
    rmse: dict[str, np.ndarray]
    data_std: np.ndarray
    histories: dict[str, dict | None] = field(default_factory=dict)
    output_corrections: dict[str, np.ndarray] = field(default_factory=dict)
    induced_corrections: dict[str, np.ndarray] = field(default_factory=dict)

    @property
    def rows(self) -> int:
        return len(self.truth)

    def csv(self) -> str:
        """The RMSE table as CSV: one row per model, then the data's standard deviation."""
        lines = ["model," + ",".join(self.outputs)]
        lines += [f"{n}," + ",".join(f"{v:.6g}" for v in t) for n, t in self.rmse.items()]
        lines.append("data_std," + ",".join(f"{v:.6g}" for v in self.data_std))
        return "\n".join(lines) + "\n"

    def table(self) -> str:
        """The RMSE table as aligned text."""
        w = max(len(n) for n in [*self.rmse, "data std"]) + 2
        lines = [f"RMSE on {self.rows} {self.split} rows of {self.source}",
                 f"{'model':{w}s}" + "".join(f"{o:>11s}" for o in self.outputs)]
        lines += [f"{n:{w}s}" + "".join(f"{v:11.4g}" for v in t) for n, t in self.rmse.items()]
        lines.append(f"{'data std':{w}s}" + "".join(f"{v:11.4g}" for v in self.data_std))
        return "\n".join(lines)

    def to_dict(self) -> dict:
        return {"rows": self.rows, "split": self.split, "outputs": list(self.outputs),
                "rmse": {n: dict(zip(self.outputs, map(float, t))) for n, t in self.rmse.items()},
                "data_std": dict(zip(self.outputs, map(float, self.data_std)))}

    def write(self, folder) -> list[Path]:
        """rmse.csv and the figures (RMSE bars, predicted against true, convergence, each
        surrogate's corrections) into an existing ``folder``; returns the paths written."""
        from .plotting import plot_corrections, plot_histories, plot_rmse_bars, plot_scatter

        folder = Path(folder)
        paths = [folder / "rmse.csv", folder / "rmse.png", folder / "scatter.png",
                 folder / "convergence.png"]
        paths[0].write_text(self.csv(), encoding="utf-8")
        plot_rmse_bars(list(self.rmse), self.outputs, list(self.rmse.values()), paths[1],
                       std=self.data_std)
        plot_scatter(list(self.predictions), self.outputs, list(self.predictions.values()),
                     self.truth, paths[2])
        plot_histories(self.histories, paths[3])
        speed = self.inputs[:, 0]
        for name, c in self.output_corrections.items():
            paths.append(folder / f"{name}_output_corrections.png")
            plot_corrections(speed, self.outputs, c, paths[-1],
                             f"{name}: output correction (after - before) / std", "correction")
        for name, dv in self.induced_corrections.items():
            paths.append(folder / f"{name}_induced_corrections.png")
            plot_corrections(speed, INDUCED_LABELS, dv, paths[-1],
                             f"{name}: induced-velocity correction", "m/s")
        return paths


def _load(m, aircraft):
    """(model, history) from a model object or a folder written by ``vtol-aero train``."""
    if not isinstance(m, (str, Path)):
        return m, None
    from .training import load_any

    meta = Path(m) / "model.json"
    hist = json.loads(meta.read_text(encoding="utf-8")).get("history") if meta.is_file() else None
    return load_any(m, aircraft), hist


def compare(models: Mapping, dataset: Dataset, split: str = "validation",
            aircraft="default", baseline: bool = True) -> Comparison:
    """Each model of ``models`` ({name: model or model folder}) on the usable rows of
    ``dataset``'s ``split`` ("train", "validation" or "all"), with the bare low-fidelity model
    of ``aircraft`` first as the baseline (``baseline=False`` leaves it out)."""
    import jax

    from .paper import paper_indices, paper_operating_point
    from .surrogates import PimlA, PimlB, SurrogateConfig, build

    part = dataset.usable if split == "all" else dataset.part(split)
    if len(part) == 0:
        raise DataError(f"{dataset.source}: no usable rows in split '{split}'. Fix: use split "
                        "'all', or a dataset with a split column.")
    if not models and not baseline:
        raise InputError("compare: no models given. Fix: give at least one model.")
    loaded = {name: _load(m, aircraft) for name, m in models.items()}
    outputs = output_names(next(iter(loaded.values()))[0]) if loaded else dataset.output_names
    for name, (m, _) in loaded.items():
        if output_names(m) != outputs:
            raise InputError(f"compare: {name} predicts {list(output_names(m))}, the first model "
                             f"{list(outputs)}. Fix: compare models with the same outputs.")
    truth = part.columns(outputs)
    entries = {}
    if baseline:
        entries["lowfi"] = build(SurrogateConfig(kind="lowfi", outputs=outputs), part.inputs,
                                 truth, model=LowFidelityModel(aircraft))
    entries.update({name: m for name, (m, _) in loaded.items()})
    x = np.asarray(part.inputs, dtype=float)
    preds = {name: predict(m, x) for name, m in entries.items()}
    rmse = {name: np.sqrt(np.mean((p - truth) ** 2, axis=0)) for name, p in preds.items()}
    std = truth.std(axis=0)
    out_corr, induced = {}, {}
    for name, (m, _) in loaded.items():
        if isinstance(m, PimlA):
            phys = np.asarray(jax.jit(jax.vmap(m.physics_outputs))(x))
            out_corr[name] = (preds[name] - phys) / std
        if isinstance(m, PimlB):
            mm = m.model
            rs0 = jax.jit(jax.vmap(lambda xi, mm=mm: mm.propeller(
                paper_operating_point(mm, xi))[0]))(x)
            rs1 = jax.jit(jax.vmap(m.corrected))(x, rs0)
            idx = paper_indices(mm)
            cols = [idx.star, idx.port, idx.hover[0]]
            induced[name] = np.concatenate([np.asarray(rs1.va - rs0.va)[:, cols],
                                            np.asarray(rs1.vt - rs0.vt)[:, cols]], axis=1)
    return Comparison(source=str(dataset.source), split=split, outputs=tuple(outputs),
                      inputs=x, truth=truth, predictions=preds, rmse=rmse, data_std=std,
                      histories={name: h for name, (_, h) in loaded.items()},
                      output_corrections=out_corr, induced_corrections=induced)
