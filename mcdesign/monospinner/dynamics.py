"""Nonlinear Monospinner dynamics: eqs. (1)-(8) in the inertial frame, and the C/L-frame equations (21), (23),
(31), (2), with the first-order motor (42).

Thrust sign convention (see ``sign_convention`` in ``data/monospinner.yaml``): the propeller is left-handed (3)
and spins at ``Omega > 0`` relative to the body, so ``omega_PE . n_P = n_P . omega_BE - Omega < 0`` in hover and
eq. (5) read literally would give a negative thrust. We use the consistent reading

    f_P = kappa_f (Omega - n_P . omega_BE)^2,   tau_P = kappa f_P along +n_P  (kappa > 0),

valid while the propeller turns the thrust-producing way (``Omega - n_P . omega_BE > 0``). With
``I_P^B = I_P n_P n_P^T`` the propeller terms of (2) then depend on the thrust only:
``n_P . omega_PE = -sqrt(f_P / kappa_f)``, so the gyroscopic term is ``-sqrt(f_P/kappa_f) I_P (omega x n_P)`` and
the spin-up term ``I_P n_P d/dt(n_P . omega_PE) = -I_P n_P f_dot / (2 sqrt(kappa_f f_P))``.

The E frame has z up: ``g^E = (0, 0, -g)``.

State layouts (flat vectors, for speed in large vmapped batches):

* inertial (14): ``s^E (3), v^E (3), q_EB (4, scalar first), omega_BE^B (3), f_P (1)``
* C/L with motor (13): ``s^C, v^C, (phi, theta, psi), omega_CE^C = (p, q, r), f_P`` — order (32) plus f_P
* C/L thrust-input (12): order (32), the thrust is the input (the linearization model of (33)-(34))
"""

from __future__ import annotations

import dataclasses

import jax.numpy as jnp
from jaxtyping import Array, Float

from ..rotations import (
    euler_rates_matrix,
    euler_ypr_to_rotmat,
    quat_derivative,
    quat_normalize,
    quat_to_rotmat,
    rot_z,
    rotmat_to_quat,
)
from .vehicle import VehicleParams

__all__ = ["ModelOptions", "drag_torque", "angular_acceleration_B", "inertial_dynamics", "cl_dynamics",
           "cl_dynamics_thrust_input", "cl_to_inertial", "inertial_to_cl", "propeller_speed", "thrust_from_speed"]


@dataclasses.dataclass(frozen=True)
class ModelOptions:
    """Static modelling choices (hashable; pass as a static argument).

    drag: ``"norm"`` is (7), ``tau_d = -|omega| K_d omega``; ``"axis"`` is the per-axis form
        ``tau_d,i = -K_i omega_i |omega_i|`` (used by the special case 1 of Section 3.2.3, eq. (41)).
    spinup_torque: include the propeller spin-up reaction ``I_P n_P f_dot / (2 sqrt(kappa_f f_P))`` of (2)
        in the motor-driven simulation. The linearization (33)-(34) always neglects it (its input is the thrust).
    """

    drag: str = "norm"
    spinup_torque: bool = True

    def __post_init__(self):
        if self.drag not in ("norm", "axis"):
            raise ValueError(f"ModelOptions.drag must be 'norm' or 'axis', got {self.drag!r}")


DEFAULT_OPTIONS = ModelOptions()


def drag_torque(p: VehicleParams, omega_B: Float[Array, "3"], opts: ModelOptions = DEFAULT_OPTIONS):
    """(7)-(8): airframe drag torque in B."""
    if opts.drag == "norm":
        # sqrt(|w|^2 + tiny) keeps the derivative finite at omega = 0.
        nrm = jnp.sqrt(omega_B @ omega_B + jnp.finfo(omega_B.dtype).tiny)
        return -nrm * p.drag_B * omega_B
    return -p.drag_B * omega_B * jnp.abs(omega_B)


def thrust_from_speed(p: VehicleParams, Omega, omega_B):
    """(5) with the sign convention of this module: ``kappa_f (Omega - n_P . omega_BE)^2``."""
    rel = Omega - p.n_P_B @ omega_B
    return p.thrust_coefficient * rel * jnp.abs(rel)


def propeller_speed(p: VehicleParams, f, omega_B):
    """Inverse of :func:`thrust_from_speed` on the thrust-producing branch: ``Omega`` [rad/s]."""
    return p.n_P_B @ omega_B + jnp.sqrt(jnp.maximum(f, 0.0) / p.thrust_coefficient)


def angular_acceleration_B(p: VehicleParams, omega_B, f, f_dot=0.0, opts: ModelOptions = DEFAULT_OPTIONS,
                           inertia_inv=None):
    """Solve the Euler equation (2) for ``omega_dot_BE^B`` given the thrust ``f`` (and its rate ``f_dot``).

    ``inertia_inv`` (optional, ``I_B^-1``) replaces the linear solve by a product (Monte Carlo fast path)."""
    n = p.n_P_B
    spin = jnp.sqrt(jnp.maximum(f, 0.0) / p.thrust_coefficient)  # = -(n_P . omega_PE) >= 0
    h = p.inertia_B @ omega_B - p.propeller_inertia * spin * n  # total angular momentum I_B w + I_P w_PE (along n)
    torque = jnp.cross(p.r_P_B, n) * f + n * (p.torque_to_thrust * f) + drag_torque(p, omega_B, opts)
    rhs = torque - jnp.cross(omega_B, h)
    if opts.spinup_torque:
        safe = jnp.sqrt(jnp.maximum(p.thrust_coefficient * f, jnp.finfo(omega_B.dtype).tiny))
        rhs = rhs + p.propeller_inertia * n * (f_dot / (2.0 * safe))
    if inertia_inv is not None:
        return inertia_inv @ rhs
    return jnp.linalg.solve(p.inertia_B, rhs)


