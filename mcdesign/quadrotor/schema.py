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
from typing import Annotated, Literal, NamedTuple, Union, get_args

import jax.numpy as jnp
import numpy as np
import pydantic
import yaml
from pydantic import BeforeValidator, Field, ValidationInfo, field_validator, model_validator

from ..config import ConfigError, ConfigModel, Seed, described
from ..grids import AxisSpec
from . import controller as td
from .plant import QuadrotorParams, nominal_params

__all__ = ["QuadrotorConfig", "Parameters", "TorqueBounds", "Simulation", "SetPointReference", "ConeReference",
           "LissajousReference", "Reference", "InitialError", "SetPointScenario", "ConeScenario",
           "LissajousScenario", "ErrorIdentity", "Scenarios", "MonteCarlo", "SweepAxis", "Sweep", "SweepParam",
           "SweepParamName", "SWEEP_PARAMS", "DEFAULT_PARAMETERS", "cell_gains"]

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


SweepParamName = Literal["c_phi", "delta_phi", "v_max", "v_phi", "r_phi", "c_Omega", "d_z", "k", "tau_xy", "tau_z",
                         "phi_l_deg", "phi_u_deg", "delta_phi_deg"]
"""The config name of a sweepable controller parameter: the keys of :data:`SWEEP_PARAMS`, in order."""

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
if tuple(SWEEP_PARAMS) != get_args(SweepParamName):
    raise ImportError("SweepParamName must list the keys of SWEEP_PARAMS, in order")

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

    xy: PosNum = described("roll/pitch torque bound tau_xy of (12)", "N m", float(_D["torque_bounds"]["xy"]))
    z: PosNum = described("yaw torque bound tau_z of (12)", "N m", float(_D["torque_bounds"]["z"]))


class Parameters(ConfigModel):
    """Vehicle inertia and controller gains (keys of ``mcdesign/data/quadrotor_fritsch.yaml``)."""

    inertia: Annotated[tuple[PosNum, PosNum, PosNum], _as_tuple(3)] = described(
        "principal moments (J1, J1, J2) of the symmetric vehicle, body frame B",
        "kg m^2", tuple(float(v) for v in _D["inertia"]))
    """The principal moments (J1, J1, J2), kg m^2."""
    torque_bounds: TorqueBounds = described("the torque bounds (12)", "n/a", TorqueBounds())
    phi_l_deg: Num = described("lower region boundary phi_l of (1)", "deg", float(_D["phi_l_deg"]))
    phi_u_deg: Num = described("upper region boundary phi_u of (1)", "deg", float(_D["phi_u_deg"]))
    delta_phi_deg: Num = described("interpolation width Delta phi of (32)", "deg", float(_D["delta_phi_deg"]))
    c_phi: Num = described("spring gain c_phi of (17)", "N m/rad", float(_D["c_phi"]))
    delta_phi: Num = described("damping delta_phi = d_perp of (32), (33)", "N m s", float(_D["delta_phi"]))
    v_max: Num = described("largest tilt rate v_max of the switching curve (37)", "rad/s", float(_D["v_max"]))
    v_phi: Num = described("ramp rate v_phi of the damping (36)", "rad/s", float(_D["v_phi"]))
    r_phi: Num = described("switching-curve ratio r_phi of (35), 0 < r_phi < 1", "1", float(_D["r_phi"]))
    c_Omega: Num = described("integral spring gain c_Omega of (20)", "N m/rad", float(_D["c_Omega"]))
    Omega_bar: Num = described("integral state bound Omega_bar of (20)", "rad", float(_D["Omega_bar"]))
    disturbance_bound_b: Num = described(
        "bound b of (13) on the yaw disturbance torque",
        "N m", float(_D["disturbance_bound_b"]))
    d_z: Num = described("yaw damping d_z", "N m s", float(_D["d_z"]))
    k: Num = described("constant k of the input transformation (10)", "1", float(_D["k"]))

    @model_validator(mode="after")
    def _paper_constraints(self):
        J1, J1b, J2 = self.inertia
        if J1 != J1b:
            raise ConfigError("inertia", f"must be (J1, J1, J2), the paper's symmetric vehicle; got "
                                         f"{list(self.inertia)}")
        if J2 > 2 * J1:
            raise ConfigError("inertia", f"J2 <= 2 J1 holds for every rigid body; got {list(self.inertia)}")
        for name, msg in td.check_constraints(self.gains(np.asarray), self.disturbance_bound_b):
            raise ConfigError(_CONFIG_NAME.get(name, name), msg)
        return self

    def gains(self, array=jnp.asarray) -> td.ThrustDirectionGains:
        """The controller's parameters: ``inertia`` (J1, J1, J2) kg m^2, ``torque_bounds`` N m, angles ``*_deg``
        converted to rad, gains. ``array=np.asarray`` gives numpy leaves (config validation must not start a JAX
        backend)."""
        J = np.diag(np.asarray(self.inertia, dtype=float))
        f = lambda v: array(float(v))  # noqa: E731
        return td.ThrustDirectionGains(
            J_hat=array(J), J1_hat=f(J[0, 0]), tau_xy=f(self.torque_bounds.xy), tau_z=f(self.torque_bounds.z),
            phi_l=f(np.deg2rad(self.phi_l_deg)), phi_u=f(np.deg2rad(self.phi_u_deg)),
            dphi=f(np.deg2rad(self.delta_phi_deg)), c_phi=f(self.c_phi), delta_phi=f(self.delta_phi),
            v_max=f(self.v_max), v_phi=f(self.v_phi), r_phi=f(self.r_phi), c_Omega=f(self.c_Omega),
            Omega_bar=f(self.Omega_bar), d_z=f(self.d_z), k=f(self.k))

    def plant_params(self) -> QuadrotorParams:
        """The nominal vehicle of the plant (:func:`~mcdesign.quadrotor.plant.nominal_params`)."""
        return nominal_params(self.inertia)


