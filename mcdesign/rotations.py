"""Rotations: skew matrices, the Monospinner paper's Euler yaw-pitch-roll sequence (17)-(20), quaternions and
axis-angle rotations, shared by every vehicle model.

Conventions: ``R^{AB}`` maps coordinates in frame B to frame A (``v^A = R^{AB} v^B``). The elementary
rotations :func:`rot_x`, :func:`rot_y`, :func:`rot_z` are *passive* (frame) rotations, as printed in eqs.
(18)-(20) of the Monospinner paper; :func:`rotation_about_axis` is the *active* rotation of a vector about an
axis (Rodrigues), so ``rot_x(a) == rotation_about_axis(e_x, -a)``. Quaternions are scalar-first ``(w, x, y, z)``
(the hexarotor paper writes ``[eta, eps]``) and represent the active rotation of the body into the world frame,
so ``quat_to_rotmat(q_EB) = R^{EB}``.

Quaternion functions accept leading batch axes (``(..., 4)``); the matrix helpers take single vectors.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jaxtyping import Array, Float

__all__ = ["inv3", "skew", "rot_x", "rot_y", "rot_z", "euler_ypr_to_rotmat", "euler_ypr_from_rotmat",
           "euler_rates_matrix", "quat_multiply", "quat_conjugate", "quat_to_rotmat", "rotmat_to_quat",
           "quat_normalize", "quat_derivative", "quat_from_axis_angle", "quat_from_rpy", "rpy_from_quat",
           "rotation_about_axis", "rotation_from_rotvec", "rotation_to_direction", "uniform_rotation"]


def skew(a: Float[Array, "... 3"]) -> Float[Array, "... 3 3"]:
    """``[[a x]]``, so that ``skew(a) @ b == cross(a, b)``."""
    z = jnp.zeros_like(a[..., 0])
    return jnp.stack([
        jnp.stack([z, -a[..., 2], a[..., 1]], -1),
        jnp.stack([a[..., 2], z, -a[..., 0]], -1),
        jnp.stack([-a[..., 1], a[..., 0], z], -1),
    ], -2)


def rot_x(phi):
    """(18): passive rotation about x."""
    c, s = jnp.cos(phi), jnp.sin(phi)
    o, z = jnp.ones_like(c), jnp.zeros_like(c)
    return jnp.array([[o, z, z], [z, c, s], [z, -s, c]])


def rot_y(theta):
    """(19): passive rotation about y."""
    c, s = jnp.cos(theta), jnp.sin(theta)
    o, z = jnp.ones_like(c), jnp.zeros_like(c)
    return jnp.array([[c, z, -s], [z, o, z], [s, z, c]])


def rot_z(psi):
    """(20): passive rotation about z."""
    c, s = jnp.cos(psi), jnp.sin(psi)
    o, z = jnp.ones_like(c), jnp.zeros_like(c)
    return jnp.array([[c, s, z], [-s, c, z], [z, z, o]])


def euler_ypr_to_rotmat(phi, theta, psi) -> Float[Array, "3 3"]:
    """(17): ``R^{CL} = R_x(phi) R_y(theta) R_z(psi)`` (roll, pitch, yaw)."""
    return rot_x(phi) @ rot_y(theta) @ rot_z(psi)


def euler_ypr_from_rotmat(R: Float[Array, "... 3 3"]) -> Float[Array, "... 3"]:
    """The inverse of (17): ``(phi, theta, psi)`` (rad) with ``R = R_x(phi) R_y(theta) R_z(psi)``, pitch
    ``theta`` in ``[-pi/2, pi/2]`` (``R[..., 0, 2] = -sin(theta)``, clipped to [-1, 1] against rounding)."""
    theta = -jnp.arcsin(jnp.clip(R[..., 0, 2], -1.0, 1.0))
    phi = jnp.arctan2(R[..., 1, 2], R[..., 2, 2])
    psi = jnp.arctan2(R[..., 0, 1], R[..., 0, 0])
    return jnp.stack([phi, theta, psi], axis=-1)


def euler_rates_matrix(phi, theta) -> Float[Array, "3 3"]:
    """(29): maps ``omega_CL^C`` to ``(phi_dot, theta_dot, psi_dot)``."""
    sp, cp, tt, ct = jnp.sin(phi), jnp.cos(phi), jnp.tan(theta), jnp.cos(theta)
    o, z = jnp.ones_like(sp), jnp.zeros_like(sp)
    return jnp.array([[o, sp * tt, cp * tt], [z, cp, -sp], [z, sp / ct, cp / ct]])


def quat_multiply(p: Float[Array, "... 4"], q: Float[Array, "... 4"]) -> Float[Array, "... 4"]:
    """Hamilton product ``p * q`` (scalar first); eq. (3) of the hexarotor paper."""
    pw, pv = p[..., 0], p[..., 1:]
    qw, qv = q[..., 0], q[..., 1:]
    w = pw * qw - jnp.sum(pv * qv, axis=-1)
    v = pw[..., None] * qv + qw[..., None] * pv + jnp.cross(pv, qv)
    return jnp.concatenate([w[..., None], v], axis=-1)


def quat_conjugate(q: Float[Array, "... 4"]) -> Float[Array, "... 4"]:
    """``(w, -x, -y, -z)``: the inverse of a unit quaternion."""
    return jnp.concatenate([q[..., :1], -q[..., 1:]], axis=-1)


def quat_normalize(q: Float[Array, "... 4"]) -> Float[Array, "... 4"]:
    return q / jnp.linalg.norm(q, axis=-1, keepdims=True)


def quat_to_rotmat(q: Float[Array, "... 4"]) -> Float[Array, "... 3 3"]:
    """Rotation matrix of a unit quaternion (active): ``R @ v`` rotates ``v`` by ``q``. ``q`` is used as given
    (normalize a drifting integrated state with :func:`quat_normalize` first)."""
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    rows = [
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ]
    return jnp.stack([jnp.stack(r, -1) for r in rows], -2)


def rotmat_to_quat(R) -> Float[Array, "4"]:
    """Unit quaternion (w >= 0 branch, computed robustly with the largest-diagonal rule)."""
    tr = jnp.trace(R)
    cands = jnp.stack([
        jnp.array([1 + tr, R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]]),
        jnp.array([R[2, 1] - R[1, 2], 1 + R[0, 0] - R[1, 1] - R[2, 2], R[0, 1] + R[1, 0], R[0, 2] + R[2, 0]]),
        jnp.array([R[0, 2] - R[2, 0], R[0, 1] + R[1, 0], 1 - R[0, 0] + R[1, 1] - R[2, 2], R[1, 2] + R[2, 1]]),
        jnp.array([R[1, 0] - R[0, 1], R[0, 2] + R[2, 0], R[1, 2] + R[2, 1], 1 - R[0, 0] - R[1, 1] + R[2, 2]]),
    ])
    i = jnp.argmax(jnp.array([tr, R[0, 0], R[1, 1], R[2, 2]]))
    q = cands[i]
    q = q / jnp.linalg.norm(q)
    return jnp.where(q[0] < 0, -q, q)


def quat_derivative(q, omega_body):
    """``q_dot = 1/2 q * (0, omega)`` with ``omega`` (rad/s) in the body frame."""
    zero = jnp.zeros(omega_body.shape[:-1] + (1,), dtype=omega_body.dtype)
    return 0.5 * quat_multiply(q, jnp.concatenate([zero, omega_body], axis=-1))


def quat_from_axis_angle(angle, axis) -> Float[Array, "... 4"]:
    """``q(delta, n) = (cos(delta/2), sin(delta/2) n)``, eq. (2) of the hexarotor paper (``angle`` in rad)."""
    axis = jnp.asarray(axis, dtype=float)
    angle = jnp.asarray(angle, dtype=float)
    return jnp.concatenate([jnp.cos(angle / 2)[..., None], jnp.sin(angle / 2)[..., None] * axis], axis=-1)


def quat_from_rpy(roll, pitch, yaw) -> Float[Array, "... 4"]:
    """Roll-pitch-yaw (rad; ``R = R_z(yaw) R_y(pitch) R_x(roll)``, active) to a quaternion."""
    qx = quat_from_axis_angle(roll, jnp.array([1.0, 0, 0]))
    qy = quat_from_axis_angle(pitch, jnp.array([0, 1.0, 0]))
    qz = quat_from_axis_angle(yaw, jnp.array([0, 0, 1.0]))
    return quat_multiply(qz, quat_multiply(qy, qx))


def rpy_from_quat(q) -> Float[Array, "... 3"]:
    """Inverse of :func:`quat_from_rpy` (ZYX Euler angles, rad), shape ``(..., 3)``."""
    R = quat_to_rotmat(quat_normalize(q))
    roll = jnp.arctan2(R[..., 2, 1], R[..., 2, 2])
    pitch = -jnp.arcsin(jnp.clip(R[..., 2, 0], -1.0, 1.0))
    yaw = jnp.arctan2(R[..., 1, 0], R[..., 0, 0])
    return jnp.stack([roll, pitch, yaw], axis=-1)


def rotation_about_axis(n: Float[Array, "3"], s, c) -> Float[Array, "3 3"]:
    """Rodrigues' active rotation about the unit axis ``n`` by the angle with sine ``s`` and cosine ``c``."""
    N = skew(n)
    return jnp.eye(3, dtype=N.dtype) + s * N + (1.0 - c) * (N @ N)


