"""The multicopter config schema (``model: multicopter``): typed, frozen blocks mirroring the YAML keys.

The ``vehicle:`` block uses the Monospinner's key names per rotor (``configs/multicopter_monospinner.yaml`` is the
paper vehicle as one rotor). Units are SI; every vector is in the body frame B (origin at the centre of mass).
``failed_rotors`` lists the rotors that produce no thrust: a list of indices, or a string (``none``, ``"0"``,
``"0,2"``) so that a ``grid:`` axis can take the failed set as a categorical value.
"""

from __future__ import annotations

from typing import Annotated, Any, Literal

import jax
import jax.numpy as jnp
import numpy as np
import pydantic
from pydantic import Field

from ..config import Seed, described
from ..grids import AxisSpec
from ..monospinner.dynamics import ModelOptions
from ..monospinner.schema import Block, NoiseConfig, check_inertia, config_error
from .vehicle import MulticopterParams

__all__ = ["MulticopterConfig", "VehicleConfig", "RotorConfig", "HoverConfig", "ControlConfig", "LqrCosts",
           "SweepConfig", "MonteCarloConfig", "PerturbationConfig", "FailureConfig", "parse_failed"]

Number = Annotated[float, Field(allow_inf_nan=False)]
Positive = Annotated[float, Field(gt=0, allow_inf_nan=False)]
NonNegative = Annotated[float, Field(ge=0, allow_inf_nan=False)]
Vector3 = Annotated[list[Number], Field(min_length=3, max_length=3)]


def parse_failed(value: Any, n: int) -> tuple[int, ...]:
    """The failed rotor indices of a ``failed_rotors`` value (a list of ints, one int, ``none``, or ``"0,2"``) for
    ``n`` rotors; a :class:`ValueError` naming what is wrong."""
    if isinstance(value, int) and not isinstance(value, bool):
        value = [value]
    if isinstance(value, str):
        text = value.strip()
        if text.lower() in ("", "none"):
            return ()
        try:
            value = [int(t) for t in text.split(",")]
        except ValueError:
            raise ValueError(f"must be a list of rotor indices, 'none' or a string like '0,2', got {value!r}") from None
    if not isinstance(value, list) or any(isinstance(i, bool) or not isinstance(i, int) for i in value):
        raise ValueError(f"must be a list of rotor indices, 'none' or a string like '0,2', got {value!r}")
    for i in value:
        if not 0 <= i < n:
            raise ValueError(f"rotor index {i} is outside 0..{n - 1}")
    if len(set(value)) != len(value):
        raise ValueError(f"lists a rotor twice: {value}")
    return tuple(sorted(value))


class RotorConfig(Block):
    """One rotor: the Monospinner's per-propeller keys plus its hand."""

    propeller_position_B: Vector3 = described("rotor position r_P^B from the body origin (B frame)", "m")
    thrust_direction_B: Vector3 = described("unit thrust direction n_P^B (B frame)", "1", [0.0, 0.0, 1.0])
    handedness: Literal["left", "right"] = described(
        "propeller hand: left is the Monospinner's (3) (omega_PB = -Omega n_P, reaction torque +kappa f n_P), "
        "right the other", "n/a", "left")
    thrust_coefficient: Positive = described("thrust coefficient kappa_f of (5)", "N s^2")
    torque_to_thrust: NonNegative = described("torque-to-thrust ratio kappa of (6)", "m")
    propeller_inertia: NonNegative = described("propeller moment of inertia I_P about its spin axis", "kg m^2")
    motor_time_constant: Positive = described("motor time constant tau_mot of (42)", "s")
    max_thrust: Positive = described("largest thrust of the motor", "N")

    @pydantic.field_validator("thrust_direction_B")
    @classmethod
    def _unit(cls, v):
        n = float(np.linalg.norm(np.asarray(v, np.float64)))
        if abs(n - 1.0) > 1e-6:
            raise ValueError(f"must be a unit vector, has norm {n:.6g}")
        return v


