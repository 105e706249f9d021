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

The equations are written once in struct-of-arrays form (:func:`inertial_derivative`,
:func:`angular_acceleration`, :func:`drag_terms` on :class:`BodyTerms`: every quantity a scalar or a vector over
lanes, 3-vectors as lists): the engine evaluates them on one vmapped lane (:func:`inertial_dynamics`, the array
form), the fused kernel (:mod:`mcdesign.monospinner.fused`) on a block of lanes, and the C/L-frame model of the
linearization through :func:`angular_acceleration_B`.

Euler's equation (2) of any rotor count is :func:`euler_torque` (its right-hand side ``I_B omega_dot``) and
:func:`euler_acceleration` (solved for ``omega_dot``), given the rotors' summed terms (:class:`RotorSums`). The
Monospinner's one left-handed rotor (``sigma = +1``) gives them :func:`rotor_terms`; the multicopter
(:mod:`mcdesign.multicopter.dynamics`) its N-rotor sums. The hover torque balance (12) of both models is
:func:`euler_torque` at ``omega_dot = 0`` (:func:`mcdesign.monospinner.hover.hover_residual`,
:func:`mcdesign.multicopter.hover.torque_balance`), in its array form. The spin ``sqrt(f / kappa_f)`` has two
numerical forms: :func:`spin_and_inverse_root` (one reciprocal square root shared with the spin-up term) in the
dynamics, :func:`spin_of_thrust` (a square root) in the hover and the propeller speed.
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple, Protocol

import jax
import jax.numpy as jnp
from jaxtyping import Array, Float

from ..rotations import (
    euler_rates_matrix,
    euler_ypr_to_rotmat,
    inv3,
    quat_normalize,
    quat_to_rotmat,
    rot_z,
    rotmat_to_quat,
)
from .vehicle import VehicleParams

__all__ = ["ModelOptions", "DEFAULT_OPTIONS", "BodyTerms", "body_terms", "unstack_terms", "cross", "sym_matvec",
           "quat_rotation", "symmetric_entries", "unstack", "tiny", "drag_terms", "RotorSums", "euler_torque",
           "euler_acceleration", "spin_of_thrust", "spin_and_inverse_root", "rotor_terms", "angular_acceleration",
           "inertial_derivative", "drag_torque", "gravity_E", "cl_kinematics", "angular_acceleration_B",
           "inertial_dynamics", "cl_dynamics", "cl_dynamics_thrust_input", "cl_to_inertial", "inertial_to_cl",
           "propeller_speed", "thrust_from_speed"]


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


# ------------------------------------------------------------------------------------------------------------
# struct-of-arrays form: every quantity a scalar-or-lane-vector, vectors as lists of 3, matrices as lists of rows
# ------------------------------------------------------------------------------------------------------------

def cross(a, b) -> list:
    """``a x b`` of two 3-lists."""
    return [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]


def sym_matvec(S, x) -> list:
    """``S x`` for a symmetric 3x3 matrix stored as ``(xx, yy, zz, xy, xz, yz)``."""
    xx, yy, zz, xy, xz, yz = S
    return [xx * x[0] + xy * x[1] + xz * x[2], xy * x[0] + yy * x[1] + yz * x[2], xz * x[0] + yz * x[1] + zz * x[2]]


def quat_rotation(w, x, y, z) -> list:
    """``R^EB`` (rows of 3) of the unit quaternion ``q_EB = (w, x, y, z)`` (scalar first)."""
    return [[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]]


def symmetric_entries(m: Float[Array, "... 3 3"]) -> Float[Array, "... 6"]:
    """``(xx, yy, zz, xy, xz, yz)`` of the symmetric part of ``m``."""
    return jnp.stack([m[..., 0, 0], m[..., 1, 1], m[..., 2, 2], 0.5 * (m[..., 0, 1] + m[..., 1, 0]),
                      0.5 * (m[..., 0, 2] + m[..., 2, 0]), 0.5 * (m[..., 1, 2] + m[..., 2, 1])], axis=-1)


def unstack(a):
    """An array as nested lists of its scalars along every axis (a ``(3, 3)`` matrix: 3 rows of 3 scalars)."""
    a = jnp.asarray(a)
    return a if a.ndim == 0 else [unstack(a[i]) for i in range(a.shape[0])]


