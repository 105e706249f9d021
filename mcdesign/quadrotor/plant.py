"""Quadrotor attitude as a torque-actuated rigid body: equations (6)-(7) of Fritsch's thrust-direction paper.

State ``x = {"R": R_BI (3, 3), "w": omega_B^IB (3,)}``; ``R_BI`` maps inertial (north-east-down) coordinates to
body coordinates, so the body z-axis in inertial coordinates is ``R_BI.T @ e_z`` and a direction ``z_dI``
seen from the body is ``z_dB = R_BI @ z_dI``.

    R_dot   = -<w> R                                  (6)
    J w_dot = -<w> J w + tau + tau_dist               (7)

The paper's disturbance is a constant ``tau_hat_z e_z``; ``tau_dist`` is a constant body-fixed vector whose
z-component is that disturbance (its xy-components default to zero and are outside the paper's analysis).

Parameters (a pytree): ``{"J": (3, 3) inertia in B, "tau_dist": (3,) constant body torque}``.

``perturb`` draws a vehicle with an inertia mismatch (principal moments scaled by ``1 + U(-rel, rel)`` each,
principal axes rotated by a random rotation of angle ``U(0, tilt)`` about a uniform axis) and a disturbance
torque (``tau_hat_z ~ U(-dist_z, dist_z)``, an xy part uniform in a disk of radius ``dist_xy``), both added to
the nominal values. The controller keeps the nominal inertia, so a perturbed vehicle is a model mismatch.
"""

from __future__ import annotations

from dataclasses import dataclass

import jax
import jax.numpy as jnp

__all__ = [
    "QuadrotorAttitude",
    "hat",
    "rotation_from_rotvec",
    "rotation_about_axis",
    "rotation_to_direction",
    "uniform_rotation",
    "quat_to_rotation",
    "nominal_params",
]


def hat(v):
    """The skew-symmetric matrix <v> with <v> b = v x b."""
    return jnp.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def rotation_about_axis(n, s, c):
    """Rodrigues' rotation about the unit axis ``n`` by the angle with sine ``s`` and cosine ``c``."""
    N = hat(n)
    return jnp.eye(3) + s * N + (1.0 - c) * (N @ N)


def rotation_from_rotvec(r):
    """exp(<r>) for a rotation vector ``r`` (safe at r = 0)."""
    th2 = r @ r
    small = th2 < 1e-24
    th = jnp.sqrt(jnp.where(small, 1.0, th2))
    n = jnp.where(small, jnp.array([1.0, 0.0, 0.0]), r / th)
    ang = jnp.where(small, 0.0, th)
    return rotation_about_axis(n, jnp.sin(ang), jnp.cos(ang))


def rotation_to_direction(v):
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


def quat_to_rotation(q):
    """Rotation matrix of a unit quaternion ``q = (w, x, y, z)``."""
    w, x, y, z = q
    return jnp.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


def uniform_rotation(key):
    """A rotation uniformly distributed on SO(3) (Haar measure): a normalized 4-D Gaussian quaternion."""
    q = jax.random.normal(key, (4,))
    return quat_to_rotation(q / jnp.linalg.norm(q))


def nominal_params(inertia_diag, tau_dist=(0.0, 0.0, 0.0)):
    """Plant parameters from principal moments ``(J1, J1, J2)`` and a constant body torque."""
    return {"J": jnp.diag(jnp.asarray(inertia_diag, dtype=float)), "tau_dist": jnp.asarray(tau_dist, dtype=float)}


@dataclass(frozen=True)
class QuadrotorAttitude:
    """The rigid-body attitude plant (6)-(7); perturbation magnitudes are static fields.

    inertia_rel:   principal moments scaled by 1 + U(-inertia_rel, inertia_rel), independently per axis
    axis_tilt_deg: principal axes rotated by a random rotation of angle U(0, axis_tilt_deg)
    dist_z:        tau_hat_z ~ U(-dist_z, dist_z) added to the nominal disturbance
    dist_xy:       xy disturbance uniform in a disk of this radius (outside the paper's assumptions)
    rate_noise:    white gyro noise (rad/s, standard deviation per axis) on the measured rates
    """

    inertia_rel: float = 0.0
    axis_tilt_deg: float = 0.0
    dist_z: float = 0.0
    dist_xy: float = 0.0
    rate_noise: float = 0.0

    def dynamics(self, params, x, u):
        R, w = x["R"], x["w"]
        J = params["J"]
        tau = u["tau"] if isinstance(u, dict) else u
        w_dot = jnp.linalg.solve(J, -jnp.cross(w, J @ w) + tau + params["tau_dist"])
        return {"R": -hat(w) @ R, "w": w_dot}

    def actuate(self, params, command, key):
        return {"tau": command["tau"] if isinstance(command, dict) else command}

    def measure(self, params, x, key):
        if self.rate_noise == 0.0:
            return {"R": x["R"], "w": x["w"]}
        return {"R": x["R"], "w": x["w"] + self.rate_noise * jax.random.normal(key, (3,))}

    def perturb(self, params, key):
        k_scale, k_axis, k_ang, k_z, k_xy_r, k_xy_a = jax.random.split(key, 6)
        scale = 1.0 + self.inertia_rel * jax.random.uniform(k_scale, (3,), minval=-1.0, maxval=1.0)
        axis = jax.random.normal(k_axis, (3,))
        axis = axis / jnp.linalg.norm(axis)
        angle = jnp.deg2rad(self.axis_tilt_deg) * jax.random.uniform(k_ang, ())
        Q = rotation_from_rotvec(angle * axis)
        S = jnp.diag(jnp.sqrt(scale))
        J = Q @ (S @ params["J"] @ S) @ Q.T
        J = 0.5 * (J + J.T)
        tz = self.dist_z * jax.random.uniform(k_z, (), minval=-1.0, maxval=1.0)
        r = self.dist_xy * jnp.sqrt(jax.random.uniform(k_xy_r, ()))
        a = 2 * jnp.pi * jax.random.uniform(k_xy_a, ())
        tau = params["tau_dist"] + jnp.array([r * jnp.cos(a), r * jnp.sin(a), tz])
        return {**params, "J": J, "tau_dist": tau}  # other keys pass through


def body_z_inertial(R):
    """The body z-axis in inertial coordinates (the negative thrust direction)."""
    return R[2, :]
