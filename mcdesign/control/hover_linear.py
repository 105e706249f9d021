"""Linear models about a hover of a vehicle with any number of rotors: the twelve-state linearization (33) of the
C/L-frame dynamics by automatic differentiation with the thrusts as inputs, the yaw-reduced system (36), the
motor-augmented pair ``(A_c, B_c)`` of (42)-(43) with one motor state per rotor, and the diagonal LQR weights of
Section 4. The Monospinner is the one-rotor case with the yaw removed.

State orders (:class:`StateLayout`): (32) ``(s_x, s_y, s_z, v_x, v_y, v_z, phi, theta, psi, p, q, r)`` (C frame;
deviations from (27)) for the linearization; for ``(A_c, B_c)`` the order (58) followed by the N thrusts, ``(s (3),
v (3), phi, theta, p, q, r, f_1 .. f_N)``, or with the yaw kept ``(s (3), v (3), phi, theta, psi, p, q, r, f_1 ..
f_N)``. Inputs: the thrust deviations ``u_i = f_i - f_bar_i`` [N] for (33) and the command deviations ``u_i =
f_com,i - f_bar_i`` [N] for (43).
"""

from __future__ import annotations

from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from .augment import motor_augment

__all__ = ["YAW", "REDUCED", "StateLayout", "LinearModel", "linearize", "lqr_weights"]

YAW = 8  # index of psi in (32)
REDUCED = (0, 1, 2, 3, 4, 5, 6, 7, 9, 10, 11)  # (32) without psi: the body states of (36) and (58)


class StateLayout(NamedTuple):
    """Where each state of ``(A_c, B_c)`` sits (static): ``keep_yaw`` and the rotor count ``n_rotors``."""

    n_rotors: int
    keep_yaw: bool

    @property
    def body(self) -> tuple[int, ...]:
        """The indices of (32) that the pair keeps, in order."""
        return tuple(range(12)) if self.keep_yaw else REDUCED

    @property
    def n_body(self) -> int:
        return len(self.body)

    @property
    def n(self) -> int:
        return self.n_body + self.n_rotors

    @property
    def attitude(self) -> tuple[int, ...]:
        return (6, 7, 8) if self.keep_yaw else (6, 7)

    @property
    def rates(self) -> tuple[int, ...]:
        k = self.n_body - 3
        return (k, k + 1, k + 2)

    @property
    def motors(self) -> tuple[int, ...]:
        return tuple(range(self.n_body, self.n))

    @property
    def measured(self) -> tuple[int, ...]:
        """(47)-(48): every state but the velocity."""
        return (0, 1, 2) + self.attitude + self.rates + self.motors


class LinearModel(NamedTuple):
    """The linear models of one hover; ``N`` the rotor count (the Monospinner's drop the input axis)."""

    A: Float[Array, "12 12"]  # (33), state order (32)
    B: Float[Array, "12 N"]
    A_S_C: Float[Array, "3 3"]  # linearized Euler equation (2) in the C frame
    B_S_C: Float[Array, "3 N"]
    A_c: Float[Array, "n n"]  # (43), order of the StateLayout
    B_c: Float[Array, "n N"]


def linearize(dynamics: Callable[[Float[Array, "12"], Float[Array, " N"]], Float[Array, "12"]],
              x_bar: Float[Array, "12"], f_bar: Float[Array, " N"], tau_mot: Float[Array, " N"] | float,
              layout: StateLayout) -> LinearModel:
    """Jacobians of the C/L-frame state equations ``dynamics(x, f)`` ((21), (23), (31), (2) in state order (32),
    the thrusts ``f`` [N] as input) at the equilibrium ``(x_bar, f_bar)`` of (27) with ``jax.jacfwd``, then the
    states of ``layout`` ((36) where the yaw is removed) and the motors (42)-(43) of time constants ``tau_mot``
    [s]."""
    A = jax.jacfwd(dynamics, argnums=0)(x_bar, f_bar)
    B = jax.jacfwd(dynamics, argnums=1)(x_bar, f_bar)
    order = np.array(layout.body)
    A_c, B_c = motor_augment(A[order][:, order], B[order], tau_mot)
    return LinearModel(A, B, A[9:12, 9:12], B[9:12], A_c, B_c)


def lqr_weights(layout: StateLayout, position=1.0, roll_pitch=10.0, input=1.0, others=0.0, yaw=1.0,
                dtype=jnp.float64):
    """Section 4's diagonal LQR costs of (44) in the order of ``layout``: ``position`` [m^-2 s^-1] on s^C,
    ``roll_pitch`` and (if kept) ``yaw`` [rad^-2 s^-1], ``others`` on the remaining states, and ``input`` on every
    thrust [N^-2 s^-1]. Returns ``(Q (n x n), R (N x N))``."""
    position, roll_pitch, input, others, yaw = (jnp.asarray(w, dtype) for w in (position, roll_pitch, input, others,
                                                                                 yaw))  # traced float64 weights too
    q = jnp.full(layout.n, others, dtype).at[0:3].set(position).at[6:8].set(roll_pitch)
    if layout.keep_yaw:
        q = q.at[8].set(yaw)
    return jnp.diag(q), input * jnp.eye(layout.n_rotors, dtype=dtype)