def tiny(dtype) -> float:
    """The smallest positive normal number of ``dtype``: keeps square roots and their derivatives finite."""
    return float(jnp.finfo(dtype).tiny)


class BodyTerms(NamedTuple):
    """The numbers of (1)-(8) + (42) of one vehicle as the struct-of-arrays dynamics read them (derived once
    from :class:`~mcdesign.monospinner.vehicle.VehicleParams` by :func:`body_terms`; leaves may carry leading
    batch axes). Symmetric matrices are stored as ``(xx, yy, zz, xy, xz, yz)``."""

    inv_mass: Float[Array, ""]  # 1 / m [1/kg]
    inertia: Float[Array, "6"]  # I_B^B [kg m^2]
    inertia_inv: Float[Array, "6"]  # (I_B^B)^-1 [1/(kg m^2)]
    drag: Float[Array, "3"]  # diagonal of K_d^B in (7) [N m s^2]
    thrust_direction: Float[Array, "3"]  # n_P^B
    arm: Float[Array, "3"]  # r_P^B x n_P^B: the thrust's moment arm [m]
    torque_to_thrust: Float[Array, ""]  # kappa of (6) [m]
    thrust_coefficient: Float[Array, ""]  # kappa_f of (5) [N s^2]
    inv_thrust_coefficient: Float[Array, ""]  # 1 / kappa_f
    propeller_inertia: Float[Array, ""]  # I_P [kg m^2]
    inv_motor_time_constant: Float[Array, ""]  # 1 / tau_mot of (42) [1/s]
    gravity: Float[Array, ""]  # |g| [m/s^2]


def body_terms(p: VehicleParams, inertia_inv=None) -> BodyTerms:
    """:class:`BodyTerms` of ``p``; ``inertia_inv`` (optional) is ``I_B^-1`` when the caller holds it."""
    inertia_inv = inv3(p.inertia_B) if inertia_inv is None else inertia_inv
    return BodyTerms(1.0 / p.mass, symmetric_entries(p.inertia_B), symmetric_entries(inertia_inv), p.drag_B,
                     p.n_P_B, jnp.cross(p.r_P_B, p.n_P_B), p.torque_to_thrust, p.thrust_coefficient,
                     1.0 / p.thrust_coefficient, p.propeller_inertia, 1.0 / p.motor_time_constant, p.gravity)


def drag_terms(drag, w, opts: ModelOptions, eps: float) -> list:
    """(7)-(8) in struct-of-arrays form: ``K_d |omega| omega`` (``"norm"``) or ``K_i omega_i |omega_i|``
    (``"axis"``), the airframe drag torque in B with the sign reversed (``eps`` keeps ``|omega|``
    differentiable at 0)."""
    if opts.drag == "norm":
        nrm = jnp.sqrt(w[0] * w[0] + w[1] * w[1] + w[2] * w[2] + eps)
        return [nrm * drag[i] * w[i] for i in range(3)]
    return [drag[i] * w[i] * jnp.abs(w[i]) for i in range(3)]


class RotorSums(NamedTuple):
    """The rotors' terms of Euler's equation (2), summed over the rotors ``i``, in B: 3-vectors as 3-lists of
    scalars or lane vectors (struct of arrays) or as (3,) arrays (array form). ``w_i = sqrt(f_i / kappa_f,i)``
    [rad/s] is rotor ``i``'s spin relative to the air along its thrust-producing sense and ``sigma_i`` its
    handedness (+1 left-handed, eq. (3)).

    ``spin_momentum`` enters (2) with the sign of the propellers' spin: their axial angular momentum
    ``sum_i I_P,i n_i (n_i . omega_PiE)`` is ``-spin_momentum`` (``n_i . omega_PiE = -sigma_i w_i``, the sign
    convention of this module), so that one left-handed rotor's terms carry no negation."""

    moment: list | Array  # sum_i (r_i x n_i f_i + sigma_i kappa_i f_i n_i): thrust moments, reaction torques (6) [N m]
    spin_momentum: list | Array  # L = sum_i sigma_i I_P,i w_i n_i [kg m^2/s]; the angular momentum is I_B omega - L
    spin_momentum_rate: list | Array | None  # dL/dt = sum_i sigma_i I_P,i w_i_dot n_i, the spin-up reaction [N m]


