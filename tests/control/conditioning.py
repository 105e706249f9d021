"""Condition estimates of the Riccati and Stein/Lyapunov equations (numpy/scipy), for tolerances of the form
``c * kappa * eps``.

Derivation (first-order perturbation theory; Kenney & Hewer 1990, Sun 1998). Let ``Omega`` be the linear operator
of the equation linearized at its solution X (the closed-loop Lyapunov operator):

* CARE ``A^T X + X A - X G X + Q = 0`` with ``G = B R^-1 B^T``: ``Omega(Z) = Acl^T Z + Z Acl``, ``Acl = A - G X``;
* DARE ``X = A^T X (I + G X)^-1 A + Q``: ``Omega(Z) = Z - Acl^T Z Acl``, ``Acl = (I + G X)^-1 A``;
* Stein ``X = A X A^T + Q``: ``Omega(Z) = Z - A Z A^T``.

A relative perturbation of size ``eps`` of each coefficient (what rounding in a backward-stable solver, or on
another CPU's instruction set, amounts to) changes the residual by at most ``eps * T`` with ``T`` the sum of the
norms of the equation's terms at X, so the relative forward error is at most about

    ||dX|| / ||X|| <= ||Omega^-1|| * T / ||X|| * eps = kappa * eps.

``T`` is ``||Q|| + 2 ||A|| ||X|| + ||G|| ||X||^2`` (CARE), ``||Q|| + 2 ||A|| ||Acl|| ||X|| + ||Acl||^2 ||G||
||X||^2`` (DARE) and ``||Q|| + 2 ||A||^2 ||X||`` (Stein), Frobenius norms. ``||Omega^-1||`` (the 2-norm on
vec(Z), i.e. the Frobenius-induced norm) is estimated by power iteration on ``Omega^-T Omega^-1``, each step two
Lyapunov/Stein solves by scipy's Bartels-Stewart: an estimate from below that is within a few percent after a
handful of steps for these sizes. A cross term S is folded in first (``A - B R^-1 S^T``, ``Q - S R^-1 S^T``).
"""

from __future__ import annotations

import numpy as np
import scipy.linalg as sl

EPS64 = float(np.finfo(np.float64).eps)


def _fro(X) -> float:
    return float(np.linalg.norm(X))


def _inverse_norm(solve, solve_adjoint, n: int, steps: int = 12) -> float:
    """Power-iteration estimate of ||Omega^-1||_2 on n x n matrices (``solve(W)`` = Omega^-1 W)."""
    Z = np.random.default_rng(0).standard_normal((n, n))
    Z /= _fro(Z)
    est = 0.0
    for _ in range(steps):
        Y = solve(Z)
        est = _fro(Y)
        Z = solve_adjoint(Y)
        Z /= _fro(Z)
    return est


def _fold_cross(A, B, Q, R, S):
    if S is None:
        return A, Q
    RiSt = np.linalg.solve(R, S.T)
    return A - B @ RiSt, Q - S @ RiSt


def care_condition(A, B, Q, R, X, S=None) -> float:
    """kappa of the CARE at its solution X (see the module docstring)."""
    A, Q = _fold_cross(A, B, Q, R, S)
    G = B @ np.linalg.solve(R, B.T)
    Acl = A - G @ X
    inv = _inverse_norm(lambda W: sl.solve_continuous_lyapunov(Acl.T, W),
                        lambda W: sl.solve_continuous_lyapunov(Acl, W), len(A))
    return inv * (_fro(Q) + 2 * _fro(A) * _fro(X) + _fro(G) * _fro(X) ** 2) / _fro(X)


def dare_condition(A, B, Q, R, X, S=None) -> float:
    """kappa of the DARE at its solution X (see the module docstring)."""
    A, Q = _fold_cross(A, B, Q, R, S)
    G = B @ np.linalg.solve(R, B.T)
    Acl = np.linalg.solve(np.eye(len(A)) + G @ X, A)
    inv = _inverse_norm(lambda W: sl.solve_discrete_lyapunov(Acl.T, W),
                        lambda W: sl.solve_discrete_lyapunov(Acl, W), len(A))
    a, acl = _fro(A), _fro(Acl)
    return inv * (_fro(Q) + 2 * a * acl * _fro(X) + acl**2 * _fro(G) * _fro(X) ** 2) / _fro(X)


def stein_condition(A, Q, X) -> float:
    """kappa of the Stein equation ``X = A X A^T + Q`` at its solution X (see the module docstring)."""
    inv = _inverse_norm(lambda W: sl.solve_discrete_lyapunov(A, W),
                        lambda W: sl.solve_discrete_lyapunov(A.T, W), len(A))
    return inv * (_fro(Q) + 2 * _fro(A) ** 2 * _fro(X)) / _fro(X)


def eigenvalue_conditions(M) -> tuple[np.ndarray, np.ndarray]:
    """Eigenvalues of M and their condition numbers ``1 / |y^H x|`` (unit left/right eigenvectors): a
    perturbation dM moves eigenvalue i by at most about ``cond_i * ||dM||``."""
    w, vl, vr = sl.eig(M, left=True, right=True)
    vl /= np.linalg.norm(vl, axis=0)
    vr /= np.linalg.norm(vr, axis=0)
    return w, 1.0 / np.maximum(np.abs(np.sum(vl.conj() * vr, axis=0)), 1e-300)
