"""A surrogate made consistent with its data's source where the optimiser looks.

``vtol-aero refine`` (:mod:`trim.refine`) asks the oracle at the surrogate's optima and adds a
*discrepancy*: a Gaussian radial-basis interpolant of (oracle - surrogate) at those rows, so the
refined model reproduces the oracle there exactly (zero-order consistency, the additive
correction of trust-region model management; Alexandrov, Dennis, Lewis and Torczon 1998) and is
the unchanged surrogate a few length scales away from every refine row (it can only differ from
its base near rows the oracle evaluated).

    refined(x) = base(x) + sum_i w_i  phi(|v - v_i| / s)  exp(-|D (u - u_i)|^2 / (2 l^2))

over the refine rows ``i``: ``v`` is the speed and ``u`` the other seven inputs, ``D`` scales
each by the trusted box's width (distances are fractions of the box). Along speed the kernel is
Wendland's compactly supported ``phi(r) = (1 - r)^4 (4 r + 1)`` for ``r < 1`` (zero beyond;
Wendland 1995): with the support ``s`` below the spacing of the speeds being refined, a row added
at one speed leaves the model at every other refined speed exactly as it was, so a trim verified
there stays verified. Between them the corrections of neighbouring speeds blend smoothly (C2).
``w`` solves the interpolation ``K w = r`` per output (outputs scaled by the dataset's standard
deviation); the length ``l`` is chosen by leave-one-out error on the refine rows alone (Rippa
1999: ``e_i = w_i / (K^-1)_ii``, no refits), over the rows that share their speed's support with
another row (until there are :data:`MIN_LOO` of them, ``l`` is :data:`DEFAULT_LENGTH`).

A refined model is a folder: ``refined.json`` (what was fitted, and a sha256 of itself and of the
arrays), ``discrepancy.npz`` (plain arrays; loaded with ``allow_pickle=False``) and ``base/``, the
base model's folder copied whole (its own hashes still checked when it loads).
"""

from __future__ import annotations

import hashlib
import io
import json
import shutil
import zipfile
from pathlib import Path

import equinox as eqx
import jax.numpy as jnp
import numpy as np

from .data import ModelFileError
from .files import check_outputs, staged
from .paper import PAPER_INPUTS

__all__ = ["Discrepancy", "Refined", "fit_discrepancy", "save_refined", "load_refined",
           "is_refined", "LENGTHS", "REFINED_FORMAT"]

REFINED_FORMAT = 1
LENGTHS = (0.05, 0.1, 0.2, 0.3, 0.5, 0.8)  # candidate lengths, fractions of the box
DEFAULT_LENGTH = 0.3  # below MIN_LOO rows that have a neighbour within the speed support
MIN_LOO = 4
_ARRAYS = ("centres", "inv", "weights", "y_scale")  # Discrepancy's fields, in order
NUGGET = 1e-9  # relative to the kernel's diagonal: keeps K^-1 finite for near-repeated rows


class Discrepancy(eqx.Module):
    """``x (8,) -> (k,)``: the fitted oracle-minus-base residual, in output units."""

    centres: jnp.ndarray  # (n, 8) inputs of the refine rows
    inv: jnp.ndarray  # (n, 8) per row: 1 / support [1/(m/s)] for speed, 1 / (l width) the rest
    weights: jnp.ndarray  # (n, k) on the scaled outputs
    y_scale: jnp.ndarray  # (k,)

    def __call__(self, x):
        return (_k(x[None, :], self.centres, self.inv)[0] @ self.weights) * self.y_scale

    @property
    def rows(self) -> int:
        """Refine rows it interpolates (padding rows, see :meth:`padded`, not counted)."""
        return int(np.sum(np.any(np.asarray(self.inv) != 0, axis=1)))

    def padded(self, capacity: int) -> Discrepancy:
        """The same function with its arrays padded to ``capacity`` rows: a padding row has zero
        weight and zero inverse lengths, so it adds exactly nothing (nor to any derivative). A
        compiled program that takes the arrays as arguments then serves every discrepancy of up
        to ``capacity`` rows without compiling again. More rows than ``capacity``: unchanged."""
        n = int(self.centres.shape[0])
        if n >= capacity:
            return self
        pad = ((0, int(capacity) - n), (0, 0))
        return Discrepancy(jnp.pad(self.centres, pad), jnp.pad(self.inv, pad),
                           jnp.pad(self.weights, pad), self.y_scale)

    def unpadded(self) -> Discrepancy:
        """Without the padding rows of :meth:`padded` (what is saved)."""
        real = np.flatnonzero(np.any(np.asarray(self.inv) != 0, axis=1))
        if len(real) == self.centres.shape[0]:
            return self
        return Discrepancy(self.centres[real], self.inv[real], self.weights[real], self.y_scale)


