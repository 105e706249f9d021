"""Quadrotor thrust-direction tracking (Fritsch, "Fast Tracking Control for the Thrust Direction of a Quadrotor
Helicopter") behind the engine seam: the closed loops and the tracking scenario that
:func:`mcdesign.engine.rollout` runs.

Two closed loops are offered:

``continuous``
    the paper's setting: the control law is evaluated at every RK4 stage, expressed as a closed-loop "plant"
    (:class:`ContinuousClosedLoop`) whose parameters carry the controller's (:class:`ClosedLoopParams`); the
    engine's controller sends nothing (:class:`NoCommand`). Used to check the paper's continuous-time claims (V
    (15) non-increasing, identical error trajectories for every reference, almost global convergence).
``sampled``
    the deployable form: :class:`~mcdesign.quadrotor.controller.ThrustDirectionController` samples the state
    every ``dt`` and holds the torque (zero-order hold), integrating Omega (14) by forward Euler.

Frames and units: inertial north-east-down; ``R_BI`` maps inertial to body coordinates; angles in rad (config
keys ending in ``_deg`` excepted), times in s, torques in N m. Fixed initial errors (z_dB(0), omega_tilde(0),
Omega(0)) become explicit initial states (``x0`` of the engine); random starts (attitudes uniform on SO(3),
error rates uniform in a ball) are the scenario's ``initial_state``.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any, NamedTuple, Union

import jax
import jax.numpy as jnp

from ..rotations import rot_z, rotation_about_axis, rotation_to_direction, uniform_rotation
from . import controller as td
from .plant import QuadrotorAttitude, QuadrotorParams
from .schema import InitialError, MonteCarlo, QuadrotorConfig, Sweep

__all__ = ["ClosedLoopParams", "ContinuousClosedLoop", "NoCommand", "Loop", "TrackingScenario", "error_attitude",
           "error_starts", "build_loop", "build_scenario"]


class ClosedLoopParams(NamedTuple):
    """The parameters of the continuous closed loop: the vehicle and the controller's."""

    plant: QuadrotorParams
    ctrl: td.ThrustDirectionGains


# ----------------------------------------------------------------------------------------------------------
# Closed loops behind the engine seam
# ----------------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class ContinuousClosedLoop:
    """Plant (6)-(7) with the control law (10), (23) inside the vector field; state ``{R, w, Omega, t}``,
    parameters :class:`ClosedLoopParams`; ``perturb`` perturbs the vehicle only.

    The state keeps the time ``t`` (s, ``t_dot = 1``) because nothing else can supply it where it is needed: the
    law needs the reference z_dI at the time of each RK4 stage (``t_k``, ``t_k + h/2``, ``t_k + h``), while the
    engine calls ``dynamics(params, x, u)`` without a time and holds ``u`` over the control period; it hands
    out the time only at control instants (to the controller, ``step_stats`` and ``record``). A reference held
    at ``t_k`` would make the loop a sampled one. The diagnostics (:meth:`Loop.diagnostics`) evaluate the law at
    this clock too, so a record holds exactly the torque the integration used; it equals the engine's
    ``t = k dt`` up to rounding (RK4 sums dt in floating point).
    """

    plant: QuadrotorAttitude
    controller: td.ThrustDirectionController
    reference: Any

    def law(self, params: ClosedLoopParams, x, t):
        return td.control_law(x["R"], x["w"], x["Omega"], self.reference(t), params.ctrl,
                              self.controller.integral, self.controller.k_fn)

    def dynamics(self, params: ClosedLoopParams, x, u):
        out = self.law(params, x, x["t"])
        dx = self.plant.dynamics(params.plant, x, out["tau"])
        om = out["wt"][2] if self.controller.integral else jnp.zeros(())
        return {"t": jnp.ones(()), "R": dx["R"], "w": dx["w"], "Omega": om}

    def actuate(self, params, command, key):
        return command

    def measure(self, params, x, key):
        return x

    def perturb(self, params: ClosedLoopParams, key) -> ClosedLoopParams:
        return params._replace(plant=self.plant.perturb(params.plant, key))


@dataclass(frozen=True)
class NoCommand:
    """The engine controller of the continuous loop: the law lives in the plant, nothing is sent."""

    def init(self, params, y0, ref0):
        return jnp.zeros(())

    def step(self, params, state, y, ref, t):
        return state, jnp.zeros(())


