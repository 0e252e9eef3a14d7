"""Trim, transition corridor and transition optimisation with CasADi / IPOPT.

The only package that imports CasADi; ``trim.bridge`` is the one module that wraps JAX functions
as CasADi functions.
"""

import vtol_aero  # noqa: F401  (float64 JAX before anything is traced)

from .bridge import jax_function
from .model import LOWFI_BOX, TrimModel
from .problems import CorridorResult, TrimResult, controls_dict, corridor, solve_trim
from .refine import RefineResult, refine
from .sensitivity import Sensitivity, sensitivity
from .transition import TransitionResult, transition

__all__ = ["jax_function", "TrimModel", "LOWFI_BOX", "solve_trim", "TrimResult", "corridor",
           "CorridorResult", "controls_dict", "transition", "TransitionResult", "refine",
           "RefineResult", "sensitivity", "Sensitivity"]
