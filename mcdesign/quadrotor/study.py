"""Quadrotor thrust-direction tracking (Fritsch) in the Monte Carlo engine: scenarios, design study, plots.

Two closed loops are offered, both run by :func:`mcdesign.engine.rollout`:

``continuous``
    the paper's setting: the control law is evaluated at every RK4 stage. The engine's plant ``dynamics``
    has no time argument and its input is held over a control period, so the loop is expressed as a
    closed-loop "plant" (:class:`ContinuousClosedLoop`) whose state carries the clock ``t`` and the
    integrator ``Omega`` and whose parameters carry the controller's; the engine's controller then sends
    nothing (:class:`NoCommand`). Used to check the paper's continuous-time claims (V non-increasing,
    identical error trajectories, almost global convergence).
``sampled``
    the deployable form: :class:`~mcdesign.controllers.thrust_direction.ThrustDirectionController` samples
    the state every ``dt`` and holds the torque (zero-order hold), integrating Omega by forward Euler.

Entry points for the CLI: :func:`validate`, :func:`simulate`, :func:`sweep`.
"""

from __future__ import annotations

import copy
import functools
import hashlib
import json
import math
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import yaml

import mcdesign  # noqa: F401  (float64)
from mcdesign.config import ConfigError, check_keys, get_bool, get_int, get_number
from mcdesign.controllers import thrust_direction as td
from mcdesign.engine import monte_carlo, rollout, vehicle_keys
from mcdesign.plants.quadrotor_attitude import (QuadrotorAttitude, nominal_params, rotation_about_axis,
                                                rotation_to_direction, uniform_rotation)
from mcdesign.results import load_npz, read_dataset, save_npz, write_dataset

__all__ = ["ContinuousClosedLoop", "NoCommand", "Loop", "FixedError", "GivenInitial", "RandomInitial", "TrackingScenario",
           "default_parameters", "make_reference", "settle_time", "validate", "simulate", "sweep", "load_setup"]


# ----------------------------------------------------------------------------------------------------------
# Closed loops behind the engine seam
# ----------------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class ContinuousClosedLoop:
    """Plant (6)-(7) with the control law inside the vector field; state ``{t, R, w, Omega}``,
    parameters ``{"plant": ..., "ctrl": ...}``; ``perturb`` perturbs the vehicle only."""

    plant: QuadrotorAttitude
    controller: td.ThrustDirectionController
    reference: Any

    def law(self, params, x):
        ref = self.reference(x["t"])
        return td.control_law(x["R"], x["w"], x["Omega"], ref, params["ctrl"], self.controller.integral,
                              self.controller.k_fn)

    def dynamics(self, params, x, u):
        out = self.law(params, x)
        dx = self.plant.dynamics(params["plant"], x, out["tau"])
        om = out["wt"][2] if self.controller.integral else jnp.zeros(())
        return {"t": jnp.ones(()), "R": dx["R"], "w": dx["w"], "Omega": om}

    def actuate(self, params, command, key):
        return command

    def measure(self, params, x, key):
        return x

    def perturb(self, params, key):
        return {**params, "plant": self.plant.perturb(params["plant"], key)}


@dataclass(frozen=True)
class NoCommand:
    """The engine controller of the continuous loop: the law lives in the plant, nothing is sent."""

    def init(self, params, y0, ref0):
        return jnp.zeros(())

    def step(self, params, state, y, ref, t):
        return state, jnp.zeros(())


@dataclass(frozen=True)
class Loop:
    """One closed loop (mode ``continuous`` or ``sampled``) of plant, controller and reference."""

    mode: str
    plant: QuadrotorAttitude
    controller: td.ThrustDirectionController
    reference: Any

    def engine(self):
        if self.mode == "continuous":
            return ContinuousClosedLoop(self.plant, self.controller, self.reference), NoCommand()
        return self.plant, self.controller

    def params(self, plant_params, ctrl_params, x0=None):
        """(engine plant params, engine controller params); ``x0`` for :class:`GivenInitial`."""
        extra = {} if x0 is None else {"x0": x0}
        if self.mode == "continuous":
            return {"plant": plant_params, "ctrl": ctrl_params, **extra}, {}
        return {**plant_params, **extra}, ctrl_params

    def vehicle(self, eparams):
        return eparams["plant"] if self.mode == "continuous" else eparams

    def initial(self, R0, w0, Omega0=0.0):
        if self.mode == "continuous":
            return {"t": jnp.zeros(()), "R": R0, "w": w0, "Omega": jnp.asarray(Omega0, dtype=float)}
        return {"R": R0, "w": w0}

    def diagnostics(self, eparams, x, command):
        """Error state, torques, phi and V at the state ``x`` (sampled: from the command computed there)."""
        if self.mode == "continuous":
            out = ContinuousClosedLoop(self.plant, self.controller, self.reference).law(eparams, x)
            d = {k: out[k] for k in ("zdB", "wt", "Omega", "tau_tilde", "tau")}
            d["bounds"] = jnp.stack([eparams["ctrl"]["tau_xy"], eparams["ctrl"]["tau_z"]])
        else:
            d = {k: command[k] for k in ("zdB", "wt", "Omega", "tau_tilde", "tau", "bounds")}
        d["phi"] = jnp.arctan2(jnp.linalg.norm(d["zdB"][:2]), d["zdB"][2])
        return d


# ----------------------------------------------------------------------------------------------------------
# Initial conditions and the scenario
# ----------------------------------------------------------------------------------------------------------


def _rot_z(yaw):
    c, s = math.cos(yaw), math.sin(yaw)
    return jnp.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


@dataclass(frozen=True)
class FixedError:
    """A given initial error: z_dB0 at angle ``phi0_deg`` from e_z (azimuth ``azimuth_deg``), error rates
    ``wt0`` (body, rad/s), rotation ``yaw_deg`` about z_d (which the error does not see) and ``Omega0``.
    phi0 = 180 deg gives z_dB0 = -e_z exactly. :meth:`x0` gives the numbers :class:`GivenInitial` reads."""

    phi0_deg: float = 170.0
    azimuth_deg: float = 30.0
    wt0: tuple = (0.0, 0.0, 0.0)
    yaw_deg: float = 0.0
    Omega0: float = 0.0

    def x0(self, ref0) -> dict:
        """``{"R": R_BI(0), "wt": omega_tilde(0), "Omega": Omega(0)}`` with R_BI(0) z_dI(0) = z_dB0."""
        phi, beta = math.radians(self.phi0_deg), math.radians(self.azimuth_deg)
        s, c = (0.0, -1.0) if self.phi0_deg == 180.0 else (math.sin(phi), math.cos(phi))
        n = jnp.array([-math.sin(beta), math.cos(beta), 0.0])
        A = rotation_about_axis(n, s, c)  # e_z -> z_dB0, exact at phi0 = 180 deg
        R0 = A @ _rot_z(math.radians(self.yaw_deg)) @ rotation_to_direction(ref0["z"]).T
        return {"R": R0, "wt": jnp.asarray(self.wt0, dtype=float), "Omega": jnp.asarray(self.Omega0, dtype=float)}


