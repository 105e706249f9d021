"""Algebraic Riccati and Stein (discrete Lyapunov) equations in pure JAX.

Every solver here

* runs a fixed budget of doubling steps (derived below) and leaves early once every lane of the batch has
  converged: a lane stops at the first step after which its doubled matrix is below ``eps (1 + ||M_0||)``
  (so every further update would be below rounding, ``O(eps^2)`` relative) and is frozen there, so that a
  lane's result does not depend on the other lanes of its batch, and a batch never runs more than the budget;
* is written for a single system and vectorized over arbitrary leading batch axes with
  ``jnp.vectorize`` (inputs broadcast against each other like NumPy gufuncs);
* follows the input dtype (float32 or float64);
* is differentiated *implicitly*: the tangent of the solution solves a linear Stein / Lyapunov
  equation built from the (converged) solution, never by differentiating through the iterations
  (``jax.custom_jvp`` + ``lax.custom_linear_solve``, so forward and reverse mode both work);
* reports failure instead of returning a wrong answer: if the input is not stabilizable/detectable
  (or the fixed iteration budget was not enough) the solution is NaN-filled for that batch element and,
  with ``return_info=True``, :class:`SolveInfo` says ``converged=False``.

Conventions are python-control's (``control.care``, ``control.dare``, ``control.dlyap``).

Iteration count
---------------
All three solvers are *doubling* methods: after ``k`` steps the error behaves like ``rho ** (2 ** k)``
where ``rho < 1`` is the spectral radius of the relevant stable matrix (the closed loop for the Riccati
equations, ``A`` itself for ``dlyap``, the Cayley-transformed closed loop for ``care``). Reaching
``rho ** (2 ** k) <= eps`` needs ``2 ** k >= ln(1/eps) / (1 - rho)``. The default count is

* float64: 30 steps -> every ``1 - rho >= 36.0 / 2**30 ~= 3.4e-8`` converges to working precision
  (e.g. rho = 0.9995, a 0.5 rad/s pole sampled at 1 kHz, needs only 17 steps; rho = 1 - 1e-7 needs 29);
* float32: 24 steps -> ``1 - rho >= 16.6 / 2**24 ~= 1e-6``, which is already at the resolution with
  which float32 can represent a pole next to the unit circle (rounding A perturbs its eigenvalues by
  ``~n * eps32 ~ 1e-6``), so more steps would not buy accuracy.

The count does not depend on the state dimension: the rate depends only on ``rho``; the size only
changes the per-step cost (a handful of n x n products and one n x n LU). The count is a budget: a lane
whose doubled matrix has reached ``eps (1 + ||M_0||)`` (one step after its update fell below ``eps``
relative) stops there, and a batch stops with its slowest lane (``jax.vmap`` of a ``lax.while_loop``
freezes the lanes that are done). A lane that never contracts (not stabilizable, or the budget too small)
runs the whole budget and is reported as not converged. ``iterations=`` overrides the budget.
"""

from __future__ import annotations

from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax import lax
from jaxtyping import Array, Bool, Float, Int

__all__ = ["SolveInfo", "care", "dare", "dlyap", "lyap", "default_iterations"]


class SolveInfo(NamedTuple):
    """Diagnostics of a (batched) solve; every field has the batch shape of the solution.

    converged:  True where the doubling iteration contracted (the relevant closed loop is stable),
                the solution is finite and the relative residual is below tolerance.
    residual:   relative residual ``||F(X)||_F / (sum of the Frobenius norms of the terms of F)``.
    iterations: first doubling step after which the relative update was below ~eps (the loop runs until
                every lane of the batch is one step or so past that, or the budget is spent).
    """

    converged: Bool[Array, "*batch"]
    residual: Float[Array, "*batch"]
    iterations: Int[Array, "*batch"]


# ----------------------------------------------------------------------------------------------------
# helpers
# ----------------------------------------------------------------------------------------------------


def default_iterations(dtype) -> int:
    """The doubling-step budget for ``dtype`` (see the module docstring for the derivation)."""
    return 30 if jnp.finfo(dtype).bits >= 64 else 24


def float_dtype(*xs):
    return jnp.result_type(*[x for x in xs if x is not None], float)


