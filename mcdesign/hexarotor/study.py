"""Tilted hexarotor with the zero-moment-direction controller (``seeds/002``, Section 7), behind the engine seam.

Entry points for the CLI (config top level ``model: hexarotor_michieletto``):

* :func:`validate` ``(config) -> None`` raises :class:`mcdesign.config.ConfigError`;
* :func:`simulate` ``(config, out_dir) -> summary``: the three-phase simulation of Fig. 4 and the nine initial
  attitudes of Fig. 5, each without and with the realistic effects; plots (PNG + SVG) and ``summary.json``;
* :func:`sweep` ``(config, out_dir, resume=False) -> results.nc``: Monte Carlo design study over the rotor tilt
  angles ``(alpha, beta)`` (perturbed vehicles + noise), per-chunk checkpoints, heatmaps.

Choices the paper leaves open (documented in ``docs/hexarotor.md``): reference positions (0, 0, 1) then (1, 1, 1);
start at the origin with ``q = q_d = identity`` and no ground (the vehicle sinks first, as ``f(0) = m g / 2``);
``d* = (0, sin pi/18, cos pi/18)`` in phases 2-3 (the roll of +pi/18 about ``x_W``; rotors 1 and 4 slow down, as
the text says); Fig. 5 starts hovering at (0, 0, 1) with ``q_d(0) = identity``, ``f(0) = m g``; rotor-rate limits
[0, 1024 x 0.12 Hz]; rotor-rate noise 0.5 % of the rate.

Engine-seam workarounds (the engine is unchanged): the per-lane initial attitude of the Fig. 5 batch travels in
the plant parameters (``plant_params["x0"]``, ignored by the plant); the controller's internal signals ride in the
command dict (``record`` sees the command, not the controller state); the plant state carries a clock ``t`` so
that ``step_stats`` can average over a steady-state window.
"""

from __future__ import annotations

import functools
import hashlib
import json
import math
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import yaml

import mcdesign  # noqa: F401  (float64)
from mcdesign.config import ConfigError, check_keys, get_bool, get_int, get_number
from .controller import (AssumptionError, DelayedSampledFeedback, ZeroMomentController,
                                              analyze, controller_params)
from mcdesign.engine import monte_carlo, rollout, vehicle_keys
from .plant import (HZ, MultirotorPlant, Perturbation, allocation_matrices, nominal_params,
                                        quat_conj, quat_from_rpy, quat_mul, quat_to_rot, rpy_from_quat,
                                        star_geometry)
from mcdesign.results import load_npz, save_npz, write_dataset

__all__ = ["MODEL", "validate", "simulate", "sweep", "resolve", "HexScenario", "build_vehicle",
           "run_three_phase", "run_fig5", "three_phase_metrics", "fig5_metrics", "settling_time"]

MODEL = "hexarotor_michieletto"
TOP_KEYS = {"model", "vehicle", "controller", "effects", "simulation", "tolerances", "sweep"}


# ============================================================================================== configuration
def _data_defaults() -> dict:
    text = resources.files("mcdesign").joinpath("data/hexarotor_michieletto.yaml").read_text()
    return yaml.safe_load(text)


def _defaults() -> dict:
    d = _data_defaults()
    fb, mo = d["feedback"], d["motor"]
    return {
        "vehicle": {
            "arm_length": d["arm_length"], "alpha_deg": [math.degrees(a) for a in d["alpha"]],
            "beta_deg": math.degrees(d["beta"]), "spin_sign": list(d["spin_sign"]),
            "thrust_coefficient": d["thrust_coefficient"], "drag_coefficient": d["drag_coefficient"],
            "mass": d["mass"], "inertia": list(d["inertia"]), "gravity": d["gravity"],
        },
        "controller": {"gains": {k: d["gains"][k] for k in ("k_pp", "k_pd", "k_ap", "k_ad", "k_Delta")},
                       "k_q": d["gains"]["k_q_phase3"], "omega_dd": "exact", "remark3": "qd"},
        "effects": {
            "delay_s": fb["delay_s"], "position_attitude_rate_hz": fb["position_attitude_rate_hz"],
            "control_rate_hz": fb["control_rate_hz"], "motor_time_constant_s": mo["time_constant_s"],
            "quantization_step_hz": mo["quantization_step_hz"], "rate_min_hz": 0.0,
            "rate_max_hz": mo["quantization_step_hz"] * 2 ** mo["quantization_bits"],
            "sensor_noise_std": dict(d["sensor_noise_std"]), "rotor_rate_noise_rel": 0.005,
        },
        "simulation": {
            "substeps": 2, "record_every": 10, "seed": 0,
            "three_phase": {"phase_duration_s": 10.0, "reference_positions": [[0, 0, 1], [1, 1, 1]],
                            "tilt_roll_deg": 10.0, "reference_orientation_rpy_deg": [10.0, 0.0, 45.0],
                            "f0_factor": 0.5},
            "fig5": {"duration_s": 15.0, "initial_position": [0, 0, 1], "reference_position": [1, 1, 1],
                     "angles_deg": [-60.0, 0.0, 60.0], "f0_factor": 1.0},
        },
        "tolerances": {"position_m": 0.05, "attitude_deg": 2.0},
        "sweep": {
            "alpha_deg": [0.0, 10.0, 20.0, 30.0, 40.0], "beta_deg": [-10.0, 0.0, 10.0, 20.0],
            "n_vehicles": 16, "seed": 0, "chunk_cells": 4, "duration_s": 10.0, "steady_window_s": [7.0, 10.0],
            "initial_position": [0, 0, 1], "reference_position": [1, 1, 1], "tilt_roll_deg": 10.0,
            "realistic": True,
            "perturbation": {"mass_rel": 0.02, "inertia_rel": 0.10, "c_f_rel": 0.03, "c_tau_rel": 0.10,
                             "position_std_m": 0.005, "axis_std_deg": 0.5},
            "failure": {"position_m": 1.0, "attitude_deg": 5.0},
        },
    }


def _merge(base: dict, over: dict) -> dict:
    out = dict(base)
    for k, v in over.items():
        if isinstance(v, dict) and isinstance(base.get(k), dict):
            out[k] = _merge(base[k], v)
        else:
            out[k] = v
    return out


