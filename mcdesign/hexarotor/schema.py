"""The hexarotor config (``model: hexarotor_michieletto``) as typed, frozen config models.

Every block mirrors its YAML keys one to one. Every key is optional except ``model``: the defaults (one place,
:func:`defaults`) are the Section 7 vehicle, gains, feedback and motor numbers of the data file
``mcdesign/data/hexarotor_michieletto.yaml`` plus the study's own choices, merged under the given config before
validation. Units are in the key names (``_deg``, ``_s``, ``_hz``, ``_m``); ``*_rel`` are relative 1-sigma
spreads. A bad value raises :class:`mcdesign.config.ConfigError` naming its dotted field (through
:func:`mcdesign.config.validate_config`).
"""

from __future__ import annotations

import copy
import functools
import math
from importlib import resources
from typing import Annotated, Any, Literal

import numpy as np
import yaml
from pydantic import Field, FiniteFloat, ValidationInfo, field_validator, model_validator

from mcdesign.config import ConfigError, ConfigModel, Seed, described
from mcdesign.grids import AxisSpec

from .controller import AssumptionError, analyze
from .plant import allocation_matrices, star_geometry

__all__ = ["NAME", "HexarotorConfig", "Vehicle", "Gains", "Controller", "SensorNoise", "Effects", "ThreePhase",
           "Fig5", "Simulation", "Tolerances", "SweepPerturbation", "SweepFailure", "Sweep", "defaults",
           "tilted_direction", "geometry", "vehicle_analysis"]

NAME = "hexarotor_michieletto"

MAX_DURATION_S = 600.0      # one closed loop: 300 000 control steps at 500 Hz
MAX_VEHICLES = 100_000      # per sweep cell
MAX_CELLS = 100_000         # per sweep grid
MAX_REL = 1.0 / 3.0         # relative spreads: a draw truncated at 3 sigma keeps the value positive

Positive = Annotated[FiniteFloat, Field(gt=0)]
NonNegative = Annotated[FiniteFloat, Field(ge=0)]
Angle = Annotated[FiniteFloat, Field(ge=-90, le=90)]            # deg
Duration = Annotated[FiniteFloat, Field(gt=0, le=MAX_DURATION_S)]  # s
RelSpread = Annotated[FiniteFloat, Field(ge=0, lt=MAX_REL)]
Point = Annotated[list[FiniteFloat], Field(min_length=3, max_length=3)]  # m, world frame
Rate = Annotated[FiniteFloat, Field(gt=0, le=1e5)]               # Hz


# ------------------------------------------------------------------------------------------------ defaults
@functools.lru_cache(maxsize=1)
def _data() -> dict:
    text = resources.files("mcdesign").joinpath("data/hexarotor_michieletto.yaml").read_text()
    return yaml.safe_load(text)