def _tols(dtype, n):
    eps = float(jnp.finfo(dtype).eps)
    # doubling contraction: ||A_K|| <= sqrt(eps) means the neglected term is O(eps) relative.
    tol_a = eps**0.5
    # relative residual: a backward-stable-quality solve sits at ~n*eps; allow a margin, but not more
    # than sqrt(eps) (float32: 3.4e-4), since the forward error is the residual times the condition number.
    tol_r = min(eps**0.5, 1e3 * n * eps) if eps < 1e-10 else eps**0.5
    return tol_a, tol_r


def _sym(X):
    return 0.5 * (X + X.T)


def _fro(X):
    return jnp.sqrt(jnp.sum(X * X))


def _T(X):
    return jnp.swapaxes(X, -1, -2)


def _solve(M, Y):
    """``M^-1 Y`` (LAPACK / cuSOLVER LU with partial pivoting; differentiable)."""
    return jnp.linalg.solve(M, Y)


def _logabsdet(M):
    return jnp.linalg.slogdet(M)[1]


def _inv(M):
    return _solve(M, jnp.eye(M.shape[-1], dtype=M.dtype))


# ----------------------------------------------------------------------------------------------------
# Smith doubling for the Stein equation  X = F X F^T + W   (linear in W)
# ----------------------------------------------------------------------------------------------------


def _doubling(body, init, iters, size=None):
    """Run ``body`` (one doubling step of a carry whose first entry is the doubled matrix ``M_k``) at most
    ``iters`` times, stopping once ``size(carry) <= eps (1 + size(init))`` (see the module docstring;
    ``size`` defaults to ``||M_k||_F``). Returns the final carry and the number of steps taken."""
    size = size or (lambda c: _fro(c[0]))
    thr = jnp.finfo(init[0].dtype).eps * (1.0 + lax.stop_gradient(size(init)))

    def cond(c):
        k, carry = c
        return (k < iters) & (size(carry) > thr)

    def step(c):
        k, carry = c
        return k + 1, body(k, carry)

    k, carry = lax.while_loop(cond, step, (jnp.array(0, jnp.int32), init))
    return carry, k


def _smith(F, W, iters, G=None):
    """Return ``X = sum_{j < 2**k} F^j W G^jT`` (``G`` defaults to ``F``), the size of the doubled matrices
    ``max(||F^(2**k)||_F, ||G^(2**k)||_F)`` and the ``k <= iters`` doubling steps :func:`_doubling` takes. W
    need not be symmetric or square (F n x n, G m x m, W n x m); X is linear in W (the step count depends on
    F and G only)."""
    if G is None:
        def body(_, c):
            Fk, Xk = c
            return Fk @ Fk, Xk + Fk @ Xk @ Fk.T

        (Fk, X), k = _doubling(body, (F, W), iters)
        return X, _fro(Fk), k

    def pair(_, c):
        Fk, Gk, Xk = c
        return Fk @ Fk, Gk @ Gk, Xk + Fk @ Xk @ Gk.T

    size = lambda c: jnp.maximum(_fro(c[0]), _fro(c[1]))  # noqa: E731
    (Fk, Gk, X), k = _doubling(pair, (F, G, W), iters, size)
    return X, size((Fk, Gk)), k


def _stein_solve(F, W, iters, G=None):
    """Solve ``X - F X G^T = W`` for X (``G`` defaults to ``F``), linear in W, with the exact adjoint for
    reverse mode (the transposed operator is ``Y -> Y - F^T Y G``)."""
    Gm = F if G is None else G

    def matvec(X):
        return X - F @ X @ Gm.T

    def solve(_, b):
        return _smith(F, b, iters, G)[0]

    def transpose_solve(_, b):
        return _smith(F.T, b, iters, None if G is None else G.T)[0]

    return lax.custom_linear_solve(matvec, W, solve, transpose_solve)


def _lyap_cayley(Acl, gamma):
    """Cayley data for ``Acl^T Y + Y Acl + W = 0``  <=>  ``Y = Fd^T Y Fd + 2g N^-T W N^-1``.

    N = g I - Acl, Fd = 2 g N^-1 - I; for stable Acl and g > 0, N is invertible and rho(Fd) < 1.
    """
    n = Acl.shape[-1]
    eye = jnp.eye(n, dtype=Acl.dtype)
    N = gamma * eye - Acl
    Ninv = _inv(N)
    Fd = 2.0 * gamma * Ninv - eye
    return Fd, Ninv


