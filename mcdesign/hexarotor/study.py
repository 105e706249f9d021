"""Tilted hexarotor with the zero-moment-direction controller (Michieletto, Cenedese, Zaccarian, Franchi,
"Hierarchical nonlinear control for multi-rotor asymptotic stabilization based on zero-moment direction",
Section 7) behind the engine seam: scenarios, closed loops, metrics, :func:`simulate` and the tilt-angle sweep
:class:`HexarotorStudy` that :func:`mcdesign.sweeps.run_sweep` runs.

* :func:`simulate` ``(config, out=None) -> summary``: the three-phase simulation of Fig. 4 and the nine initial
  attitudes of Fig. 5, each without ("ideal") and with ("realistic") the effects of Section 7; figures (PNG +
  SVG) and ``summary.json`` in ``out`` when given.
* :class:`HexarotorStudy`: Monte Carlo design study over the rotor tilt angles ``(alpha, beta)`` (deg; perturbed
  vehicles + noise), one cell per angle pair.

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

import dataclasses
import functools
import json
import math
import warnings
from dataclasses import dataclass
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import xarray as xr

from mcdesign.config import ConfigError
from mcdesign.engine import monte_carlo, rollout, vehicle_keys
from mcdesign.metrics import settling_time, to_jsonable
from mcdesign.rotations import (
    quat_conjugate,
    quat_from_rpy,
    quat_multiply,
    quat_normalize,
    quat_to_rotmat,
    rpy_from_quat,
)
from mcdesign.sweeps import Axis, Grid, Stage, check_limit, check_memory, config_hash, shard

from . import plots
from .controller import AssumptionError, DelayedSampledFeedback, ZeroMomentController, controller_params
from .plant import (
    HZ,
    MultirotorPerturbation,
    MultirotorPlant,
    allocation_matrices,
    nominal_params,
    quat_angle,
    rotor_rates_hz,
)
from .schema import NAME, HexarotorConfig, tilted_direction, vehicle_analysis

__all__ = ["HexScenario", "HexarotorStudy", "simulate", "loop_objects", "vehicle_plant_params",
           "vehicle_controller_params", "three_phase_scenario", "fig5_scenario", "sweep_scenario",
           "fig5_initial_attitudes", "initial_states", "rollout_batch", "run_three_phase", "run_fig5",
           "three_phase_metrics", "fig5_metrics", "PAPER_TILT_DEG"]

PAPER_TILT_DEG = (30.0, 10.0)  # (|alpha|, beta) of Section 7, deg


# ================================================================================================== vehicle
def vehicle_plant_params(cfg: HexarotorConfig, pos, axes, realistic: bool) -> dict:
    """Plant parameters of the configured vehicle with rotor positions ``pos`` (m) and spin axes ``axes``; the
    ideal plant has no noise and no rate limits."""
    veh, eff = cfg.vehicle, cfg.effects
    sn = eff.sensor_noise_std
    noise = ({"p": sn.position, "v": sn.velocity, "q": sn.quaternion, "w": sn.angular_velocity,
              "rotor_rel": eff.rotor_rate_noise_rel} if realistic else None)
    return nominal_params(positions=pos, axes=axes, c_f=veh.thrust_coefficient, c_tau_plus=veh.drag_coefficient,
                          sigma=veh.spin_sign, mass=veh.mass, inertia=veh.inertia, gravity=veh.gravity,
                          rate_min_hz=eff.rate_min_hz if realistic else 0.0,
                          rate_max_hz=eff.rate_max_hz if realistic else 1e9,
                          tau_motor=eff.motor_time_constant_s, quant_step_hz=eff.quantization_step_hz,
                          quant_bits=eff.quantization_bits, noise=noise)


def vehicle_controller_params(cfg: HexarotorConfig, an, f0_factor: float, qd0=(1.0, 0.0, 0.0, 0.0)) -> dict:
    """Controller parameters from the nominal vehicle's analysis ``an``; ``f(0) = f0_factor m g``."""
    veh = cfg.vehicle
    return controller_params(an, mass=veh.mass, inertia=veh.inertia, gravity=veh.gravity,
                             gains=cfg.controller.gains.model_dump(), f0=f0_factor * veh.mass * veh.gravity,
                             qd0=qd0)