def cell_gains(gains: td.ThrustDirectionGains, values: dict[str, td.ScalarLeaf]) -> td.ThrustDirectionGains:
    """``gains`` with the sweep parameters ``values`` (config name -> value in config units) set."""
    leaves = gains._asdict()
    leaves.update({SWEEP_PARAMS[name].key: v * SWEEP_PARAMS[name].factor for name, v in values.items()})
    return td.ThrustDirectionGains(**leaves)


def _renamed(data, renames: dict[str, str]):
    """Refuse the keys of a block that carry another name now (``docs/results.md``), naming the key to use."""
    if isinstance(data, dict):
        for old, new in renames.items():
            if old in data:
                raise ConfigError(old, f"is named {new} (docs/results.md)")
    return data


# ----------------------------------------------------------------------------------------------------------
# simulation, references, initial errors
# ----------------------------------------------------------------------------------------------------------

class Simulation(ConfigModel):
    """Integration and judging of every closed loop. ``loop``: ``continuous`` (the paper's setting: the law
    evaluated at every RK4 stage) or ``sampled`` (zero-order hold at ``dt``)."""

    loop: Loop = described(
        "control loop: continuous (law evaluated at every RK4 stage) or sampled (zero-order hold at "
        "simulation.dt)",
        "n/a", "continuous")
    dt: Annotated[float, Field(gt=0, le=0.05, allow_inf_nan=False)] = described("control period", "s", 0.002)
    substeps: Annotated[int, Field(ge=1)] = described("RK4 steps per control period", "1", 1)
    horizon: Horizon = described("flight time of each scenario", "s", 4.0)
    record_every: Annotated[int, Field(ge=1)] = described("control steps per recorded sample", "1", 5)
    tol_deg: Annotated[float, Field(gt=0, le=90, allow_inf_nan=False)] = described(
        "a loop has converged when the tilt error phi is below this",
        "deg", 1.0)

    @model_validator(mode="after")
    def _record_period(self):
        if int(round(self.horizon / self.dt)) < self.record_every:
            raise ConfigError("horizon", "shorter than one record period")
        return self


class SetPointReference(ConfigModel):
    """A constant desired direction z_dI (north-east-down; hover is (0, 0, 1)), normalized."""

    type: Literal["setpoint"] = described("reference kind: setpoint", "n/a", "setpoint")
    z: Vec3 = described(
        "constant desired direction z_dI, inertial frame I (north-east-down; hover is (0, 0, 1)), normalized",
        "1", (0.0, 0.0, 1.0))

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

    type: Literal["cone"] = described("reference kind: cone", "n/a", "cone")
    half_angle_deg: Annotated[float, Field(ge=0, le=180, allow_inf_nan=False)] = described(
        "half angle of the cone about e_z",
        "deg", 30.0)
    rate: Num = described("angular rate of z_d about e_z", "rad/s", 3.0)
    phase: Num = described("initial phase of z_d on the cone", "rad", 0.0)

    def build(self) -> td.Cone:
        return td.Cone(self.half_angle_deg, self.rate, self.phase)


