"""The hexarotor's time histories (``mcdesign simulate``): the three-phase simulation of Fig. 4 and the nine
initial attitudes of Fig. 5, each without ("ideal") and with ("realistic") the effects of Section 7, their
metrics and the summary.

:func:`simulate` ``(config, out=None) -> summary``: a JSON-able summary; figures (PNG + SVG) and ``summary.json``
in ``out`` when given. The noise keys come from ``simulation.seed``.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import math
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from mcdesign.engine import RolloutResult, rollout
from mcdesign.metrics import settling_time, to_jsonable
from mcdesign.rotations import (
    quat_conjugate,
    quat_from_rpy,
    quat_multiply,
    quat_normalize,
    quat_to_rotmat,
    rpy_from_quat,
)
from mcdesign.sweeps import check_limit, check_memory

from . import plots
from .plant import (
    HZ,
    MultirotorParams,
    MultirotorPerturbation,
    MultirotorPlant,
    allocation_matrices,
    quat_angle,
    rotor_rates_hz,
)
from .scenarios import (
    fig5_initial_attitudes,
    fig5_scenario,
    initial_states,
    loop_objects,
    three_phase_scenario,
    vehicle_controller_params,
    vehicle_plant_params,
)
from .schema import NAME, HexarotorConfig, tilted_direction, vehicle_analysis

__all__ = ["rollout_batch", "run_three_phase", "run_fig5", "three_phase_metrics", "fig5_metrics",
           "check_simulate_workload", "simulate", "trajectory_arrays", "SIMULATE_SAMPLE_BYTES"]


@functools.lru_cache(maxsize=16)
def _jit_rollout(plant, ctrl, scenario, record: bool):
    return jax.jit(lambda pp, cp, key: rollout(plant, ctrl, scenario, pp, cp, key, record=record))


@functools.lru_cache(maxsize=16)
def _jit_batch(plant, ctrl, scenario, record: bool):
    def batch(pp, cp, x0s, keys):
        one = lambda x0, key: rollout(plant, ctrl, scenario, pp, cp, key, x0=x0, record=record)  # noqa: E731
        return jax.vmap(one)(x0s, keys)

    return jax.jit(batch)


def rollout_batch(plant, ctrl, scenario, pp: MultirotorParams, cp, x0s, keys, *, record: bool = True) -> RolloutResult:
    """One vehicle from a batch of explicit initial states ``x0s`` (leading axis), one key per lane."""
    # the program's key holds what its trace reads: no perturbation, and the explicit starts replace the scenario's
    plant = dataclasses.replace(plant, perturbation=MultirotorPerturbation())
    scenario = dataclasses.replace(scenario, p0=(0.0, 0.0, 0.0), q0=(1.0, 0.0, 0.0, 0.0))
    return _jit_batch(plant, ctrl, scenario, record)(pp, cp, x0s, keys)



# ============================================================================================ simulations
def trajectory_arrays(tr) -> dict:
    """A recorded trajectory as numpy arrays."""
    return {k: np.asarray(v) for k, v in tr.items()}


def _applied(plant: MultirotorPlant, pp: MultirotorParams, tr: dict) -> None:
    """Add the applied (clipped, quantized; noise-free) rotor-rate commands ``rate_hz`` (Hz) and, for the
    realistic plant, the levels they span (``rate_limits_hz``) to a trajectory."""
    tr["rate_hz"] = np.asarray(plant.command_to_rate(pp, jnp.asarray(tr["u"]))) / HZ
    tr["rate_limits_hz"] = (np.asarray(plant.command_to_rate(pp, jnp.array([-1.0, 1e30]))) / HZ
                            if plant.limit_rates else None)


def _vertical_thrust(plant: MultirotorPlant, pp: MultirotorParams, tr: dict) -> np.ndarray:
    """World-``z`` rotor thrust (N) along a trajectory, noise-free: from the motor states of the realistic plant,
    from the applied rate commands of the ideal one."""
    rate = tr["rotor"] if plant.motor_dynamics else tr["rate_hz"] * HZ
    F, _ = allocation_matrices(pp.positions, pp.axes, pp.c_f, pp.c_tau, pp.sigma)
    force_B = (rate * np.abs(rate)) @ np.asarray(F).T
    R = np.asarray(quat_to_rotmat(quat_normalize(jnp.asarray(tr["q"]))))
    return np.einsum("...ij,...j->...i", R, force_B)[..., 2]


def run_three_phase(cfg: HexarotorConfig, realistic: bool) -> dict:
    """Recorded trajectory of the three-phase simulation (numpy arrays) plus the phase table."""
    pos, axes, _, _, an1 = vehicle_analysis(cfg.vehicle)
    an2 = vehicle_analysis(cfg.vehicle, d_star=tilted_direction(cfg.simulation.three_phase.tilt_roll_deg))[4]
    plant, ctrl = loop_objects(cfg, realistic)  # the default perturbation, which an unperturbed rollout never reads
    sc = three_phase_scenario(cfg)
    pp = vehicle_plant_params(cfg, pos, axes, realistic)
    cp = vehicle_controller_params(cfg, an1, cfg.simulation.three_phase.f0_factor)
    res = _jit_rollout(plant, ctrl, sc, True)(pp, cp, jax.random.PRNGKey(cfg.simulation.seed))
    tr = trajectory_arrays(res.trajectory)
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
    tr = trajectory_arrays(res.trajectory)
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
    summary: dict[str, Any] = {"model": NAME, "analysis": {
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