EngineParams = Union[ClosedLoopParams, QuadrotorParams]
"""The engine's plant parameters: the closed loop's (continuous) or the vehicle's (sampled)."""


@dataclass(frozen=True)
class Loop:
    """One closed loop (mode ``continuous`` or ``sampled``) of plant, controller and reference z_dI(t)."""

    mode: str
    plant: QuadrotorAttitude
    controller: td.ThrustDirectionController
    reference: Any

    def unperturbed(self) -> Loop:
        """This loop with the perturbation sizes of its plant at zero: what a program that never perturbs the vehicle
        is keyed by (the sizes are static fields that such a trace does not read)."""
        plant = dataclasses.replace(self.plant, inertia_rel=0.0, axis_tilt_deg=0.0, dist_z=0.0, dist_xy=0.0)
        return dataclasses.replace(self, plant=plant)

    def engine(self):
        """``(plant, controller)`` as the engine sees them."""
        if self.mode == "continuous":
            return ContinuousClosedLoop(self.plant, self.controller, self.reference), NoCommand()
        return self.plant, self.controller

    def params(self, plant_params: QuadrotorParams, ctrl_params: td.ThrustDirectionGains):
        """(engine plant params, engine controller params); the continuous loop's controller has none."""
        if self.mode == "continuous":
            return ClosedLoopParams(plant_params, ctrl_params), None
        return plant_params, ctrl_params

    def vehicle(self, eparams: EngineParams) -> QuadrotorParams:
        """The plant parameters inside the engine's plant parameters."""
        return eparams.plant if isinstance(eparams, ClosedLoopParams) else eparams

    def initial_state(self, R0, wt0, Omega0=0.0):
        """The engine state at t = 0 from R_BI(0), the error rates omega_tilde(0) (rad/s) and Omega(0) (rad,
        kept by the continuous loop; the sampled controller starts its integrator at 0): the body rates are
        omega_tilde(0) + omega_dB(0)."""
        ref0 = self.reference(jnp.zeros(()))
        w0 = wt0 + R0 @ jnp.cross(ref0["z"], ref0["zd"])
        if self.mode == "continuous":
            return {"t": jnp.zeros(()), "R": R0, "w": w0, "Omega": jnp.asarray(Omega0, dtype=float)}
        return {"R": R0, "w": w0}

    def diagnostics(self, eparams, x, command, t):
        """Error state, torques, phi and the bounds (12) at the state ``x`` at time ``t`` (sampled: from the
        command computed there; continuous: the law at the loop's clock ``x["t"]``, see
        :class:`ContinuousClosedLoop`)."""
        if self.mode == "continuous":
            out = ContinuousClosedLoop(self.plant, self.controller, self.reference).law(eparams, x, x["t"])
            d = {k: out[k] for k in ("zdB", "wt", "Omega", "tau_tilde", "tau")}
            d["bounds"] = jnp.stack([eparams.ctrl.tau_xy, eparams.ctrl.tau_z])
        else:
            d = {k: command[k] for k in ("zdB", "wt", "Omega", "tau_tilde", "tau", "bounds")}
        d["phi"] = jnp.arctan2(jnp.linalg.norm(d["zdB"][:2]), d["zdB"][2])
        return d


# ----------------------------------------------------------------------------------------------------------
# Initial conditions and the scenario
# ----------------------------------------------------------------------------------------------------------


def error_attitude(err: InitialError, ref0) -> jax.Array:
    """R_BI(0) with R_BI(0) z_dI(0) = z_dB(0) at ``err.phi0_deg`` from e_z (exact at 180 deg), turned by
    ``err.yaw_deg`` about z_d."""
    phi, beta = math.radians(err.phi0_deg), math.radians(err.azimuth_deg)
    s, c = (0.0, -1.0) if err.phi0_deg == 180.0 else (math.sin(phi), math.cos(phi))
    n = jnp.array([-math.sin(beta), math.cos(beta), 0.0])
    A = rotation_about_axis(n, s, c)  # e_z -> z_dB0, exact at phi0 = 180 deg
    turn = rot_z(math.radians(err.yaw_deg)).T  # the active rotation by yaw about e_z (rot_z is passive, (20))
    return A @ turn @ rotation_to_direction(ref0["z"]).T


