"""Traced programs kept between runs (vtol_aero.exported): a kept program is found again only
for the same function, arguments and code, gives the bits a fresh trace gives, and a damaged file
is traced again rather than used."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import vtol_aero  # noqa: F401  (float64)
from vtol_aero import exported
from vtol_aero.aircraft import load_aircraft


@pytest.fixture
def kept(tmp_path):
    before = exported.folder()
    exported.enable(tmp_path / "traces")
    yield tmp_path / "traces"
    exported.enable(before)


def _counted():
    """A fresh jitted function of (points, params) that counts how often it is traced."""
    traces = []

    def f(x, p):
        traces.append(1)  # runs only while tracing
        return jnp.stack([jnp.sin(x[0]) * p["a"], x[1] ** 3 + p["b"] @ x])

    return jax.jit(jax.vmap(f, in_axes=(0, None))), traces


X = np.linspace(-1.0, 2.0, 6).reshape(3, 2)
P = {"a": np.float64(1.5), "b": np.array([0.25, -2.0])}


def test_a_kept_program_is_loaded_not_traced_and_gives_a_fresh_traces_bits(kept):
    jitted, traces = _counted()
    first = exported.Persisted(jitted, "k")(X, P)
    assert len(list(kept.glob("*.jaxexport"))) == 1 and len(traces) == 1
    # another process's view: a new function object, the same code; nothing is traced
    jitted2, traces2 = _counted()
    again = exported.Persisted(jitted2, "k")
    y = again(X, P)
    assert traces2 == []
    # the reference: the same function traced and compiled directly
    direct = np.asarray(jitted2(X, P))
    assert traces2 == [1]
    np.testing.assert_array_equal(np.asarray(first), direct)
    np.testing.assert_array_equal(np.asarray(y), direct)
    # new parameter values of the same shapes run the kept program, without a trace
    P2 = {"a": np.float64(-0.5), "b": np.array([1.0, 3.0])}
    np.testing.assert_array_equal(np.asarray(again(X, P2)), np.asarray(jitted2(X, P2)))
    assert len(list(kept.glob("*.jaxexport"))) == 1


def test_another_key_or_shape_is_another_entry_and_off_is_the_function_itself(kept):
    jitted, traces = _counted()
    exported.Persisted(jitted, "k")(X, P)
    exported.Persisted(jitted, "other aircraft")(X, P)
    exported.Persisted(jitted, "k")(X[:2], P)
    assert len(list(kept.glob("*.jaxexport"))) == 3
    exported.enable(None)
    off = exported.Persisted(jitted, "k")
    off(X, P)
    assert off._by_shape[X.shape] is jitted
    assert len(list(kept.glob("*.jaxexport"))) == 3


@pytest.mark.parametrize("damage", ["cut short", "one byte changed", "not ours"])
def test_a_damaged_file_is_traced_again_and_replaced_never_used(kept, damage):
    jitted, _ = _counted()
    exported.Persisted(jitted, "k")(X, P)
    (path,) = kept.glob("*.jaxexport")
    raw = bytearray(path.read_bytes())
    if damage == "cut short":
        raw = raw[:len(raw) // 2]
    elif damage == "one byte changed":
        raw[-10] ^= 0xFF
    else:
        raw = b"something else entirely\n" + bytes(100)
    path.write_bytes(bytes(raw))
    jitted2, traces2 = _counted()
    y = exported.Persisted(jitted2, "k")(X, P)
    assert traces2 == [1]  # traced again
    np.testing.assert_array_equal(np.asarray(y), np.asarray(jax.jit(jax.vmap(
        lambda x, p: jnp.stack([jnp.sin(x[0]) * p["a"], x[1] ** 3 + p["b"] @ x]),
        in_axes=(0, None)))(X, P)))
    # and the file was written whole again: a third function loads it without a trace
    jitted3, traces3 = _counted()
    exported.Persisted(jitted3, "k")(X, P)
    assert traces3 == []


def test_an_aircraft_digest_follows_its_content_not_its_identity():
    a, b = load_aircraft("default"), load_aircraft("default")
    assert a is not b and exported.digest(a) == exported.digest(b)
    heavier = dataclasses.replace(a, mass=dataclasses.replace(a.mass, mass=a.mass.mass + 1e-9))
    assert exported.digest(heavier) != exported.digest(a)
    moved = dataclasses.replace(a, mass=dataclasses.replace(
        a.mass, cg=a.mass.cg + np.array([0.0, 0.0, 1e-12])))
    assert exported.digest(moved) != exported.digest(a)


def test_call_kept_loads_without_a_trace_and_a_kept_lattice_is_the_assembled_one(kept):
    traces = []

    @jax.jit
    def f(d, v):
        traces.append(1)
        return d["m"] @ v, jnp.sum(d["m"])

    args = ({"m": np.arange(6.0).reshape(2, 3)}, np.array([1.0, -1.0, 0.5]))
    first = exported.call_kept(f, "toy", *args)
    files = {q.name: q.stat().st_mtime_ns for q in kept.glob("*.jaxexport")}
    exported._KEPT.clear()  # another process's view: nothing of f in memory
    f.clear_cache()
    again = exported.call_kept(f, "toy", *args)
    assert traces == [1]
    assert {q.name: q.stat().st_mtime_ns for q in kept.glob("*.jaxexport")} == files
    for u, v in zip(first, again, strict=True):
        np.testing.assert_array_equal(np.asarray(u), np.asarray(v))

    # the default aircraft's lattice through the kept program, against the assembly compiled
    # directly (what build_vortex_lattice ran before): every field, bit for bit
    from vtol_aero import vlm
    from vtol_aero.model import LowFidelityModel

    geom = LowFidelityModel("default").geometry
    exported._KEPT.clear()
    built = [vlm.build_vortex_lattice(geom) for _ in range(2)]  # traced and kept, then read
    assert any(kept.glob("*.jaxexport"))
    direct = jax.jit(vlm.assemble_vortex_lattice, static_argnames=("n_strips", "inverse"))(
        {k: getattr(geom, k) for k in vlm._ARRAY_FIELDS}, geom.strip, geom.component,
        geom.n_strips, inverse=True)
    for vl in built:
        assert vl.n_strips == direct.n_strips
        for a, b in zip(jax.tree.leaves(vl), jax.tree.leaves(direct), strict=True):
            assert np.asarray(a).dtype == np.asarray(b).dtype
            np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def test_a_function_jax_export_cannot_keep_runs_as_before_and_writes_nothing(kept):
    # a host callback: jax.export refuses it (today at export, or at serialisation)
    def f(x, p):
        doubled = jax.pure_callback(lambda a: np.asarray(a) * 2.0,
                                    jax.ShapeDtypeStruct(x.shape, x.dtype), x,
                                    vmap_method="sequential")
        return doubled + p["a"]

    jitted = jax.jit(jax.vmap(f, in_axes=(0, None)))
    y = exported.Persisted(jitted, "callback")(X, P)
    np.testing.assert_array_equal(np.asarray(y), 2.0 * X + P["a"])
    assert not list(kept.glob("*.jaxexport"))
    parts = exported.call_kept(jax.jit(lambda d: (d["m"] * 3.0, jax.pure_callback(
        lambda a: np.asarray(a) + 1.0, jax.ShapeDtypeStruct((2,), jnp.float64), d["m"]))),
        "callback 2", {"m": np.array([1.0, 2.0])})
    np.testing.assert_array_equal(np.asarray(parts[0]), [3.0, 6.0])
    np.testing.assert_array_equal(np.asarray(parts[1]), [2.0, 3.0])
    assert not list(kept.glob("*.jaxexport"))