def _vec(block, key, field, n=None, *, default=None, positive=False):
    name = f"{field}.{key}"
    v = block.get(key, default)
    try:
        a = np.asarray(v, dtype=float)
    except (TypeError, ValueError):
        raise ConfigError(name, f"must be a number or list of numbers, got {v!r}") from None
    if a.ndim > 1 or (n is not None and a.ndim == 1 and a.shape[0] != n) or a.size == 0:
        raise ConfigError(name, f"must be a number or a list of {n} numbers" if n else "must be a list of numbers")
    if not np.all(np.isfinite(a)):
        raise ConfigError(name, "must be finite")
    if positive and np.any(a <= 0):
        raise ConfigError(name, "must be positive")
    return a


def _point(block, key, field):
    a = _vec(block, key, field, 3)
    if a.shape != (3,):
        raise ConfigError(f"{field}.{key}", "must be a list of 3 numbers")
    return a


def resolve(config: dict) -> dict:
    """Validated config with defaults filled in (raises :class:`ConfigError`)."""
    if not isinstance(config, dict):
        raise ConfigError("config", "must be a mapping")
    check_keys(config, "", TOP_KEYS, required=("model",))
    if config["model"] != MODEL:
        raise ConfigError("model", f"must be {MODEL!r} for this study, got {config['model']!r}")
    for k in TOP_KEYS - {"model"}:
        if k in config and not isinstance(config[k], dict):
            raise ConfigError(k, f"must be a mapping, got {type(config[k]).__name__}")
    cfg = _merge(_defaults(), {k: v for k, v in config.items() if k != "model"})
    cfg["model"] = MODEL
    d = _defaults()

    veh = check_keys(cfg["vehicle"], "vehicle", set(d["vehicle"]))
    n = len(np.atleast_1d(np.asarray(veh["spin_sign"])))
    sig = _vec(veh, "spin_sign", "vehicle", n)
    if not set(np.unique(sig)) <= {-1.0, 1.0}:
        raise ConfigError("vehicle.spin_sign", "entries must be +1 or -1")
    if n < 1:
        raise ConfigError("vehicle.spin_sign", "needs at least one rotor")
    _vec(veh, "alpha_deg", "vehicle", n)
    _vec(veh, "beta_deg", "vehicle", n)
    for k in ("arm_length", "thrust_coefficient", "drag_coefficient", "mass", "gravity"):
        get_number(veh, k, "vehicle", positive=(k != "drag_coefficient"), nonnegative=True)
    J = _vec(veh, "inertia", "vehicle", 3, positive=True)
    if J.shape != (3,):
        raise ConfigError("vehicle.inertia", "must be the 3 diagonal entries")

    ctl = check_keys(cfg["controller"], "controller", set(d["controller"]))
    check_keys(ctl["gains"], "controller.gains", set(d["controller"]["gains"]))
    for k in d["controller"]["gains"]:
        get_number(ctl["gains"], k, "controller.gains", positive=True)
    get_number(ctl, "k_q", "controller", nonnegative=True)
    if ctl["omega_dd"] not in ("exact", "box1"):
        raise ConfigError("controller.omega_dd", f"must be 'exact' or 'box1', got {ctl['omega_dd']!r}")
    if ctl["remark3"] not in ("qd", "q", "printed"):
        raise ConfigError("controller.remark3", f"must be 'qd', 'q' or 'printed', got {ctl['remark3']!r}")

    eff = check_keys(cfg["effects"], "effects", set(d["effects"]))
    for k in ("delay_s", "motor_time_constant_s", "rate_min_hz", "rotor_rate_noise_rel"):
        get_number(eff, k, "effects", nonnegative=True)
    for k in ("position_attitude_rate_hz", "control_rate_hz", "quantization_step_hz", "rate_max_hz"):
        get_number(eff, k, "effects", positive=True)
    if eff["rate_max_hz"] <= eff["rate_min_hz"]:
        raise ConfigError("effects.rate_max_hz", "must exceed effects.rate_min_hz")
    if eff["motor_time_constant_s"] == 0:
        raise ConfigError("effects.motor_time_constant_s", "must be positive (set a small value for fast motors)")
    ratio = eff["control_rate_hz"] / eff["position_attitude_rate_hz"]
    if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
        raise ConfigError("effects.position_attitude_rate_hz", "control_rate_hz must be an integer multiple of it")
    sn = check_keys(eff["sensor_noise_std"], "effects.sensor_noise_std", set(d["effects"]["sensor_noise_std"]))
    for k in sn:
        get_number(sn, k, "effects.sensor_noise_std", nonnegative=True)

    sim = check_keys(cfg["simulation"], "simulation", set(d["simulation"]))
    get_int(sim, "substeps", "simulation", minimum=1)
    get_int(sim, "record_every", "simulation", minimum=1)
    get_int(sim, "seed", "simulation", minimum=0)
    tp = check_keys(sim["three_phase"], "simulation.three_phase", set(d["simulation"]["three_phase"]))
    get_number(tp, "phase_duration_s", "simulation.three_phase", positive=True)
    rp = tp["reference_positions"]
    if not isinstance(rp, list) or len(rp) != 2:
        raise ConfigError("simulation.three_phase.reference_positions", "must be two positions (phase 1, phases 2-3)")
    for i, pt in enumerate(rp):
        _point({"p": pt}, "p", f"simulation.three_phase.reference_positions[{i}]")
    get_number(tp, "tilt_roll_deg", "simulation.three_phase", minimum=-80, maximum=80)
    _point(tp, "reference_orientation_rpy_deg", "simulation.three_phase")
    get_number(tp, "f0_factor", "simulation.three_phase", positive=True)
    f5 = check_keys(sim["fig5"], "simulation.fig5", set(d["simulation"]["fig5"]))
    get_number(f5, "duration_s", "simulation.fig5", positive=True)
    _point(f5, "initial_position", "simulation.fig5")
    _point(f5, "reference_position", "simulation.fig5")
    _vec(f5, "angles_deg", "simulation.fig5")
    get_number(f5, "f0_factor", "simulation.fig5", positive=True)

    tol = check_keys(cfg["tolerances"], "tolerances", set(d["tolerances"]))
    get_number(tol, "position_m", "tolerances", positive=True)
    get_number(tol, "attitude_deg", "tolerances", positive=True)

    sw = check_keys(cfg["sweep"], "sweep", set(d["sweep"]))
    for k in ("alpha_deg", "beta_deg"):
        a = _vec(sw, k, "sweep")
        if a.ndim != 1 or np.any(np.abs(a) > 90):
            raise ConfigError(f"sweep.{k}", "must be a list of angles in [-90, 90] degrees")
        if len(np.unique(a)) != a.size:
            raise ConfigError(f"sweep.{k}", "angles must be distinct")
    get_int(sw, "n_vehicles", "sweep", minimum=1)
    get_int(sw, "seed", "sweep", minimum=0)
    get_int(sw, "chunk_cells", "sweep", minimum=1)
    get_number(sw, "duration_s", "sweep", positive=True)
    win = _vec(sw, "steady_window_s", "sweep", 2)
    if win.shape != (2,) or not (0 <= win[0] < win[1] <= sw["duration_s"]):
        raise ConfigError("sweep.steady_window_s", "must be [t0, t1] with 0 <= t0 < t1 <= sweep.duration_s")
    _point(sw, "initial_position", "sweep")
    _point(sw, "reference_position", "sweep")
    get_number(sw, "tilt_roll_deg", "sweep", minimum=-80, maximum=80)
    get_bool(sw, "realistic", "sweep", default=True)
    pt = check_keys(sw["perturbation"], "sweep.perturbation", set(d["sweep"]["perturbation"]))
    for k in pt:
        get_number(pt, k, "sweep.perturbation", nonnegative=True)
    fl = check_keys(sw["failure"], "sweep.failure", set(d["sweep"]["failure"]))
    get_number(fl, "position_m", "sweep.failure", positive=True)
    get_number(fl, "attitude_deg", "sweep.failure", positive=True)

    # The nominal vehicle must satisfy Assumption 1 (a sweep may still contain cells where it fails).
    try:
        build_vehicle(cfg)
    except AssumptionError as e:
        raise ConfigError("vehicle", str(e)) from None
    try:
        build_vehicle(cfg, d_star=tilted_direction(tp["tilt_roll_deg"]))
    except AssumptionError as e:
        raise ConfigError("simulation.three_phase.tilt_roll_deg", str(e)) from None
    return cfg


