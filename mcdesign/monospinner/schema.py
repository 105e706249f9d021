"""The Monospinner config schema: typed, frozen blocks mirroring the YAML keys one to one.

Every default lives here. Validation numbers are computed in numpy float64 (independent of JAX's x64 flag); the
objects the numerical code needs (the :class:`~mcdesign.monospinner.vehicle.Components`, the aerodynamic
parameters, :class:`~mcdesign.monospinner.dynamics.ModelOptions`, the design grid, the Monte Carlo settings) are
methods and properties of these models.

Units are SI throughout; vectors of the explicit vehicle are in the body frame B of the paper, the components'
positions in the design frame D (axes parallel to B, Section 5.1).
"""

from __future__ import annotations

from typing import Annotated, Any, Literal

import jax.numpy as jnp
import numpy as np
import pydantic
from pydantic import Field

from ..config import ConfigError, ConfigModel, Seed, described
from ..grids import AxisSpec, stepped_count, stepped_values
from .dynamics import ModelOptions
from .linear import LqrWeights
from .saturation import ControlParams, NoiseParams
from .vehicle import Components, vehicle_from_components, vehicle_from_dict

__all__ = ["MonospinnerConfig", "VehicleConfig", "ComponentsConfig", "PointConfig", "NoiseConfig",
           "ControlConfig", "LqrCosts", "DesignConfig", "SweepConfig", "MonteCarloConfig", "PerturbationConfig",
           "StepConfig", "LaunchConfig", "OptimizeConfig", "VariableConfig", "OptimizeMonteCarloConfig",
           "SoftFailureConfig", "EvaluateConfig", "HeatmapConfig", "WeightsConfig", "AERO_KEYS"]

Number = Annotated[float, Field(allow_inf_nan=False)]
Positive = Annotated[float, Field(gt=0, allow_inf_nan=False)]
NonNegative = Annotated[float, Field(ge=0, allow_inf_nan=False)]
Vector3 = Annotated[list[Number], Field(min_length=3, max_length=3)]
Precision = Literal["float64", "float32"]

# Parameters a components-built vehicle shares with an explicit one (everything but mass, inertia, r_P, n_P).
AERO_KEYS = ("thrust_coefficient", "torque_to_thrust", "drag_coefficients_B", "propeller_inertia",
             "motor_time_constant", "max_thrust", "gravity")
_EXPLICIT_KEYS = ("mass", "inertia_B", "propeller_position_B", "thrust_direction_B")


def config_error(field: str, message: str) -> ConfigError:
    """A :class:`ConfigError` to raise inside a validator (``field`` relative to the validated block), carrying
    the ``message`` attribute that :func:`mcdesign.config.validate_config` reads."""
    err = ConfigError(field, message)
    err.message = message
    return err


class Block(ConfigModel):
    """A config block whose unset optional keys (``None``) are left out of :meth:`to_dict`."""

    @pydantic.model_serializer(mode="wrap")
    def _drop_none(self, handler):
        return {k: v for k, v in handler(self).items() if v is not None}


def _unit(v: list[float]) -> list[float]:
    n = float(np.linalg.norm(np.asarray(v, np.float64)))
    if abs(n - 1.0) > 1e-6:
        raise ValueError(f"must be a unit vector, has norm {n:.6g}")
    return v


def check_inertia(inertia: np.ndarray) -> str | None:
    """Why ``inertia`` (3, 3) [kg m^2] is not the inertia of a physical body (``None`` if it is): symmetric,
    positive definite, principal moments satisfying the triangle inequality I1 + I2 >= I3."""
    if not np.allclose(inertia, inertia.T, rtol=1e-9, atol=1e-14):
        return "must be symmetric"
    ev = np.linalg.eigvalsh(0.5 * (inertia + inertia.T))
    if ev[0] <= 0:
        return f"must be positive definite (eigenvalues {np.round(ev, 10).tolist()})"
    if ev[0] + ev[1] < ev[2] * (1 - 1e-9):
        return (f"principal moments {ev.tolist()} violate the triangle inequality I1 + I2 >= I3 "
                "(no physical body has them)")
    return None


# ----------------------------------------------------------------------------------------------------------
# vehicle
# ----------------------------------------------------------------------------------------------------------

class PointConfig(Block):
    """A point mass of the components model: ``position`` [m, design frame], ``mass`` [kg] (0: a hub)."""

    position: Vector3 = described(
        "position of the point mass in the design frame D (axes parallel to the body frame B, Section 5.1)",
        "m")
    mass: NonNegative = described("mass of the point (0: a massless hub joining rods)", "kg", 0.0)


