"""Closed-form probability of input saturation through the Kalman filter + LQR loop (Section 5.2.1, (46)-(54)).

For one nominal design (hover, A_c, B_c of :mod:`mcdesign.monospinner.analysis`) at control period ``dt``, the
loop of :mod:`mcdesign.control.lqg` (which :mod:`mcdesign.multicopter.saturation` calls too) with the one input:

* (46) ZOH discretization ``A_d, B_d`` of ``(A_c, B_c)``;
* (47)-(48) measurements: every state of (58) but the velocity (:data:`MEASURED`),
  ``C_d = [[I3, 0, 0], [0, 0, I6]]`` (9 x 12);
* (49) steady-state Kalman filter gain ``K_f`` for process noise ``sigma_act^2 B_d B_d^T`` (plus an optional
  extra process noise on the body rates :data:`RATES`, a documented robustness knob, default 0) and measurement
  noise ``diag(sigma_meas^2)``;
* (50) ``u_true = -K_d x_hat + w_act`` with the discrete LQR gain ``K_d`` for the same Q and R as (44);
* (51)-(53) the extended system in ``x_tilde = (x, x_hat)``, the estimator fed the true input as (52) prints it
  (``estimator_input="true"``) or the command (``"command"``);
* (54a) the discrete Lyapunov equation for ``P_x_tilde``, (54b) ``Var(u_true)``;
* ``P(f_bar + u_true > max_thrust)`` and ``P(f_bar + u_true < 0)`` for the Gaussian thrust, as log10.

Here ``B_d``, ``K_d``, ``C_tilde`` and ``D_tilde`` (one column or row of :mod:`mcdesign.control.lqg`'s) are vectors
and the results scalars. Everything is a pure JAX function that jits, vmaps over designs and differentiates
(implicitly through hover, Riccati and Lyapunov solves).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from ..control import lqg
from ..control.lqg import spectral_radius
from .linear import LqrWeights, lqr_weights

__all__ = ["NoiseParams", "ControlParams", "MEASURED", "RATES", "measurement_matrix", "DiscreteController",
           "discrete_controller", "SaturationResult", "extended_system", "saturation", "saturation_report",
           "spectral_radius"]

MEASURED = (0, 1, 2, 6, 7, 8, 9, 10, 11)  # (s_x, s_y, s_z, phi, theta, p, q, r, f_P) in state order (58)
RATES = (8, 9, 10)  # (p, q, r) in state order (58)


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
    return lqg.measurement_matrix(MEASURED, 12, dtype)


class DiscreteController(NamedTuple):
    """The nominal discrete controller of (46)-(50)."""

    A_d: jax.Array  # (12, 12)
    B_d: jax.Array  # (12,)
    C_d: jax.Array  # (9, 12)
    K_d: jax.Array  # (12,) discrete LQR gain, u = -K_d x_hat
    K_f: jax.Array  # (12, 9) Kalman filter gain of (49)
    ok: jax.Array  # bool: both Riccati solves converged


def _loop_controller(A_c, B_c, dt, costs: LqrWeights, meas_std, act_std, extra_rate_noise) -> lqg.DiscreteController:
    """:func:`mcdesign.control.lqg.discrete_controller` of the one-input pair ``(A_c, B_c (12,))``."""
    Q, R = lqr_weights(costs, A_c.dtype)
    return lqg.discrete_controller(A_c, B_c[:, None], dt, Q, R, measurement_matrix(A_c.dtype), RATES, meas_std,
                                   act_std, extra_rate_noise)


def discrete_controller(A_c, B_c, dt, costs: LqrWeights, meas_std, act_std, extra_rate_noise=0.0) -> DiscreteController:
    """(46), (49), (50): ZOH model, steady-state Kalman filter gain and discrete LQR gain at period ``dt``."""
    dc = _loop_controller(A_c, B_c, dt, costs, meas_std, act_std, extra_rate_noise)
    return DiscreteController(dc.A_d, dc.B_d[:, 0], dc.C_d, dc.K_d[0], dc.K_f, dc.ok)


def extended_system(dc: DiscreteController, estimator_input: str = "true"):
    """(51)-(53): ``(A_tilde (24x24), B_tilde (24x10), C_tilde (24,), D_tilde (10,))`` for
    ``x_tilde = (x, x_hat)``, ``w_tilde = (w_meas (9), w_act)``."""
    loop = lqg.DiscreteController(dc.A_d, dc.B_d[:, None], dc.C_d, dc.K_d[None], dc.K_f, dc.ok)
    At, Bt, Ct, Dt = lqg.extended_system(loop, estimator_input)
    return At, Bt, Ct[0], Dt[0]


class SaturationResult(NamedTuple):
    std_u: jax.Array  # std of u_true [N]
    log10_p_sat: jax.Array  # log10 P(f_bar + u_true > max_thrust)
    log10_p_below_zero: jax.Array  # log10 P(f_bar + u_true < 0)
    spectral_radius: jax.Array  # of A_tilde
    ok: jax.Array  # bool: Riccati and Lyapunov solves converged and the loop is stable


def saturation(f_bar, max_thrust, A_c, B_c, dt, costs, meas_std, act_std, extra_rate_noise=0.0,
               estimator_input: str = "true") -> SaturationResult:
    """(46)-(54) for one design (vmap over designs): :func:`mcdesign.control.lqg.saturation_probability` of the
    one rotor."""
    dc = _loop_controller(A_c, B_c, dt, costs, meas_std, act_std, extra_rate_noise)
    one = lambda a: jnp.reshape(a, (1,))  # noqa: E731
    r = lqg.saturation_probability(dc, one(f_bar), one(max_thrust), jnp.ones(1, A_c.dtype), meas_std, act_std,
                                   estimator_input)
    return SaturationResult(r.std_u[0], r.log10_p_sat[0], r.log10_p_below_zero[0], r.spectral_radius,
                            r.ok & (r.spectral_radius < 1))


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
