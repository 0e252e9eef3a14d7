"""vtol-aero: auto-differentiable tilt-rotor eVTOL aerodynamics in JAX.

Table of contents of the public API:

- :func:`load_aircraft`, :class:`Aircraft`, :class:`AircraftFileError`: the TOML aircraft format
- :class:`LowFidelityModel`: BEMT propellers + blown-wing vortex lattice; its stages
  :meth:`~LowFidelityModel.propeller` and :meth:`~LowFidelityModel.airframe` meet at
  :class:`RotorState`
- :class:`OperatingPoint`, :class:`Loads`, :data:`COEFFICIENTS`, :class:`InputError`,
  :class:`PrecisionError`, :class:`GeometryWarning`
- :mod:`vtol_aero.oracle`: the data's source (reference model or an external command) for
  verifying optima
- :mod:`vtol_aero.files`: results written without destroying anything (``--force`` to replace)
- :mod:`vtol_aero.paper`: the paper's 7 (+ hover RPM) input interface on the default aircraft
- :class:`ReferenceModel`: the higher-fidelity stand-in for the paper's CHARM data
- :mod:`vtol_aero.data`: the dataset CSV format, validation, Latin-hypercube generation
- :mod:`vtol_aero.surrogates` (low-fidelity, ANN, PIML-A, PIML-B) and :mod:`vtol_aero.training`
  (training through the physics, cross-validation, ensembles, save / load)
- kernels by file: :mod:`~vtol_aero.bemt` (propeller), :mod:`~vtol_aero.lattice` (geometry),
  :mod:`~vtol_aero.vlm` (vortex lattice), :mod:`~vtol_aero.slipstream` (blown wing)
"""

from .memory import keep_freed_memory as _keep_freed_memory

# before JAX allocates anything: XLA's per-call buffers reuse freed memory instead of fresh,
# page-faulting pages (vtol_aero.memory; VTOL_AERO_MALLOC=off leaves malloc as it is)
_keep_freed_memory()

import jax as _jax  # noqa: E402

# float64 end to end. NOTE: this turns 64-bit floats on for the whole process that imports
# vtol_aero (JAX has one global switch); every public entry point refuses to run if it was turned
# off again (PrecisionError)
_jax.config.update("jax_enable_x64", True)

from .threads import one_blas_thread as _one_blas_thread  # noqa: E402

# LAPACK inside XLA's programs without OpenBLAS's own threads spinning on XLA's cores
# (vtol_aero.threads; VTOL_AERO_BLAS=keep leaves BLAS as it is)
_one_blas_thread()

from .aircraft import (  # noqa: E402
    Aircraft,
    AircraftFileError,
    GeometryWarning,
    load_aircraft,
    parse_aircraft,
)
from .model import (  # noqa: E402
    COEFFICIENTS,
    InputError,
    Loads,
    LowFidelityModel,
    OperatingPoint,
    PrecisionError,
    RotorState,
)
from .reference import ReferenceModel  # noqa: E402

__version__ = "0.1.0"

__all__ = [
    "Aircraft",
    "AircraftFileError",
    "load_aircraft",
    "parse_aircraft",
    "LowFidelityModel",
    "OperatingPoint",
    "RotorState",
    "Loads",
    "COEFFICIENTS",
    "InputError",
    "PrecisionError",
    "GeometryWarning",
    "ReferenceModel",
]