class ComponentsConfig(Block):
    """The simplified mechanical model of Section 5.1: named point masses, thin rods of linear density
    ``rod_density`` [kg/m] between point pairs, the propeller at a named point thrusting along the unit
    ``thrust_direction`` (design frame)."""

    points: dict[str, PointConfig] = described(
        "named point masses of the simplified mechanical model of Section 5.1",
        "n/a")
    rods: list[Any] = described("thin rods, each a pair [point, point] of names from points", "n/a")
    rod_density: NonNegative = described("linear density of every rod", "kg/m")
    propeller_at: str = described("name of the point where the propeller sits (r_P)", "n/a")
    thrust_direction: Vector3 = described("unit thrust direction n_P in the design frame D", "1")

    @pydantic.model_validator(mode="after")
    def _check(self):
        names = list(self.points)
        if not names:
            raise config_error("points", "must be a non-empty mapping of named points")
        if sum(p.mass for p in self.points.values()) <= 0:
            raise config_error("points", "total point mass must be positive")
        for i, r in enumerate(self.rods):
            if not (isinstance(r, list) and len(r) == 2 and all(isinstance(x, str) and x in names for x in r)):
                raise config_error(f"rods[{i}]", f"must be a pair of point names from {names}")
            if r[0] == r[1]:
                raise config_error(f"rods[{i}]", "a rod needs two different points")
        if self.propeller_at not in names:
            raise config_error("propeller_at", f"must be one of the points {names}")
        try:
            _unit(self.thrust_direction)
        except ValueError as e:
            raise config_error("thrust_direction", str(e)) from None
        return self

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(self.points)

    def mass_properties(self) -> tuple[float, np.ndarray, np.ndarray]:
        """Total mass [kg], CoM [m] and inertia about the CoM [kg m^2] in numpy float64 (the thin-rod model of
        :func:`mcdesign.monospinner.vehicle.mass_properties`)."""
        pts = np.array([p.position for p in self.points.values()], np.float64)
        masses = [np.array([p.mass for p in self.points.values()], np.float64)]
        centers = [pts]
        own = np.zeros((3, 3))
        for a, b in self.rods:
            pa, pb = pts[self.names.index(a)], pts[self.names.index(b)]
            d = pb - pa
            length = float(np.linalg.norm(d))
            m = self.rod_density * length
            u = d / length if length > 0 else d
            own += m * length**2 / 12.0 * (np.eye(3) - np.outer(u, u))
            masses.append(np.array([m]))
            centers.append(0.5 * (pa + pb)[None])
        mass_all, c_all = np.concatenate(masses), np.concatenate(centers)
        m = float(mass_all.sum())
        com = (mass_all[:, None] * c_all).sum(0) / m
        r = c_all - com
        point_like = np.einsum("i,ijk->jk", mass_all, np.einsum("i,jk->ijk", (r * r).sum(1), np.eye(3))
                               - r[:, :, None] * r[:, None, :])
        return m, com, point_like + own

    def components(self):
        """The :class:`~mcdesign.monospinner.vehicle.Components` pytree (JAX arrays of the default dtype)."""

        names = self.names
        return Components(points=jnp.asarray(np.array([p.position for p in self.points.values()])),
                          point_masses=jnp.asarray(np.array([p.mass for p in self.points.values()])),
                          rod_density=jnp.asarray(self.rod_density),
                          thrust_direction=jnp.asarray(np.array(self.thrust_direction)),
                          rods=tuple((names.index(a), names.index(b)) for a, b in self.rods),
                          propeller=names.index(self.propeller_at), names=names)