def _clyap_solve(Acl, W, iters, gamma=None):
    """Solve ``Acl^T Y + Y Acl + W = 0`` (Acl Hurwitz) for Y, linear in W, with exact adjoint."""
    n = Acl.shape[-1]
    # shift = geometric mean of |eig(Acl)| (= |det Acl|^(1/n)): puts the Cayley images of the closed-loop
    # poles as far inside the unit disc as a single shift can. (care passes the shift it already has.)
    if gamma is None:
        logdet = _logabsdet(Acl)
        gamma = jnp.exp(logdet / n)
    fallback = _fro(Acl) / jnp.sqrt(n) + jnp.finfo(Acl.dtype).tiny
    gamma = jnp.where(jnp.isfinite(gamma) & (gamma > 0), gamma, fallback)
    Fd, Ninv = _lyap_cayley(Acl, gamma)
    # transposed operator: Z -> -(Acl Z + Z Acl^T): same thing with Acl^T.
    FdT, NinvT = Fd.T, Ninv.T

    def matvec(Y):
        return -(Acl.T @ Y + Y @ Acl)

    def solve(_, b):
        return _smith(Fd.T, 2.0 * gamma * (Ninv.T @ b @ Ninv), iters)[0]

    def transpose_solve(_, b):
        return _smith(FdT.T, 2.0 * gamma * (NinvT.T @ b @ NinvT), iters)[0]

    return lax.custom_linear_solve(matvec, W, solve, transpose_solve)


# ----------------------------------------------------------------------------------------------------
# dlyap
# ----------------------------------------------------------------------------------------------------


@partial(jax.custom_jvp, nondiff_argnums=(0,))
def _dlyap_x(iters, A, Q, B):
    X, fnorm, k = _smith(A, Q, iters, B)
    return X, jnp.stack([fnorm, k.astype(A.dtype)])


@_dlyap_x.defjvp
def _dlyap_x_jvp(iters, primals, tangents):
    A, Q, B = primals
    dA, dQ, dB = tangents
    X, aux = _dlyap_x(iters, A, Q, B)
    if B is None:
        W = dA @ X @ A.T + A @ X @ dA.T + dQ
    else:
        W = dA @ X @ B.T + A @ X @ dB.T + dQ
    dX = _stein_solve(A, W, iters, B)
    return (X, aux), (dX, jnp.zeros_like(aux))


def _dlyap_single(A, Q, B, iters):
    tol_a, tol_r = _tols(A.dtype, A.shape[-1])
    X, aux = _dlyap_x(iters, A, Q, B)
    AXB = A @ X @ (A if B is None else B).T
    res = _fro(AXB - X + Q) / (_fro(AXB) + _fro(X) + _fro(Q) + jnp.finfo(A.dtype).tiny)
    res = lax.stop_gradient(res)
    scale = 1.0 + (_fro(A) if B is None else jnp.maximum(_fro(A), _fro(B)))
    conv = jnp.all(jnp.isfinite(X)) & (lax.stop_gradient(aux[0]) <= tol_a * scale) & (res <= tol_r)
    X = jnp.where(conv, X, jnp.nan)
    return X, conv, res, aux[1].astype(jnp.int32)


def dlyap(
    A: Float[Array, "*batch n n"],
    Q: Float[Array, "*batch n m"],
    *,
    B: Float[Array, "*batch m m"] | None = None,
    return_info: bool = False,
    iterations: int | None = None,
):
    """Solve the discrete Lyapunov (Stein) equation ``A X A^T - X + Q = 0`` (python-control's ``dlyap``), or
    with ``B`` the Stein-Sylvester equation ``A X B^T - X + Q = 0``.

    Args:
      A: ``(*batch, n, n)``, must be Schur stable (spectral radius < 1).
      Q: ``(*batch, n, n)`` (with ``B``: ``(*batch, n, m)``); need not be symmetric (without ``B``, X is
        symmetric iff Q is).
      B: ``(*batch, m, m)``, Schur stable; default: the Lyapunov case ``B = A``.
      return_info: also return a :class:`SolveInfo`.
      iterations: override the doubling budget (default :func:`default_iterations`).

    Returns:
      ``X`` of the shape of ``Q`` (broadcast batch of A, Q and B), or ``(X, info)``. Where A (or B) is not
      Schur stable (the series ``sum A^j Q B^jT`` does not converge) X is NaN and ``converged`` False;
      this solver does not handle the (rare, non-covariance) unstable-but-solvable case.

    Algorithm: Smith's doubling ``X <- X + A_k X A_k^T, A_k <- A_k^2``: after k steps X holds the first
    ``2**k`` terms of the series, so the error is ``O(rho(A) ** 2**(k+1))``; two n x n products per step,
    no factorization, trivially batched. A Bartels-Stewart (Schur) method would be more accurate for A
    with eigenvalues very close to the unit circle, but needs a Schur decomposition (CPU-only in JAX,
    sequential, not batch-friendly). The equation is linear, so the tangent is another dlyap:
    ``dX = dlyap(A, dA X B^T + A X dB^T + dQ, B=B)``. With ``B`` each step costs three products
    (``A_k^2``, ``B_k^2``, ``A_k X B_k^T``) of the two sizes.
    """
    dtype = float_dtype(A, Q, B)
    A = jnp.asarray(A, dtype)
    Q = jnp.asarray(Q, dtype)
    iters = default_iterations(dtype) if iterations is None else int(iterations)
    if B is None:
        fn = jnp.vectorize(lambda A, Q: _dlyap_single(A, Q, None, iters), signature="(n,n),(n,n)->(n,n),(),(),()")
        X, conv, res, it = fn(A, Q)
    else:
        fn = jnp.vectorize(partial(_dlyap_single, iters=iters), signature="(n,n),(n,m),(m,m)->(n,m),(),(),()")
        X, conv, res, it = fn(A, Q, jnp.asarray(B, dtype))
    if return_info:
        return X, SolveInfo(conv, res, it)
    return X


