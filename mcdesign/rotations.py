"""Rotations: skew matrices, the paper's Euler yaw-pitch-roll sequence (17)-(20), and quaternions.

Conventions: ``R^{AB}`` maps coordinates in frame B to frame A (``v^A = R^{AB} v^B``). The elementary
rotations (18)-(20) are *passive* (frame) rotations, as printed in the paper. Quaternions are scalar-first
``(w, x, y, z)`` and represent the active rotation of B into E, so ``quat_to_rotmat(q_EB) = R^{EB}``.
"""

from __future__ import annotations

import jax.numpy as jnp
from jaxtyping import Array, Float

__all__ = ["inv3", "skew", "rot_x", "rot_y", "rot_z", "euler_ypr_to_rotmat", "euler_rates_matrix",
           "quat_multiply", "quat_to_rotmat", "rotmat_to_quat", "quat_normalize", "quat_derivative"]


def skew(a: Float[Array, "3"]) -> Float[Array, "3 3"]:
    """``[[a x]]``, so that ``skew(a) @ b == cross(a, b)``."""
    z = jnp.zeros_like(a[0])
    return jnp.array([[z, -a[2], a[1]], [a[2], z, -a[0]], [-a[1], a[0], z]])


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


def euler_rates_matrix(phi, theta) -> Float[Array, "3 3"]:
    """(29): maps ``omega_CL^C`` to ``(phi_dot, theta_dot, psi_dot)``."""
    sp, cp, tt, ct = jnp.sin(phi), jnp.cos(phi), jnp.tan(theta), jnp.cos(theta)
    o, z = jnp.ones_like(sp), jnp.zeros_like(sp)
    return jnp.array([[o, sp * tt, cp * tt], [z, cp, -sp], [z, sp / ct, cp / ct]])


def quat_multiply(p, q):
    """Hamilton product ``p * q`` (scalar first)."""
    pw, pv = p[0], p[1:]
    qw, qv = q[0], q[1:]
    return jnp.concatenate([jnp.array([pw * qw - pv @ qv]), pw * qv + qw * pv + jnp.cross(pv, qv)])


def quat_normalize(q):
    return q / jnp.linalg.norm(q)


def quat_to_rotmat(q) -> Float[Array, "3 3"]:
    """Rotation matrix of a unit quaternion (active): ``R @ v`` rotates ``v`` by ``q``."""
    w, x, y, z = q[0], q[1], q[2], q[3]
    return jnp.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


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
    """``q_dot = 1/2 q * (0, omega)`` with ``omega`` in the body frame."""
    return 0.5 * quat_multiply(q, jnp.concatenate([jnp.zeros(1, dtype=omega_body.dtype), omega_body]))


def inv3(M: Float[Array, "3 3"]) -> Float[Array, "3 3"]:
    """Inverse of a 3x3 matrix by the adjugate (rows are cross products of columns): elementwise only, so it
    fuses into GPU kernels instead of calling a batched LAPACK solve every RK4 stage."""
    c0, c1, c2 = M[:, 0], M[:, 1], M[:, 2]
    r0, r1, r2 = jnp.cross(c1, c2), jnp.cross(c2, c0), jnp.cross(c0, c1)
    det = c0 @ r0
    return jnp.stack([r0, r1, r2]) / det
