"""Closed-form probability of input saturation through the Kalman filter + LQR loop (Section 5.2.1, (46)-(54)).

For one nominal design (hover, A_c, B_c of :mod:`mcdesign.monospinner.analysis`) at control period ``dt``:

* (46) ZOH discretization ``A_d, B_d`` of ``(A_c, B_c)``;
* (47)-(48) measurements: every state of (58) but the velocity, ``C_d = [[I3, 0, 0], [0, 0, I6]]`` (9 x 12);
* (49) steady-state Kalman filter gain ``K_f`` for process noise ``sigma_act^2 B_d B_d^T`` (plus an optional
  extra process noise on the body rates, a documented robustness knob, default 0) and measurement noise
  ``diag(sigma_meas^2)``;
* (50) ``u_true = -K_d x_hat + w_act`` with the discrete LQR gain ``K_d`` for the same Q and R as (44);
* (51)-(53) the extended system in ``x_tilde = (x, x_hat)``, ``w_tilde[k] = (w_meas[k+1], w_act[k])``. Eq. (52)
  as printed feeds the estimator the *true* input ``B_d w_act`` (``estimator_input="true"``); physically the
  estimator knows only the command, which replaces ``B_d`` by ``K_f C_d B_d`` in the ``w_act`` column
  (``estimator_input="command"``);
* (54a) the discrete Lyapunov equation for ``P_x_tilde``, (54b) ``Var(u_true) = C P C^T + D P_w D^T``;
* ``P(f_bar + u_true > max_thrust)`` and ``P(f_bar + u_true < 0)`` for the Gaussian thrust, as log10 (through
  ``log_ndtr``, so 1e-45 is still a number).

Everything is a pure JAX function that jits, vmaps over designs and differentiates (implicitly through hover,
Riccati and Lyapunov solves).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.scipy.special import log_ndtr
from jaxtyping import Array, Float

from ..control import dare, discretize_zoh, dlyap
from .linear import LqrWeights, lqr_weights

__all__ = ["NoiseParams", "ControlParams", "MEASURED", "measurement_matrix", "DiscreteController", "discrete_controller", "SaturationResult",
           "extended_system", "saturation", "saturation_report", "spectral_radius"]

MEASURED = (0, 1, 2, 6, 7, 8, 9, 10, 11)  # (s_x, s_y, s_z, phi, theta, p, q, r, f_P) in state order (58)
_LN10 = float(np.log(10.0))


class NoiseParams(NamedTuple):
    """The noise levels of Section 5.2 that the closed loop and its design read
    (:meth:`mcdesign.monospinner.schema.NoiseConfig.params`)."""

    measurement: Float[Array, "9"] | Float[np.ndarray, "9"]  # sigma_meas of (47)-(48): s^C [m], roll, pitch [rad], p, q, r [rad/s], f [N]
    actuator: Float[Array, ""] | float  # sigma_act of w_act [N]
    extra_rate_process_noise: Float[Array, ""] | float  # extra body-rate process noise of the filter's model [rad/s]


class ControlParams(NamedTuple):
    """The numbers the discrete controller (46), (49), (50) is designed from
    (:meth:`mcdesign.monospinner.schema.ControlConfig.params`)."""

    period_s: Float[Array, ""] | float  # control period dt = 1 / rate_hz [s]
    lqr_costs: LqrWeights  # Q, R of (44) and (50)


def measurement_matrix(dtype=jnp.float64):
    """(48): ``C_d`` (9 x 12)."""
    return jnp.eye(12, dtype=dtype)[jnp.array(MEASURED)]


class DiscreteController(NamedTuple):
    """The nominal discrete controller of (46)-(50)."""

    A_d: jax.Array  # (12, 12)
    B_d: jax.Array  # (12,)
    C_d: jax.Array  # (9, 12)
    K_d: jax.Array  # (12,) discrete LQR gain, u = -K_d x_hat
    K_f: jax.Array  # (12, 9) Kalman filter gain of (49)
    ok: jax.Array  # bool: both Riccati solves converged


def _solve_dare(A, B, Q, R):
    """DARE solution and gain (SDA, no eigenvalues: runs on any backend)."""
    X, _, G, info = dare(A, B, Q, R, return_info=True)
    return X, G, info.converged


def discrete_controller(A_c, B_c, dt, costs: LqrWeights, meas_std, act_std, extra_rate_noise=0.0) -> DiscreteController:
    """(46), (49), (50): ZOH model, steady-state Kalman filter gain and discrete LQR gain at period ``dt``."""
    dtype = A_c.dtype
    A_d, B_d = discretize_zoh(A_c, B_c[:, None], dt)
    C = measurement_matrix(dtype)
    Q, R = lqr_weights(costs, dtype)
    _, Kd, ok_lqr = _solve_dare(A_d, B_d, Q, R)
    # Kalman filter: process noise G w with G = [B_d, E_rates], Var(w) = diag(act^2, extra^2 I3).
    E_rates = jnp.zeros((12, 3), dtype).at[8:11].set(jnp.eye(3, dtype=dtype))
    G = jnp.concatenate([B_d, E_rates], axis=1)
    QN = jnp.diag(jnp.concatenate([jnp.atleast_1d(act_std) ** 2, jnp.full(3, extra_rate_noise, dtype) ** 2]))
    RN = jnp.diag(jnp.asarray(meas_std, dtype) ** 2)
    P, _, ok_kf = _solve_dare(A_d.T, C.T, G @ QN @ G.T, RN)
    PCt = P @ C.T
    Kf = jnp.linalg.solve(C @ PCt + RN, PCt.T).T
    return DiscreteController(A_d, B_d[:, 0], C, Kd[0], Kf, ok_lqr & ok_kf)


def extended_system(dc: DiscreteController, estimator_input: str = "true"):
    """(51)-(53): ``(A_tilde (24x24), B_tilde (24x10), C_tilde (24,), D_tilde (10,))`` for
    ``x_tilde = (x, x_hat)``, ``w_tilde = (w_meas (9), w_act)``."""
    A, B, C, Kd, Kf = dc.A_d, dc.B_d, dc.C_d, dc.K_d, dc.K_f
    dtype = A.dtype
    n = A.shape[0]
    I = jnp.eye(n, dtype=dtype)
    BK = jnp.outer(B, Kd)
    At = jnp.block([[A, -BK], [Kf @ C @ A, (I - Kf @ C) @ A - BK]])
    if estimator_input == "true":
        b_act_est = B  # (52) as printed
    elif estimator_input == "command":
        b_act_est = Kf @ (C @ B)
    else:
        raise ValueError(f"estimator_input must be 'true' or 'command', got {estimator_input!r}")
    Bt = jnp.block([[jnp.zeros((n, 9), dtype), B[:, None]], [Kf, b_act_est[:, None]]])
    Ct = jnp.concatenate([jnp.zeros(n, dtype), -Kd])
    Dt = jnp.zeros(10, dtype).at[9].set(1.0)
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
    std_u: jax.Array  # std of u_true [N]
    log10_p_sat: jax.Array  # log10 P(f_bar + u_true > max_thrust)
    log10_p_below_zero: jax.Array  # log10 P(f_bar + u_true < 0)
    spectral_radius: jax.Array  # of A_tilde
    ok: jax.Array  # bool: Riccati and Lyapunov solves converged and the loop is stable


def saturation(f_bar, max_thrust, A_c, B_c, dt, costs, meas_std, act_std, extra_rate_noise=0.0,
               estimator_input: str = "true") -> SaturationResult:
    """(46)-(54) for one design (vmap over designs)."""
    dc = discrete_controller(A_c, B_c, dt, costs, meas_std, act_std, extra_rate_noise)
    At, Bt, Ct, Dt = extended_system(dc, estimator_input)
    dtype = At.dtype
    Pw = jnp.diag(jnp.concatenate([jnp.asarray(meas_std, dtype) ** 2, jnp.atleast_1d(act_std) ** 2]))
    Px, info = dlyap(At, Bt @ Pw @ Bt.T, return_info=True)
    var_u = Ct @ Px @ Ct + Dt @ Pw @ Dt
    std = jnp.sqrt(jnp.maximum(var_u, 0.0))
    ok = dc.ok & info.converged & jnp.isfinite(std) & (std > 0)
    safe = jnp.where(ok, std, 1.0)
    lp_sat = log_ndtr(-(max_thrust - f_bar) / safe) / _LN10
    lp_neg = log_ndtr(-f_bar / safe) / _LN10
    rho = spectral_radius(At)
    nan = jnp.asarray(jnp.nan, dtype)
    return SaturationResult(jnp.where(ok, std, nan), jnp.where(ok, lp_sat, nan), jnp.where(ok, lp_neg, nan), rho,
                            ok & (rho < 1))


def saturation_of_design(d, noise: NoiseParams, control: ControlParams,
                         estimator_input: str = "true") -> SaturationResult:
    """:func:`saturation` of a :class:`mcdesign.monospinner.analysis.NominalDesign`."""
    dtype = d.lin.A_c.dtype
    return saturation(d.hover.f, d.params.max_thrust, d.lin.A_c, d.lin.B_c, control.period_s, control.lqr_costs,
                      jnp.asarray(noise.measurement, dtype), jnp.asarray(noise.actuator, dtype),
                      noise.extra_rate_process_noise, estimator_input)


def saturation_report(d, noise: NoiseParams, control: ControlParams, estimator_input: str = "true") -> dict:
    """The numbers of the ``saturation`` block of ``mcdesign analyze --json``."""
    r = jax.jit(lambda d: saturation_of_design(d, noise, control, estimator_input))(d)
    return {"std_u": float(r.std_u), "log10_p_sat": float(r.log10_p_sat),
            "log10_p_below_zero": float(r.log10_p_below_zero), "spectral_radius": float(r.spectral_radius),
            "ok": bool(r.ok)}