def _listed(v) -> bool:
    return isinstance(v, (list, tuple))


def _componentwise(fn, *vectors):
    """``fn`` of 3-vectors component by component: per entry of 3-lists, elementwise on (3,) arrays."""
    if _listed(vectors[0]):
        return [fn(*entries) for entries in zip(*vectors)]
    return fn(*vectors)


def euler_torque(inertia, drag, w, rotors: RotorSums, opts: ModelOptions, eps: float):
    """The right-hand side of Euler's equation (2) in B, ``I_B omega_dot`` [N m]:

        I_B omega_dot = moment + tau_d - omega x (I_B omega - L) + dL/dt,

    ``w`` ``omega_BE^B`` [rad/s], ``drag`` the diagonal of ``K_d`` (7) [N m s^2], ``rotors`` the summed rotor terms
    (:class:`RotorSums`), ``tau_d`` the airframe drag torque (7)-(8) (:func:`drag_terms` with the sign reversed;
    ``eps`` keeps ``|omega|`` differentiable at 0). At ``omega_dot = 0`` and ``dL/dt = 0`` it is the hover torque
    balance (12).

    One body for two representations, all arguments in the same one:

    * 3-lists of scalars or lane vectors, ``inertia`` the entries ``(xx, yy, zz, xy, xz, yz)`` [kg m^2] (struct of
      arrays: the engine, the fused kernel, the linearization);
    * (3,) arrays, ``inertia`` the (3, 3) matrix [kg m^2] (array form: the hovers' Newton iterations, whose roots
      are sensitive to the rounding of the residual; ``I_B omega`` is one matrix product and the residual of (12),
      ``omega x h - (moment + tau_d)``, is formed in that order and negated, which is exact)."""
    L = rotors.spin_momentum
    rhs: list | Array
    if _listed(w):
        Iw = sym_matvec(inertia, w)
        wxh = cross(w, [Iw[i] - L[i] for i in range(3)])
        d = drag_terms(drag, w, opts, eps)
        rhs = [rotors.moment[i] - d[i] - wxh[i] for i in range(3)]
    else:
        tau_d = -jnp.stack(drag_terms(unstack(drag), unstack(w), opts, eps))  # (7)-(8)
        # omega x h - (moment + tau_d), the residual of (12) as the hovers read it, negated (exactly)
        rhs = -(jnp.cross(w, inertia @ w - L) - (jnp.asarray(rotors.moment) + tau_d))
    if rotors.spin_momentum_rate is not None:
        rhs = _componentwise(lambda r, dL: r + dL, rhs, rotors.spin_momentum_rate)
    return rhs


def euler_acceleration(inertia, inertia_inv, drag, w, rotors: RotorSums, opts: ModelOptions, eps: float) -> list:
    """Euler's equation (2) solved for ``omega_dot_BE^B`` [rad/s^2] (struct of arrays, 3-lists):
    ``inertia_inv`` (``(xx, yy, zz, xy, xz, yz)`` of the inverse of ``inertia`` [1/(kg m^2)]) times
    :func:`euler_torque`; a product with the inverse, not a solve, so that it stays elementwise arithmetic in the
    fused kernel."""
    return sym_matvec(inertia_inv, euler_torque(inertia, drag, w, rotors, opts, eps))


def spin_of_thrust(thrust_coefficient, f):
    """(5) inverted on the thrust-producing branch: the spin ``w = sqrt(max(f, 0) / kappa_f)`` [rad/s] relative to
    the air, elementwise (``thrust_coefficient`` ``kappa_f`` [N s^2], ``f`` [N]); the hover's form (a correctly
    rounded square root), :func:`spin_and_inverse_root` the dynamics'."""
    return jnp.sqrt(jnp.maximum(f, 0.0) / thrust_coefficient)


