"""Shared vehicles of the multicopter tests: the paper Monospinner as one rotor and an X quadrotor, with the
package's jitted programs (one compilation per rotor count and yaw choice for the whole session)."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
import pytest

from mcdesign.multicopter.vehicle import MulticopterParams, with_failed

#: the quadrotor failure sets of the IJRR paper: none, one, two opposing, two adjacent, three
FAILURE_SETS = {"none": [], "one": [0], "two_opposing": [0, 2], "two_adjacent": [0, 1], "three": [0, 1, 2]}
COSTS = {"position": 1.0, "roll_pitch": 10.0, "input": 1.0, "others": 0.0, "yaw": 1.0}
NOISE = {"measurement": [5e-3] * 5 + [5e-2] * 4, "actuator": 0.2}


def quadrotor_numbers(arm=0.17, com_offset=(0.0, 0.0, 0.0)) -> dict:
    """An X quadrotor (rotors at 45, 135, 225, 315 degrees, alternating hands) as plain numpy numbers; the CoM
    moved by ``com_offset`` [m, B] (so the rotors sit at ``r - offset``)."""
    ang = np.deg2rad([45.0, 135.0, 225.0, 315.0])
    r = np.stack([arm * np.cos(ang), arm * np.sin(ang), np.zeros(4)], 1) - np.asarray(com_offset)
    return dict(mass=0.5, inertia_B=np.array([[2.5e-3, 1e-5, 0.0], [1e-5, 2.6e-3, 0.0], [0.0, 0.0, 4.5e-3]]),
                drag_B=np.array([7e-5, 7e-5, 8e-5]), gravity=9.81, r_P_B=r, n_P_B=np.tile([0.0, 0.0, 1.0], (4, 1)),
                handedness=np.array([1.0, -1.0, 1.0, -1.0]), thrust_coefficient=np.full(4, 6e-6),
                torque_to_thrust=np.full(4, 0.016), propeller_inertia=np.full(4, 3e-6),
                motor_time_constant=np.full(4, 0.03), max_thrust=np.full(4, 8.0), active=np.ones(4))


def params_of(numbers: dict) -> MulticopterParams:
    return MulticopterParams(**{k: jnp.asarray(np.asarray(v, float), jnp.float64) for k, v in numbers.items()})


def symmetric_quadrotor() -> MulticopterParams:
    """The X quadrotor with a diagonal inertia and isotropic drag (every symmetry of the square)."""
    n = quadrotor_numbers()
    n["inertia_B"] = np.diag([2.5e-3, 2.5e-3, 4.5e-3])
    n["drag_B"] = np.full(3, 7e-5)
    return params_of(n)


@pytest.fixture(scope="session")
def quadrotor():
    return params_of(quadrotor_numbers())


@pytest.fixture(scope="session")
def failed_quadrotors(quadrotor):
    return {name: with_failed(quadrotor, fl) for name, fl in FAILURE_SETS.items()}