class VehicleConfig(Block):
    """``vehicle:``, in one of two forms.

    Explicit (the keys of ``paper_vehicle`` in ``mcdesign/data/monospinner.yaml``, eq. (55)): ``mass`` [kg],
    ``inertia_B`` (3x3) [kg m^2] about the CoM in B, ``propeller_position_B`` r_P^B [m], ``thrust_direction_B``
    n_P^B (unit). Components (Section 5.1): ``components:`` (:class:`ComponentsConfig`); mass, inertia and
    r_P^B are computed. Both forms need the aerodynamic/motor keys: ``thrust_coefficient`` kappa_f of (5)
    [N s^2], ``torque_to_thrust`` kappa of (6) [m], ``drag_coefficients_B`` diag K_d^B of (7) [N m s^2] (one
    number or three), ``propeller_inertia`` I_P [kg m^2], ``motor_time_constant`` tau_mot of (42) [s],
    ``max_thrust`` [N], ``gravity`` |g| [m/s^2]. Model options: ``drag_model`` (``norm``, eq. (7); ``axis``,
    eq. (41)) and ``spinup_torque`` (the I_P Omega-dot term of (4)).
    """

    components: ComponentsConfig | None = described(
        "the components form of the vehicle (Section 5.1): mass, inertia and r_P^B are computed",
        "n/a", None)
    mass: Positive | None = described("total mass m of the explicit form", "kg", None)
    inertia_B: list[list[Number]] | None = described(
        "inertia I_B about the centre of mass in the body frame B (3x3) of the explicit form, eq. (55)",
        "kg m^2", None)
    propeller_position_B: Vector3 | None = described(
        "propeller position r_P^B from the centre of mass, body frame B (explicit form)",
        "m", None)
    thrust_direction_B: Vector3 | None = described(
        "unit thrust direction n_P^B, body frame B (explicit form)",
        "1", None)
    thrust_coefficient: Positive | None = described(
        "thrust coefficient kappa_f of (5): f_P = kappa_f Omega^2",
        "N s^2", None)
    torque_to_thrust: NonNegative | None = described("propeller torque-to-thrust ratio kappa of (6)", "m", None)
    drag_coefficients_B: list[NonNegative] | None = described(
        "diagonal of the rotational drag matrix K_d^B of (7), body frame B (one number or three)",
        "N m s^2", None)
    propeller_inertia: NonNegative | None = described(
        "propeller moment of inertia I_P about its spin axis",
        "kg m^2", None)
    motor_time_constant: Positive | None = described(
        "motor time constant tau_mot of the first-order thrust lag (42)",
        "s", None)
    max_thrust: Positive | None = described(
        "largest propeller thrust the motor can produce (saturation bound of (46)-(54))",
        "N", None)
    gravity: Positive | None = described("magnitude of the gravitational acceleration |g|", "m/s^2", None)
    drag_model: Literal["norm", "axis"] = described(
        "rotational drag model: norm (eq. (7)) or axis (eq. (41))",
        "n/a", "norm")
    spinup_torque: bool = described("include the propeller spin-up torque I_P Omega-dot of (4)", "n/a", True)
    sign_convention: str | None = described(
        "free-text note on the sign convention of the data file's vehicle (documentation only)",
        "n/a", None)
    inertia_B_as_printed_eq55: list[list[Number]] | None = described(
        "eq. (55) as printed in the paper, body frame B (documentation only)",
        "kg m^2", None)

    @pydantic.field_validator("drag_coefficients_B", mode="before")
    @classmethod
    def _drag_scalar(cls, v):
        if isinstance(v, (int, float)) and not isinstance(v, bool):
            return [v] * 3
        return v

    @pydantic.field_validator("drag_coefficients_B")
    @classmethod
    def _drag_three(cls, v):
        if v is not None and len(v) != 3:
            raise ValueError(f"must be one number or 3 numbers, got {len(v)}")
        return v

    @pydantic.field_validator("inertia_B")
    @classmethod
    def _inertia(cls, v):
        if v is None:
            return v
        a = np.asarray(v, np.float64) if all(len(r) == len(v[0]) for r in v) else np.zeros(0)
        if a.shape != (3, 3):
            raise ValueError("must have shape (3, 3)")
        why = check_inertia(a)
        if why:
            raise ValueError(why)
        return v

    @pydantic.field_validator("thrust_direction_B")
    @classmethod
    def _unit_n(cls, v):
        return v if v is None else _unit(v)

    @pydantic.model_validator(mode="after")
    def _form(self):
        explicit = [k for k in _EXPLICIT_KEYS if getattr(self, k) is not None]
        if self.components is not None and explicit:
            raise config_error(explicit[0], "unknown key in the components form (mass, inertia and the propeller "
                                           "position are computed from vehicle.components)")
        required = AERO_KEYS if self.components is not None else _EXPLICIT_KEYS + AERO_KEYS
        for k in sorted(required):
            if getattr(self, k) is None:
                raise config_error(k, "missing required key")
        if self.components is not None:
            m, _, inertia = self.components.mass_properties()
            why = check_inertia(inertia)
            if why:
                raise config_error("", f"the computed inertia of the components {why}")
        return self

    @property
    def kind(self) -> Literal["explicit", "components"]:
        return "components" if self.components is not None else "explicit"

    def aero(self) -> dict:
        """The :data:`AERO_KEYS` as numbers (drag as a (3,) array) for
        :func:`~mcdesign.monospinner.vehicle.vehicle_from_components`."""
        out: dict[str, Any] = {k: float(getattr(self, k)) for k in AERO_KEYS if k != "drag_coefficients_B"}
        out["drag_coefficients_B"] = np.asarray(self.drag_coefficients_B, np.float64)
        return out

    def explicit(self) -> dict:
        """The explicit form's keys as numpy float64 values (the input of
        :func:`~mcdesign.monospinner.vehicle.vehicle_from_dict`)."""
        out = self.aero()
        for k in _EXPLICIT_KEYS:
            out[k] = np.asarray(getattr(self, k), np.float64)
        return out

    def model_options(self) -> ModelOptions:
        return ModelOptions(drag=self.drag_model, spinup_torque=self.spinup_torque)

    def params(self, dtype=None):
        """The nominal :class:`~mcdesign.monospinner.vehicle.VehicleParams` (components: at the configured
        positions), cast to ``dtype`` (default float64)."""

        dtype = dtype or jnp.float64
        if self.components is None:
            return vehicle_from_dict(self.explicit(), dtype)
        return vehicle_from_components(self.components.components(), self.aero()).astype(dtype)


# ----------------------------------------------------------------------------------------------------------
# noise and control
# ----------------------------------------------------------------------------------------------------------

class NoiseConfig(Block):
    """Noise of Section 5.2: ``measurement`` standard deviations of the 9 measured states of (47)-(48)
    (s^C [m], roll/pitch [rad], body rates [rad/s], thrust [N]), ``actuator`` std of w_act [N], and an optional
    ``extra_rate_process_noise`` added to the Kalman filter's process covariance of the body rates."""

    measurement: Annotated[list[Number], Field(min_length=9, max_length=9)] = described(
        "standard deviations of the 9 measured states of (47)-(48): s^C (3) [m], roll and pitch (2) [rad], body "
        "rates (3) [rad/s], thrust (1) [N]",
        "m, rad, rad/s, N")
    actuator: NonNegative = described("standard deviation of the actuator noise w_act on the thrust", "N")
    extra_rate_process_noise: NonNegative = described(
        "standard deviation of an extra process noise on the body rates in the Kalman filter's model (0: none)",
        "rad/s", 0.0)

    @pydantic.field_validator("measurement")
    @classmethod
    def _positive(cls, v):
        if any(x <= 0 for x in v):
            raise ValueError("standard deviations must be positive (the Kalman filter needs a positive definite "
                             "measurement covariance)")
        return v

    def params(self) -> NoiseParams:
        """The :class:`~mcdesign.monospinner.saturation.NoiseParams` that the closed loop and its design take
        (float64)."""
        return NoiseParams(np.asarray(self.measurement, np.float64), float(self.actuator),
                           float(self.extra_rate_process_noise))