def loop_objects(cfg: HexarotorConfig, realistic: bool, perturbation: MultirotorPerturbation = MultirotorPerturbation()):
    """The static ``(plant, controller)`` pair: ideal (model (12), control law held at the control rate) or
    realistic (delayed, sampled feedback; limits, quantization, motor lag)."""
    n = len(cfg.vehicle.spin_sign)
    eff = cfg.effects
    dt = cfg.dt
    plant = MultirotorPlant(n_rotors=n, motor_dynamics=realistic, quantize=realistic, limit_rates=realistic,
                            perturbation=perturbation)
    ctrl = ZeroMomentController(dt=dt, omega_dd=cfg.controller.omega_dd, remark3=cfg.controller.remark3)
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
        sat = jnp.any((uc < params["rate_min"] ** 2) | (uc > params["rate_max"] ** 2))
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


# ============================================================================================ compiled loops
@functools.lru_cache(maxsize=16)
def _jit_rollout(plant, ctrl, scenario, record: bool):
    return jax.jit(lambda pp, cp, key: rollout(plant, ctrl, scenario, pp, cp, key, record=record))


@functools.lru_cache(maxsize=16)
def _jit_batch(plant, ctrl, scenario, record: bool):
    def batch(pp, cp, x0s, keys):
        one = lambda x0, key: rollout(plant, ctrl, scenario, pp, cp, key, x0=x0, record=record)  # noqa: E731
        return jax.vmap(one)(x0s, keys)

    return jax.jit(batch)


def rollout_batch(plant, ctrl, scenario, pp, cp, x0s, keys, *, record: bool = True):
    """One vehicle from a batch of explicit initial states ``x0s`` (leading axis), one key per lane."""
    return _jit_batch(plant, ctrl, scenario, record)(pp, cp, x0s, keys)


@functools.lru_cache(maxsize=8)
def _jit_sweep_chunk(plant, ctrl, scenario):
    """One flat vmap over the lanes (cell, vehicle) of a chunk: ``(n_cells, n_vehicles, ...)`` outputs.

    Each lane is ``monte_carlo`` of one vehicle (its key split into perturbation and rollout keys, as the engine
    does); a flat batch compiles several times faster on CPU than a vmap over cells of a vmap over vehicles.
    """
    def lane(pp, cp, key):
        r = jax.tree.map(lambda a: a[0], monte_carlo(plant, ctrl, scenario, pp, cp, key[None]))
        st = r.step_stats
        return {"failed": r.failed, "finite": r.finite, "sat_fraction": st["sat"] / st["steps"],
                "ss_rate_hz": st["rate_sum"] / jnp.maximum(st["win"], 1.0) / HZ,
                "ss_steps": st["win"], "pos_err": r.final_stats["pos_err"], "tilt_err": r.final_stats["tilt_err"]}

    def chunk(pp, cp, keys):  # pp, cp: leading cell axis; keys: (cells, vehicles, 2)
        nc, nv = keys.shape[:2]
        rep = lambda a: jnp.repeat(a, nv, axis=0)  # noqa: E731
        out = jax.vmap(lane)(jax.tree.map(rep, pp), jax.tree.map(rep, cp), keys.reshape(nc * nv, -1))
        return jax.tree.map(lambda a: a.reshape((nc, nv) + a.shape[1:]), out)

    return jax.jit(chunk)


@functools.lru_cache(maxsize=8)
def _jit_record(plant, ctrl, scenario):
    return jax.jit(lambda pp, cp, keys: monte_carlo(plant, ctrl, scenario, pp, cp, keys, record=True))


# ============================================================================================ simulations
def _traj_np(tr) -> dict:
    return {k: np.asarray(v) for k, v in tr.items()}


def _applied(plant: MultirotorPlant, pp: dict, tr: dict) -> None:
    """Add the applied (clipped, quantized; noise-free) rotor-rate commands ``rate_hz`` (Hz) and, for the
    realistic plant, the levels they span (``rate_limits_hz``) to a trajectory."""
    tr["rate_hz"] = np.asarray(plant.command_to_rate(pp, jnp.asarray(tr["u"]))) / HZ
    tr["rate_limits_hz"] = (np.asarray(plant.command_to_rate(pp, jnp.array([-1.0, 1e30]))) / HZ
                            if plant.limit_rates else None)