@dataclass(frozen=True)
class GivenInitial:
    """The initial state comes from the parameters: ``plant_params["x0"] = {"R", "wt", "Omega"}`` (error
    rates; the body rates add omega_dB(0)). Keeps initial conditions out of the static scenario, so one
    compiled rollout serves any batch of them."""

    def sample(self, plant_params, ref0, key):
        x0 = plant_params["x0"]
        R0 = x0["R"]
        return R0, x0["wt"] + R0 @ jnp.cross(ref0["z"], ref0["zd"]), x0["Omega"]


@dataclass(frozen=True)
class RandomInitial:
    """Attitude uniform on SO(3) (Haar), error rates uniform in the ball of radius ``rate_max`` (rad/s)."""

    rate_max: float = 3.0

    def sample(self, plant_params, ref0, key):
        k1, k2, k3 = jax.random.split(key, 3)
        R0 = uniform_rotation(k1)
        d = jax.random.normal(k2, (3,))
        wt0 = self.rate_max * jax.random.uniform(k3, ()) ** (1.0 / 3.0) * d / jnp.linalg.norm(d)
        return R0, wt0 + R0 @ jnp.cross(ref0["z"], ref0["zd"]), jnp.zeros(())


@dataclass(frozen=True)
class TrackingScenario:
    """The engine scenario: a loop, an initial condition, a horizon; convergence means phi < ``tol_deg``."""

    loop: Loop
    init: Any
    dt: float = 0.002
    n_steps: int = 2000
    substeps: int = 1
    record_every: int = 5
    tol_deg: float = 1.0
    rate_limit: float = 1e3
    record_kind: str = "full"  # "energy": only phi, V, |tau_tilde_xy|, |tau_tilde_z| (continuous loop)

    def initial_state(self, plant_params, key):
        R0, w0, Om0 = self.init.sample(plant_params, self.reference(jnp.zeros(())), key)
        return self.loop.initial(R0, w0, Om0)

    def reference(self, t):
        return self.loop.reference(t)

    def step_stats(self, plant_params, x, command, u):
        d = self.loop.diagnostics(plant_params, x, command)
        return {"time_outside": self.dt * (d["phi"] > math.radians(self.tol_deg)).astype(float),
                "torque_sq": self.dt * (d["tau"] @ d["tau"]),
                "excess_xy": jnp.maximum(jnp.linalg.norm(d["tau_tilde"][:2]) - d["bounds"][0], 0.0),
                "excess_z": jnp.maximum(jnp.abs(d["tau_tilde"][2]) - d["bounds"][1], 0.0)}

    def final_stats(self, plant_params, x, ref):
        R = x["R"]
        zdB = R @ ref["z"]
        phi = jnp.arctan2(jnp.linalg.norm(zdB[:2]), zdB[2])
        wt = x["w"] - R @ jnp.cross(ref["z"], ref["zd"])
        return {"failed": ~(phi < math.radians(self.tol_deg)), "phi": phi, "rate_error": jnp.linalg.norm(wt)}

    def diverged(self, plant_params, x):
        return jnp.linalg.norm(x["w"]) > self.rate_limit

    def record(self, plant_params, x, command):
        d = self.loop.diagnostics(plant_params, x, command)
        if self.record_kind == "energy":
            if self.loop.mode != "continuous":
                raise ValueError("record_kind='energy' needs the continuous loop (V needs the controller params)")
            pp = plant_params["plant"]
            V = td.energy(d["zdB"], d["Omega"], d["wt"], pp["J"], pp["tau_dist"][2], plant_params["ctrl"],
                          self.loop.controller.integral)
            return {"phi": d["phi"], "V": V, "tt_xy": jnp.linalg.norm(d["tau_tilde"][:2]),
                    "tt_z": jnp.abs(d["tau_tilde"][2])}
        return {"phi": d["phi"], "zdB": d["zdB"], "wt": d["wt"], "Omega": d["Omega"], "tau": d["tau"],
                "tau_tilde": d["tau_tilde"], "z_I": x["R"][2, :]}


def energy_along(loop: Loop, traj, plant_params, ctrl_params):
    """V (15) along a recorded (possibly batched) trajectory, with each vehicle's J and tau_hat_z."""
    integral = loop.controller.integral

    def one(zdB, Om, wt, J, tz):
        return td.energy(zdB, Om, wt, J, tz, ctrl_params, integral)

    f = jax.vmap(one, in_axes=(0, 0, 0, None, None))
    return f(traj["zdB"], traj["Omega"], traj["wt"], plant_params["J"], plant_params["tau_dist"][2])


def settle_time(phi, record_dt, tol_rad):
    """Time of the last recorded sample with phi >= tol, plus one record period (0 if never outside);
    ``phi`` has the time axis last."""
    phi = np.asarray(phi)
    outside = phi >= tol_rad
    n = phi.shape[-1]
    last = np.where(outside.any(-1), n - 1 - np.argmax(outside[..., ::-1], axis=-1), -1)
    return (last + 1) * record_dt


# ----------------------------------------------------------------------------------------------------------
# Configuration
# ----------------------------------------------------------------------------------------------------------


def default_parameters() -> dict:
    """The packaged parameter set ``mcdesign/data/quadrotor_fritsch.yaml``."""
    return yaml.safe_load(resources.files("mcdesign").joinpath("data/quadrotor_fritsch.yaml").read_text())


SWEEP_PARAMS = {  # config name -> (controller pytree key, factor from config units)
    "c_phi": ("c_phi", 1.0), "delta_phi": ("delta_phi", 1.0), "v_max": ("v_max", 1.0), "v_phi": ("v_phi", 1.0),
    "r_phi": ("r_phi", 1.0), "c_Omega": ("c_Omega", 1.0), "d_z": ("d_z", 1.0), "k": ("k", 1.0),
    "tau_xy": ("tau_xy", 1.0), "tau_z": ("tau_z", 1.0), "phi_l_deg": ("phi_l", math.pi / 180),
    "phi_u_deg": ("phi_u", math.pi / 180), "delta_phi_deg": ("dphi", math.pi / 180),
}