class LqrCosts(Block):
    """Diagonal LQR weights of (44): ``position`` (s^C), ``roll_pitch``, ``others`` (the remaining states),
    ``input`` (R, must be positive)."""

    position: NonNegative = described("LQR state weight of (44) on the position states s^C", "1", 1.0)
    roll_pitch: NonNegative = described("LQR state weight of (44) on roll and pitch", "1", 10.0)
    input: Positive = described("LQR input weight R of (44) (positive)", "1", 1.0)
    others: NonNegative = described("LQR state weight of (44) on the remaining states", "1", 0.0)

    def weights(self) -> LqrWeights:
        """The :class:`~mcdesign.monospinner.linear.LqrWeights` that the designs take."""
        return LqrWeights(float(self.position), float(self.roll_pitch), float(self.input), float(self.others))


class ControlConfig(Block):
    """``rate_hz`` of the discrete controller (49)-(50) [Hz], the LQR costs, and which input the estimator (49)
    is fed: ``true`` (eq. (52) as printed) or ``command``."""

    rate_hz: Positive = described("rate of the discrete controller and estimator (49)-(50)", "Hz", 1000.0)
    lqr_costs: LqrCosts = described("diagonal LQR weights of (44)", "n/a", LqrCosts())
    estimator_input: Literal["true", "command"] = described(
        "input fed to the estimator (49): true (eq. (52) as printed) or command",
        "n/a", "true")

    @property
    def period_s(self) -> float:
        """The control period ``dt = 1 / rate_hz`` [s]."""
        return 1.0 / float(self.rate_hz)

    def params(self) -> ControlParams:
        """The :class:`~mcdesign.monospinner.saturation.ControlParams` that the controller's design takes."""
        return ControlParams(self.period_s, self.lqr_costs.weights())


# ----------------------------------------------------------------------------------------------------------
# design grid and sweep
# ----------------------------------------------------------------------------------------------------------

class DesignConfig(Block):
    """The grid over one component point (Section 5.2, Figs. 6-7): ``vary`` names the point, ``x``/``y`` are
    ``[min, max]`` [m, design frame] sampled every ``resolution`` [m], ``z`` is the point's fixed height [m],
    ``chosen`` the design recorded by ``--record``."""

    vary: str = described("name of the components point whose position the grid varies (Section 5.2, Figs. 6-7)", "n/a")
    x: Annotated[list[Number], Field(min_length=2, max_length=2)] = described(
        "[min, max] of the grid along x, design frame D",
        "m")
    y: Annotated[list[Number], Field(min_length=2, max_length=2)] = described(
        "[min, max] of the grid along y, design frame D",
        "m")
    resolution: Positive = described("grid spacing along x and y", "m")
    chosen: Annotated[list[Number], Field(min_length=2, max_length=2)] | None = described(
        "(x, y) of the design that --record keeps, design frame D",
        "m", None)
    z: Number = described("fixed height of the varied point, design frame D", "m", 0.0)

    @pydantic.field_validator("x", "y")
    @classmethod
    def _ordered(cls, v):
        if not v[1] >= v[0]:
            raise ValueError(f"must be [min, max] with min <= max, got [{v[0]}, {v[1]}]")
        return v

    @pydantic.model_validator(mode="after")
    def _size(self):
        nx, ny = self.counts_at(self.resolution)
        if nx * ny > 50_000_000:
            raise config_error("resolution", f"grid of {nx} x {ny} cells is too large")
        return self

    @staticmethod
    def _axis(lo: float, hi: float, res: float) -> np.ndarray:
        return stepped_values(lo, hi, res)

    def counts_at(self, resolution: float) -> tuple[int, int]:
        """``(nx, ny)``: how many grid values the box has along x and y every ``resolution`` [m] (nothing is
        allocated, so a size can be checked before the grid is made)."""
        return stepped_count(self.x[0], self.x[1], resolution), stepped_count(self.y[0], self.y[1], resolution)

    @property
    def x_values(self) -> np.ndarray:
        """Grid coordinates along x [m]: ``x[0] + resolution * k`` up to ``x[1]``, rounded to the decimals of
        ``x[0]`` and ``resolution`` (:func:`mcdesign.grids.stepped_values`)."""
        return self._axis(self.x[0], self.x[1], self.resolution)

    @property
    def y_values(self) -> np.ndarray:
        """Grid coordinates along y [m]."""
        return self._axis(self.y[0], self.y[1], self.resolution)

    def values_at(self, resolution: float) -> tuple[np.ndarray, np.ndarray]:
        """``(x, y)`` coordinates of the same box sampled every ``resolution`` [m] from ``x[0]``/``y[0]`` up to the
        last grid value of :attr:`x_values`/:attr:`y_values`."""
        return (self._axis(self.x[0], float(self.x_values[-1]), resolution),
                self._axis(self.y[0], float(self.y_values[-1]), resolution))