def _vertical_thrust(plant: MultirotorPlant, pp: dict, tr: dict) -> np.ndarray:
    """World-``z`` rotor thrust (N) along a trajectory, noise-free: from the motor states of the realistic plant,
    from the applied rate commands of the ideal one."""
    rate = tr["rotor"] if plant.motor_dynamics else tr["rate_hz"] * HZ
    F, _ = allocation_matrices(pp["positions"], pp["axes"], pp["c_f"], pp["c_tau"], pp["sigma"])
    force_B = (rate * np.abs(rate)) @ np.asarray(F).T
    R = np.asarray(quat_to_rotmat(quat_normalize(jnp.asarray(tr["q"]))))
    return np.einsum("...ij,...j->...i", R, force_B)[..., 2]


def run_three_phase(cfg: HexarotorConfig, realistic: bool) -> dict:
    """Recorded trajectory of the three-phase simulation (numpy arrays) plus the phase table."""
    pos, axes, _, _, an1 = vehicle_analysis(cfg.vehicle)
    an2 = vehicle_analysis(cfg.vehicle, d_star=tilted_direction(cfg.simulation.three_phase.tilt_roll_deg))[4]
    plant, ctrl = loop_objects(cfg, realistic)
    sc = three_phase_scenario(cfg)
    pp = vehicle_plant_params(cfg, pos, axes, realistic)
    cp = vehicle_controller_params(cfg, an1, cfg.simulation.three_phase.f0_factor)
    res = _jit_rollout(plant, ctrl, sc, True)(pp, cp, jax.random.PRNGKey(cfg.simulation.seed))
    tr = _traj_np(res.trajectory)
    _applied(plant, pp, tr)
    tr["thrust_z"] = _vertical_thrust(plant, pp, tr)
    tr["failed"] = bool(res.failed)
    tr["phases"] = sc.phases
    tr["mg"] = cfg.vehicle.mass * cfg.vehicle.gravity
    tr["hover_rates_hz"] = {"phase1": an1.hover_rates_hz, "phase2": an2.hover_rates_hz}
    tr["sat_fraction"] = float(res.step_stats["sat"] / res.step_stats["steps"])
    return tr


def run_fig5(cfg: HexarotorConfig, realistic: bool) -> dict:
    """The Fig. 5 batch: one lane per initial (roll, pitch), yaw 0 (numpy arrays with a leading case axis)."""
    d = tilted_direction(cfg.simulation.three_phase.tilt_roll_deg)
    pos, axes, _, _, an = vehicle_analysis(cfg.vehicle, d_star=d)
    plant, ctrl = loop_objects(cfg, realistic)
    sc = fig5_scenario(cfg)
    cases = fig5_initial_attitudes(cfg)
    pp = vehicle_plant_params(cfg, pos, axes, realistic)
    cp = vehicle_controller_params(cfg, an, cfg.simulation.fig5.f0_factor)
    n = len(cases)
    q0 = jnp.stack([quat_from_rpy(math.radians(r), math.radians(p), 0.0) for r, p in cases])
    x0s = initial_states(plant, np.broadcast_to(np.asarray(sc.p0), (n, 3)), q0)
    keys = jax.random.split(jax.random.PRNGKey(cfg.simulation.seed + 1), n)
    res = rollout_batch(plant, ctrl, sc, pp, cp, x0s, keys, record=True)
    tr = _traj_np(res.trajectory)
    _applied(plant, pp, tr)
    tr["failed"] = np.asarray(res.failed)
    tr["cases_deg"] = cases
    tr["p_r"] = np.asarray(sc.phases[0][1])
    tr["d"] = np.asarray(sc.phases[0][2])
    tr["mg"] = cfg.vehicle.mass * cfg.vehicle.gravity
    tr["sat_fraction"] = np.asarray(res.step_stats["sat"] / res.step_stats["steps"])
    return tr


# ================================================================================================== metrics
def _q_inv_mul(a, b):
    return np.asarray(quat_multiply(quat_conjugate(jnp.asarray(a)), jnp.asarray(b)))