TOP_KEYS = {"model", "parameters", "integral", "simulation", "scenarios", "montecarlo", "sweep", "seed", "plots"}
SIM_KEYS = {"loop", "dt", "substeps", "horizon", "record_every", "tol_deg"}
REF_KEYS = {"type", "z", "half_angle_deg", "rate", "phase", "ax", "ay", "wx", "wy"}
INIT_KEYS = {"phi0_deg", "azimuth_deg", "wt0", "yaw_deg"}
MC_KEYS = {"n", "rate_max", "inertia_rel", "axis_tilt_deg", "disturbance_z", "disturbance_xy", "reference",
           "horizon", "loop"}
SWEEP_KEYS = {"x", "y", "n_vehicles", "chunk_cells", "rate_max", "inertia_rel", "axis_tilt_deg",
              "disturbance_z", "disturbance_xy", "reference", "horizon", "loop", "percentiles", "out_name"}


def _parameters(config: dict) -> dict:
    base = default_parameters()
    over = config.get("parameters", {}) or {}
    check_keys(over, "parameters", set(td.PARAM_KEYS))
    merged = copy.deepcopy(base)
    for key, v in over.items():
        if key == "inertia":
            a = np.asarray(v, dtype=float) if isinstance(v, list) and all(
                isinstance(e, (int, float)) and not isinstance(e, bool) for e in v) else None
            if a is None or a.shape != (3,) or not np.all(a > 0) or not np.isfinite(a).all():
                raise ConfigError("parameters.inertia", "must be three positive numbers (J1, J1, J2)")
            merged[key] = a.tolist()
        elif key == "torque_bounds":
            check_keys(v, "parameters.torque_bounds", {"xy", "z"})
            for kk in v:
                merged[key][kk] = get_number(v, kk, "parameters.torque_bounds", positive=True)
        else:
            merged[key] = get_number(over, key, "parameters")
    return merged


def _reference(block, field):
    if block is None:
        return td.SetPoint()
    check_keys(block, field, REF_KEYS, required=("type",))
    kind = block["type"]
    if kind == "setpoint":
        check_keys(block, field, {"type", "z"})
        z = block.get("z", [0.0, 0.0, 1.0])
        try:
            a = np.asarray(z, dtype=float)
        except (TypeError, ValueError):
            raise ConfigError(f"{field}.z", "must be three numbers") from None
        if a.shape != (3,) or not np.isfinite(a).all() or np.linalg.norm(a) < 1e-9:
            raise ConfigError(f"{field}.z", "must be a nonzero vector of three numbers")
        return td.SetPoint(tuple(float(e) for e in a))
    if kind == "cone":
        check_keys(block, field, {"type", "half_angle_deg", "rate", "phase"})
        return td.Cone(get_number(block, "half_angle_deg", field, default=30.0, minimum=0.0, maximum=180.0),
                       get_number(block, "rate", field, default=3.0),
                       get_number(block, "phase", field, default=0.0))
    if kind == "lissajous":
        check_keys(block, field, {"type", "ax", "ay", "wx", "wy", "phase"})
        return td.Lissajous(*(get_number(block, k, field, default=d) for k, d in
                              (("ax", 0.6), ("ay", 0.4), ("wx", 2.0), ("wy", 3.0), ("phase", 0.5))))
    raise ConfigError(f"{field}.type", f"unknown reference {kind!r} (setpoint, cone, lissajous)")


def make_reference(block):
    return _reference(block, "reference")


def _simulation(config):
    block = config.get("simulation", {}) or {}
    check_keys(block, "simulation", SIM_KEYS)
    loop = block.get("loop", "continuous")
    if loop not in ("continuous", "sampled"):
        raise ConfigError("simulation.loop", f"must be continuous or sampled, got {loop!r}")
    dt = get_number(block, "dt", "simulation", default=0.002, positive=True, maximum=0.05)
    horizon = get_number(block, "horizon", "simulation", default=4.0, positive=True)
    n = int(round(horizon / dt))
    every = get_int(block, "record_every", "simulation", default=5, minimum=1)
    if n < every:
        raise ConfigError("simulation.horizon", "shorter than one record period")
    return {"loop": loop, "dt": dt, "substeps": get_int(block, "substeps", "simulation", default=1, minimum=1),
            "horizon": horizon, "record_every": every,
            "tol_deg": get_number(block, "tol_deg", "simulation", default=1.0, positive=True, maximum=90.0)}


def _initial(block, field):
    block = block or {}
    check_keys(block, field, INIT_KEYS | {"reference"})
    wt0 = block.get("wt0", [0.0, 0.0, 0.0])
    try:
        w = np.asarray(wt0, dtype=float)
    except (TypeError, ValueError):
        raise ConfigError(f"{field}.wt0", "must be three numbers") from None
    if w.shape != (3,) or not np.isfinite(w).all():
        raise ConfigError(f"{field}.wt0", "must be three finite numbers (rad/s)")
    return FixedError(get_number(block, "phi0_deg", field, default=170.0, minimum=0.0, maximum=180.0),
                      get_number(block, "azimuth_deg", field, default=30.0),
                      tuple(float(e) for e in w),
                      get_number(block, "yaw_deg", field, default=0.0))


def _mc_block(block, field, keys, defaults):
    block = block or {}
    check_keys(block, field, keys)
    out = {
        "rate_max": get_number(block, "rate_max", field, default=defaults.get("rate_max", 3.0), nonnegative=True),
        "inertia_rel": get_number(block, "inertia_rel", field, default=defaults.get("inertia_rel", 0.0),
                                  nonnegative=True, maximum=0.9),
        "axis_tilt_deg": get_number(block, "axis_tilt_deg", field, default=0.0, nonnegative=True, maximum=90.0),
        "disturbance_z": get_number(block, "disturbance_z", field, default=defaults.get("disturbance_z", 0.0),
                                    nonnegative=True),
        "disturbance_xy": get_number(block, "disturbance_xy", field, default=0.0, nonnegative=True),
        "reference": _reference(block.get("reference"), f"{field}.reference"),
        "horizon": get_number(block, "horizon", field, default=defaults.get("horizon", 4.0), positive=True),
        "loop": block.get("loop", defaults.get("loop", "continuous")),
    }
    if out["loop"] not in ("continuous", "sampled"):
        raise ConfigError(f"{field}.loop", f"must be continuous or sampled, got {out['loop']!r}")
    return out


