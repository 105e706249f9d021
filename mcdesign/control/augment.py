"""First-order actuators in series with a linear system: the motor augmentation (42)-(43) of the Monospinner paper."""

from __future__ import annotations

import jax.numpy as jnp
from jaxtyping import Array, Float

__all__ = ["motor_augment"]


def motor_augment(A11: Float[Array, "n n"], B1: Float[Array, "n N"], tau_mot: Float[Array, " N"] | float):
    """(42)-(43) per input: append the actuator outputs ``delta f_i`` with ``f_i_dot = (f_com,i - f_i) / tau_mot,i``
    (``tau_mot`` [s], one per input or one for all). Returns ``A_c`` ((n + N) x (n + N)) and ``B_c`` ((n + N) x
    N), the commands ``delta f_com,i`` the new inputs."""
    n, N = B1.shape
    A_c = jnp.zeros((n + N, n + N), A11.dtype)
    idx = n + jnp.arange(N)
    A_c = A_c.at[:n, :n].set(A11).at[:n, n:].set(B1).at[idx, idx].set(-1.0 / tau_mot)
    B_c = jnp.zeros((n + N, N), A11.dtype).at[idx, jnp.arange(N)].set(1.0 / tau_mot)
    return A_c, B_c