class LissajousReference(ConfigModel):
    """z_d = p / |p|, p = (ax sin(wx t + phase), ay sin(wy t), 1) (wx, wy in rad/s)."""

    type: Literal["lissajous"] = described("reference kind: lissajous", "n/a", "lissajous")
    ax: Num = described("amplitude ax of p = (ax sin(wx t + phase), ay sin(wy t), 1), z_d = p / |p|", "1", 0.6)
    ay: Num = described("amplitude ay of p", "1", 0.4)
    wx: Num = described("frequency wx of p", "rad/s", 2.0)
    wy: Num = described("frequency wy of p", "rad/s", 3.0)
    phase: Num = described("phase of the x component of p", "rad", 0.5)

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

    phi0_deg: Annotated[float, Field(ge=0, le=180, allow_inf_nan=False)] = described(
        "initial angle of z_dB from e_z",
        "deg", 170.0)
    azimuth_deg: Num = described("azimuth of the initial error about e_z", "deg", 30.0)
    wt0: Vec3 = described("initial error rates omega_tilde_B(0), body frame B", "rad/s", (0.0, 0.0, 0.0))
    yaw_deg: Num = described("rotation about z_d, which the error does not see", "deg", 0.0)


class SetPointScenario(InitialError):
    reference: Reference = described("the reference of this scenario", "n/a", SetPointReference())


class ConeScenario(InitialError):
    reference: Reference = described("the reference of this scenario", "n/a", ConeReference())


class LissajousScenario(InitialError):
    reference: Reference = described("the reference of this scenario", "n/a", LissajousReference())


class ErrorIdentity(InitialError):
    """The common initial error of the error-identity check (run against every reference)."""

    phi0_deg: Annotated[float, Field(ge=0, le=180, allow_inf_nan=False)] = described(
        "initial angle of z_dB from e_z",
        "deg", 120.0)
    azimuth_deg: Num = described("azimuth of the initial error about e_z", "deg", -40.0)
    wt0: Vec3 = described("initial error rates omega_tilde_B(0), body frame B", "rad/s", (1.0, -2.0, 3.0))


class Scenarios(ConfigModel):
    """The fixed-start scenarios of ``simulate``: one per reference, and the error-identity start."""

    setpoint: SetPointScenario = described("the set-point scenario", "n/a", SetPointScenario())
    cone: ConeScenario = described("the cone scenario", "n/a", ConeScenario())
    lissajous: LissajousScenario = described("the Lissajous scenario", "n/a", LissajousScenario())
    error_identity: ErrorIdentity = described(
        "the common initial error of the error-identity check",
        "n/a", ErrorIdentity())


# ----------------------------------------------------------------------------------------------------------
# Monte Carlo and sweep
# ----------------------------------------------------------------------------------------------------------

class _Batch(ConfigModel):
    """A batch of perturbed vehicles from random starts: attitudes uniform on SO(3), error rates uniform in the
    ball of radius ``rate_max``. ``disturbance_z`` (tau_hat_z ~ U(-dz, dz)) defaults to the bound
    ``parameters.disturbance_bound_b``, ``horizon`` to ``simulation.horizon``; the validated config holds the
    resolved numbers."""

    loop: Loop = described(
        "control loop: continuous (law evaluated at every RK4 stage) or sampled (zero-order hold at "
        "simulation.dt)",
        "n/a", "continuous")
    rate_max: NonNegNum = described("radius of the ball of initial error rates omega_tilde_B(0)", "rad/s", 3.0)
    inertia_rel: Annotated[float, Field(ge=0, le=0.9, allow_inf_nan=False)] = described(
        "relative spread of the inertia the vehicle has versus the one the controller assumes",
        "1", 0.0)
    axis_tilt_deg: Annotated[float, Field(ge=0, le=90, allow_inf_nan=False)] = described(
        "tilt of the vehicle's principal axes from the assumed ones",
        "deg", 0.0)
    disturbance_z: NonNegNum | None = described(
        "half-range of the yaw disturbance torque tau_hat_z ~ U(-dz, dz) (default parameters.disturbance_bound_b)",
        "N m", None)
    disturbance_xy: NonNegNum = described("half-range of the roll/pitch disturbance torques", "N m", 0.0)
    reference: Reference = described("the desired thrust direction z_d the vehicles track", "n/a", SetPointReference())
    horizon: Horizon | None = described("flight time of each closed loop (default simulation.horizon)", "s", None)

    @property
    def resolved_disturbance_z(self) -> float:
        """``disturbance_z`` of a validated config (N m): the configured half-range, else
        ``parameters.disturbance_bound_b``."""
        if self.disturbance_z is None:
            raise ConfigError("disturbance_z", "not resolved: validate the block as part of a QuadrotorConfig")
        return self.disturbance_z

    @property
    def resolved_horizon(self) -> float:
        """``horizon`` of a validated config (s): the configured flight time, else ``simulation.horizon``."""
        if self.horizon is None:
            raise ConfigError("horizon", "not resolved: validate the block as part of a QuadrotorConfig")
        return self.horizon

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
    """The random-start Monte Carlo of ``simulate`` (the paper's almost-global-convergence claim): ``vehicles``
    random-start vehicles, keys from ``seed``."""

    vehicles: Annotated[int, Field(ge=1)] = described("number of random-start vehicles", "1", 500)
    seed: Seed = described("seed of the random starts and perturbations of simulate's Monte Carlo", "1", 0)

    @model_validator(mode="before")
    @classmethod
    def _renamed_keys(cls, data):
        return _renamed(data, {"n": "montecarlo.vehicles"})