def spin_and_inverse_root(thrust_coefficient, inv_thrust_coefficient, f, eps: float):
    """The spin of :func:`spin_of_thrust` and ``1 / sqrt(kappa_f f)`` (the factor of the spin-up rate ``w_dot =
    f_dot / (2 sqrt(kappa_f f))``) with one reciprocal square root, elementwise: ``w = kappa_f f / (kappa_f
    sqrt(kappa_f f))``, the form of the dynamics (of the fused kernel's arithmetic). ``inv_thrust_coefficient`` is
    ``1 / kappa_f``; ``eps`` bounds ``kappa_f f`` below, so ``f <= 0`` gives the finite ``w = sqrt(eps) /
    kappa_f``, though not a finite derivative (a caller that differentiates at ``f <= 0`` guards ``f``, as
    :func:`mcdesign.multicopter.dynamics.angular_acceleration_B` does)."""
    kff = jnp.maximum(thrust_coefficient * f, eps)
    ir = jax.lax.rsqrt(kff)
    return kff * ir * inv_thrust_coefficient, ir


def rotor_terms(b: BodyTerms, f, spin, spinup=None) -> RotorSums:
    """The :class:`RotorSums` of the Monospinner's one left-handed rotor (``sigma = +1``) at thrust ``f`` [N] and
    spin ``spin`` = ``w`` [rad/s]: ``r_P x n_P f + kappa f n_P``, ``I_P w n_P`` and ``spinup n_P`` with ``spinup
    = I_P w_dot`` [N m] (None: no spin-up term). ``b``'s leaves as 3-lists (struct of arrays) or arrays (array
    form, :func:`body_terms`)."""
    n = b.thrust_direction
    moment = _componentwise(lambda a, ni: a * f + ni * (b.torque_to_thrust * f), b.arm, n)
    L = _componentwise(lambda ni: b.propeller_inertia * spin * ni, n)
    rate = None if spinup is None else _componentwise(lambda ni: ni * spinup, n)
    return RotorSums(moment, L, rate)


def angular_acceleration(b: BodyTerms, w, f, f_dot, opts: ModelOptions, eps: float) -> list:
    """The Monospinner's Euler equation (2) solved for ``omega_dot_BE^B`` [rad/s^2] (struct of arrays):
    :func:`euler_acceleration` of its one rotor (:func:`rotor_terms`, the spin of :func:`spin_and_inverse_root`),
    the spin-up reaction ``I_P f_dot / (2 sqrt(kappa_f f))`` included with ``opts.spinup_torque``."""
    spin, ir = spin_and_inverse_root(b.thrust_coefficient, b.inv_thrust_coefficient, f, eps)
    spinup = b.propeller_inertia * f_dot * (0.5 * ir) if opts.spinup_torque else None
    rotors = rotor_terms(b, f, spin, spinup)
    return euler_acceleration(b.inertia, b.inertia_inv, b.drag, w, rotors, opts, eps)


def inertial_derivative(b: BodyTerms, x: list, f_com, opts: ModelOptions, eps: float) -> list:
    """(1)-(8) + (42) in struct-of-arrays form: the time derivative of the inertial state ``x`` (14 entries:
    ``s^E, v^E, q_EB, omega_BE^B, f_P``) under the thrust command ``f_com`` (N). The quaternion derivative
    carries the drift correction ``0.5 (1 - |q|^2) q`` that keeps ``|q| = 1``."""
    v, q, w, f = x[3:6], x[6:10], x[10:13], x[13]
    n = b.thrust_direction
    R = quat_rotation(*q)
    f_dot = (f_com - f) * b.inv_motor_time_constant
    fm = f * b.inv_mass
    a = [(R[i][0] * n[0] + R[i][1] * n[1] + R[i][2] * n[2]) * fm for i in range(3)]
    a[2] = a[2] - b.gravity
    w_dot = angular_acceleration(b, w, f, f_dot, opts, eps)
    qw, qx, qy, qz = q
    corr = 0.5 * (1.0 - (qw * qw + qx * qx + qy * qy + qz * qz))
    pxw = cross([qx, qy, qz], w)
    q_dot = [-0.5 * (qx * w[0] + qy * w[1] + qz * w[2]) + corr * qw] + \
            [0.5 * (qw * w[i] + pxw[i]) + corr * q[1 + i] for i in range(3)]
    return list(v) + a + q_dot + w_dot + [f_dot]


