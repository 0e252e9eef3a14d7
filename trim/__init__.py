"""Trim, transition corridor and transition optimisation with CasADi / IPOPT.

The only package that imports CasADi; ``trim.bridge`` is the one module that wraps JAX functions
as CasADi functions.
"""

import vtol_aero  # noqa: F401  (float64 JAX before anything is traced)

from .bridge import jax_function
from .corridor_map import CorridorResult, corridor
from .model import LOWFI_BOX, TrimModel
from .refine import RefineResult, refine
from .sensitivity import Sensitivity, sensitivity
from .transition import TransitionResult, transition
from .trim_point import TrimResult, controls_dict, solve_trim

__all__ = ["jax_function", "TrimModel", "LOWFI_BOX", "solve_trim", "TrimResult", "corridor",
           "CorridorResult", "controls_dict", "transition", "TransitionResult", "refine",
           "RefineResult", "sensitivity", "Sensitivity"]