def load_setup(config: dict) -> dict:
    """Parse and check a config into the objects the study needs (raises ConfigError naming the field)."""
    if not isinstance(config, dict):
        raise ConfigError("config", "top level must be a mapping")
    check_keys(config, "", TOP_KEYS, required=("model",))
    if config["model"] != "quadrotor_fritsch":
        raise ConfigError("model", f"must be quadrotor_fritsch for this study, got {config['model']!r}")
    params = _parameters(config)
    integral = get_bool(config, "integral", "", default=True)
    cp = td.controller_params(params)
    b = float(params["disturbance_bound_b"])
    for name, msg in td.check_constraints(cp, b):
        raise ConfigError(f"parameters.{_config_name(name)}", msg)
    seed = get_int(config, "seed", "", default=0, minimum=0)
    sim = _simulation(config)
    scen = config.get("scenarios", {}) or {}
    check_keys(scen, "scenarios", {"setpoint", "cone", "lissajous", "error_identity"})
    scenarios = {}
    for name, dflt in (("setpoint", {"type": "setpoint"}), ("cone", {"type": "cone"}),
                       ("lissajous", {"type": "lissajous"})):
        blk = scen.get(name, {}) or {}
        check_keys(blk, f"scenarios.{name}", INIT_KEYS | {"reference"})
        ref = _reference(blk.get("reference", dflt), f"scenarios.{name}.reference")
        scenarios[name] = (ref, _initial({k: v for k, v in blk.items() if k != "reference"}, f"scenarios.{name}"))
    ident = scen.get("error_identity", {}) or {}
    check_keys(ident, "scenarios.error_identity", INIT_KEYS)
    ident_init = _initial(ident or {"phi0_deg": 120.0, "azimuth_deg": -40.0, "wt0": [1.0, -2.0, 3.0]},
                          "scenarios.error_identity")
    mc = _mc_block(config.get("montecarlo"), "montecarlo", MC_KEYS | {"n"},
                   {"rate_max": 3.0, "disturbance_z": b, "horizon": sim["horizon"], "loop": "continuous"})
    mc["n"] = get_int(config.get("montecarlo", {}) or {}, "n", "montecarlo", default=500, minimum=1)
    for blk, field in ((mc, "montecarlo"),):
        if blk["disturbance_z"] > b:
            raise ConfigError(f"{field}.disturbance_z", f"must be <= disturbance_bound_b = {b} (13)")
    out = {"params": params, "cp": cp, "integral": integral, "seed": seed, "sim": sim, "scenarios": scenarios,
           "error_identity": ident_init, "montecarlo": mc, "b": b}
    if "sweep" in config:
        out["sweep"] = _sweep_block(config["sweep"], cp, b, sim)
    return out


def _config_name(key):
    inv = {v[0]: k for k, v in SWEEP_PARAMS.items()}
    return {"J1_hat": "inertia"}.get(key, inv.get(key, key))


def _sweep_block(block, cp, b, sim):
    field = "sweep"
    check_keys(block, field, SWEEP_KEYS, required=("x", "y"))
    axes = []
    for ax in ("x", "y"):
        a = block[ax]
        check_keys(a, f"{field}.{ax}", {"param", "values"}, required=("param", "values"))
        name = a["param"]
        if name not in SWEEP_PARAMS:
            raise ConfigError(f"{field}.{ax}.param", f"unknown parameter {name!r} (one of {', '.join(SWEEP_PARAMS)})")
        vals = a["values"]
        if (not isinstance(vals, list) or not vals
                or not all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in vals)):
            raise ConfigError(f"{field}.{ax}.values", "must be a non-empty list of finite numbers")
        if len(set(vals)) != len(vals):
            raise ConfigError(f"{field}.{ax}.values", "values must be distinct")
        axes.append((name, [float(v) for v in vals]))
    if axes[0][0] == axes[1][0]:
        raise ConfigError(f"{field}.y.param", "must differ from sweep.x.param")
    # every cell must satisfy the paper's constraints
    for xv in axes[0][1]:
        for yv in axes[1][1]:
            p = _cell_params(cp, axes, xv, yv)
            bad = td.check_constraints(p, b)
            if bad:
                raise ConfigError(f"{field}.x.values", f"cell {axes[0][0]}={xv}, {axes[1][0]}={yv}: {bad[0][1]}")
    mc = _mc_block({k: v for k, v in block.items() if k in MC_KEYS}, field, MC_KEYS,
                   {"rate_max": 3.0, "inertia_rel": 0.2, "disturbance_z": b, "horizon": sim["horizon"],
                    "loop": "sampled"})
    if mc["disturbance_z"] > b:
        raise ConfigError(f"{field}.disturbance_z", f"must be <= disturbance_bound_b = {b} (13)")
    pct = block.get("percentiles", [50, 90])
    if (not isinstance(pct, list) or not pct
            or not all(isinstance(v, (int, float)) and not isinstance(v, bool) and 0 <= v <= 100 for v in pct)):
        raise ConfigError(f"{field}.percentiles", "must be a non-empty list of numbers in [0, 100]")
    out_name = block.get("out_name", "quadrotor_sweep")
    if not isinstance(out_name, str) or not out_name or "/" in out_name:
        raise ConfigError(f"{field}.out_name", "must be a plain file stem")
    mc.update(axes=axes, percentiles=[float(v) for v in pct], out_name=out_name,
              n_vehicles=get_int(block, "n_vehicles", field, default=32, minimum=1),
              chunk_cells=get_int(block, "chunk_cells", field, default=4, minimum=1))
    return mc


def _cell_params(cp, axes, xv, yv):
    p = dict(cp)
    for (name, _), v in zip(axes, (xv, yv)):
        key, f = SWEEP_PARAMS[name]
        p[key] = jnp.asarray(v * f)
    return p


def validate(config: dict) -> None:
    """Check a ``model: quadrotor_fritsch`` config; raises :class:`ConfigError` naming the bad field."""
    load_setup(config)


# ----------------------------------------------------------------------------------------------------------
# Running
# ----------------------------------------------------------------------------------------------------------


def build_loop(setup: dict, reference, mode=None, mc=None) -> Loop:
    """The loop of a setup; ``mc`` (a Monte Carlo block) sets the plant's perturbation magnitudes."""
    mc = mc or {}
    plant = QuadrotorAttitude(inertia_rel=mc.get("inertia_rel", 0.0), axis_tilt_deg=mc.get("axis_tilt_deg", 0.0),
                              dist_z=mc.get("disturbance_z", 0.0), dist_xy=mc.get("disturbance_xy", 0.0))
    return Loop(mode or setup["sim"]["loop"], plant, td.ThrustDirectionController(setup["integral"]), reference)


def build_scenario(setup: dict, loop: Loop, init, horizon=None, record_every=None) -> TrackingScenario:
    sim = setup["sim"]
    dt = sim["dt"]
    every = record_every or sim["record_every"]
    n = int(round((horizon or sim["horizon"]) / dt))
    n = max(every, n - n % every)
    return TrackingScenario(loop, init, dt=dt, n_steps=n, substeps=sim["substeps"], record_every=every,
                            tol_deg=sim["tol_deg"])