# ------------------------------------------------------------------------------------------------------------
# array form (one vehicle): the functions above on arrays
# ------------------------------------------------------------------------------------------------------------

class HasDrag(Protocol):
    """Parameters with the drag coefficients ``drag_B`` (3,) of (7) [N m s^2] (a Monospinner or multicopter vehicle)."""

    @property
    def drag_B(self) -> Float[Array, "3"]: ...


def drag_torque(p: HasDrag, omega_B: Float[Array, "3"], opts: ModelOptions = DEFAULT_OPTIONS):
    """(7)-(8): airframe drag torque in B (:func:`drag_terms`)."""
    return -jnp.stack(drag_terms(unstack(p.drag_B), unstack(omega_B), opts, tiny(omega_B.dtype)))


def thrust_from_speed(p: VehicleParams, Omega, omega_B):
    """(5) with the sign convention of this module: ``kappa_f (Omega - n_P . omega_BE)^2``."""
    rel = Omega - p.n_P_B @ omega_B
    return p.thrust_coefficient * rel * jnp.abs(rel)


def propeller_speed(p: VehicleParams, f, omega_B):
    """Inverse of :func:`thrust_from_speed` on the thrust-producing branch: ``Omega`` [rad/s]."""
    return p.n_P_B @ omega_B + spin_of_thrust(p.thrust_coefficient, f)


def angular_acceleration_B(p: VehicleParams, omega_B, f, f_dot=0.0, opts: ModelOptions = DEFAULT_OPTIONS,
                           inertia_inv=None):
    """The Euler equation (2) solved for ``omega_dot_BE^B`` given the thrust ``f`` (and its rate ``f_dot``)
    (:func:`angular_acceleration`); ``inertia_inv`` (optional) is ``I_B^-1``."""
    b = unstack_terms(body_terms(p, inertia_inv))
    return jnp.stack(angular_acceleration(b, unstack(omega_B), f, f_dot, opts, tiny(omega_B.dtype)))


def unstack_terms(b: BodyTerms) -> BodyTerms:
    """:class:`BodyTerms` with every leaf as nested lists of scalars (:func:`unstack`)."""
    return BodyTerms(*(unstack(a) for a in b))


def inertial_dynamics(p: VehicleParams, x: Float[Array, "14"], f_com, opts: ModelOptions = DEFAULT_OPTIONS,
                      inertia_inv=None) -> Float[Array, "14"]:
    """(1)-(8) + (42): time derivative of the inertial state ``(s^E, v^E, q_EB, omega_BE^B, f_P)``
    (:func:`inertial_derivative`) under the thrust command ``f_com``; ``inertia_inv`` (optional) is ``I_B^-1``."""
    b = unstack_terms(body_terms(p, inertia_inv))
    return jnp.stack(inertial_derivative(b, unstack(x), f_com, opts, tiny(x.dtype)))


class HasGravity(Protocol):
    """Parameters with the gravitational acceleration ``gravity`` [m/s^2] (a Monospinner or multicopter vehicle)."""

    @property
    def gravity(self) -> Float[Array, ""]: ...


def gravity_E(p: HasGravity) -> Float[Array, "3"]:
    """``g^E = (0, 0, -g)`` [m/s^2]."""
    z = jnp.zeros_like(p.gravity)
    return jnp.stack([z, z, -p.gravity])


def cl_kinematics(x: Float[Array, "12"], thrust_C: Float[Array, "3"], mass, g_E: Float[Array, "3"], omega_bar,
                  w_dot_C: Float[Array, "3"]) -> Float[Array, "12"]:
    """(21), (23), (30)-(31) in state order (32), with ``omega_dot_CE^C = w_dot_C`` [rad/s^2] of (2) appended: the
    C/L-frame state derivative of any rotor count. ``thrust_C`` [N] is the total thrust force in C, ``mass`` [kg],
    ``g_E`` [m/s^2] gravity in E (:func:`gravity_E`; ``R^CE g^E = R^CL g^E``, the yaw of L about the vertical does
    not change it), ``omega_bar`` [rad/s] the signed spin rate of the L frame about the vertical (16)."""
    s, v, eul, w = x[0:3], x[3:6], x[6:9], x[9:12]
    phi, theta, psi = eul[0], eul[1], eul[2]
    R_CL = euler_ypr_to_rotmat(phi, theta, psi)
    s_dot = v - jnp.cross(w, s)  # (21)
    v_dot = thrust_C / mass + R_CL @ g_E - jnp.cross(w, v)  # (23)
    z = jnp.zeros_like(omega_bar)
    w_CL = w - R_CL @ jnp.stack([z, z, omega_bar])  # (30)
    eul_dot = euler_rates_matrix(phi, theta) @ w_CL  # (31)
    return jnp.concatenate([s_dot, v_dot, eul_dot, w_dot_C])