def defaults() -> dict:
    """The complete default config (without ``model``) as plain data: the data file's Section 7 numbers and the
    study's choices (references, tolerances, rotor-rate noise, the sweep)."""
    d = _data()
    fb, mo = d["feedback"], d["motor"]
    bits = int(mo["quantization_bits"])
    return copy.deepcopy({
        "vehicle": {
            "arm_length": d["arm_length"], "alpha_deg": [math.degrees(a) for a in d["alpha"]],
            "beta_deg": math.degrees(d["beta"]), "spin_sign": list(d["spin_sign"]),
            "thrust_coefficient": d["thrust_coefficient"], "drag_coefficient": d["drag_coefficient"],
            "mass": d["mass"], "inertia": list(d["inertia"]), "gravity": d["gravity"],
        },
        "controller": {"gains": {k: float(d["gains"][k]) for k in ("k_pp", "k_pd", "k_ap", "k_ad", "k_Delta")},
                       "k_q": float(d["gains"]["k_q_phase3"]), "omega_dd": "exact", "remark3": "qd"},
        "effects": {
            "delay_s": fb["delay_s"], "position_attitude_rate_hz": float(fb["position_attitude_rate_hz"]),
            "control_rate_hz": float(fb["control_rate_hz"]), "motor_time_constant_s": mo["time_constant_s"],
            "quantization_step_hz": mo["quantization_step_hz"], "quantization_bits": bits, "rate_min_hz": 0.0,
            # the top of the 2^bits levels 0 ... 2^bits - 1 above rate_min
            "rate_max_hz": round(mo["quantization_step_hz"] * (2 ** bits - 1), 9),
            "sensor_noise_std": dict(d["sensor_noise_std"]), "rotor_rate_noise_rel": 0.005,
        },
        "simulation": {
            "substeps": 2, "record_every": 10, "seed": 0,
            "three_phase": {"phase_duration_s": 10.0, "reference_positions": [[0.0, 0.0, 1.0], [1.0, 1.0, 1.0]],
                            "tilt_roll_deg": 10.0, "reference_orientation_rpy_deg": [10.0, 0.0, 45.0],
                            "f0_factor": 0.5},
            "fig5": {"duration_s": 15.0, "initial_position": [0.0, 0.0, 1.0], "reference_position": [1.0, 1.0, 1.0],
                     "angles_deg": [-60.0, 0.0, 60.0], "f0_factor": 1.0},
        },
        "tolerances": {"position_m": 0.05, "attitude_deg": 2.0},
        "sweep": {
            "alpha_deg": [0.0, 10.0, 20.0, 30.0, 40.0], "beta_deg": [-10.0, 0.0, 10.0, 20.0],
            "vehicles": 16, "seed": 0, "chunk_cells": 4, "duration_s": 10.0, "steady_window_s": [7.0, 10.0],
            "initial_position": [0.0, 0.0, 1.0], "reference_position": [1.0, 1.0, 1.0], "tilt_roll_deg": 10.0,
            "realistic": True,
            "perturbation": {"mass_rel": 0.02, "inertia_rel": 0.10, "c_f_rel": 0.03, "c_tau_rel": 0.10,
                             "position_std_m": 0.005, "axis_std_deg": 0.5},
            "failure": {"position_m": 1.0, "attitude_deg": 5.0},
        },
    })


def _merge(base: dict, over: dict) -> dict:
    out = dict(base)
    for k, v in over.items():
        out[k] = _merge(base[k], v) if isinstance(v, dict) and isinstance(base.get(k), dict) else v
    return out


# --------------------------------------------------------------------------------------- vehicle helpers
def tilted_direction(roll_deg: float) -> np.ndarray:
    """``d*`` (body frame) with ``R(q) d* = e3`` for ``q`` a roll of ``roll_deg`` (deg) about ``x_W``:
    ``(0, sin, cos)``."""
    r = math.radians(roll_deg)
    return np.array([0.0, math.sin(r), math.cos(r)])


def geometry(vehicle: "Vehicle", alpha_deg=None, beta_deg=None):
    """Rotor positions (m) and spin axes of ``vehicle`` (65)-(66), ``(n, 3)`` each; ``alpha_deg``/``beta_deg``
    (deg, scalars or one per rotor) replace the vehicle's tilt angles."""
    n = len(vehicle.spin_sign)
    a = np.radians(np.broadcast_to(np.asarray(vehicle.alpha_deg if alpha_deg is None else alpha_deg, float), (n,)))
    b = np.radians(np.broadcast_to(np.asarray(vehicle.beta_deg if beta_deg is None else beta_deg, float), (n,)))
    return star_geometry(vehicle.arm_length, a, b, n)


def vehicle_analysis(vehicle: "Vehicle", alpha_deg=None, beta_deg=None, d_star=None):
    """``(positions, axes, F, M, analysis)`` of the nominal ``vehicle`` (numpy; raises
    :class:`~mcdesign.hexarotor.controller.AssumptionError`)."""
    pos, axes = geometry(vehicle, alpha_deg, beta_deg)
    F, M = allocation_matrices(pos, axes, vehicle.thrust_coefficient, vehicle.drag_coefficient, vehicle.spin_sign,
                               xp=np)
    an = analyze(F, M, d_star, mass=vehicle.mass, gravity=vehicle.gravity)
    return pos, axes, F, M, an


