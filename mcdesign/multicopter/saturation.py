"""Closed-form probability of input saturation through the Kalman filter + LQR loop, (46)-(54) of the Monospinner
paper with a vector input: one thrust per rotor.

For one nominal design (:class:`mcdesign.multicopter.analysis.NominalDesign`) at control period ``dt``:

* (46) ZOH discretization ``A_d, B_d`` of ``(A_c, B_c)`` (``B_d``: n x N);
* (47)-(48) measurements: every state but the velocity (:attr:`mcdesign.multicopter.linear.StateLayout.measured`);
* (49) steady-state Kalman filter gain ``K_f`` for the process noise ``sigma_act^2 B_d B_d^T`` (independent
  actuator noise on every rotor), plus an optional extra process noise on the body rates, and the measurement
  noise ``diag(sigma_meas^2)``;
* (50) ``u_true = -K_d x_hat + w_act`` (N,) with the discrete LQR gain ``K_d`` (N x n) for the Q and R of (44);
* (51)-(53) the extended system in ``x_tilde = (x, x_hat)``, ``w_tilde[k] = (w_meas[k+1], w_act[k])``, with the
  estimator fed the true input (52) as printed (``estimator_input="true"``) or the command (``"command"``);
* (54a) the discrete Lyapunov equation for ``P_x_tilde``, (54b) the covariance of the input
  ``Cov(u_true) = C P C^T + D P_w D^T`` (N x N);
* per rotor ``i`` the Gaussian probabilities per control step ``P(f_bar_i + u_i > f_max,i)``,
  ``P(f_bar_i + u_i < 0)`` and of leaving ``[0, f_max,i]`` (their sum), as log10 (through ``log_ndtr``);
* for the vehicle, the probability that *any* working rotor leaves its range in a control step. The ``u_i`` are
  jointly Gaussian and correlated (one controller drives them all), so their joint law gives no closed form; we
  report the bounds that hold for every joint law: the union (Boole) bound ``P(any) <= sum_i P_i``
  (``log10_p_any``, the number a design is judged by: conservative, and tight when the probabilities are small)
  and ``P(any) >= max_i P_i`` (``log10_p_any_lower``). The tests check both against a sampled estimate from the
  joint Gaussian of ``Cov(u_true)``.

Failed rotors have no thrust to saturate: their entries are NaN and they are left out of ``any``. With one rotor
every number is that of :func:`mcdesign.monospinner.saturation.saturation`.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.scipy.special import log_ndtr

from ..control import dare, discretize_zoh, dlyap
from ..monospinner.saturation import spectral_radius
from .linear import StateLayout, lqr_weights

__all__ = ["DiscreteController", "discrete_controller", "measurement_matrix", "measurement_std", "SaturationResult",
           "extended_system", "saturation", "DOUBLING_STEPS"]

_LN10 = float(np.log(10.0))

#: Doubling steps of the discrete Riccati (:func:`mcdesign.control.dare`) and Stein (:func:`mcdesign.control.dlyap`)
#: solves (the solvers' default is 30): a closed loop of spectral radius ``rho`` needs ``2^k >= 36 / (1 - rho)``;
#: 22 steps cover ``1 - rho >= 8.6e-6`` per control step, i.e. poles faster than 0.004 rad/s at 500 Hz (the
#: quadrotor and Monospinner designs need 13-18, the most with an actuator noise of 1e-5 N). A design beyond that
#: is reported as not converged (``ok`` false, NaN probabilities), never with a wrong number.
DOUBLING_STEPS = 22


def measurement_matrix(layout: StateLayout, dtype=jnp.float64):
    """(48): ``C_d`` (m x n), the rows of :attr:`StateLayout.measured`."""
    return jnp.eye(layout.n, dtype=dtype)[jnp.array(layout.measured)]


def measurement_std(layout: StateLayout, meas9, dtype=jnp.float64):
    """The standard deviations of the measured states from the Monospinner's nine of (47)-(48) ``(s (3) [m],
    roll, pitch [rad], rates (3) [rad/s], thrust [N])``: the yaw (if kept) gets the roll's, every rotor's thrust
    the thrust's."""
    m = jnp.asarray(meas9, dtype)
    att = m[3:5] if not layout.keep_yaw else jnp.concatenate([m[3:5], m[3:4]])
    return jnp.concatenate([m[0:3], att, m[5:8], jnp.full(layout.n_rotors, m[8], dtype)])


class DiscreteController(NamedTuple):
    """The nominal discrete controller of (46)-(50)."""

    A_d: jax.Array  # (n, n)
    B_d: jax.Array  # (n, N)
    C_d: jax.Array  # (m, n)
    K_d: jax.Array  # (N, n) discrete LQR gain, u = -K_d x_hat
    K_f: jax.Array  # (n, m) Kalman filter gain of (49)
    ok: jax.Array  # both Riccati solves converged