def lyap(
    A: Float[Array, "*batch n n"],
    Q: Float[Array, "*batch n n"],
    *,
    iterations: int | None = None,
):
    """Solve the continuous Lyapunov equation ``A X + X A^T + Q = 0`` for Hurwitz A (python-control's ``lyap``).

    Cayley transform with shift ``g = |det A|^(1/n)`` to a Stein equation, then Smith doubling; NaN where
    A is not Hurwitz (detected by the doubling not contracting). Differentiable w.r.t. Q (linear);
    used internally for the tangent of :func:`care`.
    """
    dtype = float_dtype(A, Q)
    A = jnp.asarray(A, dtype)
    Q = jnp.asarray(Q, dtype)
    iters = default_iterations(dtype) if iterations is None else int(iterations)

    def single(A, Q):
        X = _clyap_solve(A.T, Q, iters)  # A X + X A^T + Q = 0  <=> (A^T)^T X + X A^T + Q = 0
        tol_a, tol_r = _tols(A.dtype, A.shape[-1])
        res = _fro(A @ X + X @ A.T + Q) / (2 * _fro(A @ X) + _fro(Q) + jnp.finfo(A.dtype).tiny)
        ok = jnp.all(jnp.isfinite(X)) & (res <= tol_r) & jnp.all(jnp.real(jnp.linalg.eigvals(
            jnp.where(jnp.all(jnp.isfinite(A)), lax.stop_gradient(A), 0.0))) < 0)
        return jnp.where(ok, X, jnp.nan)

    return jnp.vectorize(single, signature="(n,n),(n,n)->(n,n)")(A, Q)


# ----------------------------------------------------------------------------------------------------
# structure-preserving doubling (SDA) for the symplectic pencil in standard form
#   [[A0, 0], [-H0, I]] - lambda [[I, G0], [0, A0^T]]
# H_k -> X (stabilizing solution of X = A0^T X (I + G0 X)^-1 A0 + H0), A_k -> 0 quadratically.
# ----------------------------------------------------------------------------------------------------


def _sda(A0, G0, H0, iters):
    n = A0.shape[-1]
    eye = jnp.eye(n, dtype=A0.dtype)
    thr = jnp.finfo(A0.dtype).eps * 4

    def body(k, c):
        Ak, Gk, Hk, first = c
        W = eye + Gk @ Hk
        WAG = _solve(W, jnp.concatenate([Ak, Gk], axis=1))
        WA, WG = WAG[:, :n], WAG[:, n:]  # (I + G H)^-1 A, (I + G H)^-1 G
        dH = Ak.T @ Hk @ WA
        A1 = Ak @ WA
        G1 = _sym(Gk + Ak @ WG @ Ak.T)
        H1 = _sym(Hk + dH)
        small = _fro(dH) <= thr * _fro(H1)
        first = jnp.where((first < 0) & small, k + 1, first)
        return A1, G1, H1, first

    (Ak, Gk, Hk, first), steps = _doubling(body, (A0, _sym(G0), _sym(H0), jnp.array(-1, jnp.int32)), iters)
    first = jnp.where(first < 0, steps, first)
    return Hk, _fro(Ak), first