def three_phase_metrics(tr: dict, tol_pos: float, tol_att_rad: float) -> dict:
    """Settling times (s, from the start of each phase), force, heights (m) and steady rotor-rate commands
    (Hz, averaged over the last 2 s of a phase) of a three-phase trajectory; tolerances in m and rad."""
    t = tr["t"]
    (t1, p1, d1, _, _), (t2, p2, d2, _, _), (t3, _, _, qr, _) = tr["phases"]
    T = t2 - t1
    m1, m2, m3 = (t >= t1) & (t < t2), (t >= t2) & (t < t3), t >= t3
    e1 = np.linalg.norm(tr["p"] - np.asarray(p1), axis=-1)
    e2 = np.linalg.norm(tr["p"] - np.asarray(p2), axis=-1)
    rpy = np.asarray(rpy_from_quat(jnp.asarray(tr["q"])))
    roll_target = math.atan2(d2[1], d2[2])
    qerr_r = quat_angle(_q_inv_mul(np.broadcast_to(np.asarray(qr), tr["q"].shape), tr["q"]))
    rates = rotor_rates_hz(tr["u"])
    end2 = (t >= t3 - 2.0) & (t < t3)
    end3 = t >= t3 + T - 2.0
    lift = m1 & (tr["thrust_z"] >= tr["mg"])
    return {
        "phase1_position_settle_s": settling_time(t[m1], e1[m1] <= tol_pos, t1),
        "phase1_f_end": float(tr["f"][m1][-1]), "mg": tr["mg"],
        "phase1_f_rel_err_end": float(abs(tr["f"][m1][-1] - tr["mg"]) / tr["mg"]),
        "phase1_min_height_m": float(tr["p"][m1][:, 2].min()),
        "phase1_takeoff_s": float(t[m1][np.argmax((tr["p"][m1][:, 2] > 0) & (t[m1] > 0.05))]),
        "phase1_thrust_reaches_mg_s": float(t[np.argmax(lift)] - t1) if lift.any() else math.inf,
        "phase2_roll_settle_s": settling_time(t[m2], np.abs(rpy[m2][:, 0] - roll_target) <= tol_att_rad, t2),
        "phase2_roll_end_deg": float(np.degrees(rpy[m2][-1, 0])),
        "phase2_position_settle_s": settling_time(t[m2], e2[m2] <= tol_pos, t2),
        "phase3_orientation_settle_s": settling_time(t[m3], qerr_r[m3] <= tol_att_rad, t3),
        "phase3_orientation_err_end_deg": float(np.degrees(qerr_r[-1])),
        "phase3_position_err_max_m": float(e2[m3].max()),
        "rates_end_phase1_hz": rates[(t >= t2 - 2.0) & (t < t2)].mean(0).tolist(),
        "rates_end_phase2_hz": rates[end2].mean(0).tolist(),
        "rates_end_phase3_hz": rates[end3].mean(0).tolist(),
        "rates_change_phase2_to_3_hz": float(np.abs(rates[end3].mean(0) - rates[end2].mean(0)).max()),
        "sat_fraction": tr["sat_fraction"], "failed": tr["failed"],
    }


def fig5_metrics(tr: dict, tol_pos: float, tol_att_rad: float) -> list:
    """Per initial attitude: settling times (s), largest position error (m), extreme rotor-rate commands (Hz,
    ``sqrt(u)``), saturation fraction, failure."""
    out = []
    d = tr["d"]
    for i, (r, p) in enumerate(tr["cases_deg"]):
        t = tr["t"][i]
        e = np.linalg.norm(tr["p"][i] - tr["p_r"], axis=-1)
        qD = quat_angle(_q_inv_mul(tr["q_d"][i], tr["q"][i]))
        R = np.asarray(quat_to_rotmat(quat_normalize(jnp.asarray(tr["q"][i]))))
        tilt = np.arccos(np.clip(R @ d, -1, 1)[:, 2])
        ok = (e <= tol_pos) & (qD <= tol_att_rad) & (tilt <= tol_att_rad)
        rates = rotor_rates_hz(tr["u"][i])
        out.append({"roll0_deg": r, "pitch0_deg": p, "settle_s": settling_time(t, ok, 0.0),
                    "position_settle_s": settling_time(t, e <= tol_pos, 0.0),
                    "max_position_err_m": float(e.max()), "max_rate_cmd_hz": float(rates.max()),
                    "min_rate_cmd_hz": float(np.sqrt(np.min(tr["u"][i])) / HZ if np.min(tr["u"][i]) > 0 else 0.0),
                    "sat_fraction": float(tr["sat_fraction"][i]), "failed": bool(tr["failed"][i])})
    return out