class VehicleConfig(Block):
    """``vehicle:``: the rigid body, the rotors, the failed rotors and a CoM offset (every rotor position is taken
    relative to the body origin and moved by ``-com_offset_B``: the centre of mass sits at ``com_offset_B``)."""

    mass: Positive = described("total mass m", "kg")
    inertia_B: list[list[Number]] = described(
        "inertia I_B about the centre of mass in B (3x3), without the propellers' axial inertias", "kg m^2")
    drag_coefficients_B: list[NonNegative] = described(
        "diagonal of the rotational drag matrix K_d^B of (7) (one number or three)", "N m s^2")
    gravity: Positive = described("magnitude of the gravitational acceleration |g|", "m/s^2", 9.81)
    rotors: Annotated[list[RotorConfig], Field(min_length=1, max_length=64)] = described(
        "the rotors, in order (their indices name them in failed_rotors)", "n/a")
    failed_rotors: list[Any] | str | int = described(
        "rotors that produce no thrust (their propellers stop relative to the body): a list of indices, one index, "
        "none, or a string like '0,2'", "n/a", [])
    com_offset_B: Vector3 = described(
        "position of the centre of mass relative to the body origin of the rotor positions (B frame)", "m",
        [0.0, 0.0, 0.0])
    drag_model: Literal["norm", "axis"] = described("rotational drag model: norm (7) or axis (41)", "n/a", "norm")
    spinup_torque: bool = described("include the propeller spin-up torque in the simulation", "n/a", True)

    @pydantic.field_validator("drag_coefficients_B", mode="before")
    @classmethod
    def _drag_scalar(cls, v):
        if isinstance(v, (int, float)) and not isinstance(v, bool):
            return [v] * 3
        return v

    @pydantic.field_validator("drag_coefficients_B")
    @classmethod
    def _drag_three(cls, v):
        if len(v) != 3:
            raise ValueError(f"must be one number or 3 numbers, got {len(v)}")
        return v

    @pydantic.field_validator("inertia_B")
    @classmethod
    def _inertia(cls, v):
        a = np.asarray(v, np.float64) if all(len(r) == len(v[0]) for r in v) else np.zeros(0)
        if a.shape != (3, 3):
            raise ValueError("must have shape (3, 3)")
        why = check_inertia(a)
        if why:
            raise ValueError(why)
        return v

    @pydantic.model_validator(mode="after")
    def _failed(self):
        try:
            parse_failed(self.failed_rotors, len(self.rotors))
        except ValueError as e:
            raise config_error("failed_rotors", str(e)) from None
        return self

    @property
    def failed(self) -> tuple[int, ...]:
        return parse_failed(self.failed_rotors, len(self.rotors))

    def model_options(self) -> ModelOptions:
        return ModelOptions(drag=self.drag_model, spinup_torque=self.spinup_torque)

    def params(self, dtype=None) -> MulticopterParams:
        """The :class:`~mcdesign.multicopter.vehicle.MulticopterParams` as JAX arrays (default float64)."""
        dtype = dtype or jnp.float64
        return jax.tree.map(lambda a: jnp.asarray(a, dtype), self.host_params())

    def host_params(self) -> MulticopterParams:
        """:meth:`params` as float64 NumPy arrays (cheap to build and stack for many configs)."""
        # one table of the rotors' numbers (a row per rotor: position, direction, handedness, the five scalars)
        t = np.array([[*r.propeller_position_B, *r.thrust_direction_B, 1.0 if r.handedness == "left" else -1.0,
                       r.thrust_coefficient, r.torque_to_thrust, r.propeller_inertia, r.motor_time_constant,
                       r.max_thrust] for r in self.rotors], np.float64)
        n = t[:, 3:6]
        active = np.ones(len(t))
        active[list(self.failed)] = 0.0
        a = lambda x: np.asarray(x, np.float64)  # noqa: E731
        leaves: dict[str, Any] = dict(  # NumPy leaves in the JAX-typed tuple (params() converts them)
            mass=a(self.mass), inertia_B=a(self.inertia_B), drag_B=a(self.drag_coefficients_B), gravity=a(self.gravity),
            r_P_B=t[:, 0:3] - a(self.com_offset_B), n_P_B=n / np.sqrt(np.sum(n * n, axis=1, keepdims=True)),
            handedness=t[:, 6], thrust_coefficient=t[:, 7], torque_to_thrust=t[:, 8], propeller_inertia=t[:, 9],
            motor_time_constant=t[:, 10], max_thrust=t[:, 11], active=active)
        return MulticopterParams(**leaves)


