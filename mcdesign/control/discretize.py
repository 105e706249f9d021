"""Zero-order-hold discretization."""

from __future__ import annotations

import jax.numpy as jnp
from jax.scipy.linalg import expm
from jaxtyping import Array, Float

from mcdesign.control.riccati import float_dtype

__all__ = ["discretize_zoh"]


def _zoh_single(A, B, dt):
    n, m = B.shape
    M = jnp.zeros((n + m, n + m), A.dtype)
    M = M.at[:n, :n].set(A * dt).at[:n, n:].set(B * dt)
    E = expm(M)
    return E[:n, :n], E[:n, n:]


def discretize_zoh(
    A: Float[Array, "*batch n n"],
    B: Float[Array, "*batch n m"],
    dt: Float[Array, "*batch"] | float,
):
    """Exact zero-order-hold discretization ``(Ad, Bd) = (e^{A dt}, int_0^dt e^{A s} ds B)``.

    Computed as one matrix exponential ``expm([[A, B], [0, 0]] dt) = [[Ad, Bd], [0, I]]`` (scaling and
    squaring Pade, differentiable), which is what ``scipy.signal.cont2discrete(..., method="zoh")`` does.
    Batch axes of A, B and dt broadcast. Returns ``Ad (*batch, n, n)``, ``Bd (*batch, n, m)``.
    """
    dtype = float_dtype(A, B, dt)
    A = jnp.asarray(A, dtype)
    B = jnp.asarray(B, dtype)
    dt = jnp.asarray(dt, dtype)
    return jnp.vectorize(_zoh_single, signature="(n,n),(n,m),()->(n,n),(n,m)")(A, B, dt)