class Refined(eqx.Module):
    """A base model (a surrogate, or an ensemble's mean) plus a :class:`Discrepancy`."""

    base: object
    discrepancy: Discrepancy
    outputs: tuple[str, ...] = eqx.field(static=True)

    def __call__(self, x):
        return self.base(x) + self.discrepancy(x)

    @property
    def output_names(self) -> tuple[str, ...]:
        return self.outputs

    @property
    def kind(self) -> str:
        return "refined"

    def physics(self):
        return self.base.physics() if hasattr(self.base, "physics") else None

    def split(self):
        """``(f, p)`` with ``f(x, p) == self(x)``: the model as a function of its discrepancy's
        arrays ``p`` (the base stays a constant of ``f``). A program compiled from ``f`` takes
        ``p`` as an argument, so a discrepancy of the same shapes needs no new compile."""
        arrays, static = eqx.partition(self.discrepancy, eqx.is_array)
        base = self.base

        def f(x, p):
            return base(x) + eqx.combine(p, static)(x)

        return f, arrays

    def batch(self, x):
        from .surrogates import batched

        return batched(self, jnp.asarray(x, dtype=float))


def _k(a, c, inv, xp=jnp):
    """Kernel between rows a (m, 8) and centres c (n, 8) with inverse lengths inv (n, 8):
    Wendland along speed (column 0) times a Gaussian over the other inputs."""
    d = (a[:, None, :] - c[None, :, :]) * inv[None, :, :]
    r = xp.abs(d[..., 0])
    phi = xp.clip(1.0 - r, 0.0, None) ** 4 * (4.0 * r + 1.0)
    return phi * xp.exp(-0.5 * xp.sum(d[..., 1:] ** 2, axis=-1))


def _groups(v, support):
    """Indices of the rows in each run of speeds closer than ``support`` to the next: rows of
    different groups do not see each other (the kernel is exactly zero between them)."""
    order = np.argsort(v, kind="stable")
    cuts = np.flatnonzero(np.diff(v[order]) >= support) + 1
    return [np.sort(g) for g in np.split(order, cuts)]


def _solve(xg, rg, inv):
    k = _k(xg, xg, inv, np) + NUGGET * np.eye(len(xg))
    kinv = np.linalg.inv(k)
    w = kinv @ rg
    return w, w / np.diag(kinv)[:, None]  # weights, leave-one-out errors (Rippa 1999)


def fit_discrepancy(x, residual, lo, width, y_scale, length: float | None = None,
                    speed_support: float | None = None) -> tuple[Discrepancy, dict]:
    """Interpolate ``residual`` (m, k) (oracle minus base, output units) at rows ``x`` (m, 8).

    ``width`` (8,) is the trusted box's (``lo`` is kept for the record); ``y_scale`` (k,) the
    outputs' spread. ``speed_support`` [m/s] is how far along speed a row reaches (default: a
    tenth of the box's speed range). Rows fall into groups of nearby speeds that do not see each
    other; each group's length (fraction of the box) is ``length``, else the leave-one-out best of
    :data:`LENGTHS` over its rows (:data:`DEFAULT_LENGTH` below :data:`MIN_LOO` rows). Returns the
    discrepancy and a record of each group's choice."""
    x = np.atleast_2d(np.asarray(x, dtype=float))
    r = np.atleast_2d(np.asarray(residual, dtype=float))
    width = np.where(np.asarray(width, dtype=float) > 0, width, 1.0)
    y_scale = np.where(np.asarray(y_scale, dtype=float) > 0, y_scale, 1.0)
    if x.shape[0] != r.shape[0] or x.shape[1] != 8 or not np.all(np.isfinite(r)):
        raise ValueError(f"fit_discrepancy: x {x.shape} and residual {r.shape}: expected (m, 8) "
                         "and (m, k) of finite numbers.")
    rn = r / y_scale
    support = float(speed_support or 0.1 * width[0])
    if not support > 0:
        raise ValueError(f"fit_discrepancy: speed_support {speed_support!r}; expected > 0 m/s.")
    inv = np.zeros_like(x)
    w = np.zeros_like(rn)
    record = {"rows": int(x.shape[0]), "speed_support_mps": support, "groups": []}

    def inv_for(ell):
        v = 1.0 / (width * ell)
        v[0] = 1.0 / support
        return v

    for g in _groups(x[:, 0], support):
        xg, rg = x[g], rn[g]
        if length:
            ell, how, loo = float(length), "given", {}
        elif len(g) < MIN_LOO:
            ell, how, loo = DEFAULT_LENGTH, f"default (fewer than {MIN_LOO} rows)", {}
        else:
            loo = {}
            for cand in LENGTHS:
                _, e = _solve(xg, rg, np.tile(inv_for(cand), (len(g), 1)))
                loo[f"{cand:g}"] = float(np.sqrt(np.mean(e**2)))
            ell, how = float(min(LENGTHS, key=lambda c: loo[f"{c:g}"])), "leave-one-out"
        inv[g] = inv_for(ell)
        w[g], _ = _solve(xg, rg, inv[g])
        record["groups"].append({"speeds_mps": [float(x[g, 0].min()), float(x[g, 0].max())],
                                 "rows": int(len(g)), "length": ell, "chosen_by": how,
                                 "loo": loo})
    disc = Discrepancy(jnp.asarray(x), jnp.asarray(inv), jnp.asarray(w), jnp.asarray(y_scale))
    return disc, record