def _aux(anorm, first, dtype):
    return jnp.stack([anorm.astype(dtype), first.astype(dtype)])


def _refine_tol(dtype):
    """The relative residual above which a doubling solution gets Newton corrections: ``64 eps`` (a
    well-scaled SDA solution sits at a few eps and is left as it is)."""
    return 64.0 * float(jnp.finfo(dtype).eps)


def _refine(newton_step, residual, X, max_steps: int):
    """At most ``max_steps`` Newton corrections ``X <- newton_step(X)`` while ``residual(X)`` (relative) is
    above :func:`_refine_tol`. A ``lax.while_loop``: under ``jax.vmap`` a batch whose lanes all meet the
    tolerance skips the corrections, and a lane that meets it is frozen."""
    tol = _refine_tol(X.dtype)

    def cond(c):
        k, _, r = c
        return (k < max_steps) & (r > tol)

    def body(c):
        k, X, _ = c
        Xn = newton_step(X)
        return k + 1, Xn, residual(Xn)

    _, X, _ = lax.while_loop(cond, body, (jnp.array(0, jnp.int32), X, residual(X)))
    return X


# ----------------------------------------------------------------------------------------------------
# DARE
# ----------------------------------------------------------------------------------------------------


def _dare_reduce(A, B, Q, R, S):
    """Remove the cross term: returns (A~, G, H) with A~ = A - B R^-1 S^T, G = B R^-1 B^T, H = Q - S R^-1 S^T."""
    Rs = _sym(R)
    n = A.shape[-1]
    Y = _solve(Rs, jnp.concatenate([B.T, S.T], axis=1))  # (m, 2n)
    RinvBt, RinvSt = Y[:, :n], Y[:, n:]
    At = A - B @ RinvSt
    G = _sym(B @ RinvBt)
    H = _sym(_sym(Q) - S @ RinvSt)
    return At, G, H


@partial(jax.custom_jvp, nondiff_argnums=(0,))
def _dare_x(iters, A, B, Q, R, S):
    At, G, H = _dare_reduce(A, B, Q, R, S)
    X, anorm, first = _sda(At, G, H, iters)
    X = _refine(lambda X: _dare_newton_step(A, B, Q, R, S, X, iters),
                lambda X: _dare_residual(A, B, Q, R, S, X)[0], X, 1)
    return X, _aux(anorm, first, A.dtype)


def _dare_newton_step(A, B, Q, R, S, X, iters):
    """One Newton(-Hewer) correction: ``D - Acl^T D Acl = F(X)``, ``X <- X + D``.

    SDA is forward stable but not self-correcting; with badly scaled Q/R its relative residual can be
    ~1e-9 (float64). One Newton step on the original (not cross-term-reduced) equation, whose Stein
    solve reuses Smith doubling, brings it back to ~eps (measured: 3e-8 -> 6e-14 relative error); it is
    taken where the relative residual is above 64 eps (:func:`_refine`).
    """
    G = _dare_gain(A, B, R, S, X)
    Acl = A - B @ G
    Fx = A.T @ X @ A - X - (A.T @ X @ B + S) @ G + _sym(Q)
    D = _smith(Acl.T, _sym(Fx), iters)[0]
    Xn = _sym(X + D)
    return jnp.where(jnp.all(jnp.isfinite(Xn)), Xn, X)


def _dare_gain(A, B, R, S, X):
    Rt = _sym(R) + B.T @ X @ B
    return _solve(Rt, B.T @ X @ A + S.T)


def _dare_residual(A, B, Q, R, S, X):
    """The relative residual of the DARE at X (not differentiated) and the gain G of X."""
    G = _dare_gain(A, B, R, S, X)
    AXA = A.T @ X @ A
    cross = (A.T @ X @ B + S) @ G
    Fx = AXA - X - cross + _sym(Q)
    res = _fro(Fx) / (_fro(AXA) + _fro(X) + _fro(cross) + _fro(Q) + jnp.finfo(A.dtype).tiny)
    return lax.stop_gradient(res), G


@_dare_x.defjvp
def _dare_x_jvp(iters, primals, tangents):
    A, B, Q, R, S = primals
    dA, dB, dQ, dR, dS = tangents
    X, aux = _dare_x(iters, A, B, Q, R, S)
    G = _dare_gain(A, B, R, S, X)
    Acl = A - B @ G
    T1 = Acl.T @ X @ (dA - dB @ G) - dS @ G
    W = T1 + T1.T + G.T @ _sym(dR) @ G + _sym(dQ)
    dX = _stein_solve(Acl.T, W, iters)
    return (X, aux), (dX, jnp.zeros_like(aux))


