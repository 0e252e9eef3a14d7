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

import jax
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
    """Velocity added at ``points`` (M, 3) by the slipstreams of n rotors, summed [m/s].

    How the rotors' tubes are summed is chosen for XLA's sake (the same values either way): a
    reduction over an (n, M) array is compiled as a separate, slow contraction in forward mode
    (108 us of CPU, a tenth of the model's 8-direction Jacobian, for the two tilt rotors); adding
    the rows of that array one by one fuses, but its slices become pads in reverse mode (a
    training step 36 -> 44 ms for the four hover rotors). So two rotors are added row by row,
    and three to eight are computed tube by tube and added (training step 35 ms; the model's
    batched Jacobian 0.77 ms a point against 1.03 with the reduction and 0.69 with row-by-row
    adds for every group).

    Parameters (one entry per rotor; a single rotor may pass scalars and (3,) vectors)
    ----------
    hub, axis : (n, 3) disk centres [m] and unit thrust directions (the slipstream goes along -axis)
    radius : (n,) rotor radii R [m]
    v_axial : (n,) freestream through each disk along its thrust axis [m/s]
    v0, vt : (n,) disk-averaged axial and tangential induced velocities [m/s]
    spin : (n,) +1 counter-clockwise, -1 clockwise (seen from behind, looking along the thrust)

    The arithmetic is written component by component on (n, M) arrays so that XLA fuses it into a
    few loops; its forward-mode Jacobian costs about a tenth of a millisecond per 1000 points.
    """
    hub = jnp.reshape(hub, (-1, 3))
    axis = jnp.reshape(axis, (-1, 3))
    n = hub.shape[0]
    if 2 < n <= 8:
        one = [jnp.broadcast_to(jnp.ravel(jnp.asarray(a)), (n,))
               for a in (radius, v_axial, v0, vt, spin)]
        v = 0.0
        for k in range(n):
            v = v + _tubes(points, hub[k:k + 1], axis[k:k + 1], *(a[k:k + 1] for a in one))
        return v
    return _tubes(points, hub, axis, radius, v_axial, v0, vt, spin)


def _tubes(points, hub, axis, radius, v_axial, v0, vt, spin):
    """:func:`slipstream_velocity` as one computation over (n, M) arrays."""
    hub = jnp.reshape(hub, (-1, 3))
    axis = jnp.reshape(axis, (-1, 3))
    col = lambda a: jnp.reshape(a, (-1, 1))  # noqa: E731  (n,) -> (n, 1) against (1, M)
    R, v0, vt, spin = col(radius), col(v0), col(vt), col(spin)
    down = [col(-axis[:, i]) for i in range(3)]
    d = [points[None, :, i] - col(hub[:, i]) for i in range(3)]
    x = d[0] * down[0] + d[1] * down[1] + d[2] * down[2]
    radial = [d[i] - x * down[i] for i in range(3)]
    rho2 = radial[0] ** 2 + radial[1] ** 2 + radial[2] ** 2
    g = _g(x, R)
    v = 0.5 * (col(v_axial) + jnp.sqrt(col(v_axial) ** 2 + 1e-8))
    ratio2 = jnp.clip((v + v0 + 1e-9) / (v + v0 * g + 1e-9), 0.25, 4.0)
    rs = R * jnp.sqrt(ratio2)
    rho = jnp.sqrt(rho2 + (1e-3 * R) ** 2)
    width = EDGE * R
    inside = jax.nn.sigmoid((rs - rho) / width)
    downstream = jax.nn.sigmoid(x / width)
    axial = v0 * g * inside
    # the swirl turns with the blades, about omega_hat = -spin * axis = spin * down
    om = [spin * down[i] for i in range(3)]
    swirl_rate = 1.5 * vt * g * inside * downstream / rs  # mean over the tube = vt * g
    cross = (om[1] * radial[2] - om[2] * radial[1],
             om[2] * radial[0] - om[0] * radial[2],
             om[0] * radial[1] - om[1] * radial[0])
    def over_rotors(a):  # (n, M) -> (M,): two rows added (fused), else a reduction
        return a[0] + a[1] if a.shape[0] == 2 else jnp.sum(a, axis=0)

    return jnp.stack([over_rotors(axial * down[i] + swirl_rate * cross[i]) for i in range(3)],
                     axis=1)