# ------------------------------------------------------------------------------------------------- blocks
class Vehicle(ConfigModel):
    """The star multi-rotor of Section 7: arm length (m), tilt angles (deg; a number or one per rotor), spin senses
    ``sigma_i``, ``c_f`` (N per (rad/s)^2), ``c_tau+`` (N m per (rad/s)^2), mass (kg), diagonal inertia (kg m^2),
    gravity (m/s^2). The nominal vehicle must satisfy Assumption 1."""

    arm_length: Annotated[FiniteFloat, Field(gt=0, le=10)] = described(
        "distance of every rotor from the centre of mass (65)",
        "m")
    alpha_deg: list[Angle] = described(
        "tilt angle alpha_i of each rotor's spin axis about its arm (65)-(66) (a number or one per rotor)",
        "deg")
    beta_deg: list[Angle] = described(
        "tilt angle beta_i of each rotor's spin axis (65)-(66) (a number or one per rotor)",
        "deg")
    spin_sign: Annotated[list[Literal[1, -1]], Field(min_length=1, max_length=64)] = described(
        "spin sense sigma_i of each rotor (+1 or -1)",
        "1")
    thrust_coefficient: Positive = described("thrust coefficient c_f: thrust = c_f w^2", "N s^2/rad^2")
    drag_coefficient: NonNegative = described("drag torque coefficient c_tau+: torque = c_tau+ w^2", "N m s^2/rad^2")
    mass: Positive = described("vehicle mass", "kg")
    inertia: Annotated[list[Positive], Field(min_length=3, max_length=3)] = described(
        "diagonal of the inertia matrix, body frame B",
        "kg m^2")
    gravity: Positive = described("magnitude of the gravitational acceleration", "m/s^2")

    @model_validator(mode="before")
    @classmethod
    def _broadcast_angles(cls, data: Any) -> Any:
        """A single tilt angle applies to every rotor."""
        if isinstance(data, dict) and isinstance(data.get("spin_sign"), list):
            data = dict(data)
            for k in ("alpha_deg", "beta_deg"):
                v = data.get(k)
                if isinstance(v, (int, float)) and not isinstance(v, bool):
                    data[k] = [v] * len(data["spin_sign"])
        return data

    @model_validator(mode="after")
    def _check(self) -> "Vehicle":
        n = len(self.spin_sign)
        for k in ("alpha_deg", "beta_deg"):
            if len(getattr(self, k)) != n:
                raise ConfigError(k, f"must be a number or a list of {n} numbers (one per rotor of spin_sign)")
        try:
            vehicle_analysis(self)
        except AssumptionError as e:
            raise ConfigError("", str(e)) from None
        return self


class Gains(ConfigModel):
    """(22)-(29): position ``k_pp`` (N/m), ``k_pd`` (N s/m), attitude ``k_ap``, ``k_ad``, force ``k_Delta`` (1/s)."""

    k_pp: Positive = described("position gain k_pp of (22)-(29)", "N/m")
    k_pd: Positive = described("velocity gain k_pd of (22)-(29)", "N s/m")
    k_ap: Positive = described("attitude proportional gain k_ap of (22)-(29)", "1/s^2")
    k_ad: Positive = described("attitude derivative gain k_ad of (22)-(29)", "1/s")
    k_Delta: Positive = described("force gain k_Delta of (22)-(29)", "1/s")


class Controller(ConfigModel):
    """Gains, the Remark 3 gain ``k_q`` (1/s, phase 3 only), the form of ``omega_dd`` and of Remark 3."""

    gains: Gains = described("the gains of (22)-(29)", "n/a")
    k_q: NonNegative = described("the Remark 3 gain k_q (phase 3 only)", "1/s")
    omega_dd: Literal["exact", "box1"] = described("form of omega_dd: exact or box1", "n/a")
    remark3: Literal["qd", "q", "printed"] = described("form of Remark 3: qd, q or printed", "n/a")