class SweepConfig(Block):
    """Which metrics the design study evaluates, its chunk size (cells per compiled call), seed (vehicle keys),
    precision of the grid stages, and whether the hover pass uses neighbour continuation."""

    metrics: Annotated[list[Literal["saturation", "montecarlo"]], Field(min_length=1)] = described(
        "metrics the design study evaluates: saturation (closed form (46)-(54)) and/or montecarlo (Section 5.2.2)",
        "n/a", ["saturation"])
    chunk_size: Annotated[int, Field(ge=1)] = described("grid cells per compiled call", "1", 4096)
    seed: Seed = described("seed of the random vehicle keys", "1", 0)
    precision: Precision = described(
        "floating-point precision of the grid stages: float64 or float32",
        "n/a", "float64")
    hover_continuation: bool = described("start each cell's hover solve from its neighbour's solution", "n/a", True)


# ----------------------------------------------------------------------------------------------------------
# Monte Carlo (Section 5.2.2)
# ----------------------------------------------------------------------------------------------------------

class PerturbationConfig(Block):
    """Relative half-ranges of the uniform perturbations and the inertia model ``inertia_model``: ``principal``
    (principal moments, capped; the default), ``entries`` (each entry of I_B, simulated as drawn, nonphysical
    draws counted) or ``rotated`` (the nominal principal moments, the axes turned by exactly
    ``inertia_axes_deg`` [deg] about a uniformly random axis; ``inertia`` must be 0); ``inertia_axes_deg`` [deg]
    turns the axes of ``principal`` by ``U(0, inertia_axes_deg)``; see
    :class:`mcdesign.monospinner.plant.MonospinnerPerturbation` and ``docs/sensitivity.md``."""

    inertia: Annotated[float, Field(ge=0, le=0.5)] = described(
        "relative half-range of the uniform inertia perturbation",
        "1", 0.03)
    inertia_axes_deg: Annotated[float, Field(ge=0, le=90)] = described(
        "half-range of the random rotation of the principal axes (principal model only)",
        "deg", 0.0)
    mass: Annotated[float, Field(ge=0, le=0.5)] = described(
        "relative half-range of the uniform mass perturbation",
        "1", 0.05)
    drag: Annotated[float, Field(ge=0, le=0.9)] = described(
        "relative half-range of the uniform drag-coefficient perturbation",
        "1", 0.2)
    inertia_model: Literal["principal", "entries", "rotated"] = described(
        "how the inertia is perturbed: principal, entries or rotated (docs/sensitivity.md)",
        "n/a", "principal")

    @pydantic.model_validator(mode="after")
    def _sizes_of_the_model(self):
        if self.inertia_axes_deg > 0 and self.inertia_model == "entries":
            raise config_error("inertia_axes_deg", "turns the principal axes of the principal and rotated models; "
                               "inertia_model: entries perturbs the entries themselves (use 0)")
        if self.inertia > 0 and self.inertia_model == "rotated":
            raise config_error("inertia", "inertia_model: rotated keeps the nominal principal moments and turns "
                               "the axes by inertia_axes_deg (use inertia: 0, or inertia_model: principal)")
        return self

    def as_dict(self) -> dict:
        return {k: (v if isinstance(v, str) else float(v)) for k, v in self}


class StepConfig(Block):
    """The Fig. 8 reference step: at ``time_s`` [s], by ``size_m`` [m, E frame], ramped over ``ramp_s`` [s]."""

    time_s: NonNegative = described("time of the Fig. 8 reference step", "s", 1.0)
    size_m: Vector3 = described("size of the reference step, inertial frame E", "m", [0.0, 1.0, 0.0])
    ramp_s: NonNegative = described("duration of the ramp of the reference step", "s", 4.0)


class LaunchConfig(Block):
    """The Fig. 9 hand launch: body rates off by ``rate_fraction`` of |omega_bar|, roll/pitch off by
    ``roll_pitch_deg`` [deg]."""

    rate_fraction: NonNegative = described(
        "initial body-rate error of the Fig. 9 hand launch as a fraction of |omega_bar|",
        "1", 0.3)
    roll_pitch_deg: NonNegative = described("initial roll and pitch error of the Fig. 9 hand launch", "deg", 20.0)


