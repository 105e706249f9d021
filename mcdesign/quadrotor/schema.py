"""The typed config of the quadrotor thrust-direction study (``model: quadrotor_fritsch``).

The classes mirror the YAML keys one to one (see ``configs/quadrotor_*.yaml``). The defaults of the
``parameters`` block are the packaged parameter set ``mcdesign/data/quadrotor_fritsch.yaml`` (the paper, Fritsch,
"Fast Tracking Control for the Thrust Direction of a Quadrotor Helicopter", gives no numbers); every other
default is written once, here. Units: angles in deg where the key ends in ``_deg``, else rad; rates rad/s;
torques N m; inertias kg m^2; times s.

Checks beyond the types: the paper's constraints on the gains (:func:`~mcdesign.quadrotor.controller.
check_constraints`: (13), (17), (20), (32), (35)) for the configured gains and for every cell of a sweep, the
yaw disturbance of a Monte Carlo within the bound ``b`` of (13), horizons of at least one record period.
Validate with ``mcdesign.config.validate_config(QuadrotorConfig, data)``.
"""

from __future__ import annotations

import math
from importlib import resources
from typing import Annotated, Literal, NamedTuple, Union

import numpy as np
import pydantic
import yaml
from pydantic import BeforeValidator, Field, ValidationInfo, field_validator, model_validator

from ..config import ConfigError, ConfigModel
from ..grids import AxisSpec
from . import controller as td

__all__ = ["QuadrotorConfig", "Parameters", "TorqueBounds", "Simulation", "SetPointReference", "ConeReference",
           "LissajousReference", "Reference", "InitialError", "SetPointScenario", "ConeScenario",
           "LissajousScenario", "ErrorIdentity", "Scenarios", "MonteCarlo", "SweepAxis", "Sweep", "SweepParam",
           "SWEEP_PARAMS", "DEFAULT_PARAMETERS", "cell_gains"]

DEFAULT_PARAMETERS: dict = yaml.safe_load(
    resources.files("mcdesign").joinpath("data/quadrotor_fritsch.yaml").read_text())
_D = DEFAULT_PARAMETERS


class SweepParam(NamedTuple):
    """A controller parameter a sweep axis can vary: its key in the gains pytree, the factor from config units
    to pytree units, and the coordinate's units and long name."""

    key: str
    factor: float
    units: str
    long_name: str


SWEEP_PARAMS: dict[str, SweepParam] = {
    "c_phi": SweepParam("c_phi", 1.0, "N m/rad", "spring gain c_phi (17)"),
    "delta_phi": SweepParam("delta_phi", 1.0, "N m s", "damping delta_phi = d_perp (32), (33)"),
    "v_max": SweepParam("v_max", 1.0, "rad/s", "largest tilt rate v_max of the switching curve (37)"),
    "v_phi": SweepParam("v_phi", 1.0, "rad/s", "ramp rate v_phi of the damping (36)"),
    "r_phi": SweepParam("r_phi", 1.0, "1", "switching-curve ratio r_phi (35)"),
    "c_Omega": SweepParam("c_Omega", 1.0, "N m/rad", "integral spring gain c_Omega (20)"),
    "d_z": SweepParam("d_z", 1.0, "N m s", "yaw damping d_z"),
    "k": SweepParam("k", 1.0, "1", "constant k of the input transformation (10)"),
    "tau_xy": SweepParam("tau_xy", 1.0, "N m", "roll/pitch torque bound tau_xy (12)"),
    "tau_z": SweepParam("tau_z", 1.0, "N m", "yaw torque bound tau_z (12)"),
    "phi_l_deg": SweepParam("phi_l", math.pi / 180, "degree", "lower region boundary phi_l (1)"),
    "phi_u_deg": SweepParam("phi_u", math.pi / 180, "degree", "upper region boundary phi_u (1)"),
    "delta_phi_deg": SweepParam("dphi", math.pi / 180, "degree", "interpolation width Delta phi (32)"),
}

# a gains-pytree key as the config names it (for the errors of check_constraints)
_CONFIG_NAME = {**{p.key: name for name, p in SWEEP_PARAMS.items()}, "J1_hat": "inertia",
                "tau_xy": "torque_bounds.xy", "tau_z": "torque_bounds.z"}


def _as_tuple(n: int):
    def check(v):
        if isinstance(v, list):
            if len(v) != n:
                raise ValueError(f"must be a list of {n} numbers, got {v!r}")
            return tuple(v)
        return v

    return BeforeValidator(check)