class HoverConfig(Block):
    """Which member of the (N_active - 1)-dimensional relaxed-hover family: ``least_squares`` (the least sum of
    squared thrusts with 0 <= f_i <= f_max) or ``thrust_ratios`` (f_i proportional to ``thrust_ratios``)."""

    member: Literal["least_squares", "thrust_ratios"] = described(
        "the member of the relaxed-hover family: least_squares or thrust_ratios", "n/a", "least_squares")
    thrust_ratios: list[Positive] | None = described(
        "one positive ratio per rotor (failed rotors' entries are ignored) for member: thrust_ratios", "1", None)

    @pydantic.model_validator(mode="after")
    def _ratios(self):
        if self.member == "thrust_ratios" and self.thrust_ratios is None:
            raise config_error("thrust_ratios", "missing required key (member: thrust_ratios)")
        return self


class LqrCosts(Block):
    """Diagonal LQR weights of (44)."""

    position: NonNegative = described("LQR state weight on the position states s^C", "1", 1.0)
    roll_pitch: NonNegative = described("LQR state weight on roll and pitch", "1", 10.0)
    yaw: NonNegative = described("LQR state weight on the yaw (where the linear model keeps it)", "1", 1.0)
    input: Positive = described("LQR input weight R on every rotor's thrust (positive)", "1", 1.0)
    others: NonNegative = described("LQR state weight on the remaining states", "1", 0.0)


class ControlConfig(Block):
    """The discrete LQR controller and estimator (49)-(50), and the yaw state of the linear model."""

    rate_hz: Positive = described("rate of the discrete controller and estimator (49)-(50)", "Hz", 1000.0)
    lqr_costs: LqrCosts = described("diagonal LQR weights of (44)", "n/a", LqrCosts())
    estimator_input: Literal["true", "command"] = described(
        "input fed to the estimator (49): true (eq. (52) as printed) or command", "n/a", "true")
    yaw: Literal["auto", "keep", "remove"] = described(
        "yaw state of the linear model: auto keeps it where the hover does not spin, removes it where it spins "
        "(Section 3)", "n/a", "auto")

    def costs(self) -> dict:
        return {k: float(v) for k, v in self.lqr_costs}


class SweepConfig(Block):
    """What the study evaluates per cell, its chunk size and seed."""

    metrics: Annotated[list[Literal["saturation", "montecarlo"]], Field(min_length=1)] = described(
        "metrics: saturation (closed form (46)-(54)) and/or montecarlo", "n/a", ["saturation"])
    chunk_size: Annotated[int, Field(ge=1)] = described("cells per compiled call of the design stage", "1", 1024)
    seed: Seed = described("seed of the random vehicle keys", "1", 0)


class PerturbationConfig(Block):
    """Relative half-ranges of the uniform perturbations of the Monte Carlo vehicles."""

    mass: Annotated[float, Field(ge=0, le=0.5)] = described("relative half-range of the mass", "1", 0.05)
    inertia: Annotated[float, Field(ge=0, le=0.5)] = described(
        "relative half-range of each principal moment of I_B (the largest capped at the sum of the others)", "1",
        0.03)
    drag: Annotated[float, Field(ge=0, le=0.9)] = described("relative half-range of each drag coefficient", "1", 0.2)
    thrust_coefficient: Annotated[float, Field(ge=0, le=0.5)] = described(
        "relative half-range of each rotor's thrust (the thrust-coefficient error, one draw per rotor)", "1", 0.05)


