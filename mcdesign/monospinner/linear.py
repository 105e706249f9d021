"""Linear models about hover: the twelve-state linearization (33)-(34) by automatic differentiation, the
yaw-reduced system (36), the motor-augmented pair (A_c, B_c) of (42)-(43) in state order (58), and the LQR
weights of Section 4.

State orders: (32) ``(s_x, s_y, s_z, v_x, v_y, v_z, phi, theta, psi, p, q, r)`` (C frame; deviations from
(27)); (58) ``(s_x, s_y, s_z, v_x, v_y, v_z, phi, theta, p, q, r, f_P)``. Input: the thrust deviation
``u = f_P - f_bar`` for (33) and ``u = f_com - f_bar`` for (43).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
from jaxtyping import Array, Float

from ..control import augment
from .dynamics import DEFAULT_OPTIONS, ModelOptions, cl_dynamics_thrust_input
from .hover import Equilibrium
from .vehicle import VehicleParams

__all__ = ["LinearModel", "linearize", "reduce_yaw", "motor_augment", "LqrWeights", "lqr_weights", "YAW", "REDUCED"]

YAW = 8  # index of psi in (32)
REDUCED = (0, 1, 2, 3, 4, 5, 6, 7, 9, 10, 11)  # (32) without psi


class LinearModel(NamedTuple):
    A: Float[Array, "12 12"]  # (33)-(34), state order (32)
    B: Float[Array, "12"]
    A_S_C: Float[Array, "3 3"]  # linearized Euler equation (2) in the C frame
    B_S_C: Float[Array, "3"]
    A_c: Float[Array, "12 12"]  # (43), state order (58)
    B_c: Float[Array, "12"]


def linearize(p: VehicleParams, eq: Equilibrium, opts: ModelOptions = DEFAULT_OPTIONS) -> LinearModel:
    """Jacobians of (21), (23), (31), (2) at the equilibrium (27) with ``jax.jacfwd``, then (36) and (43)."""
    f = lambda x, u: cl_dynamics_thrust_input(p, x, u, eq.R_CB, eq.omega, opts)  # noqa: E731
    A = jax.jacfwd(f, argnums=0)(eq.x, eq.f)
    B = jax.jacfwd(f, argnums=1)(eq.x, eq.f)
    A11, B1 = reduce_yaw(A, B)[2:]
    A_c, B_c = motor_augment(A11, B1, p.motor_time_constant)
    return LinearModel(A, B, A[9:12, 9:12], B[9:12], A_c, B_c)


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
    """``(Q (12x12), R (1x1))`` of the :class:`LqrWeights` ``costs``."""
    q = jnp.full(12, costs.others, dtype).at[0:3].set(costs.position).at[6:8].set(costs.roll_pitch)
    return jnp.diag(q), jnp.array([[costs.input]], dtype)