# ================================================================================================= simulate
SIMULATE_SAMPLE_BYTES = 4 * 48 * 8
"""One recorded sample of one closed loop of ``simulate`` [B]: 48 numbers, on the device, in numpy and in the
metrics' and figures' arrays."""


def check_simulate_workload(config: HexarotorConfig) -> None:
    """Refuse, before any simulation, closed loops whose steps (duration x control rate x substeps) exceed
    :data:`mcdesign.sweeps.LIMITS`, or whose records (the three phases, and one lane per Fig. 5 start) do not
    fit in memory."""
    sim = config.simulation
    runs = [("simulation.three_phase.phase_duration_s", 3 * sim.three_phase.phase_duration_s, 1),
            ("simulation.fig5.duration_s", sim.fig5.duration_s, len(sim.fig5.angles_deg) ** 2)]
    for field, duration_s, lanes in runs:
        steps = duration_s / config.dt
        check_limit("steps", steps * sim.substeps, field, forceable=False)
        check_memory(lanes * (steps / sim.record_every + 1) * SIMULATE_SAMPLE_BYTES, "simulation.record_every",
                     f"recording {lanes} closed loops of {steps:.3g} steps")


def simulate(config: HexarotorConfig, out: Path | None = None) -> dict:
    """Three-phase simulation and Fig. 5 batch, ideal and realistic: a JSON-able summary; with ``out``, the
    figures (PNG + SVG) and ``summary.json`` there."""
    cfg = config
    check_simulate_workload(cfg)
    out = None if out is None else Path(out)
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
    tol_p, tol_a = cfg.tolerances.position_m, math.radians(cfg.tolerances.attitude_deg)
    _, _, _, _, an = vehicle_analysis(cfg.vehicle)
    an2 = vehicle_analysis(cfg.vehicle, d_star=tilted_direction(cfg.simulation.three_phase.tilt_roll_deg))[4]
    summary = {"model": NAME, "analysis": {
        "rank_F": an.rank_F, "rank_M": an.rank_M, "singular_values_M_Fbar": an.sv_MFbar,
        "zero_moment_directions_dim": an.zero_moment_dim,
        "d_star_phase1": an.d_star, "u_bar_phase1": an.u_bar, "hover_rates_phase1_hz": an.hover_rates_hz,
        "d_star_phase2": an2.d_star, "u_bar_phase2": an2.u_bar, "hover_rates_phase2_hz": an2.hover_rates_hz,
        "rates_within_60_110_hz_phase2": bool(np.all((an2.hover_rates_hz >= 60) & (an2.hover_rates_hz <= 110))),
    }, "plots": []}
    for realistic in (False, True):
        tag = "realistic" if realistic else "ideal"
        tr = run_three_phase(cfg, realistic)
        summary[f"three_phase_{tag}"] = three_phase_metrics(tr, tol_p, tol_a)
        if out is not None:
            summary["plots"] += plots.plot_three_phase(tr, out / f"hexarotor_three_phase_{tag}",
                                                       f"Three-phase simulation (Fig. 4 style), {tag}")
        tr5 = run_fig5(cfg, realistic)
        cases = fig5_metrics(tr5, tol_p, tol_a)
        summary[f"fig5_{tag}"] = {"cases": cases, "max_settle_s": max(c["settle_s"] for c in cases),
                                  "all_converged": all(not c["failed"] for c in cases)}
        if out is not None:
            summary["plots"] += plots.plot_fig5(tr5, out / f"hexarotor_fig5_{tag}",
                                                f"Nine initial attitudes (Fig. 5 style), {tag}")
    summary["plots"] = [str(p) for p in summary["plots"]]
    summary = to_jsonable(summary)
    if out is not None:
        (out / "summary.json").write_text(json.dumps(summary, indent=2))
    return summary


# ==================================================================================================== sweep
_DIMS = ("alpha", "beta")


