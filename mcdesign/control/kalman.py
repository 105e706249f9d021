"""Steady-state discrete Kalman gains (predictor form = python-control's ``dlqe``, and filter form)."""

from __future__ import annotations

import jax.numpy as jnp
from jaxtyping import Array, Float

from mcdesign.control.riccati import dare, float_dtype

__all__ = ["dlqe", "kalman_filter_gain"]


def _T(X):
    return jnp.swapaxes(X, -1, -2)


def dlqe(
    A: Float[Array, "*batch n n"],
    G: Float[Array, "*batch n w"],
    C: Float[Array, "*batch p n"],
    QN: Float[Array, "*batch w w"],
    RN: Float[Array, "*batch p p"],
    NN: Float[Array, "*batch w p"] | None = None,
    *,
    return_info: bool = False,
    iterations: int | None = None,
):
    """Steady-state discrete Kalman predictor gain (python-control's ``dlqe``).

    System ``x[k+1] = A x[k] + B u[k] + G w[k]``, ``y[k] = C x[k] + v[k]``, ``E[w w^T] = QN``,
    ``E[v v^T] = RN``, ``E[w v^T] = NN`` (default 0; python-control itself does not implement NN).

    Returns ``(L, P, E)`` (+ ``SolveInfo``): the predictor gain L ``(*batch, n, p)`` of
    ``x_hat[k+1] = A x_hat[k] + B u[k] + L (y[k] - C x_hat[k])``, i.e.
    ``L = (A P C^T + G NN) (C P C^T + RN)^-1``; P ``(*batch, n, n)`` the a-priori (one-step predicted)
    error covariance, the stabilizing solution of the filter DARE
    ``A P A^T - P - (A P C^T + G NN)(C P C^T + RN)^-1 (C P A^T + NN^T G^T) + G QN G^T = 0``;
    E ``(*batch, n)`` the estimator poles ``eig(A - L C)``. NaN where (A, C) is not detectable or
    (A, G QN^1/2) not stabilizable on the unit circle. Computed as the dual DARE
    ``dare(A^T, C^T, G QN G^T, RN, G NN)`` (SDA doubling), exactly as python-control does.
    """
    dtype = float_dtype(A, G, C, QN, RN, NN)
    A, G, C, QN, RN = (jnp.asarray(x, dtype) for x in (A, G, C, QN, RN))
    Qx = G @ QN @ _T(G)
    S = None if NN is None else G @ jnp.asarray(NN, dtype)
    out = dare(_T(A), _T(C), Qx, RN, S, return_info=return_info, iterations=iterations)
    P, E, LT = out[:3]
    return (_T(LT), P, E) + tuple(out[3:])


def kalman_filter_gain(
    A: Float[Array, "*batch n n"],
    G: Float[Array, "*batch n w"],
    C: Float[Array, "*batch p n"],
    QN: Float[Array, "*batch w w"],
    RN: Float[Array, "*batch p p"],
    *,
    return_info: bool = False,
    iterations: int | None = None,
):
    """Steady-state Kalman gain in *filter* (measurement-update) form.

    Estimator (Monospinner paper eq. 49): ``x_hat[k] = (I - Kf C)(A x_hat[k-1] + B u[k-1]) + Kf z[k]``.

    Returns ``(Kf, P, E)`` (+ ``SolveInfo``): Kf ``(*batch, n, p) = P C^T (C P C^T + RN)^-1`` with P
    ``(*batch, n, n)`` the a-priori covariance (the same P as :func:`dlqe`; the a-posteriori covariance is
    ``(I - Kf C) P``), and E ``(*batch, n)`` the eigenvalues of the estimator error dynamics
    ``(I - Kf C) A`` (the same set as dlqe's ``eig(A - L C)``, since ``L = A Kf``). NaN where dlqe fails.
    """
    out = dlqe(A, G, C, QN, RN, return_info=return_info, iterations=iterations)
    P = out[1]
    dtype = P.dtype
    A = jnp.asarray(A, dtype)
    C = jnp.asarray(C, dtype)
    RN = jnp.asarray(RN, dtype)
    PCt = P @ _T(C)
    Sy = C @ PCt + 0.5 * (RN + _T(RN))
    # Kf = PCt Sy^-1  <=>  Sy^T Kf^T = PCt^T  (Sy symmetric)
    Kf = _T(jnp.linalg.solve(Sy, _T(PCt)))
    n = A.shape[-1]
    Fe = (jnp.eye(n, dtype=dtype) - Kf @ C) @ A
    ok = jnp.all(jnp.isfinite(Fe), axis=(-1, -2))
    E = jnp.linalg.eigvals(jnp.where(ok[..., None, None], Fe, 0.0))
    E = jnp.where(ok[..., None], E, jnp.nan + 0j)
    return (Kf, P, E) + tuple(out[3:])