class MonteCarloConfig(Block):
    """The nonlinear Monte Carlo test of Section 5.2.2: ``vehicles`` perturbed vehicles per cell flown for
    ``duration_s`` [s] at the control rate with ``substeps`` RK4 steps per period; a vehicle fails when its final
    distance to the reference exceeds ``failure_distance`` [m]."""

    vehicles: Annotated[int, Field(ge=1, le=1_000_000)] = described(
        "perturbed vehicles flown per grid cell (Section 5.2.2)",
        "1", 200)
    duration_s: Annotated[float, Field(gt=0, le=3600, allow_inf_nan=False)] = described(
        "flight time of each closed loop",
        "s", 10.0)
    substeps: Annotated[int, Field(ge=1, le=1000)] = described("RK4 steps per control period", "1", 1)
    failure_distance: Positive = described(
        "a vehicle fails when its final distance to the reference exceeds this",
        "m", 5.0)
    scenario: Literal["hover", "step", "launch"] = described(
        "the flight flown: hover, step (Fig. 8) or launch (Fig. 9)",
        "n/a", "hover")
    step: StepConfig = described("the reference step of the step scenario", "n/a", StepConfig())
    launch: LaunchConfig = described("the initial errors of the launch scenario", "n/a", LaunchConfig())
    perturbation: PerturbationConfig = described(
        "the random perturbations of the vehicles",
        "n/a", PerturbationConfig())
    chunk_cells: Annotated[int, Field(ge=1)] = described("grid cells per compiled Monte Carlo call", "1", 8)
    precision: Precision = described("floating-point precision of the rollouts: float64 or float32", "n/a", "float64")
    noise: bool = described("simulate measurement and actuator noise", "n/a", True)
    record_every: Annotated[int, Field(ge=1)] = described(
        "control periods per recorded sample of a kept trajectory",
        "1", 10)
    implementation: Literal["auto", "engine", "fused"] = described(
        "rollout implementation: auto, engine or fused (see mcdesign.monospinner.loop.choose_implementation)",
        "n/a", "auto")

    def settings(self) -> dict:
        """The flat settings :func:`mcdesign.monospinner.scenarios.build` takes (and the sweep records)."""
        return {
            "implementation": self.implementation, "vehicles": self.vehicles, "duration_s": float(self.duration_s),
            "substeps": self.substeps, "failure_distance": float(self.failure_distance), "scenario": self.scenario,
            "step_time": float(self.step.time_s), "step_size": tuple(float(v) for v in self.step.size_m),
            "step_ramp_s": float(self.step.ramp_s), "launch_rate_fraction": float(self.launch.rate_fraction),
            "launch_roll_pitch_deg": float(self.launch.roll_pitch_deg), "perturbation": self.perturbation.as_dict(),
            "chunk_cells": self.chunk_cells, "precision": self.precision, "noise": self.noise,
            "record_every": self.record_every,
        }


# ----------------------------------------------------------------------------------------------------------
# design optimization
# ----------------------------------------------------------------------------------------------------------

_AXES = ("x", "y", "z")


class VariableConfig(Block):
    """One design variable of ``optimize.variables``: ``position`` (one coordinate ``axis`` of ``point``, m),
    ``mass`` (of ``point``, kg), ``arm_angle`` (deg from +x in the design x-y plane) or ``arm_length`` (m) of
    ``point`` about ``pivot``; ``bounds: [lo, hi]``."""

    kind: Literal["position", "mass", "arm_angle", "arm_length"] = described(
        "what the variable is: position, mass, arm_angle or arm_length of point",
        "n/a")
    point: str = described("name of the components point the variable belongs to", "n/a")
    bounds: Annotated[list[Number], Field(min_length=2, max_length=2)] = described(
        "[lo, hi] of the variable, in its kind's units (position, arm_length: m; mass: kg; arm_angle: deg)",
        "m, kg or deg")
    name: str | None = described("label of the variable (default POINT_AXIS or POINT_KIND)", "n/a", None)
    axis: Literal["x", "y", "z"] | None = described(
        "coordinate of a position variable: x, y or z of the design frame D",
        "n/a", None)
    pivot: str | None = described("name of the point an arm variable turns or extends about", "n/a", None)

    @pydantic.model_validator(mode="after")
    def _check(self):
        lo, hi = self.bounds
        if not hi > lo:
            raise config_error("bounds", f"must be finite with lo < hi, got [{lo}, {hi}]")
        if self.kind == "position" and self.axis is None:
            raise config_error("axis", f"a position variable needs axis x, y or z, got {self.axis!r}")
        if self.kind == "mass" and lo < 0:
            raise config_error("bounds", "a mass must be non-negative")
        if self.kind.startswith("arm_"):
            if self.pivot is None or self.pivot == self.point:
                raise config_error("pivot", "an arm variable needs a pivot point other than the point itself")
            if self.kind == "arm_length" and lo <= 0:
                raise config_error("bounds", "an arm length must be positive")
        return self

    @property
    def label(self) -> str:
        """``name``, else ``POINT_AXIS`` (position) or ``POINT_KIND``."""
        if self.name is not None:
            return self.name
        return f"{self.point}_{self.axis}" if self.kind == "position" else f"{self.point}_{self.kind}"

    @property
    def axis_index(self) -> int:
        return _AXES.index(self.axis) if self.axis is not None else 0


class WeightsConfig(Block):
    saturation: NonNegative = described("weight of log10 P(sat) in the combined objective", "1", 1.0)
    montecarlo: NonNegative = described("weight of the Monte Carlo measure in the combined objective", "1", 1.0)


class SoftFailureConfig(Block):
    """``sigmoid((log d - log distance) / temperature)``: ``distance`` [m]."""

    distance: Positive = described("distance at which the smooth failure indicator is 1/2", "m", 0.5)
    temperature: Positive = described("temperature of the sigmoid in log distance (smaller: sharper)", "1", 0.5)