class HexarotorStudy:
    """The tilt-angle Monte Carlo study (a :class:`mcdesign.sweeps.Study`).

    Grid: ``alpha`` = ``|alpha_i|`` (deg; the signs alternate as in ``vehicle.alpha_deg``) by ``beta`` (deg, common
    to all rotors), alpha-major. Stages: ``analysis`` (every cell: Assumption 1 with the tilted ``d*`` of
    ``sweep.tilt_roll_deg``, nominal hover rates) and ``montecarlo`` (cells where Assumption 1 holds:
    ``sweep.n_vehicles`` perturbed vehicles fly the sweep manoeuvre; the others count as all failed).
    """

    model = NAME

    def __init__(self, config: HexarotorConfig):
        self.config = config
        self.seed = config.sweep.seed
        sw = config.sweep
        self.n_rotors = len(config.vehicle.spin_sign)
        self.d_star = tilted_direction(sw.tilt_roll_deg)
        sign = np.sign(np.asarray(config.vehicle.alpha_deg, float))
        sign[sign == 0] = 1.0
        self.alpha_sign = sign
        self.realistic = bool(sw.realistic)
        pt = sw.perturbation
        self.perturbation = MultirotorPerturbation(mass_rel=pt.mass_rel, inertia_rel=pt.inertia_rel, c_f_rel=pt.c_f_rel,
                                         c_tau_rel=pt.c_tau_rel, position_std_m=pt.position_std_m,
                                         axis_std_rad=math.radians(pt.axis_std_deg))
        self.plant, self.ctrl = loop_objects(config, self.realistic, self.perturbation)
        self.scenario = sweep_scenario(config)

    # -- cells ----------------------------------------------------------------------------------------------
    def cell_vehicle(self, alpha: float, beta: float):
        """``(positions, axes, analysis)`` of the nominal vehicle of one cell (raises ``AssumptionError``)."""
        pos, axes, _, _, an = vehicle_analysis(self.config.vehicle, self.alpha_sign * alpha, beta, self.d_star)
        return pos, axes, an

    def _cell_params(self, alpha: float, beta: float):
        pos, axes, an = self.cell_vehicle(alpha, beta)
        return (vehicle_plant_params(self.config, pos, axes, self.realistic),
                vehicle_controller_params(self.config, an, 1.0))

    def design_tilt(self) -> tuple[float, float]:
        """``(|alpha|, beta)`` (deg) of the configured vehicle (by default the paper's 30, 10)."""
        veh = self.config.vehicle
        return float(np.max(np.abs(veh.alpha_deg))), float(np.mean(veh.beta_deg))

    # -- Study protocol -------------------------------------------------------------------------------------
    def axes(self):
        sw = self.config.sweep
        return [Axis("alpha", np.asarray(sw.alpha_deg, float),
                     {"long_name": "rotor tilt |alpha_i| about the arm (signs alternate as in vehicle.alpha_deg)",
                      "units": "degree"}),
                Axis("beta", np.asarray(sw.beta_deg, float),
                     {"long_name": "rotor tilt beta_i about the tangential axis (all rotors)", "units": "degree"})]

    VEHICLE_BYTES = 8192
    """Working set of one Monte Carlo vehicle [B]: state, controller memory, RK4 stages and step statistics."""
    RECORD_SAMPLE_BYTES = 2 * 48 * 8
    """One recorded sample of one closed loop of ``--record`` [B]: position, attitude, rates, rotor speeds and
    commands, forces and the desired attitude (48 numbers), on the device and in numpy."""

    def workload(self, grid: Grid) -> dict:
        """The size of this sweep for :func:`mcdesign.sweeps.check_workload`: ``cells``, ``vehicle_steps`` (cells
        x ``sweep.n_vehicles`` x control steps x RK4 substeps), ``steps`` per vehicle, ``bytes_per_cell_run`` and
        ``bytes_per_chunk`` [B] (one cell's or ``sweep.chunk_cells`` cells' vehicles x 8 KiB of state, controller
        memory, RK4 stages and step statistics per vehicle), ``bytes_per_cell`` (the per-vehicle outcomes) and
        ``bytes_per_record`` [B]."""
        sw, sc = self.config.sweep, self.scenario
        steps = sc.n_steps * max(1, sc.substeps)
        return {"cells": grid.n, "vehicle_steps": grid.n * sw.n_vehicles * steps, "steps": steps,
                "bytes_per_cell_run": sw.n_vehicles * self.VEHICLE_BYTES,
                "bytes_per_chunk": min(sw.chunk_cells, grid.n) * sw.n_vehicles * self.VEHICLE_BYTES,
                "bytes_per_cell": sw.n_vehicles * 16 * 8 + 256,
                "bytes_per_record": (sc.n_steps // sc.record_every + 1) * self.RECORD_SAMPLE_BYTES
                + self.VEHICLE_BYTES,
                "fields": {"cells": "sweep.alpha_deg", "vehicle_steps": "sweep.n_vehicles", "steps": "sweep.duration_s",
                           "bytes_per_cell_run": "sweep.n_vehicles", "bytes_per_chunk": "sweep.chunk_cells",
                           "bytes_per_cell": "sweep.n_vehicles"}}

    def stages(self, grid: Grid):
        alphas, betas = grid.values("alpha"), grid.values("beta")
        n, nv = self.n_rotors, self.config.sweep.n_vehicles

        def one_cell(i):
            try:
                an = self.cell_vehicle(alphas[i], betas[i])[2]
            except AssumptionError as e:
                return False, np.full(n, np.nan), np.full(n, np.nan), str(e)
            return True, an.hover_rates_hz, an.hover_u, ""

        def analysis(cells, done):
            ok, rates, us, reasons = zip(*(one_cell(i) for i in cells))
            return {"assumption1": np.array(ok), "hover_rate_hz": np.stack(rates), "hover_u": np.stack(us),
                    "reason": np.array(reasons, dtype=str)}

        def select(done):
            cells = np.nonzero(done["assumption1"])[0]
            if cells.size == 0:
                raise ConfigError("sweep", "Assumption 1 (or the tilted d*) fails in every cell of the grid")
            return cells

        fn = _jit_sweep_chunk(self.plant, self.ctrl, self.scenario)

        def montecarlo(cells, done):
            params = [self._cell_params(alphas[i], betas[i]) for i in cells]
            stack = lambda ts: jax.tree.map(lambda *a: jnp.stack(a), *ts)  # noqa: E731
            pp, cp = stack([p for p, _ in params]), stack([c for _, c in params])
            keys = vehicle_keys(self.seed, jnp.asarray(cells), nv)
            return {k: np.asarray(v) for k, v in fn(*shard((pp, cp, keys))).items()}

        return [Stage("analysis", "hexarotor analysis", grid.n, analysis),
                Stage("montecarlo", "hexarotor Monte Carlo", self.config.sweep.chunk_cells, montecarlo,
                      select=select, fill={"failed": True, "finite": False})]

    def to_dataset(self, grid: Grid, results) -> xr.Dataset:
        sw = self.config.sweep
        nv, n = sw.n_vehicles, self.n_rotors
        ok = np.asarray(results["assumption1"], bool)
        failed = np.asarray(results["failed"], bool)
        sat = results["sat_fraction"]
        ss = results["ss_rate_hz"]
        ss_ok = np.where(results["finite"][..., None].astype(bool), ss, np.nan)
        perr = results["pos_err"]
        hover, hover_u = results["hover_rate_hz"], results["hover_u"]
        with np.errstate(invalid="ignore"), warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN cells
            worst = np.nanmax(ss_ok, axis=(1, 2))
            lowest = np.nanmin(ss_ok, axis=(1, 2))
            sat_mean = np.nanmean(sat, 1)
            med_err = np.nanmedian(perr, 1)
        cell, veh = _DIMS, _DIMS + ("vehicle",)
        r = grid.reshape

        def var(dims, values, units, long_name):
            return (dims, values, {"units": units, "long_name": long_name})

        data = {
            "failure_count": var(cell, r(failed.sum(1)).astype(np.int32), "1",
                                 "vehicles lost (diverged, or final error above sweep.failure; all where "
                                 "Assumption 1 fails)"),
            "saturation_fraction": var(cell, r(sat_mean), "1",
                                       "mean fraction of control steps with a rotor command outside the rate limits"),
            "worst_steady_rate_hz": var(cell, r(worst), "Hz",
                                        "highest steady-state applied rotor-rate command (vehicles, rotors)"),
            "lowest_steady_rate_hz": var(cell, r(lowest), "Hz",
                                         "lowest steady-state applied rotor-rate command (vehicles, rotors)"),
            "median_position_error_m": var(cell, r(med_err), "m", "median final position error over the vehicles"),
            "nominal_min_hover_rate_hz": var(cell, r(np.min(hover, axis=1)), "Hz",
                                             "nominal vehicle: lowest static-hover rotor rate (NaN: some u < 0)"),
            "assumption1": var(cell, r(ok), "1", "Assumption 1 holds and the tilted d* is a zero-moment direction"),
            "hover_rate_hz": var(cell + ("rotor",), r(hover), "Hz",
                                 "nominal vehicle: static-hover rotor rates with the tilted d* (NaN: u < 0)"),
            "hover_feasible": var(cell, r(np.all(hover_u > 0, axis=1)), "1",
                                  "nominal vehicle: static hover with every u_i > 0 (unidirectional rotors)"),
            "failed": var(veh, r(failed), "1", "vehicle lost"),
            "vehicle_saturation_fraction": var(veh, r(sat), "1",
                                               "fraction of control steps with a rotor command outside the limits"),
            "steady_rate_hz": var(veh + ("rotor",), r(ss), "Hz",
                                  "applied rotor-rate commands averaged over sweep.steady_window_s"),
            "position_error_m": var(veh, r(perr), "m", "final position error"),
        }
        coords = {"alpha": ("alpha", grid.axes[0].values, dict(grid.axes[0].attrs)),
                  "beta": ("beta", grid.axes[1].values, dict(grid.axes[1].attrs)),
                  "vehicle": ("vehicle", np.arange(nv), {"units": "1", "long_name": "perturbed vehicle index"}),
                  "rotor": ("rotor", np.arange(1, n + 1), {"units": "1", "long_name": "rotor number i"})}
        a0, b0 = self.design_tilt()
        reasons = {f"{a},{b}": str(s) for a, b, s in zip(grid.values("alpha"), grid.values("beta"), results["reason"])
                   if str(s)}
        attrs = {"config_hash": config_hash(self.config), "n_vehicles": nv, "tilt_roll_deg": sw.tilt_roll_deg,
                 "realistic": int(self.realistic), "design_alpha_deg": a0, "design_beta_deg": b0,
                 "description": "alpha: |alpha_i| (signs alternate as in the config), beta: common beta_i; "
                                "steady rates are the applied (clipped, quantized) rotor-rate commands averaged "
                                "over the steady window",
                 "reasons": json.dumps(reasons)}
        return xr.Dataset(data, coords=coords, attrs=attrs)

    def trajectories(self, n: int, results) -> dict | None:
        """``n`` recorded closed loops (the cell's first ``n`` Monte Carlo vehicles, same keys as the sweep) of the
        configured vehicle's tilt (the paper's alpha = 30, beta = 10 deg by default) if it is in the grid and
        satisfies Assumption 1, else of the first cell with a feasible hover (else the first with Assumption 1).
        Arrays: ``t`` (s), ``p`` (m), ``q``, ``v`` (m/s), ``w`` (rad/s), ``rotor`` (rad/s), ``u`` ((rad/s)^2),
        ``f`` (N), ``q_d``, ``omega_d`` (rad/s) with leading axes (vehicle, sample), ``failed``, the cell."""
        grid = Grid(self.axes())
        alphas, betas = grid.values("alpha"), grid.values("beta")
        ok = np.asarray(results["assumption1"], bool)
        feasible = ok & np.all(np.asarray(results["hover_u"]) > 0, axis=1)
        a0, b0 = self.design_tilt()
        design = ok & np.isclose(alphas, a0, atol=1e-3) & np.isclose(betas, b0, atol=1e-3)
        for choice in (design, feasible, ok):
            if choice.any():
                c = int(np.argmax(choice))
                break
        else:
            return None
        sc = dataclasses.replace(self.scenario, record_every=self.config.simulation.record_every)
        pp, cp = self._cell_params(alphas[c], betas[c])
        keys = vehicle_keys(self.seed, jnp.asarray([c]), n)[0]
        res = _jit_record(self.plant, self.ctrl, sc)(pp, cp, keys)
        out = _traj_np(res.trajectory)
        out["t"] = out["t"][0]
        out.update({"failed": np.asarray(res.failed), "cell": np.asarray(c), "alpha_deg": np.asarray(alphas[c]),
                    "beta_deg": np.asarray(betas[c])})
        return out

    def plot(self, ds, out: Path) -> list[Path]:
        return plots.plot_sweep(ds, out)