def _eig_or_nan(M, ok):
    M = jnp.where(ok, M, jnp.zeros_like(M))
    L = jnp.linalg.eigvals(M)
    return jnp.where(ok, L, jnp.nan + 0j)


def _dare_single(A, B, Q, R, S, iters):
    n = A.shape[-1]
    tol_a, tol_r = _tols(A.dtype, n)
    X, aux = _dare_x(iters, A, B, Q, R, S)
    res, G = _dare_residual(A, B, Q, R, S, X)
    anorm = lax.stop_gradient(aux[0])
    conv = jnp.all(jnp.isfinite(X)) & jnp.all(jnp.isfinite(G)) & (anorm <= tol_a * (1.0 + _fro(A))) & (res <= tol_r)
    X = jnp.where(conv, X, jnp.nan)
    G = jnp.where(conv, G, jnp.nan)
    L = _eig_or_nan(A - B @ G, conv)
    return X, L, G, conv, res, aux[1].astype(jnp.int32)


_DARE_SIG = "(n,n),(n,m),(n,n),(m,m),(n,m)->(n,n),(n),(m,n),(),(),()"


def dare(
    A: Float[Array, "*batch n n"],
    B: Float[Array, "*batch n m"],
    Q: Float[Array, "*batch n n"],
    R: Float[Array, "*batch m m"],
    S: Float[Array, "*batch n m"] | None = None,
    *,
    return_info: bool = False,
    iterations: int | None = None,
):
    """Stabilizing solution of the discrete algebraic Riccati equation (python-control's ``dare``).

    Solves ``A^T X A - X - (A^T X B + S) (B^T X B + R)^-1 (B^T X A + S^T) + Q = 0``.

    Args:
      A: ``(*batch, n, n)``; B: ``(*batch, n, m)``; Q: ``(*batch, n, n)``; R: ``(*batch, m, m)``, invertible;
      S: ``(*batch, n, m)`` cross weight, default 0. Only the symmetric parts of Q and R are used.
      return_info: also return a :class:`SolveInfo`.
      iterations: override the doubling budget.

    Returns:
      ``(X, L, G)`` (+ ``info``): X ``(*batch, n, n)`` the stabilizing solution, L ``(*batch, n)`` complex
      closed-loop eigenvalues ``eig(A - B G)``, G ``(*batch, m, n)`` the gain
      ``(B^T X B + R)^-1 (B^T X A + S^T)``. Where no stabilizing solution was found (not stabilizable, an
      unobservable mode on the unit circle, ...) X, L, G are NaN and ``info.converged`` is False.

    Algorithm: the structure-preserving doubling algorithm (SDA, Chu/Fan/Lin 2005) on the symplectic
    pencil of the cross-term-free problem ``(A - B R^-1 S^T, B R^-1 B^T, Q - S R^-1 S^T)``. Each step
    costs one n x n LU and a few products (no 2n x 2n work, no eigen/Schur decomposition, which are
    sequential and CPU-only in JAX), converges quadratically at the rate ``rho(A - B G) ** 2**k``, does not
    need a stabilizing initial gain (unlike Newton-Hewer) and is insensitive to eigenvalues of A on or
    outside the unit circle. The tangent solves the Stein equation
    ``dX = Acl^T dX Acl + sym(Acl^T X (dA - dB G)) - sym(dS G) + G^T dR G + dQ``, ``Acl = A - B G``.
    """
    dtype = float_dtype(A, B, Q, R, S)
    A, B, Q, R = (jnp.asarray(x, dtype) for x in (A, B, Q, R))
    S = jnp.zeros((A.shape[-1], B.shape[-1]), dtype) if S is None else jnp.asarray(S, dtype)
    iters = default_iterations(dtype) if iterations is None else int(iterations)
    fn = jnp.vectorize(partial(_dare_single, iters=iters), signature=_DARE_SIG)
    X, L, G, conv, res, it = fn(A, B, Q, R, S)
    if return_info:
        return X, L, G, SolveInfo(conv, res, it)
    return X, L, G


# ----------------------------------------------------------------------------------------------------
# CARE
# ----------------------------------------------------------------------------------------------------