class OptimizeMonteCarloConfig(Block):
    """The smooth Monte Carlo objective: ``vehicles`` common random numbers flown ``duration_s`` [s]."""

    vehicles: Annotated[int, Field(ge=1, le=1_000_000)] = described(
        "common-random-number vehicles of the smooth Monte Carlo objective",
        "1", 16)
    duration_s: Annotated[float, Field(gt=0, le=3600, allow_inf_nan=False)] = described(
        "flight time of each closed loop of the objective",
        "s", 2.0)
    measure: Literal["log_distance", "soft_failure"] = described(
        "per-vehicle measure: log_distance or soft_failure",
        "n/a", "log_distance")
    seed: Seed = described("seed of the common random numbers", "1", 1)
    soft_failure: SoftFailureConfig = described(
        "the smooth failure indicator of the soft_failure measure",
        "n/a", SoftFailureConfig())
    perturbation: PerturbationConfig = described(
        "the random perturbations of the objective's vehicles",
        "n/a", PerturbationConfig())
    substeps: Annotated[int, Field(ge=1, le=1000)] = described("RK4 steps per control period", "1", 1)

    def montecarlo(self) -> MonteCarloConfig:
        """The rollout settings as a :class:`MonteCarloConfig` (other keys at their defaults)."""
        return MonteCarloConfig(vehicles=self.vehicles, duration_s=self.duration_s, substeps=self.substeps,
                                perturbation=self.perturbation)


class EvaluateConfig(Block):
    """The fresh Monte Carlo re-check of the optimized and the reference design (new seeds): ``vehicles`` per
    design, enough to separate designs whose failure fractions differ by a few percent (at 2000 vehicles the 95 %
    Clopper-Pearson interval of a 15 % failure fraction is about +-1.6 %; the comparison uses Fisher's exact
    test, :func:`mcdesign.monospinner.optimize_report.failure_comparison`); ``perturbation`` defaults to
    ``optimize.montecarlo.perturbation``."""

    enabled: bool = described("re-check the optimized and the reference design with a fresh Monte Carlo", "n/a", True)
    vehicles: Annotated[int, Field(ge=1, le=1_000_000)] = described("vehicles per design of the re-check", "1", 2000)
    duration_s: Annotated[float, Field(gt=0, le=3600, allow_inf_nan=False)] = described(
        "flight time of each closed loop of the re-check",
        "s", 10.0)
    failure_distance: Positive = described(
        "a vehicle fails when its final distance to the reference exceeds this",
        "m", 5.0)
    seed: Seed = described("seed of the re-check's vehicles", "1", 20260)
    perturbation: PerturbationConfig | None = described(
        "perturbations of the re-check (default optimize.montecarlo.perturbation)",
        "n/a", None)


class HeatmapConfig(Block):
    """The Fig. 6 map (``resolution`` [m], or a sweep's ``results`` file) and the Monte Carlo map
    (``montecarlo_resolution`` [m] or ``montecarlo_results``) drawn under the optimizer paths; the other
    variables at the ``best`` or the ``reference`` design (``slice``)."""

    enabled: bool = described("draw the optimizer paths over the saturation and Monte Carlo maps", "n/a", True)
    resolution: Positive = described("grid spacing of the saturation map", "m", 0.005)
    results: str | None = described(
        "a sweep's results file to draw instead of computing the saturation map",
        "n/a", None)
    montecarlo_resolution: Positive = described("grid spacing of the Monte Carlo map", "m", 0.02)
    montecarlo_results: str | None = described(
        "a sweep's results file to draw instead of computing the Monte Carlo map",
        "n/a", None)
    slice: Literal["best", "reference"] = described(
        "the other variables at the best or the reference design",
        "n/a", "best")