class FailureConfig(Block):
    """When the rotors of ``vehicle.failed_rotors`` fail in the Monte Carlo: from the start (``at_s: null``, the
    vehicles fly the failed set's relaxed hover from t = 0), or at ``at_s`` during the healthy hover, with the
    controller switched to the failed set's relaxed-hover design ``detection_delay_s`` later. Both times are
    rounded up to control instants (multiples of ``1 / control.rate_hz``)."""

    at_s: NonNegative | None = described(
        "time at which the failed rotors stop during the healthy hover; null: failed from the start", "s", None)
    detection_delay_s: Annotated[float, Field(ge=0, le=3600, allow_inf_nan=False)] = described(
        "time from the failure to the switch to the failed set's relaxed-hover controller", "s", 0.05)


class MonteCarloConfig(Block):
    """The nonlinear Monte Carlo: ``vehicles`` perturbed vehicles per cell flown ``duration_s`` from the nominal
    hover (or, with ``failure.at_s``, from the healthy hover through a failure in flight); a vehicle fails when
    its final distance to the reference exceeds ``failure_distance``."""

    vehicles: Annotated[int, Field(ge=1, le=1_000_000)] = described("perturbed vehicles per cell", "1", 100)
    duration_s: Annotated[float, Field(gt=0, le=3600, allow_inf_nan=False)] = described(
        "flight time of each closed loop", "s", 5.0)
    substeps: Annotated[int, Field(ge=1, le=1000)] = described("RK4 steps per control period", "1", 1)
    failure_distance: Positive = described("final distance to the reference that counts as a failure", "m", 5.0)
    chunk_cells: Annotated[int, Field(ge=1)] = described("cells per compiled Monte Carlo call", "1", 8)
    noise: bool = described("simulate measurement and actuator noise", "n/a", True)
    perturbation: PerturbationConfig = described("the random perturbations", "n/a", PerturbationConfig())
    failure: FailureConfig | None = described(
        "when the failed rotors fail: from the start (no block, or at_s: null) or at a time during the healthy "
        "hover", "n/a", None)

    @pydantic.model_validator(mode="after")
    def _failure_within_flight(self):
        f = self.failure
        if f is not None and f.at_s is not None and f.at_s > self.duration_s:
            raise config_error("failure.at_s", f"must not exceed montecarlo.duration_s ({self.duration_s:g} s), "
                                               f"got {f.at_s:g}")
        return self

    @property
    def fails_in_flight(self) -> bool:
        """Whether the failed rotors fail during the flight (``failure.at_s`` set)."""
        return self.failure is not None and self.failure.at_s is not None


class MulticopterConfig(Block):
    """A multicopter config: the vehicle, the hover member, its noise and controller, the study."""

    model: Literal["multicopter"] = described("the vehicle model: multicopter", "n/a", "multicopter")
    grid: dict[str, AxisSpec] | None = described("grid axes over any config value, by dotted path", "n/a", None)
    description: str | None = described("free-text description of the config", "n/a", None)
    vehicle: VehicleConfig = described("the vehicle: rigid body and rotors", "n/a")
    hover: HoverConfig = described("which relaxed hover of the family", "n/a", HoverConfig())
    noise: NoiseConfig | None = described(
        "measurement and actuator noise (the Monospinner's nine measurement standard deviations; the thrust entry "
        "applies to every rotor, the roll entry to the yaw)", "n/a", None)
    control: ControlConfig = described("the discrete LQR controller and estimator", "n/a", ControlConfig())
    sweep: SweepConfig = described("what the study evaluates", "n/a", SweepConfig())
    montecarlo: MonteCarloConfig = described("the nonlinear Monte Carlo", "n/a", MonteCarloConfig())

    @pydantic.model_validator(mode="after")
    def _ratios_per_rotor(self):
        r = self.hover.thrust_ratios
        if r is not None and len(r) != len(self.vehicle.rotors):
            raise config_error("hover.thrust_ratios", f"must have one ratio per rotor ({len(self.vehicle.rotors)})")
        if "saturation" in self.sweep.metrics or "montecarlo" in self.sweep.metrics:
            if self.noise is None and "montecarlo" in self.sweep.metrics:
                raise config_error("noise", "the montecarlo metric needs a noise block")
        return self
