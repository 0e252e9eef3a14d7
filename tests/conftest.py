"""Strict test settings (after equinox's conftest): float64, warnings are errors (pyproject)."""

import jax
import pytest

jax.config.update("jax_enable_x64", True)

import vtol_aero  # noqa: E402


@pytest.fixture(scope="session")
def default_model():
    return vtol_aero.LowFidelityModel("default")


def wing_dict(span, chord=1.0, panels_chord=12, panels_span=20, spacing="cosine", sections=None,
              area=None):
    """A flat wing (both halves) as an aircraft-file dict."""
    sections = sections or [{"le": [0.0, 0.0, 0.0], "chord": chord},
                            {"le": [0.0, span / 2, 0.0], "chord": chord}]
    return {
        "reference": {"area": area or span * chord, "chord": chord, "span": span,
                      "point": [0.25 * chord, 0.0, 0.0], "speed": 10.0},
        "mass": {"mass": 1.0, "cg": [0.0, 0.0, 0.0], "inertia": [1.0, 1.0, 1.0]},
        "surface": [{"name": "wing", "mirror": True, "panels_chord": panels_chord,
                     "panels_span": panels_span, "spacing_span": spacing,
                     "airfoil": {"camber": 0.0}, "section": sections}],
    }