def rotation_from_rotvec(r: Float[Array, "3"]) -> Float[Array, "3 3"]:
    """``exp(<r>)`` for a rotation vector ``r`` (rad; safe at ``r = 0``)."""
    th2 = r @ r
    small = th2 < 1e-24
    th = jnp.sqrt(jnp.where(small, 1.0, th2))
    n = jnp.where(small, jnp.array([1.0, 0.0, 0.0], dtype=r.dtype), r / th)
    ang = jnp.where(small, 0.0, th)
    return rotation_about_axis(n, jnp.sin(ang), jnp.cos(ang))


def rotation_to_direction(v: Float[Array, "3"]) -> Float[Array, "3 3"]:
    """The rotation about an axis perpendicular to e_z that maps e_z onto the unit vector ``v``.

    The angle is ``atan2(|e_z x v|, v_z)``, accurate near both poles; for ``v = -e_z`` exactly the axis is
    e_x and the result is exactly ``diag(1, -1, -1)``.
    """
    c = jnp.array([-v[1], v[0], 0.0])  # e_z x v
    s2 = c @ c
    small = s2 < 1e-300
    s = jnp.sqrt(jnp.where(small, 1.0, s2))
    n = jnp.where(small, jnp.array([1.0, 0.0, 0.0]), c / s)
    s = jnp.where(small, 0.0, s)
    return rotation_about_axis(n, s, v[2])


def uniform_rotation(key) -> Float[Array, "3 3"]:
    """A rotation uniformly distributed on SO(3) (Haar measure): a normalized 4-D Gaussian quaternion."""
    q = jax.random.normal(key, (4,))
    return quat_to_rotmat(q / jnp.linalg.norm(q))


def inv3(M: Float[Array, "3 3"]) -> Float[Array, "3 3"]:
    """Inverse of a 3x3 matrix by the adjugate (rows are cross products of columns): elementwise only, so it
    fuses into GPU kernels instead of calling a batched LAPACK solve every RK4 stage."""
    c0, c1, c2 = M[:, 0], M[:, 1], M[:, 2]
    r0, r1, r2 = jnp.cross(c1, c2), jnp.cross(c2, c0), jnp.cross(c0, c1)
    det = c0 @ r0
    return jnp.stack([r0, r1, r2]) / det
