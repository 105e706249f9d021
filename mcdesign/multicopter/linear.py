"""Linear models about a relaxed hover: the twelve-state linearization (33) by automatic differentiation with the
N thrusts as inputs, the yaw-reduced system (36) where the vehicle spins, and the motor-augmented pair
``(A_c, B_c)`` of (42)-(43) with one motor state per rotor; the LQR weights of Section 4.

State orders (:class:`StateLayout`): (32) for the linearization; for ``(A_c, B_c)`` the order (58) followed by the
N thrusts, ``(s (3), v (3), phi, theta, p, q, r, f_1 .. f_N)``, or with the yaw kept (a hover that does not spin)
``(s (3), v (3), phi, theta, psi, p, q, r, f_1 .. f_N)``. Inputs: the thrust deviations ``u_i = f_i - f_bar_i``
for (33) and the command deviations ``u_i = f_com,i - f_bar_i`` for (43).

Where the vehicle spins the yaw ``psi`` (the angle between the C frame and the L frame that turns with the spin)
affects no other state (36) and, with one rotor, is never controllable (Section 3.2.1); it is removed, as
Section 3 does. A hover that does not spin keeps it: there the L frame stands still and a multicopter controls
its yaw with differential reaction torques.

A failed rotor's thrust column of ``B`` is zero. Its motor state stays in ``(A_c, B_c)`` as a decoupled first-order
lag driven by its own command: it changes no other state, so the controllability of the pair and the gains of
the working rotors are those of the vehicle without it, and every design of one rotor count has the same shapes.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from ..control.augment import motor_augment
from ..monospinner.linear import REDUCED, YAW
from .dynamics import DEFAULT_OPTIONS, ModelOptions, cl_dynamics_thrust_input
from .hover import Equilibrium
from .vehicle import MulticopterParams

__all__ = ["StateLayout", "LinearModel", "linearize", "motor_augment", "lqr_weights", "YAW", "REDUCED"]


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
    A: Float[Array, "12 12"]  # (33), state order (32)
    B: Float[Array, "12 N"]
    A_S_C: Float[Array, "3 3"]  # linearized Euler equation (2) in the C frame
    B_S_C: Float[Array, "3 N"]
    A_c: Float[Array, "n n"]  # (43), order of StateLayout
    B_c: Float[Array, "n N"]


def linearize(p: MulticopterParams, eq: Equilibrium, opts: ModelOptions = DEFAULT_OPTIONS, *,
              keep_yaw: bool = False) -> LinearModel:
    """Jacobians of (21), (23), (31), (2) at the equilibrium (27) with ``jax.jacfwd``, then (36) (unless
    ``keep_yaw``) and (43)."""
    f = lambda x, u: cl_dynamics_thrust_input(p, x, u, eq.R_CB, eq.omega, opts)  # noqa: E731
    A = jax.jacfwd(f, argnums=0)(eq.x, eq.f)
    B = jax.jacfwd(f, argnums=1)(eq.x, eq.f)
    order = np.array(StateLayout(eq.f.shape[-1], keep_yaw).body)
    A_c, B_c = motor_augment(A[order][:, order], B[order], p.motor_time_constant)
    return LinearModel(A, B, A[9:12, 9:12], B[9:12], A_c, B_c)


def lqr_weights(layout: StateLayout, position=1.0, roll_pitch=10.0, input=1.0, others=0.0, yaw=1.0,
                dtype=jnp.float64):
    """Section 4's diagonal LQR costs in the order of ``layout``: position [m^-2 s^-1], roll/pitch and (if kept)
    yaw [rad^-2 s^-1], the other states, and ``input`` on every thrust [N^-2 s^-1]. ``(Q (n x n), R (N x N))``;
    with one rotor and the yaw removed, :func:`mcdesign.monospinner.linear.lqr_weights`."""
    q = jnp.full(layout.n, others, dtype).at[0:3].set(position).at[6:8].set(roll_pitch)
    if layout.keep_yaw:
        q = q.at[8].set(yaw)
    return jnp.diag(q), input * jnp.eye(layout.n_rotors, dtype=dtype)
