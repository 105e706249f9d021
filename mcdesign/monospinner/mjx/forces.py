"""The map between the Monospinner's 14-state and MuJoCo's ``(qpos, qvel, act)``, and the force law evaluated
from the MuJoCo state (thrust, the propeller hinge torque that holds the rotor's spin, the airframe drag (7));
see :mod:`mcdesign.monospinner.mjx`."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from ...rotations import quat_to_rotmat
from ..dynamics import DEFAULT_OPTIONS, ModelOptions, drag_torque
from ..vehicle import VehicleParams

__all__ = ["SPIN_TIME_CONSTANT", "state_to_mujoco", "state_from_mujoco", "force_law", "numpy_vehicle"]

SPIN_TIME_CONSTANT = 0.005  # s: the drift-removing propeller speed servo (zero on the exact manifold)


def state_to_mujoco(x, p: VehicleParams, c=None):
    """Our 14-state -> MuJoCo ``(qpos (8), qvel (7), act (1))`` as one 16-vector."""
    c = jnp.zeros(3, x.dtype) if c is None else jnp.asarray(c, x.dtype)
    s, v, q, w, f = x[0:3], x[3:6], x[6:10], x[10:13], x[13]
    R = quat_to_rotmat(q)
    Om = p.n_P_B @ w + jnp.sqrt(jnp.maximum(f, 0.0) / p.thrust_coefficient)
    z = jnp.zeros((1,), x.dtype)
    return jnp.concatenate([s - R @ c, q, z, v - R @ jnp.cross(w, c), w, Om[None], f[None]])


def state_from_mujoco(xm, c=None):
    """MuJoCo 16-vector ``(qpos, qvel, act)`` -> our 14-state."""
    c = jnp.zeros(3, xm.dtype) if c is None else jnp.asarray(c, xm.dtype)
    p, q, pd, w, f = xm[0:3], xm[3:7], xm[8:11], xm[11:14], xm[15]
    R = quat_to_rotmat(q)
    return jnp.concatenate([p + R @ c, pd + R @ jnp.cross(w, c), q, w, f[None]])


def force_law(p: VehicleParams, omega_B, Omega, f_motor, f_com, opts: ModelOptions = DEFAULT_OPTIONS,
              spin_time_constant: float = SPIN_TIME_CONSTANT):
    """``(hinge torque, thrust, drag torque in B)`` from the MuJoCo state (see the module docstring)."""
    rel = Omega - p.n_P_B @ omega_B
    thrust = p.thrust_coefficient * rel * jnp.abs(rel)
    f_dot = (f_com - f_motor) / p.motor_time_constant
    tiny = jnp.finfo(omega_B.dtype).tiny
    safe = jnp.sqrt(jnp.maximum(p.thrust_coefficient * f_motor, tiny))
    spin = jnp.sqrt(jnp.maximum(f_motor, 0.0) / p.thrust_coefficient)
    k_s = p.propeller_inertia / spin_time_constant
    tau = p.torque_to_thrust * thrust + p.propeller_inertia * f_dot / (2.0 * safe) + k_s * (spin - rel)
    return tau, thrust, drag_torque(p, omega_B, opts)


def numpy_vehicle(p: VehicleParams) -> dict:
    """The numbers of the force law as numpy (``n`` the unit propeller axis, ``kf``, ``kap``, ``IP``, ``tau``,
    ``K`` the drag coefficients) for the MuJoCo C paths, which run it outside JAX."""
    v = jax.tree.map(lambda a: np.asarray(a, float), p)
    return {"n": v.n_P_B / np.linalg.norm(v.n_P_B), "kf": float(v.thrust_coefficient), "kap": float(v.torque_to_thrust),
            "IP": float(v.propeller_inertia), "tau": float(v.motor_time_constant), "K": np.array(v.drag_B)}
