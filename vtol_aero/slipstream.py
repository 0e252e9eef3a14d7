"""Propeller slipstream: a contracting tube along the thrust axis (momentum theory).

With ``v0`` the disk-averaged axial induced velocity and ``x`` the distance downstream of the disk,
the axial velocity increment is ``v0 g(x)`` with ``g = 1 + x / sqrt(x^2 + R^2)`` (0 far upstream,
1 at the disk, 2 far downstream) and the tube radius follows from continuity (Veldhuis 2005;
de Vries et al. 2019)::

    (Rs / R)^2 = (V + v0) / (V + v0 g(x))

written without dividing by V so that hover (V = 0) gives the R / sqrt(2) far wake. The swirl
grows with the same g(x), is zero upstream of the disk and varies linearly with radius inside the
tube (solid-body rotation with the disk-averaged swirl). The tube edge is a logistic blend of width
``EDGE * R`` so that the added velocity and its gradients stay smooth.
"""

from __future__ import annotations

import jax.numpy as jnp

__all__ = ["contraction_ratio", "slipstream_velocity", "EDGE"]

EDGE = 0.05  # tube-edge blending width as a fraction of the rotor radius


def _g(x, R):
    return 1.0 + x / jnp.sqrt(x**2 + R**2)


def contraction_ratio(x, R, v_axial, v0):
    """Rs / R at ``x`` [m] downstream for freestream ``v_axial`` and disk induced velocity ``v0``.

    A reversed or vanishing through-flow (``v_axial < 0``) is floored smoothly at zero for the
    contraction, and the ratio is kept in [0.5, 2] so a windmilling disk cannot blow the tube up.
    """
    v = 0.5 * (v_axial + jnp.sqrt(v_axial**2 + 1e-8))
    ratio2 = (v + v0 + 1e-9) / (v + v0 * _g(x, R) + 1e-9)
    ratio2 = jnp.clip(ratio2, 0.25, 4.0)
    return jnp.sqrt(ratio2)


def slipstream_velocity(points, hub, axis, radius, v_axial, v0, vt, spin):
    """Velocity added at ``points`` (M, 3) by one rotor's slipstream [m/s].

    Parameters
    ----------
    hub, axis : (3,) disk centre [m] and unit thrust direction (the slipstream goes along -axis)
    radius : rotor radius R [m]
    v_axial : freestream through the disk along the thrust axis [m/s]
    v0, vt : disk-averaged axial and tangential induced velocities [m/s]
    spin : +1 counter-clockwise, -1 clockwise (seen from behind, looking along the thrust)
    """
    down = -axis
    d = points - hub
    x = d @ down
    radial = d - x[:, None] * down
    rho2 = jnp.sum(radial * radial, axis=1)
    rs = radius * contraction_ratio(x, radius, v_axial, v0)
    rho = jnp.sqrt(rho2 + (1e-3 * radius) ** 2)
    width = EDGE * radius
    inside = 1.0 / (1.0 + jnp.exp(-(rs - rho) / width))
    g = _g(x, radius)
    axial = (v0 * g * inside)[:, None] * down
    downstream = 1.0 / (1.0 + jnp.exp(-x / width))
    omega_hat = -spin * axis  # rotation sense of the blades (and of the swirl they leave)
    swirl_rate = 1.5 * vt * g * inside * downstream / rs  # mean over the tube = vt * g
    swirl = swirl_rate[:, None] * jnp.cross(omega_hat, radial)
    return axial + swirl
