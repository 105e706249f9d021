"""Nonlinear multicopter dynamics: the Monospinner's (1)-(8) generalised to N rotors, with the first-order motor
(42) per rotor, in the inertial frame and in the C/L frames of Section 2.3 ((21), (23), (31), (2)).

Per rotor ``i`` (sign convention of :mod:`mcdesign.monospinner.dynamics`, ``sigma_i`` the handedness of
:mod:`mcdesign.multicopter.vehicle`):

* spin relative to the air along the thrust-producing sense ``w_i = Omega_i - sigma_i n_i . omega_BE`` [rad/s],
  thrust (5) ``f_i = kappa_f,i w_i^2``, so ``n_i . omega_PiE = -sigma_i w_i = -sigma_i sqrt(f_i / kappa_f,i)``
  and ``Omega_i = w_i + sigma_i n_i . omega_BE``;
* reaction torque (6) ``tau_i = sigma_i kappa_i f_i n_i``;
* propeller angular momentum ``I_P,i n_i (n_i . omega_PiE)``; the thrust is the input of the linear model and the
  state of the motor (42), so the momentum is a function of the thrust;
* a failed rotor (``active_i = 0``): ``f_i = tau_i = 0`` and ``Omega_i = 0``, so ``n_i . omega_PiE = n_i .
  omega_BE``: its axial inertia turns with the body (:func:`mcdesign.multicopter.vehicle.effective_inertia`).

Euler's equation (2) summed over the rotors, with ``h = I_eff omega + sum_active (-sigma_i I_P,i w_i n_i)``:

    I_eff omega_dot = sum_active (r_i x n_i f_i + sigma_i kappa_i f_i n_i) + tau_d - omega x h
                      + sum_active sigma_i I_P,i n_i w_i_dot,

the last (spin-up) term with ``w_i_dot = f_i_dot / (2 sqrt(kappa_f,i f_i))`` (option ``spinup_torque``). The
equation itself is the Monospinner's :func:`mcdesign.monospinner.dynamics.euler_acceleration` (and
:func:`~mcdesign.monospinner.dynamics.euler_torque`, its right-hand side): this module forms the N-rotor sums
(:func:`rotor_sums`) and hands them over. The sums are written so that one working left-handed rotor with a positive
thrust gives the bits of the Monospinner's :func:`~mcdesign.monospinner.dynamics.rotor_terms` (the same spin
formulas, :func:`~mcdesign.monospinner.dynamics.spin_and_inverse_root` in the dynamics and
:func:`~mcdesign.monospinner.dynamics.spin_of_thrust` in the hover, and the same order of the products), so
:func:`angular_acceleration_B` of :func:`mcdesign.multicopter.vehicle.from_monospinner` is the arithmetic of the
Monospinner's :func:`mcdesign.monospinner.dynamics.angular_acceleration_B` (the same bits, evaluated op by op; a
compiled program may fuse the two differently).

State layouts (flat vectors), ``N`` rotors:

* inertial (13 + N): ``s^E (3), v^E (3), q_EB (4, scalar first), omega_BE^B (3), f (N)``;
* C/L thrust-input (12): order (32), the N thrusts are the input (the linearization model of (33));
* C/L with motors (12 + N): order (32) followed by ``f (N)``. The conversions to and from the inertial state are
  the Monospinner's :func:`mcdesign.monospinner.dynamics.cl_to_inertial` and
  :func:`mcdesign.monospinner.dynamics.inertial_to_cl`, which carry any number of motor thrusts.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jaxtyping import Array, Float

from ..monospinner.dynamics import (
    DEFAULT_OPTIONS,
    ModelOptions,
    RotorSums,
    cl_kinematics,
    cl_to_inertial,
    euler_acceleration,
    gravity_E,
    inertial_to_cl,
    spin_and_inverse_root,
    spin_of_thrust,
    symmetric_entries,
    tiny,
    unstack,
)
from ..rotations import inv3, quat_derivative, quat_to_rotmat
from .vehicle import MulticopterParams, effective_inertia

__all__ = ["ModelOptions", "DEFAULT_OPTIONS", "rotor_spin", "thrust_force_B", "rotor_torque_B", "rotor_sums",
           "angular_acceleration_B", "inertial_dynamics", "cl_dynamics_thrust_input", "cl_to_inertial",
           "inertial_to_cl", "propeller_speed", "gravity_E"]


def rotor_spin(p: MulticopterParams, f: Float[Array, " N"]) -> Float[Array, " N"]:
    """``w_i = sqrt(f_i / kappa_f,i)`` [rad/s] of the working rotors
    (:func:`mcdesign.monospinner.dynamics.spin_of_thrust`, the hover's form), 0 for failed ones and for ``f_i <= 0``
    (where the derivative is 0 rather than infinite)."""
    pos = f > 0
    return p.active * jnp.where(pos, spin_of_thrust(p.thrust_coefficient, jnp.where(pos, f, 1.0)), 0.0)


def propeller_speed(p: MulticopterParams, f: Float[Array, " N"], omega_B: Float[Array, "3"]) -> Float[Array, " N"]:
    """``Omega_i = w_i + sigma_i n_i . omega_BE`` [rad/s] relative to the body (0 for a failed rotor); the
    Monospinner's :func:`mcdesign.monospinner.dynamics.propeller_speed` for one left-handed rotor."""
    return p.active * (p.n_P_B @ omega_B * p.handedness) + rotor_spin(p, f)


def thrust_force_B(p: MulticopterParams, f: Float[Array, " N"]) -> Float[Array, "3"]:
    """``sum_active f_i n_i`` [N] in B."""
    return (p.active * f) @ p.n_P_B


def rotor_torque_B(p: MulticopterParams, f: Float[Array, " N"]) -> Float[Array, "3"]:
    """``sum_active (r_i x n_i f_i + sigma_i kappa_i f_i n_i)`` [N m] in B: the thrust moments and the reaction
    torques (6) of the right-hand side of (2)."""
    fa = p.active * f
    return fa @ jnp.cross(p.r_P_B, p.n_P_B) + (fa * p.handedness * p.torque_to_thrust) @ p.n_P_B


def rotor_sums(p: MulticopterParams, f: Float[Array, " N"], spin: Float[Array, " N"],
               spinup: Float[Array, " N"] | None = None) -> RotorSums:
    """The rotors' terms of (2) summed over the working rotors (:class:`mcdesign.monospinner.dynamics.RotorSums`,
    (3,) arrays in B) at the thrusts ``f`` [N] with the spins ``spin`` = ``w_i`` [rad/s] (0 for failed rotors):
    :func:`rotor_torque_B`, ``L = sum_i sigma_i I_P,i w_i n_i`` [kg m^2/s] and, unless ``spinup`` is None, ``dL/dt
    = sum_i spinup_i n_i`` [N m] with ``spinup_i = sigma_i I_P,i w_i_dot`` (0 for failed rotors)."""
    L = (p.handedness * p.propeller_inertia * spin) @ p.n_P_B
    return RotorSums(rotor_torque_B(p, f), L, None if spinup is None else spinup @ p.n_P_B)


def angular_acceleration_B(p: MulticopterParams, omega_B, f, f_dot=None, opts: ModelOptions = DEFAULT_OPTIONS,
                           inertia_inv=None):
    """Solve (2) for ``omega_dot_BE^B`` [rad/s^2] given the thrusts ``f`` (N,) and, with ``opts.spinup_torque``,
    their rates ``f_dot`` (N,): :func:`mcdesign.monospinner.dynamics.euler_acceleration` (struct of arrays) of
    :func:`rotor_sums` with the inertia :func:`mcdesign.multicopter.vehicle.effective_inertia`. The spins and the
    spin-up factors ``1 / sqrt(kappa_f f)`` are :func:`mcdesign.monospinner.dynamics.spin_and_inverse_root` where
    ``f_i > 0`` (the Monospinner's dynamics), ``w_i = 0`` and ``1 / sqrt(tiny)`` where ``f_i <= 0`` (there with
    derivative 0). ``inertia_inv`` (optional, ``I_eff^-1`` [1/(kg m^2)]) is the inverse the plant holds; without
    it the inverse is formed by :func:`mcdesign.rotations.inv3`."""
    eps = tiny(omega_B.dtype)
    pos = f > 0
    w, ir = spin_and_inverse_root(p.thrust_coefficient, 1.0 / p.thrust_coefficient, jnp.where(pos, f, 1.0), eps)
    w = p.active * jnp.where(pos, w, 0.0)
    spinup = None
    if opts.spinup_torque and f_dot is not None:
        ir = jnp.where(pos, ir, jax.lax.rsqrt(jnp.asarray(eps, ir.dtype)))
        spinup = (p.active * p.handedness * p.propeller_inertia) * f_dot * (0.5 * ir)
    sums = rotor_sums(p, f, w, spinup)
    rate = None if sums.spin_momentum_rate is None else unstack(sums.spin_momentum_rate)
    rotors = RotorSums(unstack(sums.moment), unstack(sums.spin_momentum), rate)
    inertia = effective_inertia(p)
    inertia_inv = inv3(inertia) if inertia_inv is None else inertia_inv
    w_dot = euler_acceleration(unstack(symmetric_entries(inertia)), unstack(symmetric_entries(inertia_inv)),
                               unstack(p.drag_B), unstack(omega_B), rotors, opts, eps)
    return jnp.stack(w_dot)


def inertial_dynamics(p: MulticopterParams, x: Float[Array, " S"], f_com: Float[Array, " N"],
                      opts: ModelOptions = DEFAULT_OPTIONS, inertia_inv=None):
    """(1)-(8) + (42): time derivative of ``(s^E, v^E, q_EB, omega_BE^B, f)``; the commanded thrusts ``f_com``
    drive first-order motors (a failed rotor's thrust stays 0); the quaternion derivative has a small
    normalization drift correction."""
    v, q, w, f = x[3:6], x[6:10], x[10:13], x[13:]
    R_EB = quat_to_rotmat(q)
    f_dot = p.active * (f_com - f) / p.motor_time_constant
    a = R_EB @ thrust_force_B(p, f) / p.mass + gravity_E(p)
    w_dot = angular_acceleration_B(p, w, f, f_dot, opts, inertia_inv)
    q_dot = quat_derivative(q, w) + 0.5 * (1.0 - q @ q) * q
    return jnp.concatenate([v, a, q_dot, w_dot, f_dot])


def cl_dynamics_thrust_input(p: MulticopterParams, x: Float[Array, "12"], f: Float[Array, " N"], R_CB, omega_bar,
                             opts: ModelOptions = DEFAULT_OPTIONS):
    """(21), (23), (31), (2) in state order (32) with the N thrusts as input (no spin-up torque): the model the
    linearization (33) differentiates. ``omega_bar`` [rad/s] is the signed spin rate of the L frame about the
    vertical (16) (:func:`mcdesign.monospinner.dynamics.cl_kinematics`, the kinematics of every rotor count)."""
    w_dot_C = R_CB @ angular_acceleration_B(p, R_CB.T @ x[9:12], f, None, opts)
    return cl_kinematics(x, R_CB @ thrust_force_B(p, f), p.mass, gravity_E(p), omega_bar, w_dot_C)
