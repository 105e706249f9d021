"""Shared vehicles of the multicopter tests: the paper Monospinner as one rotor and an X quadrotor, with the
package's jitted programs (one compilation per rotor count and yaw choice for the whole session)."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
import pytest

from mcdesign.multicopter.analyze import DESIGN, HOVER
from mcdesign.multicopter.dynamics import DEFAULT_OPTIONS
from mcdesign.multicopter.vehicle import MulticopterParams, from_monospinner, with_failed
from tests.conftest import PAPER_COSTS

#: the quadrotor failure sets of the IJRR paper: none, one, two opposing, two adjacent, three
FAILURE_SETS = {"none": [], "one": [0], "two_opposing": [0, 2], "two_adjacent": [0, 1], "three": [0, 1, 2]}
COSTS = {"position": 1.0, "roll_pitch": 10.0, "input": 1.0, "others": 0.0, "yaw": 1.0}
NOISE = {"measurement": [5e-3] * 5 + [5e-2] * 4, "actuator": 0.2}


def hover(p):
    """The package's jitted hover, called as ``mcdesign analyze`` calls it (same static arguments, so the tests
    and the CLI share one compiled program per rotor count)."""
    return HOVER(p, DEFAULT_OPTIONS, thrust_ratios=None)


def design(p, h, costs=None, keep_yaw=False):
    """The package's jitted design, called as ``mcdesign analyze`` calls it (see :func:`hover`)."""
    return DESIGN(p, h, dict(COSTS if costs is None else costs), DEFAULT_OPTIONS, keep_yaw=keep_yaw)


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


@pytest.fixture(scope="session")
def one_rotor(paper_design):
    """``(monospinner design, one-rotor params, hover, design)`` of the paper vehicle; the costs carry the yaw
    weight (unused: the yaw is removed) so that the design shares the program of a multicopter config's."""
    p = from_monospinner(paper_design.params)
    h = hover(p)
    return paper_design, p, h, design(p, h, {**PAPER_COSTS, "yaw": 1.0})
