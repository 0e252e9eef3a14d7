"""One BLAS thread: the LAPACK calls inside JAX's programs do not compete with XLA's own threads.

On the CPU, XLA runs a compiled program on its own thread pool, and the few dense-linear-algebra
operations in it (an LU factorisation, triangular solves, a Cholesky factor) call LAPACK, which
jaxlib takes from SciPy's OpenBLAS. OpenBLAS then starts its own threads, one a core, that spin
while they wait for work, on the cores XLA's threads are using. On 2 cores a rebuilt 400-panel
lattice (``benchmarks/bench_geometry.py``: geometry, influence matrix, two LU factorisations,
solve, forces) took 5.7 ms with OpenBLAS's default of one thread a core against 3.1 ms with one
thread, and an LU of a 200 x 200 matrix inside a program that also computes the matrix's
derivative 20 against 9 ms (2026-12-22, 2-core CPU). Nothing without LAPACK in it changes: the
low-fidelity model's evaluations and a trained surrogate's are matrix products that XLA does
itself.

:func:`one_blas_thread` sets every BLAS library the process has loaded (NumPy's and SciPy's
OpenBLAS, or MKL) to one thread with ``threadpoolctl``; ``import vtol_aero`` calls it once. So a
NumPy matrix product in the same process is single-threaded too: set ``VTOL_AERO_BLAS=keep`` to
leave BLAS as it is, and where the user set ``OPENBLAS_NUM_THREADS``, ``MKL_NUM_THREADS`` or
``OMP_NUM_THREADS`` theirs stands.
"""

from __future__ import annotations

import os

__all__ = ["one_blas_thread", "USER_VARIABLES"]

USER_VARIABLES = ("OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "OMP_NUM_THREADS")
_DONE: dict = {}


def one_blas_thread() -> bool:
    """Limit the loaded BLAS libraries to one thread each (see the module docstring), once per
    process. Returns whether a limit was set."""
    if "result" in _DONE:
        return _DONE["result"]
    keep = os.environ.get("VTOL_AERO_BLAS", "").lower() in ("keep", "off", "0", "no", "false")
    ok = False
    if not keep and not any(k in os.environ for k in USER_VARIABLES):
        import scipy.linalg  # noqa: F401  (loads the OpenBLAS that jaxlib's LAPACK calls use)
        from threadpoolctl import ThreadpoolController

        blas = ThreadpoolController().select(user_api="blas")
        if blas.lib_controllers:
            blas.limit(limits=1)
            ok = True
    _DONE["result"] = ok
    return ok