@functools.lru_cache(maxsize=64)
def _fixed_runner(loop: Loop, scenario: TrackingScenario):
    ep, ec = loop.engine()
    integral = loop.controller.integral

    @jax.jit
    def go(plant_params, ctrl_params, x0s):
        def one(x0):
            epp, ecp = loop.params(plant_params, ctrl_params, x0)
            res = rollout(ep, ec, scenario, epp, ecp, jax.random.PRNGKey(0), record=True)
            tr = res.trajectory
            V = jax.vmap(lambda z, O, w: td.energy(z, O, w, plant_params["J"], plant_params["tau_dist"][2],
                                                   ctrl_params, integral))(tr["zdB"], tr["Omega"], tr["wt"])
            return res, V

        return jax.vmap(one)(x0s)

    return go


def run_fixed(loop: Loop, scenario: TrackingScenario, plant_params, ctrl_params, x0s):
    """Recorded rollouts of one unperturbed vehicle from a batch of initial states ``x0s`` (stacked
    :meth:`FixedError.x0` dicts; ``scenario.init`` must be :class:`GivenInitial`). One compile per
    (loop, scenario). Returns (RolloutResult, V (n, n_rec)) as numpy."""
    res, V = _fixed_runner(loop, scenario)(plant_params, ctrl_params, x0s)
    return jax.tree.map(np.asarray, res), np.asarray(V)


def stack_x0(loop: Loop, errors) -> dict:
    """Stack :meth:`FixedError.x0` of several errors for the reference of ``loop``."""
    ref0 = loop.reference(jnp.zeros(()))
    return jax.tree.map(lambda *a: jnp.stack(a), *[e.x0(ref0) for e in errors])


@functools.lru_cache(maxsize=16)
def _mc_runner(loop: Loop, scenario: TrackingScenario, perturb: bool):
    ep, ec = loop.engine()
    integral = loop.controller.integral

    @jax.jit
    def go(nominal, ctrl_params, keys):
        epp, ecp = loop.params(nominal, ctrl_params)
        res = monte_carlo(ep, ec, scenario, epp, ecp, keys, perturb=perturb, record=True)
        veh = jax.vmap(lambda k: ep.perturb(epp, jax.random.split(k)[0]) if perturb else epp)(keys)
        veh = jax.vmap(loop.vehicle)(veh)
        V = jax.vmap(lambda tr, J, tz: jax.vmap(lambda z, O, w: td.energy(z, O, w, J, tz, ctrl_params, integral))(
            tr["zdB"], tr["Omega"], tr["wt"]))(res.trajectory, veh["J"], veh["tau_dist"][:, 2])
        return res, V, veh

    return go


def run_batch(loop: Loop, scenario: TrackingScenario, nominal, ctrl_params, keys, perturb=True):
    """A recorded Monte Carlo batch (engine ``monte_carlo``); returns (result, V (n, n_rec), vehicles) as numpy."""
    res, V, veh = _mc_runner(loop, scenario, perturb)(nominal, ctrl_params, keys)
    return jax.tree.map(np.asarray, res), np.asarray(V), jax.tree.map(np.asarray, veh)


def _nominal(setup):
    return nominal_params(setup["params"]["inertia"])


def _max_increase(V):
    """Largest step-to-step increase of V along the time axis (last)."""
    return float(np.max(np.diff(V, axis=-1))) if V.shape[-1] > 1 else 0.0


def _time_optimal(phi0, J1, tau):
    """Rest-to-rest time-optimal eigen-axis rotation by phi0 with |torque| <= tau (bang-bang)."""
    return 2.0 * math.sqrt(phi0 * J1 / tau)


def _save(fig, out_dir: Path, name: str):
    import matplotlib.pyplot as plt

    out_dir.mkdir(parents=True, exist_ok=True)
    fig.savefig(out_dir / f"{name}.png", dpi=90)
    fig.savefig(out_dir / f"{name}.svg")
    plt.close(fig)