class SensorNoise(ConfigModel):
    """Table 2 feedback noise (1-sigma): m, m/s, per quaternion component, rad/s."""

    position: Annotated[FiniteFloat, Field(ge=0, le=1)] = described("1-sigma position feedback noise (Table 2)", "m")
    velocity: Annotated[FiniteFloat, Field(ge=0, le=10)] = described("1-sigma velocity feedback noise (Table 2)", "m/s")
    quaternion: Annotated[FiniteFloat, Field(ge=0, le=0.5)] = described(
        "1-sigma noise on each quaternion component (Table 2)",
        "1")
    angular_velocity: Annotated[FiniteFloat, Field(ge=0, le=10)] = described(
        "1-sigma angular-velocity feedback noise, body frame B (Table 2)",
        "rad/s")


class Effects(ConfigModel):
    """The realistic effects of Section 7: feedback delay (s), motion-capture and control rates (Hz), motor time
    constant (s), rotor-rate quantization (step in Hz, number of bits) and limits (Hz), noise."""

    delay_s: Annotated[FiniteFloat, Field(ge=0, le=1)] = described("feedback delay", "s")
    position_attitude_rate_hz: Rate = described("motion-capture rate of the position and attitude feedback", "Hz")
    control_rate_hz: Rate = described("control rate (an integer multiple of position_attitude_rate_hz)", "Hz")
    motor_time_constant_s: Annotated[FiniteFloat, Field(ge=0, le=10)] = described(
        "motor time constant of the rotor-rate lag",
        "s")
    quantization_step_hz: Annotated[FiniteFloat, Field(gt=0, le=100)] = described(
        "step of the rotor-rate quantization",
        "Hz")
    quantization_bits: Annotated[int, Field(ge=1, le=32)] = described("bits of the rotor-rate command", "1")
    rate_min_hz: Annotated[FiniteFloat, Field(ge=0, le=1e4)] = described("lowest rotor rate", "Hz")
    rate_max_hz: Annotated[FiniteFloat, Field(gt=0, le=1e4)] = described("highest rotor rate", "Hz")
    sensor_noise_std: SensorNoise = described("the feedback noise of Table 2", "n/a")
    rotor_rate_noise_rel: Annotated[FiniteFloat, Field(ge=0, lt=1)] = described(
        "relative 1-sigma noise on the rotor rates",
        "1")

    @model_validator(mode="after")
    def _check(self) -> "Effects":
        if self.rate_max_hz <= self.rate_min_hz:
            raise ConfigError("rate_max_hz", "must exceed effects.rate_min_hz")
        if self.motor_time_constant_s == 0:
            raise ConfigError("motor_time_constant_s", "must be positive (set a small value for fast motors)")
        ratio = self.control_rate_hz / self.position_attitude_rate_hz
        if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
            raise ConfigError("position_attitude_rate_hz", "control_rate_hz must be an integer multiple of it")
        return self


class ThreePhase(ConfigModel):
    """The three-phase simulation of Fig. 4: phase length (s), the reference positions of phase 1 and of phases
    2-3 (m), the hover roll of phases 2-3 (deg), the phase-3 reference orientation (roll, pitch, yaw in deg) and
    ``f(0) = f0_factor m g``."""

    phase_duration_s: Duration = described("length of each phase of the Fig. 4 simulation", "s")
    reference_positions: Annotated[list[Point], Field(min_length=2, max_length=2)] = described(
        "reference positions of phase 1 and of phases 2-3, world frame W",
        "m")
    tilt_roll_deg: Annotated[FiniteFloat, Field(ge=-80, le=80)] = described("hover roll of phases 2-3", "deg")
    reference_orientation_rpy_deg: Annotated[list[Annotated[FiniteFloat, Field(ge=-180, le=180)]],
                                             Field(min_length=3, max_length=3)] = described(
        "phase-3 reference orientation (roll, pitch, yaw)",
        "deg")
    f0_factor: Annotated[FiniteFloat, Field(gt=0, le=10)] = described("initial thrust f(0) as a multiple of m g", "1")