Num = Annotated[float, Field(allow_inf_nan=False)]
PosNum = Annotated[float, Field(gt=0, allow_inf_nan=False)]
Horizon = Annotated[float, Field(gt=0, le=3600, allow_inf_nan=False)]  # s: at most an hour of flight
NonNegNum = Annotated[float, Field(ge=0, allow_inf_nan=False)]
Vec3 = Annotated[tuple[Num, Num, Num], _as_tuple(3)]
Loop = Literal["continuous", "sampled"]


# ----------------------------------------------------------------------------------------------------------
# parameters
# ----------------------------------------------------------------------------------------------------------

class TorqueBounds(ConfigModel):
    """The bounds (12) on tau_tilde (N m)."""

    xy: PosNum = float(_D["torque_bounds"]["xy"])
    z: PosNum = float(_D["torque_bounds"]["z"])


class Parameters(ConfigModel):
    """Vehicle inertia and controller gains (keys of ``mcdesign/data/quadrotor_fritsch.yaml``)."""

    inertia: Annotated[tuple[PosNum, PosNum, PosNum], _as_tuple(3)] = tuple(float(v) for v in _D["inertia"])
    """The principal moments (J1, J1, J2), kg m^2."""
    torque_bounds: TorqueBounds = TorqueBounds()
    phi_l_deg: Num = float(_D["phi_l_deg"])
    phi_u_deg: Num = float(_D["phi_u_deg"])
    delta_phi_deg: Num = float(_D["delta_phi_deg"])
    c_phi: Num = float(_D["c_phi"])
    delta_phi: Num = float(_D["delta_phi"])
    v_max: Num = float(_D["v_max"])
    v_phi: Num = float(_D["v_phi"])
    r_phi: Num = float(_D["r_phi"])
    c_Omega: Num = float(_D["c_Omega"])
    Omega_bar: Num = float(_D["Omega_bar"])
    disturbance_bound_b: Num = float(_D["disturbance_bound_b"])
    d_z: Num = float(_D["d_z"])
    k: Num = float(_D["k"])

    @model_validator(mode="after")
    def _paper_constraints(self):
        J1, J1b, J2 = self.inertia
        if J1 != J1b:
            raise ConfigError("inertia", f"must be (J1, J1, J2), the paper's symmetric vehicle; got "
                                         f"{list(self.inertia)}")
        if J2 > 2 * J1:
            raise ConfigError("inertia", f"J2 <= 2 J1 holds for every rigid body; got {list(self.inertia)}")
        for name, msg in td.check_constraints(td.controller_params(self.to_dict(), np.asarray),
                                              self.disturbance_bound_b):
            raise ConfigError(_CONFIG_NAME.get(name, name), msg)
        return self

    def gains(self) -> dict:
        """The controller pytree (:func:`~mcdesign.quadrotor.controller.controller_params`)."""
        return td.controller_params(self.to_dict())


def cell_gains(gains: dict, values: dict):
    """``gains`` with the sweep parameters ``values`` (config name -> value in config units) set."""
    p = dict(gains)
    for name, v in values.items():
        sp = SWEEP_PARAMS[name]
        p[sp.key] = v * sp.factor
    return p


# ----------------------------------------------------------------------------------------------------------
# simulation, references, initial errors
# ----------------------------------------------------------------------------------------------------------

class Simulation(ConfigModel):
    """Integration and judging of every closed loop. ``loop``: ``continuous`` (the paper's setting: the law
    evaluated at every RK4 stage) or ``sampled`` (zero-order hold at ``dt``)."""

    loop: Loop = "continuous"
    dt: Annotated[float, Field(gt=0, le=0.05, allow_inf_nan=False)] = 0.002  # s, control period
    substeps: Annotated[int, Field(ge=1)] = 1  # RK4 steps per control period
    horizon: Horizon = 4.0  # s
    record_every: Annotated[int, Field(ge=1)] = 5  # control steps per recorded sample
    tol_deg: Annotated[float, Field(gt=0, le=90, allow_inf_nan=False)] = 1.0  # converged: phi < tol

    @model_validator(mode="after")
    def _record_period(self):
        if int(round(self.horizon / self.dt)) < self.record_every:
            raise ConfigError("horizon", "shorter than one record period")
        return self


class SetPointReference(ConfigModel):
    """A constant desired direction z_dI (north-east-down; hover is (0, 0, 1)), normalized."""

    type: Literal["setpoint"] = "setpoint"
    z: Vec3 = (0.0, 0.0, 1.0)

    @field_validator("z")
    @classmethod
    def _nonzero(cls, z):
        if math.sqrt(sum(e * e for e in z)) < 1e-9:
            raise ValueError("must be a nonzero vector of three numbers")
        return z

    def build(self) -> td.SetPoint:
        return td.SetPoint(self.z)


