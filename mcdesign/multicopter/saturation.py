"""Closed-form probability of input saturation through the Kalman filter + LQR loop, (46)-(54) of the Monospinner
paper with a vector input: one thrust per rotor.

For one nominal design (:class:`mcdesign.multicopter.analysis.NominalDesign`) at control period ``dt``, the
loop of :mod:`mcdesign.control.lqg` in the state order of :class:`mcdesign.multicopter.linear.StateLayout`:

* (47)-(48) measurements: every state but the velocity (:attr:`StateLayout.measured`), with the Monospinner's
  nine standard deviations spread over them (:func:`measurement_std`);
* (49) independent actuator noise on every rotor, the optional extra process noise on the body rates
  (:attr:`StateLayout.rates`);
* per rotor ``i`` the probabilities per control step ``P(f_bar_i + u_i > f_max,i)``, ``P(f_bar_i + u_i < 0)``
  and of leaving ``[0, f_max,i]``; for the vehicle, the union (Boole) bound ``P(any) <= sum_i P_i``
  (``log10_p_any``, the number a design is judged by: conservative, and tight when the probabilities are small)
  and ``P(any) >= max_i P_i`` (``log10_p_any_lower``). The tests check both against a sampled estimate from the
  joint Gaussian of ``Cov(u_true)``.

Failed rotors have no thrust to saturate: their entries are NaN and they are left out of ``any``. With one rotor
every number is that of :func:`mcdesign.monospinner.saturation.saturation`, which calls the same
:mod:`mcdesign.control.lqg` functions.
"""

from __future__ import annotations

import jax.numpy as jnp

from ..control import lqg
from ..control.lqg import DiscreteController, SaturationResult, extended_system
from .linear import StateLayout, lqr_weights

__all__ = ["DiscreteController", "discrete_controller", "measurement_matrix", "measurement_std", "SaturationResult",
           "extended_system", "saturation", "DOUBLING_STEPS"]

#: Doubling steps of the discrete Riccati (:func:`mcdesign.control.dare`) and Stein (:func:`mcdesign.control.dlyap`)
#: solves (the solvers' default is 30): a closed loop of spectral radius ``rho`` needs ``2^k >= 36 / (1 - rho)``;
#: 22 steps cover ``1 - rho >= 8.6e-6`` per control step, i.e. poles faster than 0.004 rad/s at 500 Hz (the
#: quadrotor and Monospinner designs need 13-18, the most with an actuator noise of 1e-5 N). A design beyond that
#: is reported as not converged (``ok`` false, NaN probabilities), never with a wrong number.
DOUBLING_STEPS = 22


def measurement_matrix(layout: StateLayout, dtype=jnp.float64):
    """(48): ``C_d`` (m x n), the rows of :attr:`StateLayout.measured`."""
    return lqg.measurement_matrix(layout.measured, layout.n, dtype)


def measurement_std(layout: StateLayout, meas9, dtype=jnp.float64):
    """The standard deviations of the measured states from the Monospinner's nine of (47)-(48) ``(s (3) [m],
    roll, pitch [rad], rates (3) [rad/s], thrust [N])``: the yaw (if kept) gets the roll's, every rotor's thrust
    the thrust's."""
    m = jnp.asarray(meas9, dtype)
    att = m[3:5] if not layout.keep_yaw else jnp.concatenate([m[3:5], m[3:4]])
    return jnp.concatenate([m[0:3], att, m[5:8], jnp.full(layout.n_rotors, m[8], dtype)])


def discrete_controller(layout: StateLayout, A_c, B_c, dt, costs: dict, meas_std, act_std,
                        extra_rate_noise=0.0) -> DiscreteController:
    """(46), (49), (50) at period ``dt`` [s] (:func:`mcdesign.control.lqg.discrete_controller`) for the LQR
    ``costs`` of :func:`mcdesign.multicopter.linear.lqr_weights`; ``meas_std`` (m,) from :func:`measurement_std`,
    ``act_std`` [N]."""
    dtype = A_c.dtype
    Q, R = lqr_weights(layout, **costs, dtype=dtype)
    return lqg.discrete_controller(A_c, B_c, dt, Q, R, measurement_matrix(layout, dtype), layout.rates, meas_std,
                                   act_std, extra_rate_noise, iterations=DOUBLING_STEPS)


def saturation(layout: StateLayout, f_bar, max_thrust, active, A_c, B_c, dt, costs, meas9, act_std,
               extra_rate_noise=0.0, estimator_input: str = "true") -> SaturationResult:
    """(46)-(54) for one design (vmap over designs): ``f_bar``, ``max_thrust``, ``active`` per rotor,
    ``meas9`` the nine standard deviations of :func:`measurement_std`."""
    meas = measurement_std(layout, meas9, A_c.dtype)
    dc = discrete_controller(layout, A_c, B_c, dt, costs, meas, act_std, extra_rate_noise)
    return lqg.saturation_probability(dc, f_bar, max_thrust, active, meas, act_std, estimator_input,
                                      iterations=DOUBLING_STEPS)