def error_starts(loop: Loop, errors, Omega0: float = 0.0) -> dict:
    """Stacked starts ``{"R", "wt", "Omega"}`` of several initial errors for the reference of ``loop`` (the
    engine states are made from them inside the compiled rollout, :meth:`Loop.initial_state`)."""
    ref0 = loop.reference(jnp.zeros(()))
    return {"R": jnp.stack([error_attitude(e, ref0) for e in errors]),
            "wt": jnp.asarray([e.wt0 for e in errors], dtype=float),
            "Omega": jnp.full((len(errors),), float(Omega0))}


@dataclass(frozen=True)
class TrackingScenario:
    """The engine scenario: a loop, a horizon, convergence when phi < ``tol_deg``. Without explicit initial
    states a lane starts from an attitude uniform on SO(3) (Haar) and error rates uniform in the ball of
    radius ``rate_max`` (rad/s), Omega(0) = 0. ``record_kind = "energy"`` keeps only phi, V (15), |tau~_xy|
    and |tau~_z| (continuous loop)."""

    loop: Loop
    dt: float = 0.002
    n_steps: int = 2000
    substeps: int = 1
    record_every: int = 5
    tol_deg: float = 1.0
    rate_limit: float = 1e3
    rate_max: float = 3.0
    record_kind: str = "full"

    def initial_state(self, plant_params, key):
        k1, k2, k3 = jax.random.split(key, 3)
        R0 = uniform_rotation(k1)
        d = jax.random.normal(k2, (3,))
        wt0 = self.rate_max * jax.random.uniform(k3, ()) ** (1.0 / 3.0) * d / jnp.linalg.norm(d)
        return self.loop.initial_state(R0, wt0)

    def reference(self, t):
        return self.loop.reference(t)

    def step_stats(self, plant_params, x, command, u, t):
        d = self.loop.diagnostics(plant_params, x, command, t)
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

    def record(self, plant_params, x, command, t):
        d = self.loop.diagnostics(plant_params, x, command, t)
        if self.record_kind == "energy":
            if self.loop.mode != "continuous":
                raise ValueError("record_kind='energy' needs the continuous loop (V needs the controller params)")
            pp = plant_params.plant
            V = td.energy(d["zdB"], d["Omega"], d["wt"], pp.J, pp.tau_dist[2], plant_params.ctrl,
                          self.loop.controller.integral)
            return {"t": t, "phi": d["phi"], "V": V, "tt_xy": jnp.linalg.norm(d["tau_tilde"][:2]),
                    "tt_z": jnp.abs(d["tau_tilde"][2])}
        return {"t": t, "phi": d["phi"], "zdB": d["zdB"], "wt": d["wt"], "Omega": d["Omega"], "tau": d["tau"],
                "tau_tilde": d["tau_tilde"], "z_I": x["R"][2, :]}


# ----------------------------------------------------------------------------------------------------------
# Building and running
# ----------------------------------------------------------------------------------------------------------


def build_loop(config: QuadrotorConfig, reference, mode: str | None = None,
               batch: MonteCarlo | Sweep | None = None) -> Loop:
    """The loop of a config; ``batch`` (its ``montecarlo`` or ``sweep`` block) sets the plant's perturbation
    magnitudes (none without it)."""
    plant = QuadrotorAttitude() if batch is None else QuadrotorAttitude(
        inertia_rel=batch.inertia_rel, axis_tilt_deg=batch.axis_tilt_deg, dist_z=batch.resolved_disturbance_z,
        dist_xy=batch.disturbance_xy)
    return Loop(mode or config.simulation.loop, plant, td.ThrustDirectionController(config.integral), reference)


def build_scenario(config: QuadrotorConfig, loop: Loop, horizon: float | None = None,
                   record_every: int | None = None, rate_max: float = 3.0) -> TrackingScenario:
    """The scenario of ``config.simulation`` over ``horizon`` (s; default the simulation's), rounded down to
    whole record periods (at least one)."""
    sim = config.simulation
    every = record_every or sim.record_every
    n = int(round((horizon or sim.horizon) / sim.dt))
    n = max(every, n - n % every)
    return TrackingScenario(loop, dt=sim.dt, n_steps=n, substeps=sim.substeps, record_every=every,
                            tol_deg=sim.tol_deg, rate_max=rate_max)

