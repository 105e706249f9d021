"""A multicopter given as a list of rotors: the parameters as an immutable pytree with per-rotor arrays.

All SI units. ``B`` is a body frame with its origin at the centre of mass; every vector is expressed in B.
Rotor ``i`` sits at ``r_P_B[i]`` and thrusts along the unit vector ``n_P_B[i]``. ``handedness[i]`` is ``+1`` for
the Monospinner's left-handed propeller (eq. (3): ``omega_PB = -Omega n_P``, reaction torque ``+kappa f n_P``) and
``-1`` for a right-handed one (``omega_PB = +Omega n_P``, reaction torque ``-kappa f n_P``).

``active[i]`` is 1 for a working rotor and 0 for a failed one: a failed rotor produces no thrust and no reaction
torque, its propeller stops relative to the body (``Omega_i = 0``) and its axial inertia ``I_P n n^T`` turns with
the body (it joins the body's inertia, :func:`effective_inertia`). ``active`` is a traced array, so that designs
that differ only in their failed rotors share one compiled program.

The Monospinner of :mod:`mcdesign.monospinner.vehicle` is the one-rotor vehicle (:func:`from_monospinner`).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

__all__ = ["MulticopterParams", "from_monospinner", "with_failed", "effective_inertia", "n_rotors"]

LEFT, RIGHT = 1.0, -1.0


class MulticopterParams(NamedTuple):
    """Physical parameters of one multicopter with ``N`` rotors (leaves may carry leading batch axes under vmap).

    Attributes:
        mass: total mass m [kg].
        inertia_B: inertia I_B^B about the CoM in B of everything but the propellers' axial spin inertias
            [kg m^2] (the Monospinner's I_B of (2)).
        drag_B: diagonal of K_d^B in (7) [N m s^2].
        gravity: |g| [m/s^2]; g^E = (0, 0, -gravity), the E-frame z axis up.
        r_P_B: rotor positions from the CoM [m], one row per rotor.
        n_P_B: unit thrust directions, one row per rotor.
        handedness: +1 (left-handed, eq. (3)) or -1 (right-handed), per rotor.
        thrust_coefficient: kappa_f of (5) [N s^2], per rotor.
        torque_to_thrust: kappa of (6) [m], per rotor.
        propeller_inertia: I_P about the spin axis [kg m^2], per rotor.
        motor_time_constant: tau_mot of (42) [s], per rotor.
        max_thrust: largest thrust of each motor [N].
        active: 1 for a working rotor, 0 for a failed one.
    """

    mass: Float[Array, ""]
    inertia_B: Float[Array, "3 3"]
    drag_B: Float[Array, "3"]
    gravity: Float[Array, ""]
    r_P_B: Float[Array, "N 3"]
    n_P_B: Float[Array, "N 3"]
    handedness: Float[Array, " N"]
    thrust_coefficient: Float[Array, " N"]
    torque_to_thrust: Float[Array, " N"]
    propeller_inertia: Float[Array, " N"]
    motor_time_constant: Float[Array, " N"]
    max_thrust: Float[Array, " N"]
    active: Float[Array, " N"]

    def astype(self, dtype) -> "MulticopterParams":
        return jax.tree.map(lambda a: jnp.asarray(a, dtype), self)


def n_rotors(p: MulticopterParams) -> int:
    """The number of rotors N (static: the shape of the per-rotor arrays)."""
    return p.r_P_B.shape[-2]


def from_monospinner(v) -> MulticopterParams:
    """The one-rotor multicopter of a :class:`mcdesign.monospinner.vehicle.VehicleParams` (left-handed, eq. (3))."""
    one = lambda a: jnp.asarray(a)[None]  # noqa: E731
    dt = v.inertia_B.dtype
    return MulticopterParams(mass=v.mass, inertia_B=v.inertia_B, drag_B=v.drag_B, gravity=v.gravity,
                             r_P_B=one(v.r_P_B), n_P_B=one(v.n_P_B), handedness=jnp.ones(1, dt),
                             thrust_coefficient=one(v.thrust_coefficient), torque_to_thrust=one(v.torque_to_thrust),
                             propeller_inertia=one(v.propeller_inertia),
                             motor_time_constant=one(v.motor_time_constant), max_thrust=one(v.max_thrust),
                             active=jnp.ones(1, dt))


def with_failed(p: MulticopterParams, failed) -> MulticopterParams:
    """``p`` with the rotors of the index list ``failed`` failed (and every other rotor working)."""
    n = n_rotors(p)
    mask = np.ones(n)
    mask[list(failed)] = 0.0
    return p._replace(active=jnp.asarray(mask, p.mass.dtype))


def effective_inertia(p: MulticopterParams) -> Float[Array, "3 3"]:
    """``I_B + sum_failed I_P n n^T`` [kg m^2]: the inertia that turns with the body (a stopped propeller's axial
    inertia included)."""
    stopped = (1.0 - p.active) * p.propeller_inertia
    return p.inertia_B + jnp.einsum("i,ij,ik->jk", stopped, p.n_P_B, p.n_P_B)