def simulate(config: dict, out_dir: Path) -> dict:
    """Run the scenarios of a config: plots (PNG + SVG) and ``quadrotor_summary.json`` in ``out_dir``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    setup = load_setup(config)
    cp, sim = setup["cp"], setup["sim"]
    pp = _nominal(setup)
    J = np.asarray(pp["J"])
    tol = math.radians(sim["tol_deg"])
    rdt = sim["dt"] * sim["record_every"]
    summary: dict[str, Any] = {"model": "quadrotor_fritsch", "loop": sim["loop"], "dt": sim["dt"],
                               "horizon": sim["horizon"], "integral": setup["integral"], "tol_deg": sim["tol_deg"]}

    # --- linearizations (45), (48), (49)
    Ad = td.linearization_desired(cp, J, integral=setup["integral"])
    Au = td.linearization_undesired(cp, J, integral=setup["integral"])
    ev_d, ev_u = np.linalg.eigvals(Ad), np.linalg.eigvals(Au)
    summary["linearization"] = {
        "eig_desired": [[float(e.real), float(e.imag)] for e in np.sort_complex(ev_d)],
        "eig_undesired": [[float(e.real), float(e.imag)] for e in np.sort_complex(ev_u)],
        "n_unstable_undesired": int(np.sum(ev_u.real > 0)), "max_real_desired": float(ev_d.real.max()),
        "min_abs_real_undesired": float(np.abs(ev_u.real).min())}

    # --- one batch per reference: its scenario, the error-identity start (the error dynamics do not depend on
    # z_dI, so any fixed reference is the set-point case) and, for the set point, the undesired equilibrium
    # exactly at phi = pi and 1e-6 rad away. One compiled rollout per reference.
    init = setup["error_identity"]
    exact, offset = FixedError(180.0, 0.0), FixedError(180.0 - math.degrees(1e-6), 0.0)
    runs, ident, und_runs = {}, {}, {}
    for name in ("setpoint", "cone", "lissajous"):
        ref, init_s = setup["scenarios"][name]
        loop = build_loop(setup, ref)
        sc = build_scenario(setup, loop, GivenInitial(), record_every=1)
        errors = [init_s, init] + ([exact, offset] if name == "setpoint" else [])
        res, V = run_fixed(loop, sc, pp, cp, stack_x0(loop, errors))
        one = lambda i: (jax.tree.map(lambda a: a[i], res), V[i])  # noqa: E731
        runs[name] = (loop, sc) + one(0)
        ident[name] = one(1)[0].trajectory
        if name == "setpoint":  # exactly at w_u when z_d = e_z (R_BI(0) z_dI = -e_z has no rounding then)
            und_runs = {"exact": one(2), "offset_1e-6": one(3)}
        r0, V0 = one(0)
        tt = r0.trajectory["tau_tilde"]
        summary[name] = {
            "phi0_deg": init_s.phi0_deg, "settle_time": float(settle_time(r0.trajectory["phi"], sc.dt, tol)),
            "final_phi_deg": float(np.degrees(r0.final_stats["phi"])), "failed": bool(r0.failed),
            "max_V_increase": _max_increase(V0), "V0": float(V0[0]),
            "max_tau_tilde_xy": float(np.linalg.norm(tt[:, :2], axis=1).max()),
            "max_tau_tilde_z": float(np.abs(tt[:, 2]).max()),
            "max_tau_xy": float(np.linalg.norm(r0.trajectory["tau"][:, :2], axis=1).max()),
            "max_tau_z": float(np.abs(r0.trajectory["tau"][:, 2]).max()),
            "reference": type(ref).__name__}
    sp = summary["setpoint"]
    # rest-to-rest bang-bang eigen-axis time over phi0 - 3 tol (a trajectory that settles inside the tol cone
    # must have come to rest within it): no law with |tau_xy| <= tau_xy can settle faster (planar motion)
    sp["time_optimal_bound"] = _time_optimal(math.radians(sp["phi0_deg"]) - 3 * tol, float(cp["J1_hat"]),
                                             float(cp["tau_xy"]))
    _plot_setpoint(runs["setpoint"], cp, sim, out_dir)
    _plot_tracking(runs, sim, out_dir)

    # --- the central claim: identical error trajectories for a fixed and a moving reference
    dev = {name: float(max(np.abs(ident[name][k] - ident["setpoint"][k]).max() for k in ("zdB", "wt", "Omega")))
           for name in ("cone", "lissajous")}
    summary["error_identity"] = {"max_abs_difference": dev, "loop": sim["loop"], "phi0_deg": init.phi0_deg}
    _plot_identity(ident, sim, out_dir)

    # --- the undesired equilibrium
    und = {}
    for label, (res, V) in und_runs.items():
        phi = res.trajectory["phi"]
        leave = int(np.argmax(phi < math.pi - 0.1)) if np.any(phi < math.pi - 0.1) else -1
        und[label] = {"final_phi_deg": float(np.degrees(res.final_stats["phi"])),
                      "min_phi_deg": float(np.degrees(phi.min())),
                      "time_to_leave_0.1rad": leave * sim["dt"] if leave >= 0 else None}
    lam = float(ev_u.real.max())
    und["predicted_leave_time"] = math.log(0.1 / 1e-6) / lam if lam > 0 else None
    summary["undesired_equilibrium"] = und

    # --- Monte Carlo over initial attitudes uniform on SO(3)
    mc = setup["montecarlo"]
    loop = build_loop(setup, mc["reference"], mode=mc["loop"], mc=mc)
    sc = build_scenario(setup, loop, RandomInitial(mc["rate_max"]), horizon=mc["horizon"])
    keys = vehicle_keys(setup["seed"], jnp.arange(1), mc["n"])[0]
    res, V, veh = run_batch(loop, sc, pp, cp, keys)
    ts = settle_time(res.trajectory["phi"], sc.dt * sc.record_every, tol)
    ok = ~res.failed
    summary["montecarlo"] = {
        "n": mc["n"], "loop": mc["loop"], "reference": type(mc["reference"]).__name__,
        "rate_max": mc["rate_max"], "inertia_rel": mc["inertia_rel"], "axis_tilt_deg": mc["axis_tilt_deg"],
        "disturbance_z": mc["disturbance_z"], "n_failed": int(res.failed.sum()),
        "settle_time_percentiles": {str(q): float(np.percentile(ts[ok], q)) if ok.any() else None
                                    for q in (50, 90, 99, 100)},
        "max_V_increase": _max_increase(V), "max_V_increase_rel": float(np.max(np.diff(V, axis=1) / V[:, :1])),
        "max_excess_tau_tilde_xy": float(res.step_stats["excess_xy"].max()),
        "max_excess_tau_tilde_z": float(res.step_stats["excess_z"].max()),
        "max_final_phi_deg": float(np.degrees(res.final_stats["phi"].max()))}
    _plot_montecarlo(res, V, ts, sc, summary["montecarlo"], out_dir)

    (out_dir / "quadrotor_summary.json").write_text(json.dumps(summary, indent=2))
    return summary


# ----------------------------------------------------------------------------------------------------------
# Plots
# ----------------------------------------------------------------------------------------------------------


def _plot_setpoint(run, cp, sim, out_dir):
    import matplotlib.pyplot as plt

    loop, sc, res, V = run
    tr = res.trajectory
    t = np.arange(len(tr["phi"])) * sc.dt
    fig, ax = plt.subplots(2, 2, figsize=(10, 7))
    ax[0, 0].semilogy(t, np.degrees(tr["phi"]))
    ax[0, 0].axhline(sim["tol_deg"], color="k", ls=":", lw=0.8)
    ax[0, 0].set(xlabel="t [s]", ylabel="phi [deg]", title="set point: alignment error")
    ax[0, 1].plot(t, V)
    ax[0, 1].set(xlabel="t [s]", ylabel="V [J]", title="energy V (15) (non-increasing)")
    ax[1, 0].plot(t, np.linalg.norm(tr["tau_tilde"][:, :2], axis=1), label="|tau~_xy|")
    ax[1, 0].plot(t, np.abs(tr["tau_tilde"][:, 2]), label="|tau~_z|")
    ax[1, 0].axhline(float(cp["tau_xy"]), color="C0", ls=":", lw=0.8)
    ax[1, 0].axhline(float(cp["tau_z"]), color="C1", ls=":", lw=0.8)
    ax[1, 0].set(xlabel="t [s]", ylabel="torque [N m]", title="torques and bounds (12)")
    ax[1, 0].legend()
    # phase plane with the switching curve (37)
    phi = tr["phi"]
    wt, zdB = tr["wt"], tr["zdB"]
    s = np.linalg.norm(zdB[:, :2], axis=1)
    e_phi = np.stack([-zdB[:, 1], zdB[:, 0]], 1) / np.maximum(s, 1e-300)[:, None]
    phidot = -(e_phi * wt[:, :2]).sum(1)
    grid = np.linspace(float(cp["phi_l"]), math.pi, 200)
    sw = np.asarray(jax.vmap(lambda f: td.switching_curve(f, cp))(jnp.asarray(grid)))
    a = ax[1, 1]
    a.plot(np.degrees(phi), phidot, label="trajectory")
    a.plot(np.degrees(grid), sw, "k--", lw=0.8, label="s_phi (37)")
    a.plot(np.degrees(grid), float(cp["r_phi"]) * sw, "k:", lw=0.8, label="r_phi s_phi")
    for v in (cp["phi_l"], cp["phi_l"] + cp["dphi"], cp["phi_u"] - cp["dphi"], cp["phi_u"]):
        a.axvline(math.degrees(float(v)), color="0.7", lw=0.5)
    a.set(xlabel="phi [deg]", ylabel="phi_dot [rad/s]", title="phase plane (cf. Fig. 2)")
    a.legend(fontsize=8)
    fig.tight_layout()
    _save(fig, out_dir, "quadrotor_setpoint")


def _plot_tracking(runs, sim, out_dir):
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(2, 3, figsize=(13, 7))
    for j, name in enumerate(("cone", "lissajous")):
        loop, sc, res, V = runs[name]
        tr = res.trajectory
        t = np.arange(len(tr["phi"])) * sc.dt
        zd = np.asarray(jax.vmap(lambda s: loop.reference(s)["z"])(jnp.asarray(t)))
        a = ax[j, 0]
        a.plot(zd[:, 0], zd[:, 1], "k--", lw=1, label="z_d (north, east)")
        a.plot(tr["z_I"][:, 0], tr["z_I"][:, 1], lw=1, label="body z")
        a.set(aspect="equal", title=f"{name}: directions projected on the horizontal plane")
        a.legend(fontsize=8)
        ax[j, 1].semilogy(t, np.degrees(np.maximum(tr["phi"], 1e-12)))
        ax[j, 1].axhline(sim["tol_deg"], color="k", ls=":", lw=0.8)
        ax[j, 1].set(xlabel="t [s]", ylabel="phi [deg]", title=f"{name}: tracking error")
        ax[j, 2].plot(t, np.linalg.norm(tr["tau"][:, :2], axis=1), label="|tau_xy| applied (10)")
        ax[j, 2].plot(t, np.linalg.norm(tr["tau_tilde"][:, :2], axis=1), "--", label="|tau~_xy| (bounded)")
        ax[j, 2].set(xlabel="t [s]", ylabel="N m", title=f"{name}: torques")
        ax[j, 2].legend(fontsize=8)
    fig.tight_layout()
    _save(fig, out_dir, "quadrotor_tracking")


def _plot_identity(ident, sim, out_dir):
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 2, figsize=(11, 4))
    t = np.arange(len(ident["setpoint"]["phi"])) * sim["dt"]
    for name, ls in (("setpoint", "-"), ("cone", "--"), ("lissajous", ":")):
        ax[0].plot(t, np.degrees(ident[name]["phi"]), ls, label=name)
    ax[0].set(xlabel="t [s]", ylabel="phi [deg]", title="same initial error, three references")
    ax[0].legend()
    for name in ("cone", "lissajous"):
        d = np.max(np.abs(np.concatenate([ident[name]["zdB"] - ident["setpoint"]["zdB"],
                                          ident[name]["wt"] - ident["setpoint"]["wt"]], 1)), 1)
        ax[1].semilogy(t, np.maximum(d, 1e-18), label=f"{name} - setpoint")
    ax[1].set(xlabel="t [s]", ylabel="max |difference| of (z_dB, omega~)", title=f"error-state difference ({sim['loop']})")
    ax[1].legend()
    fig.tight_layout()
    _save(fig, out_dir, "quadrotor_error_identity")


def _plot_montecarlo(res, V, ts, sc, info, out_dir):
    import matplotlib.pyplot as plt

    phi = res.trajectory["phi"]
    t = np.arange(phi.shape[1]) * sc.dt * sc.record_every
    fig, ax = plt.subplots(1, 3, figsize=(14, 4))
    for i in range(min(100, phi.shape[0])):
        ax[0].semilogy(t, np.degrees(np.maximum(phi[i], 1e-12)), lw=0.5, color="C0", alpha=0.5)
    ax[0].axhline(1.0, color="k", ls=":", lw=0.8)
    ax[0].set(xlabel="t [s]", ylabel="phi [deg]", ylim=(1e-4, 200), title=f"{info['n']} random starts (100 shown)")
    ax[1].hist(ts[~res.failed], bins=40)
    ax[1].set(xlabel="convergence time (phi < 1 deg) [s]", ylabel="count",
              title=f"failed: {info['n_failed']} of {info['n']}")
    for i in range(min(100, V.shape[0])):
        ax[2].plot(t, V[i] / V[i, 0], lw=0.5, color="C1", alpha=0.5)
    ax[2].set(xlabel="t [s]", ylabel="V / V(0)", title="energy V (15), normalized")
    fig.tight_layout()
    _save(fig, out_dir, "quadrotor_montecarlo")


# ----------------------------------------------------------------------------------------------------------
# Design study: a grid over two controller parameters, Monte Carlo per cell, resumable by chunks
# ----------------------------------------------------------------------------------------------------------


def _fingerprint(config: dict) -> str:
    relevant = {k: config.get(k) for k in ("parameters", "integral", "simulation", "sweep", "seed")}
    return hashlib.sha256(json.dumps(relevant, sort_keys=True, default=str).encode()).hexdigest()[:32]


@functools.lru_cache(maxsize=8)
def _sweep_runner(loop: Loop, scenario: TrackingScenario, kx, fx, ky, fy, tol):
    """Jitted: per cell (x value, y value, vehicle keys) the per-vehicle metrics of one Monte Carlo."""
    ep, ec = loop.engine()
    rdt = scenario.dt * scenario.record_every

    def cell(nominal, cp, xval, yval, keys):
        p = dict(cp)
        p[kx], p[ky] = xval * fx, yval * fy
        epp, ecp = loop.params(nominal, p)
        res = monte_carlo(ep, ec, scenario, epp, ecp, keys, record=True)
        phi = res.trajectory["phi"]
        outside = phi >= tol
        n_rec = phi.shape[-1]
        last = jnp.where(outside.any(-1), n_rec - 1 - jnp.argmax(outside[..., ::-1], axis=-1), -1)
        return {"failed": res.failed, "settle_time": (last + 1) * rdt, "time_outside": res.step_stats["time_outside"],
                "final_phi": res.final_stats["phi"], "excess_xy": res.step_stats["excess_xy"],
                "excess_z": res.step_stats["excess_z"], "torque_sq": res.step_stats["torque_sq"]}

    return jax.jit(jax.vmap(cell, in_axes=(None, None, 0, 0, 0)))


def sweep(config: dict, out_dir: Path, resume: bool = False) -> Path:
    """Grid over ``sweep.x`` x ``sweep.y``: per cell a Monte Carlo of ``n_vehicles`` perturbed vehicles from
    random initial states; writes ``<out_name>.nc`` and heatmaps; resumable from per-chunk checkpoints."""
    import xarray as xr
    from tqdm import tqdm

    out_dir = Path(out_dir)
    setup = load_setup(config)
    if "sweep" not in setup:
        raise ConfigError("sweep", "missing required key")
    sw, cp, sim = setup["sweep"], setup["cp"], setup["sim"]
    (xn, xv), (yn, yv) = sw["axes"]
    n_cells, nv, chunk = len(xv) * len(yv), sw["n_vehicles"], min(sw["chunk_cells"], len(xv) * len(yv))
    loop = build_loop(setup, sw["reference"], mode=sw["loop"], mc=sw)
    sc = build_scenario(setup, loop, RandomInitial(sw["rate_max"]), horizon=sw["horizon"])
    ep, ec = loop.engine()
    nominal = _nominal(setup)
    tol = math.radians(sim["tol_deg"])
    grid_x = np.repeat(np.asarray(xv), len(yv))
    grid_y = np.tile(np.asarray(yv), len(xv))
    kx, fx = SWEEP_PARAMS[xn]
    ky, fy = SWEEP_PARAMS[yn]

    run_chunk = _sweep_runner(loop, sc, kx, fx, ky, fy, tol)
    ckpt = out_dir / f"{sw['out_name']}_ckpt"
    ckpt.mkdir(parents=True, exist_ok=True)
    fp = _fingerprint(config)
    chunks = [np.arange(s, min(s + chunk, n_cells)) for s in range(0, n_cells, chunk)]
    results = []
    for ci, idx in enumerate(tqdm(chunks, desc="quadrotor sweep", unit="chunk")):
        path = ckpt / f"chunk_{ci:05d}.npz"
        if resume and path.exists():
            data = load_npz(path)
            if str(data.get("fingerprint")) == fp and np.array_equal(data["cells"], idx):
                results.append(data)
                continue
        pad = np.concatenate([idx, np.full(chunk - len(idx), idx[-1])])
        keys = vehicle_keys(setup["seed"], jnp.asarray(pad), nv)
        out = jax.tree.map(np.asarray, run_chunk(nominal, cp, jnp.asarray(grid_x[pad]), jnp.asarray(grid_y[pad]), keys))
        data = {k: v[: len(idx)] for k, v in out.items()}
        data.update(cells=idx, fingerprint=np.array(fp))
        save_npz(path, **data)
        results.append(data)
    fields = ("failed", "settle_time", "time_outside", "final_phi", "excess_xy", "excess_z", "torque_sq")
    full = {k: np.concatenate([r[k] for r in results]).reshape(len(xv), len(yv), nv) for k in fields}
    failed = full["failed"].astype(bool)
    ts = np.where(failed, np.inf, full["settle_time"])
    pct = np.asarray(sw["percentiles"])
    perc = np.moveaxis(np.percentile(ts, pct, axis=-1, method="inverted_cdf"), 0, -1)  # inf-safe
    coords = {xn: np.asarray(xv), yn: np.asarray(yv), "vehicle": np.arange(nv), "percentile": pct}
    dims = (xn, yn, "vehicle")
    ds = xr.Dataset(
        {"failed": (dims, failed), "settle_time": (dims, full["settle_time"]),
         "time_outside": (dims, full["time_outside"]), "final_phi": (dims, full["final_phi"]),
         "excess_tau_tilde_xy": (dims, full["excess_xy"]), "excess_tau_tilde_z": (dims, full["excess_z"]),
         "torque_sq": (dims, full["torque_sq"]),
         "failure_fraction": ((xn, yn), failed.mean(-1)),
         "settle_time_percentile": ((xn, yn, "percentile"), perc)},
        coords=coords,
        attrs={"model": "quadrotor_fritsch", "loop": sw["loop"], "dt": sc.dt, "horizon": sc.n_steps * sc.dt,
               "tol_deg": sim["tol_deg"], "seed": setup["seed"], "n_vehicles": nv,
               "rate_max": sw["rate_max"], "inertia_rel": sw["inertia_rel"], "axis_tilt_deg": sw["axis_tilt_deg"],
               "disturbance_z": sw["disturbance_z"], "disturbance_xy": sw["disturbance_xy"],
               "reference": type(sw["reference"]).__name__, "fingerprint": fp,
               "settle_time_note": "last recorded sample with phi >= tol plus one record period; failed = inf in "
                                   "the percentiles",
               "parameters": json.dumps(setup["params"])})
    path = out_dir / f"{sw['out_name']}.nc"
    write_dataset(ds, path)
    _plot_sweep(read_dataset(path), xn, yn, out_dir, sw["out_name"])
    return path


def _plot_sweep(ds, xn, yn, out_dir, name):
    import matplotlib.pyplot as plt

    pct = ds["percentile"].values
    panels = [(f"convergence time p{p:g} [s]", ds["settle_time_percentile"].sel(percentile=p).values) for p in pct]
    panels.append(("failure fraction", ds["failure_fraction"].values))
    fig, ax = plt.subplots(1, len(panels), figsize=(4.6 * len(panels), 3.8))
    xv, yv = ds[xn].values, ds[yn].values
    for a, (title, val) in zip(np.atleast_1d(ax), panels):
        v = np.where(np.isfinite(val), val, np.nan)
        im = a.imshow(v.T, origin="lower", aspect="auto", cmap="viridis" if "time" in title else "magma_r",
                      vmin=0 if "fraction" in title else None, vmax=1 if "fraction" in title else None)
        a.set_xticks(range(len(xv)), [f"{x:g}" for x in xv], rotation=45)
        a.set_yticks(range(len(yv)), [f"{y:g}" for y in yv])
        a.set(xlabel=xn, ylabel=yn, title=title)
        for i in range(len(xv)):
            for j in range(len(yv)):
                fin = np.isfinite(val[i, j])
                txt = f"{val[i, j]:.2f}" if fin else "fail"
                color = ("k" if "fraction" in title else "w") if fin else "r"
                a.text(i, j, txt, ha="center", va="center", fontsize=7, color=color)
        fig.colorbar(im, ax=a)
    fig.suptitle(f"{int(ds.attrs['n_vehicles'])} vehicles per cell, inertia mismatch +-{ds.attrs['inertia_rel']:g}, "
                 f"loop {ds.attrs['loop']}", fontsize=10)
    fig.tight_layout()
    _save(fig, out_dir, name)
