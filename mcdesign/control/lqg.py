"""Closed-form probability of input saturation through a steady-state Kalman filter + discrete LQR loop, (46)-(54)
of the Monospinner paper, for any continuous pair ``(A_c (n x n), B_c (n x N))`` with N inputs (thrusts) and a
given measurement matrix.

* (46) ZOH discretization ``A_d, B_d`` of ``(A_c, B_c)`` at the control period ``dt`` [s];
* (47)-(48) measurements ``z = C_d x + w_meas`` with ``C_d`` (m x n) the rows of the identity that the caller
  names (:func:`measurement_matrix`) and ``w_meas ~ N(0, diag(sigma_meas^2))``;
* (49) steady-state Kalman filter gain ``K_f`` (n x m) for the process noise ``sigma_act^2 B_d B_d^T``
  (independent actuator noise on every input), plus an optional extra process noise on the body rates, a
  robustness knob of the filter's model (default 0), and the measurement noise ``diag(sigma_meas^2)``;
* (50) ``u_true = -K_d x_hat + w_act`` (N,) with the discrete LQR gain ``K_d`` (N x n) for the Q and R of (44);
* (51)-(53) the extended system in ``x_tilde = (x, x_hat)``, ``w_tilde[k] = (w_meas[k+1], w_act[k])``. Eq. (52)
  as printed feeds the estimator the *true* input ``B_d w_act`` (``estimator_input="true"``); physically the
  estimator knows only the command, which replaces ``B_d`` by ``K_f C_d B_d`` in the ``w_act`` columns
  (``estimator_input="command"``);
* (54a) the discrete Lyapunov equation for ``P_x_tilde``, (54b) the covariance of the input
  ``Cov(u_true) = C P C^T + D P_w D^T`` (N x N);
* per input ``i`` the Gaussian probabilities per control step ``P(f_bar_i + u_i > f_max,i)``,
  ``P(f_bar_i + u_i < 0)`` and of leaving ``[0, f_max,i]`` (their sum), as log10 (through ``log_ndtr``, so 1e-45
  is still a number);
* for the vehicle, the probability that *any* working input leaves its range in a control step. The ``u_i`` are
  jointly Gaussian and correlated (one controller drives them all), so their joint law gives no closed form; the
  bounds that hold for every joint law are reported: the union (Boole) bound ``P(any) <= sum_i P_i``
  (``log10_p_any``) and ``P(any) >= max_i P_i`` (``log10_p_any_lower``). With one input both are ``P_leave``.

Inputs that are not working (``active_i = 0``, a failed rotor) have no thrust to saturate: their entries are NaN
and they are left out of ``any``.

Everything is a pure JAX function that jits, vmaps over designs and differentiates (implicitly through the
Riccati and Lyapunov solves), in float32 or float64 (the dtype of ``A_c``). The model packages call these with
their state layouts: :mod:`mcdesign.monospinner.saturation` (one rotor, state order (58)) and
:mod:`mcdesign.multicopter.saturation` (N rotors).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.scipy.special import log_ndtr

from mcdesign.control.discretize import discretize_zoh
from mcdesign.control.riccati import dare, dlyap

__all__ = ["measurement_matrix", "DiscreteController", "discrete_controller", "extended_system", "SaturationResult",
           "saturation_probability", "spectral_radius"]

_LN10 = float(np.log(10.0))


def measurement_matrix(measured: tuple[int, ...], n: int, dtype=jnp.float64):
    """(48): ``C_d`` (m x n), the rows ``measured`` (static indices into the state) of the n x n identity."""
    return jnp.eye(n, dtype=dtype)[jnp.array(measured)]


class DiscreteController(NamedTuple):
    """The nominal discrete controller of (46)-(50) (n states, N inputs, m measurements)."""

    A_d: jax.Array  # (n, n)
    B_d: jax.Array  # (n, N)
    C_d: jax.Array  # (m, n)
    K_d: jax.Array  # (N, n) discrete LQR gain, u = -K_d x_hat
    K_f: jax.Array  # (n, m) Kalman filter gain of (49)
    ok: jax.Array  # bool: both Riccati solves converged


def discrete_controller(A_c, B_c, dt, Q, R, C_d, rates: tuple[int, ...], meas_std, act_std, extra_rate_noise=0.0,
                        *, iterations: int | None = None) -> DiscreteController:
    """(46), (49), (50) at period ``dt`` [s] for the LQR weights ``Q`` (n x n), ``R`` (N x N) of (44).

    ``C_d`` (m x n) from :func:`measurement_matrix`; ``rates`` the (static) state indices of the body rates
    ``(p, q, r)`` [rad/s] that the extra process noise ``extra_rate_noise`` [rad/s] drives; ``meas_std`` (m,)
    the measurement standard deviations in the units of the measured states; ``act_std`` [N] the actuator noise
    of every input. ``iterations``: the doubling steps of both Riccati solves (:func:`mcdesign.control.dare`;
    None: its default)."""
    dtype = A_c.dtype
    n, N = B_c.shape
    A_d, B_d = discretize_zoh(A_c, B_c, dt)
    _, _, K_d, info_lqr = dare(A_d, B_d, Q, R, return_info=True, iterations=iterations)
    # Kalman filter: process noise G w with G = [B_d, E_rates], Var(w) = diag(act^2 (N), extra^2 (3)).
    k = len(rates)
    E_rates = jnp.zeros((n, k), dtype).at[jnp.array(rates), jnp.arange(k)].set(1.0)
    G = jnp.concatenate([B_d, E_rates], axis=1)
    QN = jnp.diag(jnp.concatenate([jnp.full(N, act_std, dtype) ** 2, jnp.full(k, extra_rate_noise, dtype) ** 2]))
    RN = jnp.diag(jnp.asarray(meas_std, dtype) ** 2)
    P, _, _, info_kf = dare(A_d.T, C_d.T, G @ QN @ G.T, RN, return_info=True, iterations=iterations)
    PCt = P @ C_d.T
    K_f = jnp.linalg.solve(C_d @ PCt + RN, PCt.T).T
    return DiscreteController(A_d, B_d, C_d, K_d, K_f, info_lqr.converged & info_kf.converged)


def extended_system(dc: DiscreteController, estimator_input: str = "true"):
    """(51)-(53): ``(A_tilde (2n x 2n), B_tilde (2n x (m + N)), C_tilde (N x 2n), D_tilde (N x (m + N)))`` for
    ``x_tilde = (x, x_hat)``, ``w_tilde = (w_meas (m), w_act (N))``."""
    A, B, C, Kd, Kf = dc.A_d, dc.B_d, dc.C_d, dc.K_d, dc.K_f
    dtype = A.dtype
    n, N = B.shape
    m = C.shape[0]
    I = jnp.eye(n, dtype=dtype)
    BK = B @ Kd
    At = jnp.block([[A, -BK], [Kf @ C @ A, (I - Kf @ C) @ A - BK]])
    if estimator_input == "true":
        b_est = B  # (52) as printed
    elif estimator_input == "command":
        b_est = Kf @ (C @ B)
    else:
        raise ValueError(f"estimator_input must be 'true' or 'command', got {estimator_input!r}")
    Bt = jnp.block([[jnp.zeros((n, m), dtype), B], [Kf, b_est]])
    Ct = jnp.concatenate([jnp.zeros((N, n), dtype), -Kd], axis=1)
    Dt = jnp.concatenate([jnp.zeros((N, m), dtype), jnp.eye(N, dtype=dtype)], axis=1)
    return At, Bt, Ct, Dt


def spectral_radius(A, squarings: int = 24):
    """Spectral radius by Gelfand's formula on repeated normalized squarings (no eigenvalues, so it runs on
    GPUs, where JAX has no nonsymmetric eig): ``rho = lim ||A^(2^k)||^(2^-k)``; with 24 squarings
    (``A^16777216``) the Frobenius-norm bias is below ``(n cond)^(2^-24)``, i.e. about 1e-6 relative."""
    def body(carry, _):
        M, logr, w = carry
        nrm = jnp.linalg.norm(M)
        nrm = jnp.maximum(nrm, jnp.finfo(M.dtype).tiny)
        M = M / nrm
        return (M @ M, logr + w * jnp.log(nrm), 0.5 * w), None

    (M, logr, w), _ = jax.lax.scan(body, (A, jnp.zeros((), A.dtype), jnp.ones((), A.dtype)), None, length=squarings)
    return jnp.exp(logr + w * jnp.log(jnp.maximum(jnp.linalg.norm(M), jnp.finfo(A.dtype).tiny)))


class SaturationResult(NamedTuple):
    cov_u: jax.Array  # (N, N) covariance of u_true [N^2]
    std_u: jax.Array  # (N,) [N]
    log10_p_sat: jax.Array  # (N,) log10 P(f_bar_i + u_i > f_max,i) per control step
    log10_p_below_zero: jax.Array  # (N,) log10 P(f_bar_i + u_i < 0)
    log10_p_leave: jax.Array  # (N,) log10 P(f_bar_i + u_i outside [0, f_max,i])
    log10_p_any: jax.Array  # () log10 of the union bound sum_i P_leave,i over the working inputs
    log10_p_any_lower: jax.Array  # () log10 max_i P_leave,i (a lower bound of P(any))
    spectral_radius: jax.Array  # of A_tilde
    ok: jax.Array  # Riccati and Lyapunov solves converged, every working input has a finite, positive std


def saturation_probability(dc: DiscreteController, f_bar, max_thrust, active, meas_std, act_std,
                           estimator_input: str = "true", *, iterations: int | None = None) -> SaturationResult:
    """(51)-(54) and the Gaussian tails for the controller ``dc`` of :func:`discrete_controller` (vmap over
    designs): ``f_bar``, ``max_thrust`` [N] and ``active`` (1 working, 0 failed) per input, ``meas_std`` and
    ``act_std`` the noise ``dc`` was designed for. ``iterations``: the doubling steps of the Stein solve (54a)
    (:func:`mcdesign.control.dlyap`; None: its default). The converged Stein solve implies a stable loop; the
    spectral radius of ``A_tilde`` is reported next to it."""
    At, Bt, Ct, Dt = extended_system(dc, estimator_input)
    dtype = At.dtype
    n, N = dc.B_d.shape
    meas = jnp.asarray(meas_std, dtype)
    Pw = jnp.diag(jnp.concatenate([meas ** 2, jnp.full(N, act_std, dtype) ** 2]))
    # (54a) in the coordinates (x, e = x - x_hat), congruent by T = [[I, 0], [I, -I]] = T^-1: there A_tilde is
    # block upper triangular, [[A_d - B_d K_d, B_d K_d], [0, (I - K_f C_d) A_d]], so P_x_tilde takes three
    # n-dimensional Stein solves (e, then the x-e block, then x) instead of one in 2n dimensions.
    F11, F12, F22 = dc.A_d - dc.B_d @ dc.K_d, dc.B_d @ dc.K_d, dc.A_d - dc.K_f @ (dc.C_d @ dc.A_d)
    Bx, Be = Bt[:n], Bt[:n] - Bt[n:]
    Cx, Ce = Ct[:, :n] + Ct[:, n:], -Ct[:, n:]
    Pee, i_ee = dlyap(F22, Be @ Pw @ Be.T, return_info=True, iterations=iterations)
    Pxe, i_xe = dlyap(F11, F12 @ Pee @ F22.T + Bx @ Pw @ Be.T, B=F22, return_info=True, iterations=iterations)
    cross = F11 @ Pxe @ F12.T
    Pxx, i_xx = dlyap(F11, cross + cross.T + F12 @ Pee @ F12.T + Bx @ Pw @ Bx.T, return_info=True,
                      iterations=iterations)
    CPxe = Cx @ Pxe @ Ce.T
    cov = Cx @ Pxx @ Cx.T + CPxe + CPxe.T + Ce @ Pee @ Ce.T + Dt @ Pw @ Dt.T
    std = jnp.sqrt(jnp.maximum(jnp.diag(cov), 0.0))
    working = active > 0
    converged = i_ee.converged & i_xe.converged & i_xx.converged
    ok = dc.ok & converged & jnp.all(jnp.isfinite(std)) & jnp.all(jnp.where(working, std > 0, True))
    safe = jnp.where(ok & (std > 0), std, 1.0)
    lp_sat = log_ndtr(-(max_thrust - f_bar) / safe) / _LN10
    lp_neg = log_ndtr(-f_bar / safe) / _LN10
    lp_leave = jnp.logaddexp(lp_sat * _LN10, lp_neg * _LN10) / _LN10
    nan = jnp.asarray(jnp.nan, dtype)
    per = lambda a: jnp.where(ok & working, a, nan)  # noqa: E731
    ninf = jnp.asarray(-jnp.inf, dtype)
    lp_any = jax.scipy.special.logsumexp(jnp.where(working, lp_leave * _LN10, ninf)) / _LN10
    lp_low = jnp.max(jnp.where(working, lp_leave, ninf))
    rho = spectral_radius(At)
    return SaturationResult(jnp.where(ok, cov, nan), per(std), per(lp_sat), per(lp_neg), per(lp_leave),
                            jnp.where(ok, lp_any, nan), jnp.where(ok, lp_low, nan), rho, ok)