def validate(config: dict) -> None:
    """Raise :class:`ConfigError` (naming the field) if ``config`` is not a valid hexarotor config."""
    resolve(config)


# ================================================================================================== vehicle
def _geometry(veh: dict, alpha_deg=None, beta_deg=None):
    n = len(veh["spin_sign"])
    a = np.radians(np.broadcast_to(np.asarray(veh["alpha_deg"] if alpha_deg is None else alpha_deg, float), (n,)))
    b = np.radians(np.broadcast_to(np.asarray(veh["beta_deg"] if beta_deg is None else beta_deg, float), (n,)))
    return star_geometry(veh["arm_length"], a, b, n)


def tilted_direction(roll_deg: float) -> np.ndarray:
    """``d*`` with ``R(q) d* = e3`` for ``q`` a roll of ``roll_deg`` about ``x_W``: ``(0, sin, cos)``."""
    r = math.radians(roll_deg)
    return np.array([0.0, math.sin(r), math.cos(r)])


def build_vehicle(cfg: dict, alpha_deg=None, beta_deg=None, d_star=None):
    """``(positions, axes, F, M, analysis)`` of the nominal vehicle (alpha/beta override the config's)."""
    veh = cfg["vehicle"]
    pos, axes = _geometry(veh, alpha_deg, beta_deg)
    F, M = allocation_matrices(pos, axes, veh["thrust_coefficient"], veh["drag_coefficient"], veh["spin_sign"])
    an = analyze(np.asarray(F), np.asarray(M), d_star, mass=veh["mass"], gravity=veh["gravity"])
    return pos, axes, np.asarray(F), np.asarray(M), an


def _plant_params(cfg, pos, axes, realistic: bool):
    veh, eff = cfg["vehicle"], cfg["effects"]
    sn = eff["sensor_noise_std"]
    noise = ({"p": sn["position"], "v": sn["velocity"], "q": sn["quaternion"], "w": sn["angular_velocity"],
              "rotor_rel": eff["rotor_rate_noise_rel"]} if realistic else None)
    return nominal_params(positions=pos, axes=axes, c_f=veh["thrust_coefficient"],
                          c_tau_plus=veh["drag_coefficient"], sigma=veh["spin_sign"], mass=veh["mass"],
                          inertia=veh["inertia"], gravity=veh["gravity"],
                          rate_min_hz=eff["rate_min_hz"] if realistic else 0.0,
                          rate_max_hz=eff["rate_max_hz"] if realistic else 1e9,
                          tau_motor=eff["motor_time_constant_s"], quant_step_hz=eff["quantization_step_hz"],
                          noise=noise)


def _ctrl_params(cfg, an, f0_factor, qd0=(1.0, 0.0, 0.0, 0.0)):
    veh = cfg["vehicle"]
    return controller_params(an, mass=veh["mass"], inertia=veh["inertia"], gravity=veh["gravity"],
                             gains=cfg["controller"]["gains"], f0=f0_factor * veh["mass"] * veh["gravity"],
                             qd0=qd0)


def _dt(cfg):
    return 1.0 / cfg["effects"]["control_rate_hz"]


def _loop(cfg, realistic: bool, perturbation: Perturbation = Perturbation()):
    """Static plant and controller objects."""
    n = len(cfg["vehicle"]["spin_sign"])
    eff = cfg["effects"]
    dt = _dt(cfg)
    plant = MultirotorPlant(n_rotors=n, motor_dynamics=realistic, quantize=realistic, limit_rates=realistic,
                            perturbation=perturbation)
    ctrl = ZeroMomentController(dt=dt, omega_dd=cfg["controller"]["omega_dd"], remark3=cfg["controller"]["remark3"])
    if realistic:
        every = int(round(eff["control_rate_hz"] / eff["position_attitude_rate_hz"]))
        ctrl = DelayedSampledFeedback(ctrl, delay_steps=int(round(eff["delay_s"] / dt)), sample_every=every)
    return plant, ctrl


