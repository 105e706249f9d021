"""Generic multi-rotor with generically oriented, unidirectional propellers (Michieletto et al., Section 3).

Model (equation numbers of ``shared/seeds/002``):

* rotor ``i`` at ``p_i`` (body frame) spins about the unit axis ``z_i`` with signed rate ``omega_i = sigma_i Omega_i``
  (``Omega_i >= 0``: the rotors are unidirectional, each turns only in its own sense ``sigma_i``); the generalized
  input is ``u_i = sigma_i |omega_i| omega_i = Omega_i^2`` (8);
* ``F = [c_f,i z_i]`` and ``M = [c_f,i p_i x z_i + c_tau,i z_i]`` with ``c_tau,i = -sigma_i c_tau+,i`` (9)-(11);
* rigid body (12): ``p' = v``, ``q' = q o (0, w) / 2``, ``m v' = -m g e3 + R(q) F u``, ``J w' = -w x J w + M u``.

Realistic effects of Section 7 (each switchable; all numbers live in ``params``):

* rotor-rate limits ``[rate_min, rate_max]`` (rad/s): a command ``u`` outside ``[rate_min^2, rate_max^2]`` is clipped
  (negative ``u`` would need a reversed rotor); with ``limit_rates=False`` the plant is the ideal model (12): no
  limits and ``u`` of either sign (a reversible rotor, ``Omega = sign(u) sqrt|u|``);
* quantized commands: the rate command is rounded to a grid of ``quant_step`` (rad/s) above ``rate_min``;
* first-order motors ``Omega' = (Omega_cmd - Omega) / tau_motor``;
* rotor-rate noise (Section 7: "rotational velocity dependent Gaussian noise"; Table 2 gives no number):
  ``Omega_eff = Omega (1 + rotor_rel n)``, ``n ~ N(0, 1)`` drawn once per control period;
* noisy feedback (Table 2) in :meth:`MultirotorPlant.measure`. Delay and sampling are a controller wrapper
  (:class:`mcdesign.hexarotor.controller.DelayedSampledFeedback`) because they need memory across steps.

Conventions: quaternions are ``[eta, eps]`` (scalar first), ``q`` rotates body to world; world ``z`` points up.

The plant state is a dict ``{"t", "p", "q", "v", "w", "rotor"}``. ``t`` is a clock (``t' = 1``): the engine's
``step_stats`` does not receive the time, and the scenarios need it to average over a steady-state window.
"""

from __future__ import annotations

from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np

import mcdesign  # noqa: F401  (float64)

__all__ = [
    "quat_mul", "quat_conj", "quat_to_rot", "quat_axis_angle", "quat_from_rpy", "rpy_from_quat", "rot_x",
    "rot_y", "rot_z", "skew", "star_geometry", "allocation_matrices", "Perturbation", "MultirotorPlant",
    "nominal_params", "HZ", "inv3",
]

HZ = 2.0 * np.pi  # rad/s per Hz


# ----------------------------------------------------------------------------------------------- quaternions
def quat_mul(a, b):
    """Quaternion product ``a o b`` (3)."""
    ea, va = a[..., 0], a[..., 1:]
    eb, vb = b[..., 0], b[..., 1:]
    eta = ea * eb - jnp.sum(va * vb, axis=-1)
    vec = ea[..., None] * vb + eb[..., None] * va + jnp.cross(va, vb)
    return jnp.concatenate([eta[..., None], vec], axis=-1)


def quat_conj(q):
    return jnp.concatenate([q[..., :1], -q[..., 1:]], axis=-1)


def skew(w):
    z = jnp.zeros_like(w[..., 0])
    return jnp.stack([
        jnp.stack([z, -w[..., 2], w[..., 1]], -1),
        jnp.stack([w[..., 2], z, -w[..., 0]], -1),
        jnp.stack([-w[..., 1], w[..., 0], z], -1),
    ], -2)


def quat_to_rot(q):
    """R(q) of (1) (``q`` normalized first, so a slightly denormalized state still gives a rotation)."""
    q = q / jnp.linalg.norm(q, axis=-1, keepdims=True)
    eta, eps = q[..., 0], q[..., 1:]
    S = skew(eps)
    return jnp.eye(3) + 2.0 * eta[..., None, None] * S + 2.0 * S @ S


def quat_axis_angle(angle, axis):
    """``q(delta, n)`` of (2)."""
    axis = jnp.asarray(axis, dtype=float)
    angle = jnp.asarray(angle, dtype=float)
    return jnp.concatenate([jnp.cos(angle / 2)[..., None], jnp.sin(angle / 2)[..., None] * axis], axis=-1)


def quat_from_rpy(roll, pitch, yaw):
    """Roll-pitch-yaw (R = Rz(yaw) Ry(pitch) Rx(roll)) to quaternion."""
    qx = quat_axis_angle(roll, jnp.array([1.0, 0, 0]))
    qy = quat_axis_angle(pitch, jnp.array([0, 1.0, 0]))
    qz = quat_axis_angle(yaw, jnp.array([0, 0, 1.0]))
    return quat_mul(qz, quat_mul(qy, qx))


