"""Linear-quadratic regulators (python-control's ``lqr`` / ``dlqr`` conventions) on top of :mod:`riccati`."""

from __future__ import annotations

from jaxtyping import Array, Float

from mcdesign.control.riccati import care, dare

__all__ = ["lqr", "dlqr"]


def lqr(
    A: Float[Array, "*batch n n"],
    B: Float[Array, "*batch n m"],
    Q: Float[Array, "*batch n n"],
    R: Float[Array, "*batch m m"],
    N: Float[Array, "*batch n m"] | None = None,
    *,
    return_info: bool = False,
    iterations: int | None = None,
):
    """Continuous-time LQR: minimize ``int x^T Q x + u^T R u + 2 x^T N u dt`` with ``u = -K x``.

    Returns ``(K, S, E)`` (+ :class:`~mcdesign.control.riccati.SolveInfo` with ``return_info=True``):
    K ``(*batch, m, n) = R^-1 (B^T S + N^T)``, S ``(*batch, n, n)`` the stabilizing CARE solution,
    E ``(*batch, n)`` complex closed-loop eigenvalues ``eig(A - B K)``. NaN where not stabilizable /
    detectable. Solver: :func:`~mcdesign.control.riccati.care` (Cayley transform + SDA doubling).
    """
    out = care(A, B, Q, R, N, return_info=return_info, iterations=iterations)
    X, L, G = out[:3]
    return (G, X, L) + tuple(out[3:])


def dlqr(
    A: Float[Array, "*batch n n"],
    B: Float[Array, "*batch n m"],
    Q: Float[Array, "*batch n n"],
    R: Float[Array, "*batch m m"],
    N: Float[Array, "*batch n m"] | None = None,
    *,
    return_info: bool = False,
    iterations: int | None = None,
):
    """Discrete-time LQR: minimize ``sum x^T Q x + u^T R u + 2 x^T N u`` with ``u[k] = -K x[k]``.

    Returns ``(K, S, E)`` (+ ``SolveInfo``): K ``(*batch, m, n) = (B^T S B + R)^-1 (B^T S A + N^T)``,
    S the stabilizing DARE solution, E ``eig(A - B K)``. NaN where not stabilizable / detectable.
    Solver: :func:`~mcdesign.control.riccati.dare` (SDA doubling).
    """
    out = dare(A, B, Q, R, N, return_info=return_info, iterations=iterations)
    X, L, G = out[:3]
    return (G, X, L) + tuple(out[3:])