class ConeReference(ConfigModel):
    """z_d sweeping a cone of half angle ``half_angle_deg`` about e_z at ``rate`` rad/s from ``phase`` rad."""

    type: Literal["cone"] = "cone"
    half_angle_deg: Annotated[float, Field(ge=0, le=180, allow_inf_nan=False)] = 30.0
    rate: Num = 3.0
    phase: Num = 0.0

    def build(self) -> td.Cone:
        return td.Cone(self.half_angle_deg, self.rate, self.phase)


class LissajousReference(ConfigModel):
    """z_d = p / |p|, p = (ax sin(wx t + phase), ay sin(wy t), 1) (wx, wy in rad/s)."""

    type: Literal["lissajous"] = "lissajous"
    ax: Num = 0.6
    ay: Num = 0.4
    wx: Num = 2.0
    wy: Num = 3.0
    phase: Num = 0.5

    def build(self) -> td.Lissajous:
        return td.Lissajous(self.ax, self.ay, self.wx, self.wy, self.phase)


_REFERENCES = {"setpoint": SetPointReference, "cone": ConeReference, "lissajous": LissajousReference}


class _ReferenceType(pydantic.BaseModel):
    """The ``type`` key of a reference block (the other keys are checked by the chosen class)."""

    model_config = pydantic.ConfigDict(extra="ignore", strict=True)
    type: Literal["setpoint", "cone", "lissajous"]


def _pick_reference(v):
    """A reference block validated by the class its ``type`` names (errors name the block's own keys)."""
    if isinstance(v, (SetPointReference, ConeReference, LissajousReference)):
        return v
    kind = _ReferenceType.model_validate(v).type
    return _REFERENCES[kind].model_validate(v)


Reference = Annotated[Union[SetPointReference, ConeReference, LissajousReference], BeforeValidator(_pick_reference)]


class InitialError(ConfigModel):
    """A given initial error: z_dB(0) at the angle ``phi0_deg`` from e_z (azimuth ``azimuth_deg`` about e_z),
    error rates ``wt0`` = omega_tilde_B(0) (rad/s), and a rotation ``yaw_deg`` about z_d, which the error does
    not see. ``phi0_deg = 180`` gives z_dB(0) = -e_z exactly."""

    phi0_deg: Annotated[float, Field(ge=0, le=180, allow_inf_nan=False)] = 170.0
    azimuth_deg: Num = 30.0
    wt0: Vec3 = (0.0, 0.0, 0.0)
    yaw_deg: Num = 0.0


class SetPointScenario(InitialError):
    reference: Reference = SetPointReference()


class ConeScenario(InitialError):
    reference: Reference = ConeReference()


class LissajousScenario(InitialError):
    reference: Reference = LissajousReference()


class ErrorIdentity(InitialError):
    """The common initial error of the error-identity check (run against every reference)."""

    phi0_deg: Annotated[float, Field(ge=0, le=180, allow_inf_nan=False)] = 120.0
    azimuth_deg: Num = -40.0
    wt0: Vec3 = (1.0, -2.0, 3.0)


class Scenarios(ConfigModel):
    """The fixed-start scenarios of ``simulate``: one per reference, and the error-identity start."""

    setpoint: SetPointScenario = SetPointScenario()
    cone: ConeScenario = ConeScenario()
    lissajous: LissajousScenario = LissajousScenario()
    error_identity: ErrorIdentity = ErrorIdentity()


# ----------------------------------------------------------------------------------------------------------
# Monte Carlo and sweep
# ----------------------------------------------------------------------------------------------------------

class _Batch(ConfigModel):
    """A batch of perturbed vehicles from random starts: attitudes uniform on SO(3), error rates uniform in the
    ball of radius ``rate_max``. ``disturbance_z`` (tau_hat_z ~ U(-dz, dz)) defaults to the bound
    ``parameters.disturbance_bound_b``, ``horizon`` to ``simulation.horizon``; the validated config holds the
    resolved numbers."""

    loop: Loop = "continuous"
    rate_max: NonNegNum = 3.0  # rad/s
    inertia_rel: Annotated[float, Field(ge=0, le=0.9, allow_inf_nan=False)] = 0.0
    axis_tilt_deg: Annotated[float, Field(ge=0, le=90, allow_inf_nan=False)] = 0.0
    disturbance_z: NonNegNum | None = None  # N m
    disturbance_xy: NonNegNum = 0.0  # N m
    reference: Reference = SetPointReference()
    horizon: Horizon | None = None  # s

    def resolved(self, info: ValidationInfo):
        """This block with the inherited defaults filled in and checked against the other blocks."""
        params, sim = info.data.get("parameters"), info.data.get("simulation")
        if params is None or sim is None:  # already reported
            return self
        b = params.disturbance_bound_b
        out = self.model_copy(update={"disturbance_z": b if self.disturbance_z is None else self.disturbance_z,
                                      "horizon": sim.horizon if self.horizon is None else self.horizon})
        if out.disturbance_z > b:
            raise ConfigError("disturbance_z", f"must be <= disturbance_bound_b = {b} (13)")
        if int(round(out.horizon / sim.dt)) < sim.record_every:
            raise ConfigError("horizon", "shorter than one record period")
        return out