def _distinct_numbers(v: list) -> list:
    if len(set(v)) != len(v):
        raise ValueError("values must be distinct")
    return v


class SweepAxis(ConfigModel):
    """One grid axis: a controller parameter (config name and units) and its values."""

    param: SweepParamName = described("the controller parameter the axis varies (its config name)", "n/a")
    values: Annotated[list[Num], Field(min_length=1)] = described(
        "the parameter's values, in its config units (SWEEP_PARAMS: N m/rad, N m s, rad/s, N m, deg or 1)",
        "as param")

    @field_validator("values")
    @classmethod
    def _distinct(cls, v):
        return _distinct_numbers(v)


class Sweep(_Batch):
    """The design study: a grid over ``x.param`` x ``y.param``, per cell a Monte Carlo of ``vehicles``
    perturbed vehicles, keys from ``seed`` and the global cell index. ``record_cell``: the (x, y) values of the
    cell whose closed loops ``--record`` keeps (default: the first cell)."""

    x: SweepAxis = described("the grid's x axis", "n/a")
    y: SweepAxis = described("the grid's y axis", "n/a")
    vehicles: Annotated[int, Field(ge=1)] = described("perturbed vehicles per cell", "1", 32)
    seed: Seed = described("seed of the sweep's vehicle keys (random starts and perturbations)", "1", 0)
    chunk_cells: Annotated[int, Field(ge=1)] = described("cells per compiled call", "1", 4)
    loop: Loop = described(
        "control loop: continuous (law evaluated at every RK4 stage) or sampled (zero-order hold at "
        "simulation.dt)",
        "n/a", "sampled")
    inertia_rel: Annotated[float, Field(ge=0, le=0.9, allow_inf_nan=False)] = described(
        "relative spread of the inertia the vehicle has versus the one the controller assumes",
        "1", 0.2)
    percentiles: Annotated[list[Annotated[float, Field(ge=0, le=100)]], Field(min_length=1)] = described(
        "percentiles of the per-cell convergence times that the results keep",
        "%", [50.0, 90.0])
    out_name: Annotated[str, Field(min_length=1, pattern=r"^[^/\\]+$")] = described(
        "file-name stem of the sweep's figures",
        "n/a", "quadrotor_sweep")
    record_cell: Annotated[tuple[Num, Num], _as_tuple(2)] | None = described(
        "(x, y) values of the cell whose closed loops --record keeps (default the first cell)",
        "as the axes", None)

    @field_validator("percentiles")
    @classmethod
    def _distinct(cls, v):
        return _distinct_numbers(v)

    @model_validator(mode="before")
    @classmethod
    def _renamed_keys(cls, data):
        return _renamed(data, {"n_vehicles": "sweep.vehicles"})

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

    model: Literal["quadrotor_fritsch"] = described("the vehicle model: quadrotor_fritsch", "n/a")
    grid: dict[str, AxisSpec] | None = described(
        "grid axes over any config value, by dotted path (mcdesign.grids)",
        "n/a", None)
    integral: bool = described("integral action (14), (20); false drops E_Omega and E_tau_hat", "n/a", True)
    parameters: Parameters = described("vehicle inertia and controller gains", "n/a", Parameters())
    simulation: Simulation = described("integration and judging of every closed loop", "n/a", Simulation())
    scenarios: Scenarios = described("the fixed-start scenarios of simulate", "n/a", Scenarios())
    montecarlo: MonteCarlo = described(
        "the random-start Monte Carlo of simulate",
        "n/a", default_factory=MonteCarlo, validate_default=True)
    sweep: Sweep | None = described("the design study over two controller parameters", "n/a", None)

    @model_validator(mode="before")
    @classmethod
    def _renamed_keys(cls, data):
        return _renamed(data, {"seed": "sweep.seed (the sweep's vehicles) and montecarlo.seed (simulate's Monte "
                                       "Carlo)"})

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
            gains, b = params.gains(np.asarray), params.disturbance_bound_b
            for xv in sw.x.values:
                for yv in sw.y.values:
                    bad = td.check_constraints(cell_gains(gains, {sw.x.param: xv, sw.y.param: yv}), b)
                    if bad:
                        raise ConfigError("x.values", f"cell {sw.x.param}={xv}, {sw.y.param}={yv}: {bad[0][1]}")
        return sw