def _gravity_E(p: VehicleParams):
    z = jnp.zeros_like(p.gravity)
    return jnp.array([z, z, -p.gravity])


def inertial_dynamics(p: VehicleParams, x: Float[Array, "14"], f_com, opts: ModelOptions = DEFAULT_OPTIONS,
                      inertia_inv=None):
    """(1)-(8) + (42): time derivative of the inertial state ``(s^E, v^E, q_EB, omega_BE^B, f_P)``.

    The commanded thrust ``f_com`` drives the first-order motor; the quaternion derivative includes a
    small normalization drift correction.
    """
    v, q, w, f = x[3:6], x[6:10], x[10:13], x[13]
    R_EB = quat_to_rotmat(q)
    f_dot = (f_com - f) / p.motor_time_constant
    a = R_EB @ p.n_P_B * (f / p.mass) + _gravity_E(p)
    w_dot = angular_acceleration_B(p, w, f, f_dot, opts, inertia_inv)
    q_dot = quat_derivative(q, w) + 0.5 * (1.0 - q @ q) * q  # keeps |q| = 1 against drift
    return jnp.concatenate([v, a, q_dot, w_dot, f_dot[None]])


def _cl_kinematics(p, x12, f, R_CB, omega_bar, w_dot_C):
    s, v, eul, w = x12[0:3], x12[3:6], x12[6:9], x12[9:12]
    phi, theta, psi = eul[0], eul[1], eul[2]
    R_CL = euler_ypr_to_rotmat(phi, theta, psi)
    n_C = R_CB @ p.n_P_B
    s_dot = v - jnp.cross(w, s)  # (21)
    v_dot = n_C * (f / p.mass) + R_CL @ _gravity_E(p) - jnp.cross(w, v)  # (23); R^CE g^E = R^CL g^E
    z = jnp.zeros_like(omega_bar)
    w_CL = w - R_CL @ jnp.array([z, z, omega_bar])  # (30)
    eul_dot = euler_rates_matrix(phi, theta) @ w_CL  # (31)
    return jnp.concatenate([s_dot, v_dot, eul_dot, w_dot_C])


def cl_dynamics_thrust_input(p: VehicleParams, x: Float[Array, "12"], f, R_CB, omega_bar,
                             opts: ModelOptions = DEFAULT_OPTIONS):
    """(21), (23), (31), (2) with the thrust ``f`` as input (no spin-up torque): the model of (33)."""
    w_B = R_CB.T @ x[9:12]
    w_dot_C = R_CB @ angular_acceleration_B(p, w_B, f, 0.0, dataclasses.replace(opts, spinup_torque=False))
    return _cl_kinematics(p, x, f, R_CB, omega_bar, w_dot_C)


def cl_dynamics(p: VehicleParams, x: Float[Array, "13"], f_com, R_CB, omega_bar,
                opts: ModelOptions = DEFAULT_OPTIONS):
    """The C/L-frame state equations with the motor (42): state order (32) followed by ``f_P``."""
    f = x[12]
    f_dot = (f_com - f) / p.motor_time_constant
    w_B = R_CB.T @ x[9:12]
    w_dot_C = R_CB @ angular_acceleration_B(p, w_B, f, f_dot, opts)
    return jnp.concatenate([_cl_kinematics(p, x[:12], f, R_CB, omega_bar, w_dot_C), f_dot[None]])


def _R_LE(omega_bar, t):
    return rot_z(omega_bar * t)


def cl_to_inertial(x_cl: Float[Array, "13"], R_CB, omega_bar, t=0.0) -> Float[Array, "14"]:
    """Map a C/L state (with ``f_P``) at time ``t`` to the inertial state (the L frame has yaw ``omega_bar t``)."""
    s, v, eul, w = x_cl[0:3], x_cl[3:6], x_cl[6:9], x_cl[9:12]
    R_CE = euler_ypr_to_rotmat(eul[0], eul[1], eul[2]) @ _R_LE(omega_bar, t)
    R_EB = R_CE.T @ R_CB
    return jnp.concatenate([R_CE.T @ s, R_CE.T @ v, rotmat_to_quat(R_EB), R_CB.T @ w, x_cl[12:13]])


def inertial_to_cl(x: Float[Array, "14"], R_CB, omega_bar, t=0.0) -> Float[Array, "13"]:
    """Map an inertial state to the nominal C/L coordinates of (32) at time ``t`` (inverse of the above)."""
    s, v, q, w = x[0:3], x[3:6], quat_normalize(x[6:10]), x[10:13]
    R_CE = R_CB @ quat_to_rotmat(q).T
    R_CL = R_CE @ _R_LE(omega_bar, t).T
    theta = -jnp.arcsin(jnp.clip(R_CL[0, 2], -1.0, 1.0))
    phi = jnp.arctan2(R_CL[1, 2], R_CL[2, 2])
    psi = jnp.arctan2(R_CL[0, 1], R_CL[0, 0])
    return jnp.concatenate([R_CE @ s, R_CE @ v, jnp.stack([phi, theta, psi]), R_CB @ w, x[13:14]])