def _care_standard_form(At, G, H):
    """Cayley transform of the Hamiltonian ``M = [[A, -G], [-H, -A^T]]`` to SDA's standard symplectic form.

    With Z = (M - g I)^-1 and F = 2 g Z22 + I:  A0 = F^-T, G0 = -2g Z12 F^-1, H0 = -2g F^-1 Z21. The stable
    invariant subspace [I; X] of M (closed-loop eigenvalues mu) becomes the subspace of the pencil with
    eigenvalues (mu + g)/(mu - g), inside the unit disc. The shift g is chosen among three multiples of the
    geometric mean of |eig(M)| (|det M|^(1/2n), so the images of the closed-loop poles are centred in the
    disc), taking the candidate with the best-conditioned M - g I.
    """
    n = At.shape[-1]
    dtype = At.dtype
    M = jnp.block([[At, -G], [-H, -At.T]])
    eye2 = jnp.eye(2 * n, dtype=dtype)
    logdet = _logabsdet(M)
    gm = jnp.exp(logdet / (2 * n))
    fallback = _fro(M) / jnp.sqrt(2.0 * n) + 1.0
    gm = jnp.where(jnp.isfinite(gm) & (gm > jnp.finfo(dtype).tiny ** 0.5), gm, fallback)
    cands = gm * jnp.asarray([0.6180339887, 1.0, 1.6180339887 * 1.0137], dtype)
    Ms = M[None] - cands[:, None, None] * eye2[None]
    Zs = jax.vmap(_inv)(Ms)
    norm1 = lambda X: jnp.max(jnp.sum(jnp.abs(X), axis=-2), axis=-1)  # noqa: E731
    kappa = jax.vmap(norm1)(Ms) * jax.vmap(norm1)(Zs)
    kappa = jnp.where(jnp.isfinite(kappa), kappa, jnp.inf)
    j = jnp.argmin(kappa)
    gamma = cands[j]
    Z = Zs[j]
    Z12, Z21, Z22 = Z[:n, n:], Z[n:, :n], Z[n:, n:]
    eye = jnp.eye(n, dtype=dtype)
    F = 2.0 * gamma * Z22 + eye
    A0 = _inv(F.T)
    G0 = -2.0 * gamma * Z12 @ A0.T
    H0 = -2.0 * gamma * A0.T @ Z21
    return A0, G0, H0, gamma


_CARE_NEWTON_STEPS = 2


@partial(jax.custom_jvp, nondiff_argnums=(0,))
def _care_x(iters, A, B, Q, R, S):
    At, G, H = _dare_reduce(A, B, Q, R, S)  # same cross-term elimination as for the DARE
    # scalar balancing X = c X~: ||c G|| = ||H / c|| (better-conditioned Hamiltonian, same eigenvalues)
    c = jnp.sqrt((_fro(H) + jnp.finfo(A.dtype).tiny) / (_fro(G) + jnp.finfo(A.dtype).tiny))
    c = jnp.where(jnp.isfinite(c) & (c > 0), c, 1.0)
    A0, G0, H0, gamma = _care_standard_form(At, c * G, H / c)
    X, anorm, first = _sda(A0, G0, H0, iters)
    X = c * X
    # The Cayley step (an inverse of M - g I) loses accuracy for badly scaled Q/R (measured relative error
    # up to ~5e-6 before refinement, and its relative residual is no guide to that error); two Newton-Kleinman
    # steps bring it back to ~1e-14.
    X = lax.fori_loop(0, _CARE_NEWTON_STEPS, lambda _, X: _care_newton_step(A, B, Q, R, S, X, iters, gamma), X)
    return X, jnp.stack([anorm, first.astype(A.dtype), gamma])


def _care_newton_step(A, B, Q, R, S, X, iters, gamma):
    """One Newton-Kleinman correction ``Acl^T D + D Acl + F(X) = 0``, ``X <- X + D`` (see dare's)."""
    G = _care_gain(B, R, S, X)
    Acl = A - B @ G
    AX = A.T @ X
    Fx = AX + AX.T - (X @ B + S) @ G + _sym(Q)
    D = _clyap_solve(Acl, _sym(Fx), iters, gamma)
    Xn = _sym(X + D)
    return jnp.where(jnp.all(jnp.isfinite(Xn)), Xn, X)


def _care_gain(B, R, S, X):
    return _solve(_sym(R), B.T @ X + S.T)


def _care_residual(A, B, Q, R, S, X):
    """The relative residual of the CARE at X (not differentiated) and the gain G of X."""
    G = _care_gain(B, R, S, X)
    AX = A.T @ X
    cross = (X @ B + S) @ G
    Fx = AX + AX.T - cross + _sym(Q)
    res = _fro(Fx) / (2 * _fro(AX) + _fro(cross) + _fro(Q) + jnp.finfo(A.dtype).tiny)
    return lax.stop_gradient(res), G


