"""Traced programs kept between runs: a jitted function's StableHLO, saved with ``jax.export``.

JAX's persistent compilation cache (``vtol_aero.cli.compile_cache``) keeps the compiled
programs, but every process still traces and lowers its functions before it can look them up.
For a surrogate that wraps the low-fidelity physics that is the larger cost of a command's
start: the transition's 60-node Jacobian traces in 1.1-1.3 s and lowers in 0.3 s, and its compiled
program then loads from the cache in 0.4 s (benchmarks/bench_transition.py, 2-core CPU). This
module keeps the traced program too, as a ``jax.export`` artefact, so a second run of the same
function skips the trace.

A program is found again only by a key that fixes everything its trace depends on: the caller's
``key`` (what the function closes over: a model's files and its aircraft, see
``trim.TrimModel.trace_key``), the shapes and dtypes of the arguments and the structure of the
parameter pytree, the source of the ``vtol_aero`` and ``trim`` packages, and the versions of
jax, jaxlib, equinox, numpy and scipy. Any edit of the code starts a new entry (a test that
monkeypatches traced code must turn the folder off: ``enable(None)``). Each file carries a
sha256 of its payload; a file that does not match (cut short, or written by something else) is
traced again and replaced, never used.

Off unless :func:`enable` names a folder (``compile_cache`` does, in the compilation cache's
folder), so importing the library writes nothing to disk. The folder is also set in the
environment (``VTOL_AERO_TRACES``), where worker processes (corridors, sweeps) find it. Writes
go to a temporary name and are renamed into place, so two processes writing the same entry leave
one whole file; beyond :data:`MAX_BYTES` the least recently used entries are removed.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import os
import threading
import time
from pathlib import Path

import jax
import numpy as np

__all__ = ["enable", "folder", "Persisted", "call_kept", "digest", "MAX_BYTES"]

MAGIC = b"vtol-aero jax.export 1\n"
# the folder's size limit; the least recently used entries are removed beyond it (an entry of a
# model with the default aircraft's lattice is about 2.2 MB: the lattice's response matrix)
MAX_BYTES = 1024**3
ENV = "VTOL_AERO_TRACES"
_STATE = {"folder": Path(os.environ[ENV]) if os.environ.get(ENV) else None}
_LOCK = threading.Lock()


def enable(path) -> Path | None:
    """Keep traced programs in ``path`` (``None``: stop keeping them). Returns the folder, or None
    when it cannot be made (a read-only home: everything is traced, as before)."""
    path = Path(path) if path is not None else None
    try:
        if path is not None:
            path.mkdir(parents=True, exist_ok=True)
    except OSError:
        path = None
    _STATE["folder"] = path
    if path is None:
        os.environ.pop(ENV, None)
    else:
        os.environ[ENV] = str(path)
    return path


def folder() -> Path | None:
    """The folder traced programs are kept in (None: off)."""
    return _STATE["folder"]


def digest(obj) -> str:
    """A sha256 of a value's content: dataclasses field by field, arrays by dtype, shape and
    bytes, containers element by element, everything else by ``repr``. Two objects with the same
    digest trace to the same program (used for the aircraft in a key)."""
    h = hashlib.sha256()
    _feed(h, obj)
    return h.hexdigest()


def _feed(h, obj) -> None:
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        h.update(f"<{type(obj).__qualname__}".encode())
        for f in dataclasses.fields(obj):
            h.update(f.name.encode())
            _feed(h, getattr(obj, f.name))
        h.update(b">")
    elif isinstance(obj, np.ndarray | jax.Array):
        a = np.asarray(obj)
        h.update(f"<array {a.dtype.str} {a.shape}>".encode())
        h.update(np.ascontiguousarray(a).tobytes())
    elif isinstance(obj, dict):
        h.update(b"<dict")
        for k in sorted(obj, key=repr):
            _feed(h, k)
            _feed(h, obj[k])
        h.update(b">")
    elif isinstance(obj, list | tuple):
        h.update(f"<{type(obj).__name__} {len(obj)}".encode())
        for v in obj:
            _feed(h, v)
        h.update(b">")
    else:
        h.update(repr(obj).encode())


@functools.cache
def _code_digest() -> str:
    """The source of the packages whose code a traced program can come from, and the versions of
    the tools that traced it."""
    from importlib.metadata import PackageNotFoundError, version

    def ver(name):
        try:
            return version(name)
        except PackageNotFoundError:
            return "-"

    # equinox builds the networks' traces; numpy and scipy compute the constants they close over
    tools = " ".join(f"{k} {ver(k)}" for k in ("jax", "jaxlib", "equinox", "numpy", "scipy"))
    h = hashlib.sha256(f"{tools} x64 {jax.config.jax_enable_x64}".encode())
    here = Path(__file__).resolve().parent
    for pkg in (here, here.parent / "trim"):
        for path in sorted(pkg.rglob("*.py")):
            h.update(str(path.relative_to(pkg.parent)).encode())
            h.update(path.read_bytes())
    return h.hexdigest()


class Persisted:
    """``jitted(x, p)`` (a jitted function of an array and a parameter pytree) whose traced
    program is kept in :func:`folder` under ``key``, one per shape of ``x``: the first call at a
    shape loads the program (or traces it and saves it), later calls run it. With the folder off
    it is ``jitted`` itself. Safe to call from several threads."""

    def __init__(self, jitted, key: str):
        self.jitted, self.key = jitted, str(key)
        self._by_shape: dict = {}

    def __call__(self, x, p):
        fn = self._by_shape.get(np.shape(x))
        if fn is None:
            fn = self._make(x, p)
        return fn(x, p)

    def _make(self, x, p):
        with _LOCK:
            fn = self._by_shape.get(np.shape(x))
            if fn is None:
                fn = self._by_shape[np.shape(x)] = self._load_or_trace(x, p)
        return fn

    def _load_or_trace(self, x, p):
        if folder() is None:
            return self.jitted
        leaves, tree = jax.tree.flatten(p)
        jitted = self.jitted

        def flat(x, *leaves):
            return jitted(x, jax.tree.unflatten(tree, leaves))

        exp = _exported(flat, f"{self.key}\n{tree}", [x, *leaves])
        if exp is None:
            return self.jitted
        call = exp.call
        return jax.jit(lambda x, p: call(x, *jax.tree.leaves(p)))


_KEPT: dict = {}  # (key, argument signature) -> the kept program's jitted call (call_kept)


def call_kept(jitted, key: str, *args):
    """``jitted(*args)`` through a kept traced program: for a function called once per process
    (a lattice's assembly), whose arguments are arrays or pytrees of arrays and whose result is
    a tuple of arrays (``jax.export`` writes plain containers only). Everything static is the
    caller's to put in ``key``. With the folder off, ``jitted(*args)``."""
    if folder() is None:
        return jitted(*args)
    leaves, tree = jax.tree.flatten(args)
    sig = (key, str(tree), tuple((np.shape(a), np.result_type(a).str) for a in leaves))
    fn = _KEPT.get(sig)
    if fn is None:
        with _LOCK:
            fn = _KEPT.get(sig)
            if fn is None:
                def flat(*leaves):
                    return jitted(*jax.tree.unflatten(tree, leaves))

                exp = _exported(flat, f"{key}\n{tree}", leaves)
                fn = _KEPT[sig] = jax.jit(exp.call) if exp is not None else flat
    return fn(*leaves)


def _exported(flat, key: str, args):
    """The exported program of ``flat(*args)`` (arrays): read from the folder, or traced and
    saved there; None where the folder is off or the function cannot be exported (then it runs
    as a plain jitted function: keeping a trace is an optimisation, never a requirement)."""
    where = folder()
    if where is None:
        return None
    spec = [jax.ShapeDtypeStruct(np.shape(a), np.result_type(a)) for a in args]
    name = hashlib.sha256("\n".join([_code_digest(), key] + [f"{s.dtype.str} {s.shape}"
                                                              for s in spec]).encode()).hexdigest()
    path = where / f"{name}.jaxexport"
    exp = _read(path)
    if exp is None:
        try:
            exp = jax.export.export(jax.jit(flat))(*spec)
        except Exception:  # noqa: BLE001  (something jax.export does not support: no kept trace)
            return None
        try:
            payload = exp.serialize()
        except Exception:  # noqa: BLE001  (no flatbuffers, an unserialisable program: this run
            return exp  # uses it, nothing is written)
        _write(path, payload)
    return exp


def _read(path: Path):
    """The exported program in ``path``, or None (missing, cut short or not ours)."""
    try:
        raw = path.read_bytes()
    except OSError:
        return None
    head = len(MAGIC) + 65
    if len(raw) < head or not raw.startswith(MAGIC):
        return None
    if hashlib.sha256(raw[head:]).hexdigest().encode() != raw[len(MAGIC):head - 1]:
        return None
    try:
        exp = jax.export.deserialize(bytearray(raw[head:]))
    except Exception:  # noqa: BLE001  (any failure to read it back: trace again)
        return None
    try:  # used now: its access time (its write time stays) orders the size limit's removals
        os.utime(path, ns=(time.time_ns(), path.stat().st_mtime_ns))
    except OSError:
        pass
    return exp


def _write(path: Path, payload: bytes) -> None:
    """``payload`` saved as ``path`` (temporary name, then renamed); beyond :data:`MAX_BYTES`, the
    entries least recently used (read or written: their access time) removed. A folder that
    cannot be written to is left alone."""
    body = MAGIC + hashlib.sha256(payload).hexdigest().encode() + b"\n" + payload
    tmp = path.with_name(f".{path.name}.{os.getpid()}.{threading.get_ident()}.tmp")
    try:
        tmp.write_bytes(body)
        os.replace(tmp, path)
        entries = [(q.stat(), q) for q in path.parent.glob("*.jaxexport")]
        total = sum(st.st_size for st, _ in entries)
        for st, old in sorted(entries, key=lambda e: e[0].st_atime):
            if total <= MAX_BYTES:
                break
            if old != path:
                old.unlink(missing_ok=True)
                total -= st.st_size
    except OSError:
        tmp.unlink(missing_ok=True)