class Fig5(ConfigModel):
    """The Fig. 5 batch: one closed loop per initial (roll, pitch) in ``angles_deg`` x ``angles_deg`` (deg)."""

    duration_s: Duration = described("flight time of each closed loop", "s")
    initial_position: Point = described("initial position, world frame W", "m")
    reference_position: Point = described("reference position, world frame W", "m")
    angles_deg: Annotated[list[Annotated[FiniteFloat, Field(ge=-180, le=180)]],
                          Field(min_length=1, max_length=16)] = described(
        "initial roll and pitch values; the batch flies every (roll, pitch) pair", "deg")
    f0_factor: Annotated[FiniteFloat, Field(gt=0, le=10)] = described("initial thrust f(0) as a multiple of m g", "1")


class Simulation(ConfigModel):
    """``mcdesign simulate``: RK4 substeps per control period, samples kept every ``record_every`` periods, seed."""

    substeps: Annotated[int, Field(ge=1, le=100)] = described("RK4 steps per control period", "1")
    record_every: Annotated[int, Field(ge=1, le=100_000)] = described("control periods per recorded sample", "1")
    seed: Annotated[int, Field(ge=0, lt=2**31 - 1)] = described("seed of the noise", "1")
    three_phase: ThreePhase = described("the three-phase simulation of Fig. 4", "n/a")
    fig5: Fig5 = described("the Fig. 5 batch", "n/a")


class Tolerances(ConfigModel):
    """Settling tolerances of the simulate summaries: position (m) and attitude (deg)."""

    position_m: Positive = described("settling tolerance of the position", "m")
    attitude_deg: Annotated[FiniteFloat, Field(gt=0, le=180)] = described("settling tolerance of the attitude", "deg")


class SweepPerturbation(ConfigModel):
    """1-sigma spreads of the perturbed vehicles (normal draws truncated at 3 sigma): relative mass, inertia
    (each diagonal entry), ``c_f`` and ``c_tau`` (each rotor), all below 1/3 so that a draw stays positive; rotor
    positions (m, each coordinate) and spin-axis directions (deg)."""

    mass_rel: RelSpread = described("relative 1-sigma spread of the mass", "1")
    inertia_rel: RelSpread = described("relative 1-sigma spread of each diagonal inertia entry", "1")
    c_f_rel: RelSpread = described("relative 1-sigma spread of c_f, each rotor", "1")
    c_tau_rel: RelSpread = described("relative 1-sigma spread of c_tau, each rotor", "1")
    position_std_m: Annotated[FiniteFloat, Field(ge=0, le=1)] = described(
        "1-sigma error of each rotor position coordinate, body frame B",
        "m")
    axis_std_deg: Annotated[FiniteFloat, Field(ge=0, le=30)] = described(
        "1-sigma error of each spin-axis direction",
        "deg")


class SweepFailure(ConfigModel):
    """A vehicle is lost when its final position error (m) or the tilt of ``R(q) d*`` from ``e3`` (deg) exceeds
    these."""

    position_m: Positive = described("a vehicle is lost when its final position error exceeds this", "m")
    attitude_deg: Annotated[FiniteFloat, Field(gt=0, le=180)] = described(
        "a vehicle is lost when the tilt of R(q) d* from e3 exceeds this",
        "deg")