@_care_x.defjvp
def _care_x_jvp(iters, primals, tangents):
    A, B, Q, R, S = primals
    dA, dB, dQ, dR, dS = tangents
    X, aux = _care_x(iters, A, B, Q, R, S)
    G = _care_gain(B, R, S, X)
    Acl = A - B @ G
    T1 = X @ (dA - dB @ G) - dS @ G
    W = T1 + T1.T + G.T @ _sym(dR) @ G + _sym(dQ)
    dX = _clyap_solve(Acl, W, iters, aux[2])
    return (X, aux), (dX, jnp.zeros_like(aux))


def _care_single(A, B, Q, R, S, iters):
    n = A.shape[-1]
    tol_a, tol_r = _tols(A.dtype, n)
    X, aux = _care_x(iters, A, B, Q, R, S)
    res, G = _care_residual(A, B, Q, R, S, X)
    anorm = lax.stop_gradient(aux[0])
    # A_K is the Cayley-transformed closed loop raised to 2**K (dimensionless): compare with 1.
    conv = jnp.all(jnp.isfinite(X)) & jnp.all(jnp.isfinite(G)) & (anorm <= tol_a) & (res <= tol_r)
    X = jnp.where(conv, X, jnp.nan)
    G = jnp.where(conv, G, jnp.nan)
    L = _eig_or_nan(A - B @ G, conv)
    return X, L, G, conv, res, aux[1].astype(jnp.int32)


def care(
    A: Float[Array, "*batch n n"],
    B: Float[Array, "*batch n m"],
    Q: Float[Array, "*batch n n"],
    R: Float[Array, "*batch m m"],
    S: Float[Array, "*batch n m"] | None = None,
    *,
    return_info: bool = False,
    iterations: int | None = None,
):
    """Stabilizing solution of the continuous algebraic Riccati equation (python-control's ``care``).

    Solves ``A^T X + X A - (X B + S) R^-1 (B^T X + S^T) + Q = 0``.

    Args:
      A: ``(*batch, n, n)``; B: ``(*batch, n, m)``; Q: ``(*batch, n, n)``; R: ``(*batch, m, m)``, invertible;
      S: ``(*batch, n, m)`` cross weight, default 0. Only the symmetric parts of Q and R are used.
      return_info: also return a :class:`SolveInfo`.
      iterations: override the doubling budget.

    Returns:
      ``(X, L, G)`` (+ ``info``): X ``(*batch, n, n)``, L ``(*batch, n)`` complex closed-loop eigenvalues
      ``eig(A - B G)``, G ``(*batch, m, n) = R^-1 (B^T X + S^T)``. NaN (and ``converged=False``) where no
      stabilizing solution was found.

    Algorithm: Cayley transform of the Hamiltonian to a symplectic pencil in standard form (one 2n x 2n
    inverse, shift chosen from |det M|), then the same SDA doubling as :func:`dare` (Chu/Fan/Lin/Wang's
    SDA for CAREs). Chosen over Newton-Kleinman (needs a stabilizing initial gain, and each step a full
    Lyapunov solve) and over the Hamiltonian matrix-sign iteration (2n x 2n inverses every step, and a
    final least-squares step that loses accuracy for ill-conditioned X). Eigenvalues of A on the imaginary
    axis are no problem: only the Hamiltonian, which has none when (A, B) is stabilizable and (Q, A)
    detectable, is transformed. The tangent solves the Lyapunov equation
    ``Acl^T dX + dX Acl + sym(X (dA - dB G)) - sym(dS G) + G^T dR G + dQ = 0`` (Cayley + Smith doubling).
    """
    dtype = float_dtype(A, B, Q, R, S)
    A, B, Q, R = (jnp.asarray(x, dtype) for x in (A, B, Q, R))
    S = jnp.zeros((A.shape[-1], B.shape[-1]), dtype) if S is None else jnp.asarray(S, dtype)
    iters = default_iterations(dtype) if iterations is None else int(iterations)
    fn = jnp.vectorize(partial(_care_single, iters=iters), signature=_DARE_SIG)
    X, L, G, conv, res, it = fn(A, B, Q, R, S)
    if return_info:
        return X, L, G, SolveInfo(conv, res, it)
    return X, L, G
