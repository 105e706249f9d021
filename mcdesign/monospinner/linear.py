"""Linear models about hover: the one-rotor, yaw-removed case of :mod:`mcdesign.control.hover_linear` (the
twelve-state linearization (33)-(34) by automatic differentiation, the yaw-reduced system (36), the
motor-augmented pair (A_c, B_c) of (42)-(43) in state order (58)), and the LQR weights of Section 4.

State orders: (32) ``(s_x, s_y, s_z, v_x, v_y, v_z, phi, theta, psi, p, q, r)`` (C frame; deviations from
(27)); (58) ``(s_x, s_y, s_z, v_x, v_y, v_z, phi, theta, p, q, r, f_P)``. Input: the thrust deviation
``u = f_P - f_bar`` for (33) and ``u = f_com - f_bar`` for (43); the input axis of the shared model is dropped
(``B`` (12,), ``B_S_C`` (3,), ``B_c`` (12,)).
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
from jaxtyping import Array, Float

from ..control import augment, hover_linear
from ..control.hover_linear import REDUCED, YAW, LinearModel, StateLayout
from .dynamics import DEFAULT_OPTIONS, ModelOptions, cl_dynamics_thrust_input
from .hover import Equilibrium
from .vehicle import VehicleParams

__all__ = ["LinearModel", "LAYOUT", "linearize", "reduce_yaw", "motor_augment", "LqrWeights", "lqr_weights", "YAW",
           "REDUCED"]

#: the state layout of (58): one rotor, the yaw removed
LAYOUT = StateLayout(n_rotors=1, keep_yaw=False)


def linearize(p: VehicleParams, eq: Equilibrium, opts: ModelOptions = DEFAULT_OPTIONS) -> LinearModel:
    """Jacobians of (21), (23), (31), (2) at the equilibrium (27) with ``jax.jacfwd``, then (36) and (43)
    (:func:`mcdesign.control.hover_linear.linearize` with one thrust input, its axis dropped)."""
    f = lambda x, u: cl_dynamics_thrust_input(p, x, u[0], eq.R_CB, eq.omega, opts)  # noqa: E731
    lin = hover_linear.linearize(f, eq.x, eq.f[None], p.motor_time_constant, LAYOUT)
    return lin._replace(B=lin.B[:, 0], B_S_C=lin.B_S_C[:, 0], B_c=lin.B_c[:, 0])


def reduce_yaw(A, B):
    """(36): move psi last. Returns ``(A_tilde, B_tilde, A_11, B_1)``."""
    order = jnp.array(REDUCED + (YAW,))
    At = A[order][:, order]
    Bt = B[order]
    return At, Bt, At[:11, :11], Bt[:11]


def motor_augment(A11, B1, tau_mot):
    """(42)-(43): append ``delta f_P`` with ``f_dot = (f_com - f_P) / tau_mot``, the one-input case of
    :func:`mcdesign.control.augment.motor_augment` (``B1`` (n,), ``B_c`` (n + 1,))."""
    A_c, B_c = augment.motor_augment(A11, B1[:, None], tau_mot)
    return A_c, B_c[:, 0]


class LqrWeights(NamedTuple):
    """Section 4's diagonal LQR costs of (44) for state order (58) (scalar leaves, so a jitted design takes them
    as arguments): ``position`` [m^-2 s^-1] on s^C, ``roll_pitch`` [rad^-2 s^-1], ``input`` [N^-2 s^-1] (R),
    ``others`` on the remaining states."""

    position: Float[Array, ""] | float = 1.0
    roll_pitch: Float[Array, ""] | float = 10.0
    input: Float[Array, ""] | float = 1.0
    others: Float[Array, ""] | float = 0.0


def lqr_weights(costs: LqrWeights = LqrWeights(), dtype=jnp.float64):
    """``(Q (12x12), R (1x1))`` of the :class:`LqrWeights` ``costs`` in state order (58)
    (:func:`mcdesign.control.hover_linear.lqr_weights` of one rotor, the yaw removed)."""
    return hover_linear.lqr_weights(LAYOUT, costs.position, costs.roll_pitch, costs.input, costs.others,
                                    dtype=dtype)
