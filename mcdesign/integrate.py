"""The one fixed-step integrator of the project: the classical Runge-Kutta 4 step, on any pytree state.

Every plant is integrated with it (the engine, the fused kernel's reference path and the hexarotor's ideal
continuous loop), so the discretization error is the same wherever a model runs.
"""

from __future__ import annotations

from typing import Callable, TypeVar

import jax

__all__ = ["rk4_step", "rk4"]

State = TypeVar("State")


def rk4_step(f: Callable[[State], State], x: State, dt) -> State:
    """One classical RK4 step of ``x_dot = f(x)`` over ``dt`` (s); ``x`` any pytree of arrays."""
    k1 = f(x)
    k2 = f(jax.tree.map(lambda a, b: a + 0.5 * dt * b, x, k1))
    k3 = f(jax.tree.map(lambda a, b: a + 0.5 * dt * b, x, k2))
    k4 = f(jax.tree.map(lambda a, b: a + dt * b, x, k3))
    return jax.tree.map(lambda a, b1, b2, b3, b4: a + dt / 6.0 * (b1 + 2 * b2 + 2 * b3 + b4), x, k1, k2, k3, k4)


def rk4(f: Callable[[State], State], x: State, dt, n_steps: int) -> State:
    """``n_steps`` RK4 steps of ``dt`` each (a ``fori_loop``: the step is traced once, never unrolled)."""
    return jax.lax.fori_loop(0, n_steps, lambda _, s: rk4_step(f, s, dt), x)