def discrete_controller(layout: StateLayout, A_c, B_c, dt, costs: dict, meas_std, act_std,
                        extra_rate_noise=0.0) -> DiscreteController:
    """(46), (49), (50) at period ``dt`` [s]; ``meas_std`` (m,) from :func:`measurement_std`, ``act_std`` [N]."""
    dtype = A_c.dtype
    A_d, B_d = discretize_zoh(A_c, B_c, dt)
    C = measurement_matrix(layout, dtype)
    Q, R = lqr_weights(layout, **costs, dtype=dtype)
    _, _, Kd, ok_lqr = dare(A_d, B_d, Q, R, return_info=True, iterations=DOUBLING_STEPS)
    ok_lqr = ok_lqr.converged
    E_rates = jnp.zeros((layout.n, 3), dtype).at[jnp.array(layout.rates), jnp.arange(3)].set(1.0)
    G = jnp.concatenate([B_d, E_rates], axis=1)
    QN = jnp.diag(jnp.concatenate([jnp.full(layout.n_rotors, act_std, dtype) ** 2,
                                   jnp.full(3, extra_rate_noise, dtype) ** 2]))
    RN = jnp.diag(jnp.asarray(meas_std, dtype) ** 2)
    P, _, _, info = dare(A_d.T, C.T, G @ QN @ G.T, RN, return_info=True, iterations=DOUBLING_STEPS)
    PCt = P @ C.T
    Kf = jnp.linalg.solve(C @ PCt + RN, PCt.T).T
    return DiscreteController(A_d, B_d, C, Kd, Kf, ok_lqr & info.converged)


def extended_system(dc: DiscreteController, estimator_input: str = "true"):
    """(51)-(53): ``(A_tilde (2n x 2n), B_tilde (2n x (m + N)), C_tilde (N x 2n), D_tilde (N x (m + N)))``."""
    A, B, C, Kd, Kf = dc.A_d, dc.B_d, dc.C_d, dc.K_d, dc.K_f
    dtype = A.dtype
    n, N = B.shape
    m = C.shape[0]
    I = jnp.eye(n, dtype=dtype)
    BK = B @ Kd
    At = jnp.block([[A, -BK], [Kf @ C @ A, (I - Kf @ C) @ A - BK]])
    if estimator_input == "true":
        b_est = B
    elif estimator_input == "command":
        b_est = Kf @ (C @ B)
    else:
        raise ValueError(f"estimator_input must be 'true' or 'command', got {estimator_input!r}")
    Bt = jnp.block([[jnp.zeros((n, m), dtype), B], [Kf, b_est]])
    Ct = jnp.concatenate([jnp.zeros((N, n), dtype), -Kd], axis=1)
    Dt = jnp.concatenate([jnp.zeros((N, m), dtype), jnp.eye(N, dtype=dtype)], axis=1)
    return At, Bt, Ct, Dt


class SaturationResult(NamedTuple):
    cov_u: jax.Array  # (N, N) covariance of u_true [N^2]
    std_u: jax.Array  # (N,) [N]
    log10_p_sat: jax.Array  # (N,) log10 P(f_bar_i + u_i > f_max,i) per control step
    log10_p_below_zero: jax.Array  # (N,) log10 P(f_bar_i + u_i < 0)
    log10_p_leave: jax.Array  # (N,) log10 P(f_bar_i + u_i outside [0, f_max,i])
    log10_p_any: jax.Array  # () log10 of the union bound sum_i P_leave,i over the working rotors
    log10_p_any_lower: jax.Array  # () log10 max_i P_leave,i (a lower bound of P(any))
    spectral_radius: jax.Array  # of A_tilde
    ok: jax.Array  # Riccati and Lyapunov solves converged and the loop is stable


def saturation(layout: StateLayout, f_bar, max_thrust, active, A_c, B_c, dt, costs, meas9, act_std,
               extra_rate_noise=0.0, estimator_input: str = "true") -> SaturationResult:
    """(46)-(54) for one design (vmap over designs): ``f_bar``, ``max_thrust``, ``active`` per rotor,
    ``meas9`` the nine standard deviations of :func:`measurement_std`."""
    dtype = A_c.dtype
    meas = measurement_std(layout, meas9, dtype)
    dc = discrete_controller(layout, A_c, B_c, dt, costs, meas, act_std, extra_rate_noise)
    At, Bt, Ct, Dt = extended_system(dc, estimator_input)
    N = layout.n_rotors
    Pw = jnp.diag(jnp.concatenate([meas ** 2, jnp.full(N, act_std, dtype) ** 2]))
    Px, info = dlyap(At, Bt @ Pw @ Bt.T, return_info=True, iterations=DOUBLING_STEPS)
    cov = Ct @ Px @ Ct.T + Dt @ Pw @ Dt.T
    std = jnp.sqrt(jnp.maximum(jnp.diag(cov), 0.0))
    working = active > 0
    ok = dc.ok & info.converged & jnp.all(jnp.isfinite(std)) & jnp.all(jnp.where(working, std > 0, True))
    safe = jnp.where(ok & (std > 0), std, 1.0)
    lp_sat = log_ndtr(-(max_thrust - f_bar) / safe) / _LN10
    lp_neg = log_ndtr(-f_bar / safe) / _LN10
    lp_leave = jnp.logaddexp(lp_sat * _LN10, lp_neg * _LN10) / _LN10
    nan = jnp.asarray(jnp.nan, dtype)
    per = lambda a: jnp.where(ok & working, a, nan)  # noqa: E731
    ninf = jnp.asarray(-jnp.inf, dtype)
    lp_any = jax.scipy.special.logsumexp(jnp.where(working, lp_leave * _LN10, ninf)) / _LN10
    lp_low = jnp.max(jnp.where(working, lp_leave, ninf))
    rho = spectral_radius(At)  # reported; the converged Stein solve (54a) already implies rho < 1
    return SaturationResult(jnp.where(ok, cov, nan), per(std), per(lp_sat), per(lp_neg), per(lp_leave),
                            jnp.where(ok, lp_any, nan), jnp.where(ok, lp_low, nan), rho, ok)
