"""The tilted hexarotor (Michieletto, Cenedese, Zaccarian, Franchi, "Hierarchical nonlinear control for multi-rotor
asymptotic stabilization based on zero-moment direction", Section 7) behind the engine seam: the plant and
controller objects and their parameters built from the typed config, and the scenarios (piecewise-constant
references from rest) of ``simulate`` and of the sweep.

Both modes run the control law at the control rate (500 Hz: the command is held over each 2 ms period, a
zero-order hold). "Ideal" is model (12) with that sampled controller and nothing else; "realistic" adds the
feedback delay, 100 Hz position/attitude sampling, noise, rotor-rate limits, quantization and motor lag.

Choices the paper leaves open: reference positions (0, 0, 1) then (1, 1, 1) m; start at the origin with
``q = q_d = identity`` and no ground (the vehicle sinks first, as ``f(0) = m g / 2``);
``d* = (0, sin pi/18, cos pi/18)`` in phases 2-3 (the roll of +pi/18 about ``x_W``; rotors 1 and 4 slow down, as
the text says); Fig. 5 starts hovering at (0, 0, 1) with ``q_d(0) = identity``, ``f(0) = m g``; rotor-rate limits
``[0, 1023 x 0.12 Hz]`` (the 10-bit levels); rotor-rate noise 0.5 % of the rate.

The controller's internal signals (``f``, ``q_d``, ``omega_d``) ride in the command dict, since the engine's
``record`` sees the command but not the controller state.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from mcdesign.rotations import quat_from_rpy, quat_normalize, quat_to_rotmat

from .controller import (
    DelayedSampledFeedback,
    ZeroMomentAnalysis,
    ZeroMomentController,
    ZeroMomentGains,
    ZeroMomentParams,
    controller_params,
)
from .plant import FeedbackNoise, MultirotorParams, MultirotorPerturbation, MultirotorPlant, nominal_params
from .schema import HexarotorConfig, tilted_direction

__all__ = ["vehicle_plant_params", "vehicle_controller_params", "loop_objects", "HexScenario",
           "three_phase_scenario", "fig5_scenario", "sweep_scenario", "fig5_initial_attitudes", "initial_states"]


def vehicle_plant_params(cfg: HexarotorConfig, pos, axes, realistic: bool) -> MultirotorParams:
    """The plant's parameters of the configured vehicle with rotor positions ``pos`` (m) and spin axes ``axes``
    (``(n, 3)``, body frame); the ideal plant has no noise and no rate limits."""
    veh, eff = cfg.vehicle, cfg.effects
    sn = eff.sensor_noise_std
    noise = (FeedbackNoise(p=sn.position, v=sn.velocity, q=sn.quaternion, w=sn.angular_velocity,
                           rotor_rel=eff.rotor_rate_noise_rel) if realistic else None)
    return nominal_params(positions=pos, axes=axes, c_f=veh.thrust_coefficient, c_tau_plus=veh.drag_coefficient,
                          sigma=veh.spin_sign, mass=veh.mass, inertia=veh.inertia, gravity=veh.gravity,
                          rate_min_hz=eff.rate_min_hz if realistic else 0.0,
                          rate_max_hz=eff.rate_max_hz if realistic else 1e9,
                          tau_motor=eff.motor_time_constant_s, quant_step_hz=eff.quantization_step_hz,
                          quant_bits=eff.quantization_bits, noise=noise)


def vehicle_controller_params(cfg: HexarotorConfig, an: ZeroMomentAnalysis, f0_factor: float,
                              qd0=(1.0, 0.0, 0.0, 0.0)) -> ZeroMomentParams:
    """The controller's parameters from the nominal vehicle's analysis ``an``; ``f(0) = f0_factor m g``."""
    veh, g = cfg.vehicle, cfg.controller.gains
    gains = ZeroMomentGains(k_pp=g.k_pp, k_pd=g.k_pd, k_ap=g.k_ap, k_ad=g.k_ad, k_Delta=g.k_Delta)
    return controller_params(an, mass=veh.mass, inertia=veh.inertia, gravity=veh.gravity, gains=gains,
                             f0=f0_factor * veh.mass * veh.gravity, qd0=qd0)


def loop_objects(cfg: HexarotorConfig, realistic: bool,
                 perturbation: MultirotorPerturbation = MultirotorPerturbation()) -> tuple[MultirotorPlant, Any]:
    """The static ``(plant, controller)`` pair: ideal (model (12), control law held at the control rate) or
    realistic (delayed, sampled feedback; limits, quantization, motor lag)."""
    n = len(cfg.vehicle.spin_sign)
    eff = cfg.effects
    dt = cfg.dt
    plant = MultirotorPlant(n_rotors=n, motor_dynamics=realistic, quantize=realistic, limit_rates=realistic,
                            perturbation=perturbation)
    ctrl: ZeroMomentController | DelayedSampledFeedback = ZeroMomentController(
        dt=dt, omega_dd=cfg.controller.omega_dd, remark3=cfg.controller.remark3)
    if realistic:
        every = int(round(eff.control_rate_hz / eff.position_attitude_rate_hz))
        ctrl = DelayedSampledFeedback(ctrl, delay_steps=int(round(eff.delay_s / dt)), sample_every=every)
    return plant, ctrl


# ================================================================================================= scenario
@dataclass(frozen=True)
class HexScenario:
    """Piecewise-constant references (phases) from rest.

    ``phases`` is a tuple of ``(t_start (s), p_r (m), d*, q_r, k_q (1/s))``; the default initial state is at rest
    at ``p0`` (m) with attitude ``q0`` (batches pass explicit initial states ``x0`` to the engine instead).
    ``window`` (s): the steady-state window of the step statistics (control steps starting in ``[t0, t1)``).
    ``pos_tol`` (m) and ``att_tol_rad``: the final failure test (position error, tilt of ``R(q) d*`` from e3);
    ``diverge_pos`` (m) and ``diverge_rate`` (rad/s) freeze a diverging lane.
    """

    dt: float
    n_steps: int
    phases: tuple
    substeps: int = 2
    record_every: int = 10
    p0: tuple = (0.0, 0.0, 0.0)
    q0: tuple = (1.0, 0.0, 0.0, 0.0)
    n_rotors: int = 6
    window: tuple = (0.0, 0.0)
    pos_tol: float = 0.05
    att_tol_rad: float = math.radians(2.0)
    diverge_pos: float = 50.0
    diverge_rate: float = 60.0

    def _tables(self):
        cols = list(zip(*self.phases))
        return [jnp.asarray(np.asarray(c, dtype=float)) for c in cols]

    def initial_state(self, params, key):
        return {"p": jnp.asarray(self.p0, dtype=float), "q": jnp.asarray(self.q0, dtype=float),
                "v": jnp.zeros(3), "w": jnp.zeros(3), "rotor": jnp.zeros(self.n_rotors)}

    def reference(self, t):
        ts, ps, ds, qs, ks = self._tables()
        i = jnp.clip(jnp.sum(t >= ts - 1e-9) - 1, 0, len(self.phases) - 1)
        return {"p": ps[i], "d": ds[i], "q_r": qs[i], "k_q": ks[i]}

    def step_stats(self, params, x, command, u, t):
        """Per control step: a rotor command outside the rate limits (``sat``), the step in the steady window
        (``win``) and the applied rate commands (rad/s) summed over the window."""
        uc = command["u"]
        sat = jnp.any((uc < params.rate_min ** 2) | (uc > params.rate_max ** 2))
        win = ((t >= self.window[0]) & (t < self.window[1])).astype(float)
        return {"steps": jnp.ones(()), "sat": sat.astype(float), "win": win, "rate_sum": win * u["rate"],
                "sat_win": win * sat}

    def final_stats(self, params, x, ref):
        e_p = jnp.linalg.norm(x["p"] - ref["p"])
        tilt = jnp.arccos(jnp.clip((quat_to_rotmat(quat_normalize(x["q"])) @ ref["d"])[2], -1.0, 1.0))
        failed = (e_p > self.pos_tol) | (tilt > self.att_tol_rad) | ~jnp.isfinite(e_p)
        return {"failed": failed, "pos_err": e_p, "tilt_err": tilt}

    def diverged(self, params, x):
        return (jnp.max(jnp.abs(x["p"])) > self.diverge_pos) | (jnp.max(jnp.abs(x["w"])) > self.diverge_rate)

    def record(self, params, x, command, t):
        return {"t": t, "p": x["p"], "q": x["q"], "v": x["v"], "w": x["w"], "rotor": x["rotor"],
                "u": command["u"], "f": command["f"], "q_d": command["q_d"], "omega_d": command["omega_d"]}


def _phase(t, p, d, q, k):
    return (float(t), tuple(map(float, p)), tuple(map(float, d)), tuple(map(float, q)), float(k))


def three_phase_scenario(cfg: HexarotorConfig) -> HexScenario:
    """Fig. 4: hover at ``p_1`` (``d* = e3``), then at ``p_2`` tilted, then turn to ``q_r`` with Remark 3."""
    tp, sim = cfg.simulation.three_phase, cfg.simulation
    T = tp.phase_duration_s
    dt = cfg.dt
    p1, p2 = tp.reference_positions
    d1 = (0.0, 0.0, 1.0)
    d2 = tilted_direction(tp.tilt_roll_deg)
    qI = (1.0, 0.0, 0.0, 0.0)
    qr = np.asarray(quat_from_rpy(*np.radians(tp.reference_orientation_rpy_deg)))
    phases = (_phase(0, p1, d1, qI, 0), _phase(T, p2, d2, qI, 0), _phase(2 * T, p2, d2, qr, cfg.controller.k_q))
    tol = cfg.tolerances
    return HexScenario(dt=dt, n_steps=int(round(3 * T / dt)), phases=phases, substeps=sim.substeps,
                       record_every=sim.record_every, p0=(0.0, 0.0, 0.0), n_rotors=len(cfg.vehicle.spin_sign),
                       window=(3 * T - 2.0, 3 * T), pos_tol=tol.position_m, att_tol_rad=math.radians(tol.attitude_deg))


def fig5_scenario(cfg: HexarotorConfig) -> HexScenario:
    """Fig. 5: from hover at the initial position to the reference position, hovering tilted (phase 2's ``d*``)."""
    f5, sim = cfg.simulation.fig5, cfg.simulation
    dt = cfg.dt
    d2 = tilted_direction(cfg.simulation.three_phase.tilt_roll_deg)
    tol = cfg.tolerances
    T = f5.duration_s
    return HexScenario(dt=dt, n_steps=int(round(T / dt)),
                       phases=(_phase(0, f5.reference_position, d2, (1, 0, 0, 0), 0),),
                       substeps=sim.substeps, record_every=sim.record_every,
                       p0=tuple(map(float, f5.initial_position)), n_rotors=len(cfg.vehicle.spin_sign),
                       window=(T - 2.0, T), pos_tol=tol.position_m, att_tol_rad=math.radians(tol.attitude_deg))


def sweep_scenario(cfg: HexarotorConfig) -> HexScenario:
    """The sweep's manoeuvre: from rest at ``sweep.initial_position`` to ``sweep.reference_position`` hovering
    rolled ``sweep.tilt_roll_deg``; judged by ``sweep.failure``."""
    sw = cfg.sweep
    dt = cfg.dt
    return HexScenario(dt=dt, n_steps=int(round(sw.duration_s / dt)),
                       phases=(_phase(0, sw.reference_position, tilted_direction(sw.tilt_roll_deg), (1, 0, 0, 0), 0),),
                       substeps=cfg.simulation.substeps, record_every=cfg.simulation.record_every,
                       p0=tuple(map(float, sw.initial_position)), n_rotors=len(cfg.vehicle.spin_sign),
                       window=tuple(map(float, sw.steady_window_s)), pos_tol=sw.failure.position_m,
                       att_tol_rad=math.radians(sw.failure.attitude_deg))


def fig5_initial_attitudes(cfg: HexarotorConfig) -> list:
    """The initial ``(roll, pitch)`` pairs (deg) of Fig. 5: ``angles_deg`` x ``angles_deg``."""
    ang = cfg.simulation.fig5.angles_deg
    return [(r, p) for r in ang for p in ang]


def initial_states(plant: MultirotorPlant, p, q) -> dict:
    """States at rest, one per row of ``p`` (``(n, 3)``, m) and ``q`` (``(n, 4)``), for explicit ``x0``."""
    return jax.vmap(plant.hover_state)(jnp.asarray(p, dtype=float), jnp.asarray(q, dtype=float))