# ------------------------------------------------------------------------------ files
def is_refined(folder) -> bool:
    return (Path(folder) / "refined.json").is_file()


def _digest(meta: dict) -> str:
    body = {k: v for k, v in meta.items() if k != "sha256"}
    return hashlib.sha256(json.dumps(body, sort_keys=True).encode("utf-8")).hexdigest()


def _base_hash(base: Path) -> str:
    f = base / ("ensemble.json" if (base / "ensemble.json").is_file() else "model.json")
    return hashlib.sha256(f.read_bytes()).hexdigest()


def save_refined(folder, base_folder, disc: Discrepancy, outputs, extra: dict | None = None,
                 overwrite: bool = False) -> Path:
    """Write a refined model: ``base_folder`` copied to ``folder/base``, the discrepancy's arrays
    and ``refined.json``; staged beside ``folder`` and renamed into place."""
    from . import __version__

    folder, base_folder = Path(folder), Path(base_folder)
    check_outputs([folder], force=overwrite, flag="--force (API: overwrite=True)", folders=True)
    disc = disc.unpadded()
    arrays = {k: np.asarray(getattr(disc, k)) for k in _ARRAYS}
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    raw = buf.getvalue()
    with staged(folder) as staging:
        shutil.copytree(base_folder, staging / "base")
        (staging / "discrepancy.npz").write_bytes(raw)
        meta = {"format": "vtol-aero refined", "format_version": REFINED_FORMAT,
                "vtol_aero_version": __version__, "outputs": list(outputs),
                "inputs": list(PAPER_INPUTS), "rows": disc.rows,
                "base_sha256": _base_hash(staging / "base"),
                "discrepancy_sha256": hashlib.sha256(raw).hexdigest(), **(extra or {})}
        meta["sha256"] = _digest(meta)
        (staging / "refined.json").write_text(json.dumps(meta, indent=1), encoding="utf-8")
    return folder


def load_refined(folder) -> tuple[dict, Discrepancy]:
    """``refined.json`` and the discrepancy of a refined model folder, after every integrity
    check (the base is loaded by the caller from ``folder/base``)."""
    folder = Path(folder)
    p, npz, base = folder / "refined.json", folder / "discrepancy.npz", folder / "base"
    fix = "Fix: rerun 'vtol-aero refine', or restore the folder from a copy."
    try:
        meta = json.loads(p.read_text(encoding="utf-8"))
        ok = isinstance(meta, dict) and meta.get("sha256") == _digest(meta)
    except (json.JSONDecodeError, UnicodeDecodeError, RecursionError, TypeError, ValueError):
        raise ModelFileError(f"{p}: not valid JSON. {fix}") from None
    if not ok:
        raise ModelFileError(f"{p}: its content does not match the sha256 it records (edited or "
                             f"damaged). {fix}")
    if meta.get("format") != "vtol-aero refined" or meta.get("format_version") != REFINED_FORMAT:
        raise ModelFileError(f"{p}: format {meta.get('format')!r} version "
                             f"{meta.get('format_version')!r}; expected 'vtol-aero refined' "
                             f"version {REFINED_FORMAT}. {fix}")
    if not base.is_dir() or _base_hash(base) != meta.get("base_sha256"):
        raise ModelFileError(f"{base}: the base model is missing or is not the one refined.json "
                             f"records. {fix}")
    if not npz.is_file():
        raise ModelFileError(f"{npz}: missing. {fix}")
    raw = npz.read_bytes()
    if hashlib.sha256(raw).hexdigest() != meta.get("discrepancy_sha256"):
        raise ModelFileError(f"{npz}: does not match the hash in refined.json. {fix}")
    try:
        with np.load(io.BytesIO(raw), allow_pickle=False) as z:
            a = {k: np.asarray(z[k], dtype=float) for k in _ARRAYS}
    except (ValueError, OSError, EOFError, KeyError, zipfile.BadZipFile) as exc:
        raise ModelFileError(f"{npz}: unreadable ({type(exc).__name__}: {exc}). {fix}") from None
    n, k = a["weights"].shape if a["weights"].ndim == 2 else (-1, -1)
    if (a["centres"].shape != (n, 8) or a["inv"].shape != (n, 8) or a["y_scale"].shape != (k,)
            or k != len(meta.get("outputs", [])) or not all(np.isfinite(v).all()
                                                            for v in a.values())):
        raise ModelFileError(f"{npz}: arrays of the wrong shape for {meta.get('outputs')}. {fix}")
    disc = Discrepancy(*(jnp.asarray(a[k_]) for k_ in _ARRAYS))
    return meta, disc
