"""vtol-aero: auto-differentiable tilt-rotor eVTOL aerodynamics in JAX.

Table of contents of the public API:

- :func:`load_aircraft`, :class:`Aircraft`, :class:`AircraftFileError`: the TOML aircraft format
- :class:`LowFidelityModel`: BEMT propellers + blown-wing vortex lattice; its stages
  :meth:`~LowFidelityModel.propeller` and :meth:`~LowFidelityModel.airframe` meet at
  :class:`RotorState`
- :class:`OperatingPoint`, :class:`Loads`, :data:`COEFFICIENTS`, :class:`InputError`
- :mod:`vtol_aero.paper`: the paper's 7 (+ hover RPM) input interface on the default aircraft
- :class:`ReferenceModel`: the higher-fidelity stand-in for the paper's CHARM data
- :mod:`vtol_aero.data`: the dataset CSV format, validation, Latin-hypercube generation
- :mod:`vtol_aero.surrogates` (low-fidelity, ANN, PIML-A, PIML-B) and :mod:`vtol_aero.training`
  (training through the physics, cross-validation, ensembles, save / load)
- kernels by file: :mod:`~vtol_aero.bemt` (propeller), :mod:`~vtol_aero.lattice` (geometry),
  :mod:`~vtol_aero.vlm` (vortex lattice), :mod:`~vtol_aero.slipstream` (blown wing)
"""

import jax as _jax

_jax.config.update("jax_enable_x64", True)  # float64 end to end

from .aircraft import Aircraft, AircraftFileError, load_aircraft, parse_aircraft  # noqa: E402
from .model import (  # noqa: E402
    COEFFICIENTS,
    InputError,
    Loads,
    LowFidelityModel,
    OperatingPoint,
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
    "ReferenceModel",
]