class MonteCarlo(_Batch):
    """The random-start Monte Carlo of ``simulate`` (the paper's almost-global-convergence claim)."""

    n: Annotated[int, Field(ge=1)] = 500


def _distinct_numbers(v: list) -> list:
    if len(set(v)) != len(v):
        raise ValueError("values must be distinct")
    return v


class SweepAxis(ConfigModel):
    """One grid axis: a controller parameter (config name and units) and its values."""

    param: Literal[tuple(SWEEP_PARAMS)]  # type: ignore[valid-type]
    values: Annotated[list[Num], Field(min_length=1)]

    @field_validator("values")
    @classmethod
    def _distinct(cls, v):
        return _distinct_numbers(v)


class Sweep(_Batch):
    """The design study: a grid over ``x.param`` x ``y.param``, per cell a Monte Carlo of ``n_vehicles``
    perturbed vehicles. ``record_cell``: the (x, y) values of the cell whose closed loops ``--record`` keeps
    (default: the first cell)."""

    x: SweepAxis
    y: SweepAxis
    n_vehicles: Annotated[int, Field(ge=1)] = 32
    chunk_cells: Annotated[int, Field(ge=1)] = 4
    loop: Loop = "sampled"
    inertia_rel: Annotated[float, Field(ge=0, le=0.9, allow_inf_nan=False)] = 0.2
    percentiles: Annotated[list[Annotated[float, Field(ge=0, le=100)]], Field(min_length=1)] = [50.0, 90.0]
    out_name: Annotated[str, Field(min_length=1, pattern=r"^[^/\\]+$")] = "quadrotor_sweep"
    record_cell: Annotated[tuple[Num, Num], _as_tuple(2)] | None = None

    @field_validator("percentiles")
    @classmethod
    def _distinct(cls, v):
        return _distinct_numbers(v)

    @model_validator(mode="after")
    def _axes(self):
        if self.x.param == self.y.param:
            raise ConfigError("y.param", "must differ from sweep.x.param")
        if self.record_cell is not None:
            for ax, v in zip(("x", "y"), self.record_cell):
                if v not in getattr(self, ax).values:
                    raise ConfigError("record_cell", f"{v} is not one of sweep.{ax}.values")
        return self


# ----------------------------------------------------------------------------------------------------------
# the whole config
# ----------------------------------------------------------------------------------------------------------

class QuadrotorConfig(ConfigModel):
    """A ``model: quadrotor_fritsch`` config: scenarios (``simulate``) and the design sweep (``sweep``)."""

    model: Literal["quadrotor_fritsch"]
    grid: dict[str, AxisSpec] | None = None  # sweeps over any config value (mcdesign.grids)
    seed: Annotated[int, Field(ge=0)] = 0
    integral: bool = True  # integral action (14), (20); False drops E_Omega and E_tau_hat
    parameters: Parameters = Parameters()
    simulation: Simulation = Simulation()
    scenarios: Scenarios = Scenarios()
    montecarlo: MonteCarlo = Field(default_factory=MonteCarlo, validate_default=True)
    sweep: Sweep | None = None

    @field_validator("montecarlo")
    @classmethod
    def _montecarlo(cls, mc: MonteCarlo, info: ValidationInfo):
        return mc.resolved(info)

    @field_validator("sweep")
    @classmethod
    def _sweep(cls, sw: Sweep | None, info: ValidationInfo):
        if sw is None:
            return None
        sw = sw.resolved(info)
        params = info.data.get("parameters")
        if params is not None:  # every cell must satisfy the paper's constraints
            gains, b = td.controller_params(params.to_dict(), np.asarray), params.disturbance_bound_b
            for xv in sw.x.values:
                for yv in sw.y.values:
                    bad = td.check_constraints(cell_gains(gains, {sw.x.param: xv, sw.y.param: yv}), b)
                    if bad:
                        raise ConfigError("x.values", f"cell {sw.x.param}={xv}, {sw.y.param}={yv}: {bad[0][1]}")
        return sw