def rpy_from_quat(q):
    """Inverse of :func:`quat_from_rpy` (ZYX Euler angles), shape ``(..., 3)``."""
    R = quat_to_rot(q)
    roll = jnp.arctan2(R[..., 2, 1], R[..., 2, 2])
    pitch = -jnp.arcsin(jnp.clip(R[..., 2, 0], -1.0, 1.0))
    yaw = jnp.arctan2(R[..., 1, 0], R[..., 0, 0])
    return jnp.stack([roll, pitch, yaw], axis=-1)


def rot_x(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def rot_y(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def rot_z(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def inv3(A):
    """Inverse of a 3 x 3 matrix by cofactors (elementwise: compiles much faster than a batched LAPACK solve)."""
    c0 = jnp.cross(A[1], A[2])
    c1 = jnp.cross(A[2], A[0])
    c2 = jnp.cross(A[0], A[1])
    det = A[0] @ c0
    return jnp.stack([c0, c1, c2], axis=1) / det


# ------------------------------------------------------------------------------------------------- geometry
def star_geometry(arm_length: float, alpha, beta, n: int = 6):
    """Star-shaped multi-rotor of Section 7: positions (65) and spin axes (66), both ``(n, 3)`` (numpy).

    ``p_i = Rz(gamma_i) [l, 0, 0]``, ``z_i = Rz(gamma_i) Ry(beta_i) Rx(alpha_i) e3``, ``gamma_i = 2 pi (i-1) / n``.
    (66) is followed; the text's "alpha about x, then beta about the resulting y" would be Rx Ry (see ERRATA).
    """
    alpha = np.broadcast_to(np.asarray(alpha, dtype=float), (n,))
    beta = np.broadcast_to(np.asarray(beta, dtype=float), (n,))
    pos, axes = [], []
    for i in range(n):
        Rg = rot_z(2 * np.pi * i / n)
        pos.append(Rg @ np.array([arm_length, 0.0, 0.0]))
        axes.append(Rg @ rot_y(beta[i]) @ rot_x(alpha[i]) @ np.array([0.0, 0.0, 1.0]))
    return np.array(pos), np.array(axes)


def allocation_matrices(positions, axes, c_f, c_tau_plus, sigma):
    """``F, M`` (3 x n) of (9)-(11). Works on numpy and jax arrays (jnp ops)."""
    positions, axes = jnp.asarray(positions), jnp.asarray(axes)
    c_f = jnp.broadcast_to(jnp.asarray(c_f, dtype=float), axes.shape[:1])
    c_tau = -jnp.asarray(sigma, dtype=float) * jnp.broadcast_to(jnp.asarray(c_tau_plus, dtype=float), axes.shape[:1])
    F = (c_f[:, None] * axes).T
    M = (c_f[:, None] * jnp.cross(positions, axes) + c_tau[:, None] * axes).T
    return F, M


# -------------------------------------------------------------------------------------------------- plant
@dataclass(frozen=True)
class Perturbation:
    """Monte Carlo spread of a vehicle (1-sigma; normal draws truncated at 3 sigma)."""

    mass_rel: float = 0.05
    inertia_rel: float = 0.10        # each diagonal entry independently
    c_f_rel: float = 0.05            # each rotor independently
    c_tau_rel: float = 0.10
    position_std_m: float = 0.005    # each coordinate of each rotor position
    axis_std_rad: float = 0.0        # small random rotation of each spin axis


@dataclass(frozen=True)
class MultirotorPlant:
    n_rotors: int = 6
    motor_dynamics: bool = True
    quantize: bool = True
    limit_rates: bool = True
    perturbation: Perturbation = Perturbation()
    quat_norm_gain: float = 1.0  # pulls |q| back to 1 during integration (q' += gain (1 - |q|^2) q)

    # -- engine API ------------------------------------------------------------------------------------------
    def dynamics(self, params, x, u):
        rate = x["rotor"] if self.motor_dynamics else u["rate"]
        rate_eff = rate * (1.0 + u["noise"])
        uu = rate_eff * jnp.abs(rate_eff)
        F, M = allocation_matrices(params["positions"], params["axes"], params["c_f"], params["c_tau"],
                                   params["sigma"])
        q, w = x["q"], x["w"]
        R = quat_to_rot(q)
        J = params["J"]
        q_dot = 0.5 * quat_mul(q, jnp.concatenate([jnp.zeros(1), w])) \
            + self.quat_norm_gain * (1.0 - q @ q) * q
        v_dot = -params["g"] * jnp.array([0.0, 0.0, 1.0]) + R @ (F @ uu) / params["m"]
        w_dot = inv3(J) @ (-jnp.cross(w, J @ w) + M @ uu)
        rotor_dot = (u["rate"] - x["rotor"]) / params["tau_motor"] if self.motor_dynamics \
            else jnp.zeros_like(x["rotor"])
        return {"t": jnp.ones(()), "p": x["v"], "q": q_dot, "v": v_dot, "w": w_dot, "rotor": rotor_dot}

    def command_to_rate(self, params, u):
        """Rotor-rate command (rad/s) for the generalized input ``u`` (limits, then quantization)."""
        lo, hi = params["rate_min"], params["rate_max"]
        if self.limit_rates:
            rate = jnp.sqrt(jnp.clip(u, lo**2, hi**2))
        else:  # ideal: no limits at all, the rotor may reverse (rate |rate| = u), as in the paper's analysis
            rate = jnp.sign(u) * jnp.sqrt(jnp.abs(u))
        if self.quantize:
            step = params["quant_step"]
            levels = jnp.round((rate - lo) / step)
            if self.limit_rates:  # the highest level that does not exceed the limit
                levels = jnp.clip(levels, 0.0, jnp.floor((hi - lo) / step + 1e-9))
            rate = lo + levels * step
        return rate

    def actuate(self, params, command, key):
        u = command["u"] if isinstance(command, dict) else command
        rate = self.command_to_rate(params, u)
        noise = params["noise"]["rotor_rel"] * jax.random.normal(key, rate.shape)
        return {"rate": rate, "noise": noise}

    def measure(self, params, x, key):
        n = params["noise"]
        kp, kv, kq, kw = jax.random.split(key, 4)
        q = x["q"] + n["q"] * jax.random.normal(kq, (4,))
        q = q / jnp.linalg.norm(q)
        return {"p": x["p"] + n["p"] * jax.random.normal(kp, (3,)),
                "v": x["v"] + n["v"] * jax.random.normal(kv, (3,)),
                "q": q,
                "w": x["w"] + n["w"] * jax.random.normal(kw, (3,))}

    def perturb(self, params, key):
        pt = self.perturbation
        n = self.n_rotors
        ks = jax.random.split(key, 6)
        tn = lambda k, shape: jax.random.truncated_normal(k, -3.0, 3.0, shape)  # noqa: E731
        out = dict(params)
        out["m"] = params["m"] * (1.0 + pt.mass_rel * tn(ks[0], ()))
        out["J"] = params["J"] * (1.0 + pt.inertia_rel * jnp.diag(tn(ks[1], (3,))))
        out["c_f"] = params["c_f"] * (1.0 + pt.c_f_rel * tn(ks[2], (n,)))
        out["c_tau"] = params["c_tau"] * (1.0 + pt.c_tau_rel * tn(ks[3], (n,)))
        out["positions"] = params["positions"] + pt.position_std_m * tn(ks[4], (n, 3))
        if pt.axis_std_rad > 0:
            rv = pt.axis_std_rad * tn(ks[5], (n, 3))
            axes = params["axes"] + jnp.cross(rv, params["axes"])
            out["axes"] = axes / jnp.linalg.norm(axes, axis=1, keepdims=True)
        return out

    # -- helpers ---------------------------------------------------------------------------------------------
    def hover_state(self, p, q, rotor=None):
        rotor = jnp.zeros(self.n_rotors) if rotor is None else jnp.asarray(rotor, dtype=float)
        return {"t": jnp.zeros(()), "p": jnp.asarray(p, dtype=float), "q": jnp.asarray(q, dtype=float),
                "v": jnp.zeros(3), "w": jnp.zeros(3), "rotor": rotor}


def nominal_params(*, positions, axes, c_f, c_tau_plus, sigma, mass, inertia, gravity=9.81,
                   rate_min_hz=0.0, rate_max_hz=np.inf, tau_motor=0.005, quant_step_hz=0.12,
                   noise=None) -> dict:
    """Plant parameter pytree. Rates are given in Hz and stored in rad/s. ``noise`` keys: p, v, q, w, rotor_rel."""
    positions = np.asarray(positions, dtype=float)
    n = positions.shape[0]
    noise = dict(noise or {})
    noise_full = {k: float(noise.get(k, 0.0)) for k in ("p", "v", "q", "w", "rotor_rel")}
    J = np.asarray(inertia, dtype=float)
    if J.shape == (3,):
        J = np.diag(J)
    return {
        "positions": jnp.asarray(positions), "axes": jnp.asarray(axes, dtype=float),
        "c_f": jnp.broadcast_to(jnp.asarray(c_f, dtype=float), (n,)),
        "c_tau": jnp.broadcast_to(jnp.asarray(c_tau_plus, dtype=float), (n,)),
        "sigma": jnp.asarray(sigma, dtype=float), "m": jnp.asarray(float(mass)), "J": jnp.asarray(J),
        "g": jnp.asarray(float(gravity)),
        "rate_min": jnp.asarray(rate_min_hz * HZ), "rate_max": jnp.asarray(min(rate_max_hz * HZ, 1e12)),
        "tau_motor": jnp.asarray(float(tau_motor)), "quant_step": jnp.asarray(quant_step_hz * HZ),
        "noise": {k: jnp.asarray(v) for k, v in noise_full.items()},
    }