def cl_dynamics_thrust_input(p: VehicleParams, x: Float[Array, "12"], f, R_CB, omega_bar,
                             opts: ModelOptions = DEFAULT_OPTIONS):
    """(21), (23), (31), (2) with the thrust ``f`` as input (no spin-up torque): the model of (33)."""
    w_B = R_CB.T @ x[9:12]
    w_dot_C = R_CB @ angular_acceleration_B(p, w_B, f, 0.0, dataclasses.replace(opts, spinup_torque=False))
    return cl_kinematics(x, R_CB @ p.n_P_B * f, p.mass, gravity_E(p), omega_bar, w_dot_C)


def cl_dynamics(p: VehicleParams, x: Float[Array, "13"], f_com, R_CB, omega_bar,
                opts: ModelOptions = DEFAULT_OPTIONS):
    """The C/L-frame state equations with the motor (42): state order (32) followed by ``f_P``."""
    f = x[12]
    f_dot = (f_com - f) / p.motor_time_constant
    w_B = R_CB.T @ x[9:12]
    w_dot_C = R_CB @ angular_acceleration_B(p, w_B, f, f_dot, opts)
    return jnp.concatenate([cl_kinematics(x[:12], R_CB @ p.n_P_B * f, p.mass, gravity_E(p), omega_bar, w_dot_C),
                            f_dot[None]])


def _R_LE(omega_bar, t):
    return rot_z(omega_bar * t)


def cl_to_inertial(x_cl: Float[Array, " S"], R_CB, omega_bar, t=0.0) -> Float[Array, " S+1"]:
    """Map a C/L state ``(s^C, v^C, (phi, theta, psi), omega^C, f)`` at time ``t`` to the inertial state (the L
    frame has yaw ``omega_bar t``); ``f`` the motor thrusts, ``f_P`` here, one per rotor of a multicopter
    (:mod:`mcdesign.multicopter.dynamics`), carried over unchanged."""
    s, v, eul, w = x_cl[0:3], x_cl[3:6], x_cl[6:9], x_cl[9:12]
    R_CE = euler_ypr_to_rotmat(eul[0], eul[1], eul[2]) @ _R_LE(omega_bar, t)
    R_EB = R_CE.T @ R_CB
    return jnp.concatenate([R_CE.T @ s, R_CE.T @ v, rotmat_to_quat(R_EB), R_CB.T @ w, x_cl[12:]])


def inertial_to_cl(x: Float[Array, " S+1"], R_CB, omega_bar, t=0.0) -> Float[Array, " S"]:
    """Map an inertial state ``(s^E, v^E, q_EB, omega_BE^B, f)`` to the nominal C/L coordinates of (32) at time
    ``t``, the motor thrusts ``f`` unchanged (inverse of :func:`cl_to_inertial`)."""
    s, v, q, w = x[0:3], x[3:6], quat_normalize(x[6:10]), x[10:13]
    R_CE = R_CB @ quat_to_rotmat(q).T
    R_CL = R_CE @ _R_LE(omega_bar, t).T
    theta = -jnp.arcsin(jnp.clip(R_CL[0, 2], -1.0, 1.0))
    phi = jnp.arctan2(R_CL[1, 2], R_CL[2, 2])
    psi = jnp.arctan2(R_CL[0, 1], R_CL[0, 0])
    return jnp.concatenate([R_CE @ s, R_CE @ v, jnp.stack([phi, theta, psi]), R_CB @ w, x[13:]])