class Sweep(ConfigModel):
    """The tilt-angle Monte Carlo study: ``|alpha|`` and ``beta`` grids (deg), vehicles per cell, seed, cells per
    chunk, manoeuvre length and steady-state window (s), start and reference positions (m), hover roll (deg),
    realistic effects on or off, the perturbation and the failure test. Vehicle keys come from ``seed`` and the
    global cell index (``docs/results.md``)."""

    alpha_deg: Annotated[list[Angle], Field(min_length=1, max_length=1000)] = described("grid of |alpha| values", "deg")
    beta_deg: Annotated[list[Angle], Field(min_length=1, max_length=1000)] = described("grid of beta values", "deg")
    vehicles: Annotated[int, Field(ge=1, le=MAX_VEHICLES)] = described("perturbed vehicles per cell", "1")
    seed: Seed = described("seed of the sweep's vehicle keys", "1")
    chunk_cells: Annotated[int, Field(ge=1, le=MAX_CELLS)] = described("cells per compiled call", "1")
    duration_s: Duration = described("manoeuvre length", "s")
    steady_window_s: Annotated[list[FiniteFloat], Field(min_length=2, max_length=2)] = described(
        "[t0, t1] of the steady-state window",
        "s")
    initial_position: Point = described("start position, world frame W", "m")
    reference_position: Point = described("reference position, world frame W", "m")
    tilt_roll_deg: Annotated[FiniteFloat, Field(ge=-80, le=80)] = described("hover roll", "deg")
    realistic: bool = described("simulate the realistic effects of Section 7", "n/a")
    perturbation: SweepPerturbation = described("the spreads of the perturbed vehicles", "n/a")
    failure: SweepFailure = described("the failure test", "n/a")

    @model_validator(mode="before")
    @classmethod
    def _renamed_keys(cls, data: Any) -> Any:
        """Refuse the key that carries another name now (``docs/results.md``), naming the key to use."""
        if isinstance(data, dict) and "n_vehicles" in data:
            raise ConfigError("n_vehicles", "is named sweep.vehicles (docs/results.md)")
        return data

    @model_validator(mode="after")
    def _check(self) -> "Sweep":
        for k in ("alpha_deg", "beta_deg"):
            if len(set(getattr(self, k))) != len(getattr(self, k)):
                raise ConfigError(k, "angles must be distinct")
        if len(self.alpha_deg) * len(self.beta_deg) > MAX_CELLS:
            raise ConfigError("beta_deg", f"the grid has more than {MAX_CELLS} cells")
        t0, t1 = self.steady_window_s
        if not 0 <= t0 < t1 <= self.duration_s:
            raise ConfigError("steady_window_s", "must be [t0, t1] with 0 <= t0 < t1 <= sweep.duration_s")
        return self


class HexarotorConfig(ConfigModel):
    """The whole config; missing keys take :func:`defaults`."""

    model: Literal["hexarotor_michieletto"] = described("the vehicle model: hexarotor_michieletto", "n/a")
    grid: dict[str, AxisSpec] | None = described(
        "grid axes over any config value, by dotted path (mcdesign.grids)",
        "n/a", None)
    vehicle: Vehicle = described("the star multi-rotor of Section 7", "n/a")
    controller: Controller = described("the controller (22)-(29)", "n/a")
    effects: Effects = described("the realistic effects of Section 7", "n/a")
    simulation: Simulation = described("mcdesign simulate", "n/a")
    tolerances: Tolerances = described("settling tolerances of the simulate summaries", "n/a")
    sweep: Sweep = described("the tilt-angle Monte Carlo study", "n/a")

    @model_validator(mode="before")
    @classmethod
    def _fill_defaults(cls, data: Any) -> Any:
        if not isinstance(data, dict):
            return data
        return _merge(defaults(), data)

    @field_validator("simulation")
    @classmethod
    def _tilt_is_zero_moment(cls, sim: Simulation, info: ValidationInfo) -> Simulation:
        """The phase 2-3 hover direction must be a zero-moment direction of the nominal vehicle."""
        vehicle = info.data.get("vehicle")
        if vehicle is not None:
            try:
                vehicle_analysis(vehicle, d_star=tilted_direction(sim.three_phase.tilt_roll_deg))
            except AssumptionError as e:
                raise ConfigError("three_phase.tilt_roll_deg", str(e)) from None
        return sim

    @property
    def dt(self) -> float:
        """The control period (s)."""
        return 1.0 / self.effects.control_rate_hz
