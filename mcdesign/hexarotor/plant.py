"""Generic multi-rotor with generically oriented, unidirectional propellers (Michieletto, Cenedese, Zaccarian,
Franchi, "Hierarchical nonlinear control for multi-rotor asymptotic stabilization based on zero-moment
direction", Section 3), and the realistic effects of its Section 7.

Model (the paper's equation numbers):

* rotor ``i`` at ``p_i`` (body frame, m) spins about the unit axis ``z_i`` (body frame) with signed rate
  ``omega_i = sigma_i Omega_i`` (rad/s; ``Omega_i >= 0``: the rotors are unidirectional, each turns only in its own
  sense ``sigma_i``); the generalized input is ``u_i = sigma_i |omega_i| omega_i = Omega_i^2`` ((rad/s)^2, (8));
* ``F = [c_f,i z_i]`` (N per (rad/s)^2) and ``M = [c_f,i p_i x z_i + c_tau,i z_i]`` (N m per (rad/s)^2) with
  ``c_tau,i = -sigma_i c_tau+,i`` (9)-(11);
* rigid body (12), world frame ``z`` up: ``p' = v``, ``q' = q o (0, w) / 2``, ``m v' = -m g e3 + R(q) F u``,
  ``J w' = -w x J w + M u`` (``w`` in the body frame, rad/s).

Realistic effects of Section 7 (each switchable; all numbers live in :class:`MultirotorParams`):

* rotor-rate limits ``[rate_min, rate_max]`` (rad/s): a command ``u`` outside ``[rate_min^2, rate_max^2]`` is clipped
  (negative ``u`` would need a reversed rotor); with ``limit_rates=False`` the plant is the ideal model (12): no
  limits and ``u`` of either sign (a reversible rotor, ``Omega = sign(u) sqrt|u|``);
* quantized commands: the rate command is rounded to the levels ``rate_min + k quant_step``, ``k = 0 ...
  quant_levels - 1`` (10 bits: 1024 levels, the top one 1023 steps above ``rate_min``), never above ``rate_max``;
* first-order motors ``Omega' = (Omega_cmd - Omega) / tau_motor``;
* rotor-rate noise (Section 7: "rotational velocity dependent Gaussian noise"; Table 2 gives no number):
  ``Omega_eff = Omega (1 + rotor_rel n)``, ``n ~ N(0, 1)`` drawn once per control period;
* noisy feedback (Table 2) in :meth:`MultirotorPlant.measure`. Delay and sampling are a controller wrapper
  (:class:`mcdesign.hexarotor.controller.DelayedSampledFeedback`) because they need memory across steps.

Conventions: quaternions are ``[eta, eps]`` (scalar first, :mod:`mcdesign.rotations`), ``q`` rotates body to
world. The plant state is a dict ``{"p", "q", "v", "w", "rotor"}`` (m, -, m/s, rad/s, rad/s).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from mcdesign.rotations import inv3, quat_multiply, quat_normalize, quat_to_rotmat

__all__ = ["HZ", "E_X", "E_Y", "E_Z", "star_geometry", "allocation_matrices", "FeedbackNoise", "MultirotorParams",
           "MultirotorPerturbation", "MultirotorPlant", "nominal_params", "rotor_rates_hz", "quat_angle"]

HZ = 2.0 * np.pi  # rad/s per Hz
E_X, E_Y, E_Z = np.eye(3)


def _rot(axis, angle) -> np.ndarray:
    """Active rotation by ``angle`` (rad) about the unit ``axis``: Rodrigues' formula of
    :func:`mcdesign.rotations.rotation_about_axis` in numpy (geometry is set up before any JAX backend starts)."""
    x, y, z = np.asarray(axis, dtype=float)
    N = np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])
    return np.eye(3) + np.sin(angle) * N + (1.0 - np.cos(angle)) * (N @ N)


# ------------------------------------------------------------------------------------------------- geometry
def star_geometry(arm_length: float, alpha, beta, n: int = 6):
    """Star-shaped multi-rotor of Section 7: positions (65) (m) and spin axes (66), both ``(n, 3)`` (numpy,
    body frame).

    ``p_i = Rz(gamma_i) [l, 0, 0]``, ``z_i = Rz(gamma_i) Ry(beta_i) Rx(alpha_i) e3``, ``gamma_i = 2 pi (i-1) / n``,
    with active rotations and ``alpha``, ``beta`` in rad (scalars or one per rotor). (66) is followed; the text's
    "alpha about x, then beta about the resulting y" would be ``Rx Ry``.
    """
    alpha = np.broadcast_to(np.asarray(alpha, dtype=float), (n,))
    beta = np.broadcast_to(np.asarray(beta, dtype=float), (n,))
    pos, axes = [], []
    for i in range(n):
        Rg = _rot(E_Z, 2 * np.pi * i / n)
        pos.append(Rg @ np.array([arm_length, 0.0, 0.0]))
        axes.append(Rg @ _rot(E_Y, beta[i]) @ _rot(E_X, alpha[i]) @ E_Z)
    return np.array(pos), np.array(axes)


def allocation_matrices(positions, axes, c_f, c_tau_plus, sigma, xp=jnp):
    """``F, M`` (3 x n) of (9)-(11): force (N) and moment (N m) per unit generalized input, body frame, with the
    array module ``xp`` (``jax.numpy``, traceable; ``numpy`` for config validation)."""
    positions, axes = xp.asarray(positions), xp.asarray(axes)
    c_f = xp.broadcast_to(xp.asarray(c_f, dtype=float), axes.shape[:1])
    c_tau = -xp.asarray(sigma, dtype=float) * xp.broadcast_to(xp.asarray(c_tau_plus, dtype=float), axes.shape[:1])
    F = (c_f[:, None] * axes).T
    M = (c_f[:, None] * xp.cross(positions, axes) + c_tau[:, None] * axes).T
    return F, M


# -------------------------------------------------------------------------------------------------- plant
class FeedbackNoise(NamedTuple):
    """Standard deviations of the noise (Table 2; the rotor-rate noise is relative): floats as configured, jax
    scalars inside :class:`MultirotorParams` (:func:`nominal_params`)."""

    p: Float[Array, ""] | float
    """Position feedback, m."""
    v: Float[Array, ""] | float
    """Velocity feedback, m/s."""
    q: Float[Array, ""] | float
    """Each quaternion component of the attitude feedback, 1."""
    w: Float[Array, ""] | float
    """Body rates, rad/s."""
    rotor_rel: Float[Array, ""] | float
    """Rotor rates, relative to the rate, 1."""


class MultirotorParams(NamedTuple):
    """The vehicle the plant integrates (:func:`nominal_params`; a perturbed draw replaces ``m``, ``J``, ``c_f``,
    ``c_tau``, ``positions`` and ``axes``). Body frame; ``n`` rotors."""

    positions: Float[Array, "n 3"]
    """Rotor positions p_i, m."""
    axes: Float[Array, "n 3"]
    """Unit spin axes z_i."""
    c_f: Float[Array, " n"]
    """Thrust coefficients, N per (rad/s)^2."""
    c_tau: Float[Array, " n"]
    """Drag-torque coefficients c_tau+ (the sign is sigma's), N m per (rad/s)^2."""
    sigma: Float[Array, " n"]
    """Spin senses, +1 or -1."""
    m: Float[Array, ""]
    """Mass, kg."""
    J: Float[Array, "3 3"]
    """Inertia, kg m^2."""
    g: Float[Array, ""]
    """Gravitational acceleration, m/s^2."""
    rate_min: Float[Array, ""]
    """Lowest rotor rate, rad/s."""
    rate_max: Float[Array, ""]
    """Highest rotor rate, rad/s."""
    tau_motor: Float[Array, ""]
    """Motor time constant, s."""
    quant_step: Float[Array, ""]
    """Rotor-rate quantization step, rad/s."""
    quant_levels: Float[Array, ""]
    """Number of quantization levels."""
    noise: FeedbackNoise
    """The feedback and rotor-rate noise."""


@dataclass(frozen=True)
class MultirotorPerturbation:
    """Monte Carlo spread of a vehicle (1-sigma; normal draws truncated at 3 sigma)."""

    mass_rel: float = 0.05
    inertia_rel: float = 0.10        # each diagonal entry independently
    c_f_rel: float = 0.05            # each rotor independently
    c_tau_rel: float = 0.10
    position_std_m: float = 0.005    # each coordinate of each rotor position, m
    axis_std_rad: float = 0.0        # small random rotation of each spin axis, rad


@dataclass(frozen=True)
class MultirotorPlant:
    """The multi-rotor (12) behind the engine's :class:`~mcdesign.engine.Plant` protocol.

    ``motor_dynamics``, ``quantize``, ``limit_rates`` switch the realistic effects; ``quat_norm_gain`` (1/s) pulls
    ``|q|`` back to 1 during integration (``q' += gain (1 - |q|^2) q``).
    """

    n_rotors: int = 6
    motor_dynamics: bool = True
    quantize: bool = True
    limit_rates: bool = True
    perturbation: MultirotorPerturbation = MultirotorPerturbation()
    quat_norm_gain: float = 1.0

    # -- engine API ------------------------------------------------------------------------------------------
    def dynamics(self, params: MultirotorParams, x, u):
        """``x'`` of (12) (and the motor lag) with the actuation ``u = {"rate", "noise"}`` held."""
        rate = x["rotor"] if self.motor_dynamics else u["rate"]
        rate_eff = rate * (1.0 + u["noise"])
        uu = rate_eff * jnp.abs(rate_eff)
        F, M = allocation_matrices(params.positions, params.axes, params.c_f, params.c_tau,
                                   params.sigma)
        q, w = x["q"], x["w"]
        R = quat_to_rotmat(quat_normalize(q))
        J = params.J
        q_dot = 0.5 * quat_multiply(q, jnp.concatenate([jnp.zeros(1), w])) \
            + self.quat_norm_gain * (1.0 - q @ q) * q
        v_dot = -params.g * jnp.array([0.0, 0.0, 1.0]) + R @ (F @ uu) / params.m
        w_dot = inv3(J) @ (-jnp.cross(w, J @ w) + M @ uu)
        rotor_dot = (u["rate"] - x["rotor"]) / params.tau_motor if self.motor_dynamics \
            else jnp.zeros_like(x["rotor"])
        return {"p": x["v"], "q": q_dot, "v": v_dot, "w": w_dot, "rotor": rotor_dot}

    def command_to_rate(self, params: MultirotorParams, u):
        """Rotor-rate command (rad/s) for the generalized input ``u`` ((rad/s)^2): limits, then quantization.

        Elementwise, so ``u`` may have any shape (a recorded ``(T, n)`` history gives the applied rates)."""
        lo, hi = params.rate_min, params.rate_max
        if self.limit_rates:
            rate = jnp.sqrt(jnp.clip(u, lo**2, hi**2))
        else:  # ideal: no limits at all, the rotor may reverse (rate |rate| = u), as in the paper's analysis
            rate = jnp.sign(u) * jnp.sqrt(jnp.abs(u))
        if self.quantize:
            step = params.quant_step
            levels = jnp.round((rate - lo) / step)
            if self.limit_rates:  # levels 0 ... quant_levels - 1, and none above the rate limit
                top = jnp.minimum(jnp.floor((hi - lo) / step + 1e-9), params.quant_levels - 1.0)
                levels = jnp.clip(levels, 0.0, top)
            rate = lo + levels * step
        return rate

    def actuate(self, params: MultirotorParams, command, key):
        u = command["u"] if isinstance(command, dict) else command
        rate = self.command_to_rate(params, u)
        noise = params.noise.rotor_rel * jax.random.normal(key, rate.shape)
        return {"rate": rate, "noise": noise}

    def measure(self, params: MultirotorParams, x, key):
        """Table 2 noise on ``p``, ``v``, ``q`` (renormalized) and ``w``."""
        n = params.noise
        kp, kv, kq, kw = jax.random.split(key, 4)
        q = x["q"] + n.q * jax.random.normal(kq, (4,))
        q = q / jnp.linalg.norm(q)
        return {"p": x["p"] + n.p * jax.random.normal(kp, (3,)),
                "v": x["v"] + n.v * jax.random.normal(kv, (3,)),
                "q": q,
                "w": x["w"] + n.w * jax.random.normal(kw, (3,))}

    def perturb(self, params: MultirotorParams, key) -> MultirotorParams:
        pt = self.perturbation
        n = self.n_rotors
        ks = jax.random.split(key, 6)
        tn = lambda k, shape: jax.random.truncated_normal(k, -3.0, 3.0, shape)  # noqa: E731
        axes = params.axes
        if pt.axis_std_rad > 0:
            rv = pt.axis_std_rad * tn(ks[5], (n, 3))
            axes = params.axes + jnp.cross(rv, params.axes)
            axes = axes / jnp.linalg.norm(axes, axis=1, keepdims=True)
        return params._replace(
            m=params.m * (1.0 + pt.mass_rel * tn(ks[0], ())),
            J=params.J * (1.0 + pt.inertia_rel * jnp.diag(tn(ks[1], (3,)))),
            c_f=params.c_f * (1.0 + pt.c_f_rel * tn(ks[2], (n,))),
            c_tau=params.c_tau * (1.0 + pt.c_tau_rel * tn(ks[3], (n,))),
            positions=params.positions + pt.position_std_m * tn(ks[4], (n, 3)),
            axes=axes)

    # -- helpers ---------------------------------------------------------------------------------------------
    def hover_state(self, p, q, rotor=None):
        """The state at rest at position ``p`` (m) with attitude ``q`` (motor rates ``rotor``, rad/s, default 0)."""
        rotor = jnp.zeros(self.n_rotors) if rotor is None else jnp.asarray(rotor, dtype=float)
        return {"p": jnp.asarray(p, dtype=float), "q": jnp.asarray(q, dtype=float),
                "v": jnp.zeros(3), "w": jnp.zeros(3), "rotor": rotor}


def nominal_params(*, positions, axes, c_f, c_tau_plus, sigma, mass, inertia, gravity=9.81,
                   rate_min_hz=0.0, rate_max_hz=np.inf, tau_motor=0.005, quant_step_hz=0.12, quant_bits=10,
                   noise: FeedbackNoise | None = None) -> MultirotorParams:
    """The plant's parameters. Rates are given in Hz and stored in rad/s; ``quant_bits`` gives ``2**quant_bits``
    quantization levels; ``noise`` (standard deviations) defaults to none."""
    positions = np.asarray(positions, dtype=float)
    n = positions.shape[0]
    noise = FeedbackNoise(0.0, 0.0, 0.0, 0.0, 0.0) if noise is None else noise
    J = np.asarray(inertia, dtype=float)
    if J.shape == (3,):
        J = np.diag(J)
    return MultirotorParams(
        positions=jnp.asarray(positions), axes=jnp.asarray(axes, dtype=float),
        c_f=jnp.broadcast_to(jnp.asarray(c_f, dtype=float), (n,)),
        c_tau=jnp.broadcast_to(jnp.asarray(c_tau_plus, dtype=float), (n,)),
        sigma=jnp.asarray(sigma, dtype=float), m=jnp.asarray(float(mass)), J=jnp.asarray(J),
        g=jnp.asarray(float(gravity)),
        rate_min=jnp.asarray(rate_min_hz * HZ), rate_max=jnp.asarray(min(rate_max_hz * HZ, 1e12)),
        tau_motor=jnp.asarray(float(tau_motor)), quant_step=jnp.asarray(quant_step_hz * HZ),
        quant_levels=jnp.asarray(float(2 ** int(quant_bits))),
        noise=FeedbackNoise(*(jnp.asarray(float(v)) for v in noise)))


def rotor_rates_hz(u) -> np.ndarray:
    """Commanded rotor rates ``sqrt(u)`` (Hz) of the generalized input ``u`` ((rad/s)^2; 0 where ``u < 0``)."""
    return np.sqrt(np.maximum(np.asarray(u), 0.0)) / HZ


def quat_angle(q) -> np.ndarray:
    """Rotation angle (rad, in [0, pi]) of the quaternion(s) ``q`` (``(..., 4)``, normalized here)."""
    q = np.asarray(q)
    return 2 * np.arccos(np.clip(np.abs(q[..., 0]) / np.linalg.norm(q, axis=-1), 0, 1))