class OptimizeConfig(Block):
    """``optimize:`` (:mod:`mcdesign.monospinner.optimize`): the design variables, the objective (``saturation``:
    log10 P(sat) of (46)-(54); ``montecarlo``; ``combined`` with ``weights``), the hover margin and its penalty,
    and Adam's settings (``learning_rate`` in normalized box units, ``iterations``, ``starts``)."""

    variables: Annotated[list[VariableConfig], Field(min_length=1)] = described("the design variables", "n/a")
    objective: Literal["saturation", "montecarlo", "combined"] = described(
        "what is minimized: saturation (log10 P(sat) of (46)-(54)), montecarlo or combined",
        "n/a", "saturation")
    weights: WeightsConfig = described("weights of the combined objective", "n/a", WeightsConfig())
    hover_margin: Annotated[float, Field(gt=0, lt=1)] = described(
        "hover thrust fraction f_bar / max_thrust above which the hover penalty grows",
        "1", 0.9)
    penalty: NonNegative = described("weight of the hover-margin penalty", "1", 100.0)
    fold_margin: NonNegative = described(
        "margin on the smallest singular value of the dimensionless hover Jacobian, away from the fold (0: off)",
        "1", 0.0)
    method: Literal["adam"] = described("the optimizer (optax Adam)", "n/a", "adam")
    learning_rate: Positive = described(
        "Adam's learning rate in normalized box units (the bounds mapped to [0, 1])",
        "1", 0.03)
    iterations: Annotated[int, Field(ge=1, le=1_000_000)] = described("Adam iterations per start", "1", 60)
    starts: Annotated[int, Field(ge=1, le=100_000)] = described(
        "number of starts (random in the bounds unless initial gives them)",
        "1", 8)
    initial: list[list[Number]] = described(
        "given starts, each a list of one value per variable in the variables' units",
        "m, kg or deg", [])
    reference: list[Number] | None = described(
        "the baseline design to compare with, one value per variable in the variables' units",
        "m, kg or deg", None)
    seed: Seed = described("seed of the random starts", "1", 0)
    montecarlo: OptimizeMonteCarloConfig = described(
        "the smooth Monte Carlo objective",
        "n/a", OptimizeMonteCarloConfig())
    evaluate: EvaluateConfig = described("the fresh Monte Carlo re-check of the result", "n/a", EvaluateConfig())
    heatmap: HeatmapConfig = described("the maps drawn under the optimizer paths", "n/a", HeatmapConfig())

    @pydantic.model_validator(mode="after")
    def _check(self):
        labels = [v.label for v in self.variables]
        seen = set()
        for v in self.variables:
            key = (v.kind, v.point, v.axis_index)
            if key in seen or labels.count(v.label) > 1:
                raise config_error("variables", f"variable {v.label!r} is declared twice")
            seen.add(key)
        for v in self.variables:
            if v.kind == "position" and any(w.kind.startswith("arm_") and w.point == v.point for w in self.variables):
                raise config_error("variables", f"point {v.point!r} has both position and arm variables")
        d = len(self.variables)
        if any(len(r) != d for r in self.initial):
            raise config_error("initial", f"must be a list of starts, each a list of {d} numbers")
        if self.reference is not None and len(self.reference) != d:
            raise config_error("reference", f"must be a list of {d} numbers (the baseline design)")
        return self

    def check_points(self, names: tuple[str, ...], field: str = "optimize") -> None:
        """Every variable's ``point`` and ``pivot`` must be a components point (``names``)."""
        pre = f"{field}." if field else ""
        for i, v in enumerate(self.variables):
            if v.point not in names:
                raise config_error(f"{pre}variables[{i}].point",
                                  f"unknown point {v.point!r} (points: {', '.join(names)})")
            if v.pivot is not None and v.pivot not in names:
                raise config_error(f"{pre}variables[{i}].pivot",
                                  f"unknown point {v.pivot!r} (points: {', '.join(names)})")

    @property
    def effective_weights(self) -> tuple[float, float]:
        """``(w_sat, w_mc)``: the configured weights, the unused one 0 for a single objective."""
        ws, wm = float(self.weights.saturation), float(self.weights.montecarlo)
        if self.objective == "saturation":
            wm = 0.0
        elif self.objective == "montecarlo":
            ws = 0.0
        return ws, wm

    @property
    def evaluate_perturbation(self) -> PerturbationConfig:
        return self.evaluate.perturbation if self.evaluate.perturbation is not None else self.montecarlo.perturbation


# ----------------------------------------------------------------------------------------------------------
# the top level
# ----------------------------------------------------------------------------------------------------------

class SimulateConfig(Block):
    """``mcdesign simulate`` (Figs. 8-9): perturbed vehicles per scenario besides the nominal one, their seed
    (default: ``sweep.seed``), and the band (m) around the reference that counts as settled."""

    vehicles: Annotated[int, Field(ge=0, le=10_000)] = described(
        "perturbed vehicles per scenario besides the nominal one",
        "1", 20)
    seed: Seed | None = described(
        "seed of the perturbed vehicles (default sweep.seed)",
        "1", None)
    settle_tol_m: Positive = described("band around the reference that counts as settled", "m", 0.05)


class MonospinnerConfig(Block):
    """A Monospinner config: the vehicle, its noise and controller, and the blocks of the commands that use them
    (``design``/``sweep``/``montecarlo``/``backend`` for the design study, ``optimize`` for the optimizer)."""

    model: Literal["monospinner"] = described("the vehicle model: monospinner", "n/a", "monospinner")
    grid: dict[str, AxisSpec] | None = described(
        "grid axes over any config value, by dotted path (mcdesign.grids)",
        "n/a", None)
    description: str | None = described("free-text description of the config", "n/a", None)
    vehicle: VehicleConfig = described("the vehicle, explicit or from components", "n/a")
    noise: NoiseConfig | None = described("measurement and actuator noise of Section 5.2", "n/a", None)
    control: ControlConfig = described("the discrete LQR controller and estimator", "n/a", ControlConfig())
    design: DesignConfig | None = described("the design grid over one component point (Figs. 6-7)", "n/a", None)
    sweep: SweepConfig = described("what the design study evaluates and how it is chunked", "n/a", SweepConfig())
    montecarlo: MonteCarloConfig = described(
        "the nonlinear Monte Carlo test of Section 5.2.2",
        "n/a", MonteCarloConfig())
    plot: dict[str, Any] | None = described("options of the figures (free-form)", "n/a", None)
    backend: Literal["native", "mjx"] = described(
        "simulation backend of the Monte Carlo: native or mjx",
        "n/a", "native")
    optimize: OptimizeConfig | None = described("gradient-based design optimization", "n/a", None)
    simulate: SimulateConfig = described(
        "closed-loop scenarios of mcdesign simulate (Figs. 8-9)",
        "n/a", SimulateConfig())

    @pydantic.field_validator("design")
    @classmethod
    def _design_point(cls, v, info):
        veh = info.data.get("vehicle")
        if v is not None and veh is not None and veh.components is not None and v.vary not in veh.components.names:
            raise config_error("vary", f"unknown point {v.vary!r} (points: {', '.join(veh.components.names)})")
        return v

    @pydantic.field_validator("optimize")
    @classmethod
    def _optimize_points(cls, v, info):
        veh = info.data.get("vehicle")
        if v is not None and veh is not None and veh.components is not None:
            v.check_points(veh.components.names, "")
        return v
