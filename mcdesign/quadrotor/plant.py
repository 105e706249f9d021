"""Quadrotor attitude as a torque-actuated rigid body: equations (6)-(7) of Fritsch, "Fast Tracking Control for
the Thrust Direction of a Quadrotor Helicopter".

State ``x = {"R": R_BI (3, 3), "w": omega_B^IB (3,) rad/s}``; ``R_BI`` maps inertial (north-east-down)
coordinates to body coordinates, so the body z-axis in inertial coordinates is ``R_BI.T @ e_z`` and a direction
``z_dI`` seen from the body is ``z_dB = R_BI @ z_dI``.

    R_dot   = -<w> R                                  (6)
    J w_dot = -<w> J w + tau + tau_dist               (7)

with ``<w>`` the skew matrix (:func:`mcdesign.rotations.skew`). The paper's disturbance is a constant
``tau_hat_z e_z``; ``tau_dist`` (N m) is a constant body-fixed vector whose z-component is that disturbance (its
xy-components default to zero and are outside the paper's analysis).

Parameters: :class:`QuadrotorParams` (``J`` (3, 3) inertia in B (kg m^2), ``tau_dist`` (3,) constant body torque
(N m)), built from the config's principal moments by :func:`nominal_params`.

``perturb`` draws a vehicle with an inertia mismatch (principal moments scaled by ``1 + U(-rel, rel)`` each,
principal axes rotated by a random rotation of angle ``U(0, tilt)`` about a uniform axis) and a disturbance
torque (``tau_hat_z ~ U(-dist_z, dist_z)``, an xy part uniform in a disk of radius ``dist_xy``), both added to
the nominal values. The controller keeps the nominal inertia, so a perturbed vehicle is a model mismatch.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import jax
import jax.numpy as jnp
from jaxtyping import Array, Float

from ..rotations import rotation_from_rotvec, skew

__all__ = ["QuadrotorParams", "QuadrotorAttitude", "nominal_params", "body_z_inertial"]


class QuadrotorParams(NamedTuple):
    """The vehicle the attitude plant (6)-(7) integrates (a perturbed draw replaces both fields)."""

    J: Float[Array, "3 3"]
    """Inertia in the body frame B, kg m^2."""
    tau_dist: Float[Array, "3"]
    """Constant body-frame disturbance torque, N m (its z-component is the paper's tau_hat_z)."""


def nominal_params(inertia_diag: tuple[float, float, float],
                   tau_dist: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> QuadrotorParams:
    """The nominal vehicle from principal moments ``(J1, J1, J2)`` (kg m^2, ``parameters.inertia``) and a constant
    body torque (N m)."""
    return QuadrotorParams(J=jnp.diag(jnp.asarray(inertia_diag, dtype=float)),
                           tau_dist=jnp.asarray(tau_dist, dtype=float))


@dataclass(frozen=True)
class QuadrotorAttitude:
    """The rigid-body attitude plant (6)-(7); perturbation magnitudes are static fields.

    inertia_rel:   principal moments scaled by 1 + U(-inertia_rel, inertia_rel), independently per axis
    axis_tilt_deg: principal axes rotated by a random rotation of angle U(0, axis_tilt_deg) (deg)
    dist_z:        tau_hat_z ~ U(-dist_z, dist_z) (N m) added to the nominal disturbance
    dist_xy:       xy disturbance (N m) uniform in a disk of this radius (outside the paper's assumptions)
    rate_noise:    white gyro noise (rad/s, standard deviation per axis) on the measured rates
    """

    inertia_rel: float = 0.0
    axis_tilt_deg: float = 0.0
    dist_z: float = 0.0
    dist_xy: float = 0.0
    rate_noise: float = 0.0

    def dynamics(self, params: QuadrotorParams, x, u):
        R, w = x["R"], x["w"]
        J = params.J
        tau = u["tau"] if isinstance(u, dict) else u
        w_dot = jnp.linalg.solve(J, -jnp.cross(w, J @ w) + tau + params.tau_dist)
        return {"R": -skew(w) @ R, "w": w_dot}

    def actuate(self, params, command, key):
        return {"tau": command["tau"] if isinstance(command, dict) else command}

    def measure(self, params, x, key):
        if self.rate_noise == 0.0:
            return {"R": x["R"], "w": x["w"]}
        return {"R": x["R"], "w": x["w"] + self.rate_noise * jax.random.normal(key, (3,))}

    def perturb(self, params: QuadrotorParams, key) -> QuadrotorParams:
        k_scale, k_axis, k_ang, k_z, k_xy_r, k_xy_a = jax.random.split(key, 6)
        scale = 1.0 + self.inertia_rel * jax.random.uniform(k_scale, (3,), minval=-1.0, maxval=1.0)
        axis = jax.random.normal(k_axis, (3,))
        axis = axis / jnp.linalg.norm(axis)
        angle = jnp.deg2rad(self.axis_tilt_deg) * jax.random.uniform(k_ang, ())
        Q = rotation_from_rotvec(angle * axis)
        S = jnp.diag(jnp.sqrt(scale))
        J = Q @ (S @ params.J @ S) @ Q.T
        J = 0.5 * (J + J.T)
        tz = self.dist_z * jax.random.uniform(k_z, (), minval=-1.0, maxval=1.0)
        r = self.dist_xy * jnp.sqrt(jax.random.uniform(k_xy_r, ()))
        a = 2 * jnp.pi * jax.random.uniform(k_xy_a, ())
        tau = params.tau_dist + jnp.array([r * jnp.cos(a), r * jnp.sin(a), tz])
        return QuadrotorParams(J=J, tau_dist=tau)


def body_z_inertial(R):
    """The body z-axis in inertial coordinates (the negative thrust direction)."""
    return R[2, :]