# ================================================================================================= scenario
@dataclass(frozen=True)
class HexScenario:
    """Piecewise-constant references (phases) from a hover-like initial state.

    ``phases`` is a tuple of ``(t_start, p_r, d*, q_r, k_q)``. The initial position/attitude are ``p0``/``q0``
    unless the plant parameters carry ``"x0": {"p", "q"}`` (per-lane initial conditions of a batch).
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
        x0 = params.get("x0", {"p": jnp.asarray(self.p0), "q": jnp.asarray(self.q0)})
        return {"t": jnp.zeros(()), "p": jnp.asarray(x0["p"], dtype=float), "q": jnp.asarray(x0["q"], dtype=float),
                "v": jnp.zeros(3), "w": jnp.zeros(3), "rotor": jnp.zeros(self.n_rotors)}

    def reference(self, t):
        ts, ps, ds, qs, ks = self._tables()
        i = jnp.clip(jnp.sum(t >= ts - 1e-9) - 1, 0, len(self.phases) - 1)
        return {"p": ps[i], "d": ds[i], "q_r": qs[i], "k_q": ks[i]}

    def step_stats(self, params, x, command, u):
        uc = command["u"]
        sat = jnp.any((uc < params["rate_min"] ** 2) | (uc > params["rate_max"] ** 2))
        win = ((x["t"] >= self.window[0]) & (x["t"] < self.window[1])).astype(float)
        return {"steps": jnp.ones(()), "sat": sat.astype(float), "win": win, "rate_sum": win * u["rate"],
                "sat_win": win * sat}

    def final_stats(self, params, x, ref):
        e_p = jnp.linalg.norm(x["p"] - ref["p"])
        tilt = jnp.arccos(jnp.clip((quat_to_rot(x["q"]) @ ref["d"])[2], -1.0, 1.0))
        failed = (e_p > self.pos_tol) | (tilt > self.att_tol_rad) | ~jnp.isfinite(e_p)
        return {"failed": failed, "pos_err": e_p, "tilt_err": tilt}

    def diverged(self, params, x):
        return (jnp.max(jnp.abs(x["p"])) > self.diverge_pos) | (jnp.max(jnp.abs(x["w"])) > self.diverge_rate)

    def record(self, params, x, command):
        return {"t": x["t"], "p": x["p"], "q": x["q"], "v": x["v"], "w": x["w"], "rotor": x["rotor"],
                "u": command["u"], "f": command["f"], "q_d": command["q_d"], "omega_d": command["omega_d"]}


@functools.lru_cache(maxsize=16)
def _jit_rollout(plant, ctrl, scenario, record: bool):
    return jax.jit(lambda pp, cp, key: rollout(plant, ctrl, scenario, pp, cp, key, record=record))


@functools.lru_cache(maxsize=16)
def _jit_initial_batch(plant, ctrl, scenario, record: bool):
    """One vehicle, a batch of initial states ``x0`` (``{"p", "q"}`` with a leading axis) and keys."""
    def batch(pp, cp, x0s, keys):
        one = lambda x0, key: rollout(plant, ctrl, scenario, {**pp, "x0": x0}, cp, key, record=record)  # noqa: E731
        return jax.vmap(one)(x0s, keys)

    return jax.jit(batch)


def _phase(t, p, d, q, k):
    return (float(t), tuple(map(float, p)), tuple(map(float, d)), tuple(map(float, q)), float(k))


def _three_phase_scenario(cfg, n_rotors):
    tp, sim = cfg["simulation"]["three_phase"], cfg["simulation"]
    T = tp["phase_duration_s"]
    dt = _dt(cfg)
    p1, p2 = tp["reference_positions"]
    d1 = (0.0, 0.0, 1.0)
    d2 = tilted_direction(tp["tilt_roll_deg"])
    qI = (1.0, 0.0, 0.0, 0.0)
    qr = np.asarray(quat_from_rpy(*np.radians(tp["reference_orientation_rpy_deg"])))
    phases = (_phase(0, p1, d1, qI, 0), _phase(T, p2, d2, qI, 0), _phase(2 * T, p2, d2, qr, cfg["controller"]["k_q"]))
    tol = cfg["tolerances"]
    return HexScenario(dt=dt, n_steps=int(round(3 * T / dt)), phases=phases, substeps=sim["substeps"],
                       record_every=sim["record_every"], p0=(0.0, 0.0, 0.0), n_rotors=n_rotors,
                       window=(3 * T - 2.0, 3 * T), pos_tol=tol["position_m"],
                       att_tol_rad=math.radians(tol["attitude_deg"]))


def _traj_np(tr, dt) -> dict:
    out = {k: np.asarray(v) for k, v in tr.items()}
    out["t"] = np.round(out["t"] / dt) * dt  # the integrated clock, snapped to the control instants k dt
    return out


def run_three_phase(cfg: dict, realistic: bool) -> dict:
    """Recorded trajectory of the three-phase simulation (numpy arrays) plus the phase table."""
    pos, axes, _, _, an1 = build_vehicle(cfg)
    an2 = build_vehicle(cfg, d_star=tilted_direction(cfg["simulation"]["three_phase"]["tilt_roll_deg"]))[4]
    plant, ctrl = _loop(cfg, realistic)
    sc = _three_phase_scenario(cfg, plant.n_rotors)
    pp = _plant_params(cfg, pos, axes, realistic)
    cp = _ctrl_params(cfg, an1, cfg["simulation"]["three_phase"]["f0_factor"])
    res = _jit_rollout(plant, ctrl, sc, True)(pp, cp, jax.random.PRNGKey(cfg["simulation"]["seed"]))
    tr = _traj_np(res.trajectory, sc.dt)
    tr["failed"] = bool(res.failed)
    tr["phases"] = sc.phases
    tr["mg"] = cfg["vehicle"]["mass"] * cfg["vehicle"]["gravity"]
    tr["hover_rates_hz"] = {"phase1": an1.hover_rates_hz, "phase2": an2.hover_rates_hz}
    tr["sat_fraction"] = float(res.step_stats["sat"] / res.step_stats["steps"])
    return tr


def _fig5_scenario(cfg, n_rotors):
    f5, sim = cfg["simulation"]["fig5"], cfg["simulation"]
    dt = _dt(cfg)
    d2 = tilted_direction(cfg["simulation"]["three_phase"]["tilt_roll_deg"])
    tol = cfg["tolerances"]
    T = f5["duration_s"]
    return HexScenario(dt=dt, n_steps=int(round(T / dt)),
                       phases=(_phase(0, f5["reference_position"], d2, (1, 0, 0, 0), 0),),
                       substeps=sim["substeps"], record_every=sim["record_every"],
                       p0=tuple(map(float, f5["initial_position"])), n_rotors=n_rotors,
                       window=(T - 2.0, T), pos_tol=tol["position_m"], att_tol_rad=math.radians(tol["attitude_deg"]))


def fig5_initial_attitudes(cfg):
    ang = cfg["simulation"]["fig5"]["angles_deg"]
    return [(r, p) for r in ang for p in ang]


def run_fig5(cfg: dict, realistic: bool) -> dict:
    """The Fig. 5 batch: one lane per initial (roll, pitch), yaw 0 (numpy arrays with a leading case axis)."""
    pos, axes, _, _, an = build_vehicle(cfg, d_star=tilted_direction(cfg["simulation"]["three_phase"]["tilt_roll_deg"]))
    plant, ctrl = _loop(cfg, realistic)
    sc = _fig5_scenario(cfg, plant.n_rotors)
    cases = fig5_initial_attitudes(cfg)
    pp = _plant_params(cfg, pos, axes, realistic)
    cp = _ctrl_params(cfg, an, cfg["simulation"]["fig5"]["f0_factor"])
    n = len(cases)
    q0 = jnp.stack([quat_from_rpy(math.radians(r), math.radians(p), 0.0) for r, p in cases])
    x0s = {"p": jnp.broadcast_to(jnp.asarray(sc.p0), (n, 3)), "q": q0}
    keys = jax.random.split(jax.random.PRNGKey(cfg["simulation"]["seed"] + 1), n)
    res = _jit_initial_batch(plant, ctrl, sc, True)(pp, cp, x0s, keys)
    tr = _traj_np(res.trajectory, sc.dt)
    tr["failed"] = np.asarray(res.failed)
    tr["cases_deg"] = cases
    tr["p_r"] = np.asarray(sc.phases[0][1])
    tr["d"] = np.asarray(sc.phases[0][2])
    tr["mg"] = cfg["vehicle"]["mass"] * cfg["vehicle"]["gravity"]
    tr["sat_fraction"] = np.asarray(res.step_stats["sat"] / res.step_stats["steps"])
    return tr


# ================================================================================================== metrics
def quat_angle(q):
    """Rotation angle of the quaternion(s) ``q`` (rad, in [0, pi])."""
    q = np.asarray(q)
    return 2 * np.arccos(np.clip(np.abs(q[..., 0]) / np.linalg.norm(q, axis=-1), 0, 1))


def settling_time(t, ok, t_start=None):
    """First time (relative to ``t_start``) after which ``ok`` holds up to the end; ``inf`` if never."""
    t, ok = np.asarray(t), np.asarray(ok, bool)
    t_start = t[0] if t_start is None else t_start
    if not ok[-1]:
        return math.inf
    bad = np.nonzero(~ok)[0]
    i = 0 if bad.size == 0 else bad[-1] + 1
    return float(t[i] - t_start)


def _q_inv_mul(a, b):
    return np.asarray(quat_mul(quat_conj(jnp.asarray(a)), jnp.asarray(b)))


def _rates_hz(u):
    return np.sqrt(np.maximum(u, 0.0)) / HZ


def three_phase_metrics(tr: dict, tol_pos: float, tol_att_rad: float) -> dict:
    t = tr["t"]
    (t1, p1, d1, _, _), (t2, p2, d2, _, _), (t3, _, _, qr, _) = tr["phases"]
    T = t2 - t1
    m1, m2, m3 = (t >= t1) & (t < t2), (t >= t2) & (t < t3), t >= t3
    e1 = np.linalg.norm(tr["p"] - np.asarray(p1), axis=-1)
    e2 = np.linalg.norm(tr["p"] - np.asarray(p2), axis=-1)
    rpy = np.asarray(rpy_from_quat(jnp.asarray(tr["q"])))
    roll_target = math.atan2(d2[1], d2[2])
    qerr_r = quat_angle(_q_inv_mul(np.broadcast_to(np.asarray(qr), tr["q"].shape), tr["q"]))
    rates = _rates_hz(tr["u"])
    end2 = (t >= t3 - 2.0) & (t < t3)
    end3 = t >= t3 + T - 2.0
    return {
        "phase1_position_settle_s": settling_time(t[m1], e1[m1] <= tol_pos, t1),
        "phase1_f_end": float(tr["f"][m1][-1]), "mg": tr["mg"],
        "phase1_f_rel_err_end": float(abs(tr["f"][m1][-1] - tr["mg"]) / tr["mg"]),
        "phase1_min_height_m": float(tr["p"][m1][:, 2].min()),
        "phase1_takeoff_s": float(t[m1][np.argmax((tr["p"][m1][:, 2] > 0) & (t[m1] > 0.05))]),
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
    out = []
    d = tr["d"]
    for i, (r, p) in enumerate(tr["cases_deg"]):
        t = tr["t"][i]
        e = np.linalg.norm(tr["p"][i] - tr["p_r"], axis=-1)
        qD = quat_angle(_q_inv_mul(tr["q_d"][i], tr["q"][i]))
        R = np.asarray(quat_to_rot(jnp.asarray(tr["q"][i])))
        tilt = np.arccos(np.clip(R @ d, -1, 1)[:, 2])
        ok = (e <= tol_pos) & (qD <= tol_att_rad) & (tilt <= tol_att_rad)
        rates = _rates_hz(tr["u"][i])
        out.append({"roll0_deg": r, "pitch0_deg": p, "settle_s": settling_time(t, ok, 0.0),
                    "position_settle_s": settling_time(t, e <= tol_pos, 0.0),
                    "max_position_err_m": float(e.max()), "max_rate_cmd_hz": float(rates.max()),
                    "min_rate_cmd_hz": float(np.sqrt(np.min(tr["u"][i])) / HZ if np.min(tr["u"][i]) > 0 else 0.0),
                    "sat_fraction": float(tr["sat_fraction"][i]), "failed": bool(tr["failed"][i])})
    return out


# ==================================================================================================== plots
def _save(fig, out_dir: Path, name: str) -> list:
    paths = []
    for ext in ("png", "svg"):
        p = out_dir / f"{name}.{ext}"
        fig.savefig(p, dpi=90 if ext == "png" else None)
        paths.append(str(p))
    return paths


def plot_three_phase(tr: dict, out_dir: Path, name: str, title: str) -> list:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = tr["t"]
    ph = tr["phases"]
    tb = [p[0] for p in ph]
    pr = np.stack([np.asarray(ph[int(np.sum(tt >= np.asarray(tb) - 1e-9) - 1)][1]) for tt in t])
    rpy = np.degrees(np.asarray(rpy_from_quat(jnp.asarray(tr["q"]))))
    qr = np.stack([np.asarray(ph[int(np.sum(tt >= np.asarray(tb) - 1e-9) - 1)][3]) for tt in t])
    qref = np.where((t >= tb[-1])[:, None], qr, tr["q_d"])  # q_r = q_d in phases 1-2 (as in the paper)
    rpy_r = np.degrees(np.asarray(rpy_from_quat(jnp.asarray(qref))))
    qD = _q_inv_mul(tr["q_d"], tr["q"])
    rpyD = np.degrees(np.asarray(rpy_from_quat(jnp.asarray(qD))))
    wD = tr["w"] - tr["omega_d"]
    ep = tr["p"] - pr
    rates = _rates_hz(tr["u"])
    fig, axs = plt.subplots(8, 1, figsize=(7, 13), sharex=True)
    lab = ["x", "y", "z"]
    for k in range(3):
        axs[0].plot(t, tr["p"][:, k], label=lab[k])
        axs[0].plot(t, pr[:, k], "k--", lw=0.7)
        axs[1].plot(t, rpy[:, k], label=["roll", "pitch", "yaw"][k])
        axs[1].plot(t, rpy_r[:, k], "k--", lw=0.7)
        axs[2].plot(t, rpyD[:, k])
        axs[3].plot(t, wD[:, k])
        axs[4].plot(t, ep[:, k])
        axs[5].plot(t, tr["v"][:, k])
    axs[6].plot(t, tr["f"])
    axs[6].axhline(tr["mg"], color="k", ls="--", lw=0.7)
    axs[7].plot(t, rates, lw=0.8)
    names = ["p [m]", "RPY [deg]", "q_Delta RPY [deg]", "omega_Delta [rad/s]", "e_p [m]", "e_v [m/s]", "f [N]",
             "rotor rate [Hz]"]
    for ax, nm in zip(axs, names):
        ax.set_ylabel(nm, fontsize=8)
        ax.grid(alpha=0.3)
        for tt in tb[1:]:
            ax.axvline(tt, color="gray", lw=0.5)
    axs[7].axhspan(60, 110, color="green", alpha=0.08)
    axs[0].legend(fontsize=7, ncol=3)
    axs[1].legend(fontsize=7, ncol=3)
    axs[7].legend([f"{i + 1}" for i in range(rates.shape[1])], fontsize=6, ncol=6, loc="lower right")
    axs[-1].set_xlabel("t [s]")
    axs[0].set_title(title, fontsize=9)
    fig.tight_layout()
    paths = _save(fig, out_dir, name)
    plt.close(fig)
    return paths


def plot_fig5(tr: dict, out_dir: Path, name: str, title: str) -> list:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axs = plt.subplots(4, 1, figsize=(7, 9), sharex=True)
    cm = plt.get_cmap("tab10")
    for i, (r, p) in enumerate(tr["cases_deg"]):
        t = tr["t"][i]
        qD = _q_inv_mul(tr["q_d"][i], tr["q"][i])
        ang = np.degrees(quat_angle(qD))
        e = np.linalg.norm(tr["p"][i] - tr["p_r"], axis=-1)
        c = cm(i % 10)
        axs[0].plot(t, ang, color=c, label=f"({r:+.0f}, {p:+.0f})")
        axs[1].plot(t, e, color=c)
        axs[2].plot(t, tr["f"][i], color=c)
        axs[3].plot(t, _rates_hz(tr["u"][i]), color=c, lw=0.5)
    axs[2].axhline(tr["mg"], color="k", ls="--", lw=0.7)
    axs[3].axhspan(60, 110, color="green", alpha=0.08)
    for ax, nm in zip(axs, ["angle of q_Delta [deg]", "|e_p| [m]", "f [N]", "rotor rates [Hz]"]):
        ax.set_ylabel(nm, fontsize=8)
        ax.grid(alpha=0.3)
    axs[0].legend(title="(roll0, pitch0) deg", fontsize=6, title_fontsize=7, ncol=3)
    axs[-1].set_xlabel("t [s]")
    axs[0].set_title(title, fontsize=9)
    fig.tight_layout()
    paths = _save(fig, out_dir, name)
    plt.close(fig)
    return paths


# ================================================================================================= simulate
def _jsonable(x):
    if isinstance(x, dict):
        return {k: _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return _jsonable(x.tolist())
    if isinstance(x, (np.floating, float)):
        return None if not math.isfinite(float(x)) else float(x)
    if isinstance(x, (np.integer,)):
        return int(x)
    if isinstance(x, np.bool_):
        return bool(x)
    return x


def simulate(config: dict, out_dir: Path) -> dict:
    """Three-phase simulation and Fig. 5 batch, ideal and realistic: plots (PNG + SVG) and ``summary.json``."""
    cfg = resolve(config)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    tol_p, tol_a = cfg["tolerances"]["position_m"], math.radians(cfg["tolerances"]["attitude_deg"])
    _, _, F, M, an = build_vehicle(cfg)
    an2 = build_vehicle(cfg, d_star=tilted_direction(cfg["simulation"]["three_phase"]["tilt_roll_deg"]))[4]
    summary = {"model": MODEL, "analysis": {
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
        summary["plots"] += plot_three_phase(tr, out_dir, f"hexarotor_three_phase_{tag}",
                                             f"Three-phase simulation (Fig. 4 style), {tag}")
        tr5 = run_fig5(cfg, realistic)
        cases = fig5_metrics(tr5, tol_p, tol_a)
        summary[f"fig5_{tag}"] = {"cases": cases, "max_settle_s": max(c["settle_s"] for c in cases),
                                  "all_converged": all(not c["failed"] for c in cases)}
        summary["plots"] += plot_fig5(tr5, out_dir, f"hexarotor_fig5_{tag}",
                                      f"Nine initial attitudes (Fig. 5 style), {tag}")
    summary = _jsonable(summary)
    (out_dir / "summary.json").write_text(json.dumps(summary, indent=2))
    return summary


# ==================================================================================================== sweep
def _config_hash(cfg: dict) -> str:
    keep = {k: cfg[k] for k in ("vehicle", "controller", "effects", "sweep", "simulation")}
    return hashlib.sha256(json.dumps(keep, sort_keys=True, default=str).encode()).hexdigest()[:16]


def _sweep_setup(cfg):
    sw = cfg["sweep"]
    alphas = np.asarray(sw["alpha_deg"], float)
    betas = np.asarray(sw["beta_deg"], float)
    n = len(cfg["vehicle"]["spin_sign"])
    d = tilted_direction(sw["tilt_roll_deg"])
    sign = np.asarray(cfg["vehicle"]["alpha_deg"], float)
    sign = np.sign(np.broadcast_to(sign, (n,)))
    sign[sign == 0] = 1.0
    realistic = bool(sw["realistic"])
    cells = []
    for a in alphas:
        for b in betas:
            pos, axes = _geometry(cfg["vehicle"], sign * a, b)
            F, M = allocation_matrices(pos, axes, cfg["vehicle"]["thrust_coefficient"],
                                       cfg["vehicle"]["drag_coefficient"], cfg["vehicle"]["spin_sign"])
            try:
                an = analyze(np.asarray(F), np.asarray(M), d, mass=cfg["vehicle"]["mass"],
                             gravity=cfg["vehicle"]["gravity"])
                reason = ""
            except AssumptionError as e:
                an, reason = None, str(e)
            cells.append({"alpha": a, "beta": b, "pos": pos, "axes": axes, "an": an, "reason": reason})
    pt = sw["perturbation"]
    pert = Perturbation(mass_rel=pt["mass_rel"], inertia_rel=pt["inertia_rel"], c_f_rel=pt["c_f_rel"],
                        c_tau_rel=pt["c_tau_rel"], position_std_m=pt["position_std_m"],
                        axis_std_rad=math.radians(pt["axis_std_deg"]))
    plant, ctrl = _loop(cfg, realistic, pert)
    dt = _dt(cfg)
    fl = sw["failure"]
    sc = HexScenario(dt=dt, n_steps=int(round(sw["duration_s"] / dt)),
                     phases=(_phase(0, sw["reference_position"], d, (1, 0, 0, 0), 0),),
                     substeps=cfg["simulation"]["substeps"], record_every=1,
                     p0=tuple(map(float, sw["initial_position"])), n_rotors=n,
                     window=tuple(map(float, sw["steady_window_s"])), pos_tol=fl["position_m"],
                     att_tol_rad=math.radians(fl["attitude_deg"]))
    return alphas, betas, cells, plant, ctrl, sc, realistic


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


def sweep(config: dict, out_dir: Path, resume: bool = False) -> Path:
    """Monte Carlo tilt-angle sweep: ``results.nc`` + heatmaps in ``out_dir``; resumable per chunk."""
    import xarray as xr
    from tqdm import tqdm

    cfg = resolve(config)
    out_dir = Path(out_dir)
    ck_dir = out_dir / "checkpoints"
    ck_dir.mkdir(parents=True, exist_ok=True)
    sw = cfg["sweep"]
    alphas, betas, cells, plant, ctrl, sc, realistic = _sweep_setup(cfg)
    nv, n = sw["n_vehicles"], plant.n_rotors
    chash = _config_hash(cfg)
    valid = [i for i, c in enumerate(cells) if c["an"] is not None]
    ref_cell = cells[valid[0]] if valid else None
    if ref_cell is None:
        raise ConfigError("sweep", "Assumption 1 (or the tilted d*) fails in every cell of the grid")
    B = sw["chunk_cells"]
    n_cells = len(cells)
    chunks = [list(range(s, min(s + B, n_cells))) for s in range(0, n_cells, B)]
    fn = _jit_sweep_chunk(plant, ctrl, sc)
    results = {}
    for ci, idx in enumerate(tqdm(chunks, desc="hexarotor sweep", unit="chunk")):
        path = ck_dir / f"chunk_{ci:04d}.npz"
        if resume and path.exists():
            data = load_npz(path)
            if str(data.get("config_hash")) == chash and list(data["cells"]) == idx:
                results[ci] = data
                continue
        pad = idx + [idx[-1]] * (B - len(idx))  # same shapes every chunk: compiled once
        pps, cps = [], []
        for i in pad:
            c = cells[i] if cells[i]["an"] is not None else ref_cell
            pps.append(_plant_params(cfg, c["pos"], c["axes"], realistic))
            cps.append(_ctrl_params(cfg, c["an"], 1.0))
        stack = lambda ts: jax.tree.map(lambda *a: jnp.stack(a), *ts)  # noqa: E731
        keys = vehicle_keys(sw["seed"], jnp.asarray(pad), nv)
        out = fn(stack(pps), stack(cps), keys)
        data = {k: np.asarray(v)[:len(idx)] for k, v in out.items()}
        data["cells"] = np.asarray(idx)
        data["config_hash"] = np.asarray(chash)
        save_npz(path, **data)
        results[ci] = data

    def gather(k):
        return np.concatenate([results[ci][k] for ci in range(len(chunks))])

    shape = (len(alphas), len(betas))
    ok_cell = np.array([c["an"] is not None for c in cells])
    failed = gather("failed").astype(bool)
    failed[~ok_cell] = True
    sat = gather("sat_fraction")
    sat[~ok_cell] = np.nan
    ss = gather("ss_rate_hz")
    ss[~ok_cell] = np.nan
    fin = gather("finite")
    ss_ok = np.where(fin[..., None].astype(bool), ss, np.nan)
    hover = np.stack([c["an"].hover_rates_hz if c["an"] is not None else np.full(n, np.nan) for c in cells])
    hover_u = np.stack([c["an"].hover_u if c["an"] is not None else np.full(n, np.nan) for c in cells])
    with np.errstate(invalid="ignore"), __import__("warnings").catch_warnings():
        __import__("warnings").simplefilter("ignore", RuntimeWarning)
        worst = np.nanmax(ss_ok, axis=(1, 2))
        sat_mean = np.nanmean(sat, 1)
        perr = np.where(ok_cell[:, None], gather("pos_err"), np.nan)
        med_err = np.nanmedian(perr, 1)
        lowest = np.nanmin(ss_ok, axis=(1, 2))
    ds = xr.Dataset(
        {
            "failure_count": (("alpha", "beta"), failed.sum(1).reshape(shape).astype(np.int32)),
            "saturation_fraction": (("alpha", "beta"), sat_mean.reshape(shape)),
            "worst_steady_rate_hz": (("alpha", "beta"), worst.reshape(shape)),
            "lowest_steady_rate_hz": (("alpha", "beta"), lowest.reshape(shape)),
            "median_position_error_m": (("alpha", "beta"), med_err.reshape(shape)),
            "nominal_min_hover_rate_hz": (("alpha", "beta"), np.min(hover, axis=1).reshape(shape)),
            "assumption1": (("alpha", "beta"), ok_cell.reshape(shape)),
            "hover_rate_hz": (("alpha", "beta", "rotor"), hover.reshape(shape + (n,))),
            "hover_feasible": (("alpha", "beta"), np.all(hover_u > 0, axis=1).reshape(shape)),
            "failed": (("alpha", "beta", "vehicle"), failed.reshape(shape + (nv,))),
            "vehicle_saturation_fraction": (("alpha", "beta", "vehicle"), sat.reshape(shape + (nv,))),
            "steady_rate_hz": (("alpha", "beta", "vehicle", "rotor"), ss.reshape(shape + (nv, n))),
            "position_error_m": (("alpha", "beta", "vehicle"), gather("pos_err").reshape(shape + (nv,))),
        },
        coords={"alpha": alphas, "beta": betas, "vehicle": np.arange(nv), "rotor": np.arange(1, n + 1)},
        attrs={"model": MODEL, "config_hash": chash, "n_vehicles": nv, "seed": sw["seed"],
               "tilt_roll_deg": sw["tilt_roll_deg"], "realistic": int(realistic),
               "description": "alpha: |alpha_i| (signs alternate as in the config), beta: common beta_i; "
                              "rates are commanded rotor rates averaged over the steady window",
               "reasons": json.dumps({f"{c['alpha']},{c['beta']}": c["reason"] for c in cells if c["reason"]})},
    )
    ds["alpha"].attrs["units"] = "deg"
    ds["beta"].attrs["units"] = "deg"
    path = out_dir / "results.nc"
    write_dataset(ds, path)
    plot_sweep(ds, out_dir, cfg)
    return path


def plot_sweep(ds, out_dir: Path, cfg: dict) -> list:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    a, b = ds["alpha"].values, ds["beta"].values
    panels = [("failure_count", f"failures (of {ds.attrs['n_vehicles']})", "Reds", "{:.0f}"),
              ("saturation_fraction", "saturation: fraction of steps at a rate limit", "Oranges", "{:.2f}"),
              ("worst_steady_rate_hz", "worst (highest) steady rotor rate [Hz]", "viridis", "{:.0f}"),
              ("lowest_steady_rate_hz", "lowest steady rotor rate [Hz]", "viridis", "{:.0f}"),
              ("median_position_error_m", "median final position error [m]", "Purples", "{:.2f}"),
              ("nominal_min_hover_rate_hz", "nominal vehicle: lowest hover rate [Hz] (nan: u < 0)", "viridis",
               "{:.0f}")]
    fig, axs = plt.subplots(2, 3, figsize=(15, 8))
    veh = cfg["vehicle"]
    a0 = float(np.max(np.abs(veh["alpha_deg"])))
    b0 = float(np.mean(veh["beta_deg"]))
    for ax, (var, title, cmap, fmt) in zip(axs.ravel(), panels):
        Z = ds[var].values.astype(float)
        if var == "median_position_error_m":
            Z = np.minimum(Z, 2.0)  # diverged lanes would swamp the colour scale
        im = ax.imshow(Z.T, origin="lower", cmap=cmap, aspect="auto",
                       extent=[-0.5, len(a) - 0.5, -0.5, len(b) - 0.5])
        fig.colorbar(im, ax=ax, shrink=0.85)
        for i in range(len(a)):
            for j in range(len(b)):
                txt = "n/a" if not ds["assumption1"].values[i, j] else fmt.format(Z[i, j])
                rgb = im.cmap(im.norm(Z[i, j]))[:3] if np.isfinite(Z[i, j]) else (1, 1, 1)
                lum = 0.299 * rgb[0] + 0.587 * rgb[1] + 0.114 * rgb[2]
                ax.text(i, j, txt, ha="center", va="center", fontsize=7, color="k" if lum > 0.5 else "w")
        ax.set_xticks(range(len(a)), [f"{v:g}" for v in a])
        ax.set_yticks(range(len(b)), [f"{v:g}" for v in b])
        ax.set_xlabel("|alpha| [deg]")
        ax.set_ylabel("beta [deg]")
        ax.set_title(title, fontsize=9)
        ia, ib = np.nonzero(np.isclose(a, a0, atol=1e-3))[0], np.nonzero(np.isclose(b, b0, atol=1e-3))[0]
        if ia.size and ib.size:
            ax.plot(ia[0], ib[0], "s", mfc="none", mec="cyan", ms=18, mew=2)
    fig.suptitle(f"Tilt sweep: {ds.attrs['n_vehicles']} perturbed vehicles per cell, hover tilted "
                 f"{ds.attrs['tilt_roll_deg']:g} deg, {'realistic effects' if ds.attrs['realistic'] else 'ideal'} "
                 "(cyan: paper's design)", fontsize=10)
    fig.tight_layout()
    paths = _save(fig, out_dir, "hexarotor_tilt_heatmaps")
    plt.close(fig)
    return paths
