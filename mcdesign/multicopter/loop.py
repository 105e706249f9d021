"""The multicopter behind the engine seam: the nonlinear plant (1)-(8) + per-rotor motors (42), the nominal
discrete LQG controller (49)-(50), the hover scenario, perturbations, and the Monte Carlo stage of the study.

Closed loop at the control rate (zero-order hold, ``substeps`` RK4 steps per period), as the Monospinner's
(:mod:`mcdesign.monospinner.loop`):

* measurement (47)-(48): the inertial state in the nominal C/L coordinates (the L frame's turn only moves the
  yaw, which is measured only where the hover does not spin and the L frame stands still), deviations from the
  equilibrium, plus Gaussian noise; the position relative to the reference ``s_ref^E``;
* estimator (49) fed the command the controller sent (after clipping); control (50) ``u = -K_d x_hat``; the plant
  receives ``f_com,i = clip(f_bar_i + u_i + w_act,i, 0, f_max,i)`` on every working rotor (failed rotors get 0);
* perturbations (uniform, relative half-ranges): mass, the principal moments of I_B (the largest capped at the
  sum of the others), each drag coefficient, and per rotor a thrust-coefficient error ``1 + e_i``: the rotor
  makes ``(1 + e_i)`` times the thrust it is commanded, at the speed ``sqrt(f / ((1 + e_i) kappa_f))``;
* failure: the final distance to the reference exceeds ``failure_distance``, or the lane diverged.

Rotor failure in flight (:class:`FailureInFlightPlant`, :class:`SwitchedLQGController`,
:class:`FailureInFlightScenario`): the vehicle starts in the healthy hover (every rotor working, the healthy
design's equilibrium and gains); from the control instant ``t_fail`` on, the rotors of the failed set produce no
thrust and no reaction torque and their propellers stop relative to the body (the model's failed rotor,
:mod:`mcdesign.multicopter.vehicle`; their motor states follow the command 0 through (42) and act on nothing);
until the control instant ``t_detect >= t_fail`` the healthy controller keeps commanding every rotor (the failed
rotors' commands have no effect), from ``t_detect`` on the failed set's relaxed-hover design controls: its
equilibrium, C frame, gains and measurement coordinates. Its estimator (49) starts at ``t_detect`` as every
estimator starts a flight (:meth:`LQGController.init`): at the measured deviation from its equilibrium in its
C/L coordinates, with zero velocity deviation and zero previous input. The position reference stays the same
point of E. The perturbed vehicle is one vehicle: the failure changes only which rotors work. The body rate is
continuous through the failure: the stopped propellers' angular momentum relative to the body is dropped, not
passed to the body.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ..engine import monte_carlo, vehicle_keys
from ..rotations import inv3, quat_to_rotmat
from ..sweeps import Stage
from .analyze import design_of
from .dynamics import DEFAULT_OPTIONS, ModelOptions, cl_to_inertial, inertial_dynamics, inertial_to_cl
from .linear import StateLayout
from .saturation import discrete_controller, measurement_std
from .vehicle import MulticopterParams, effective_inertia

__all__ = ["PlantParams", "ControllerParams", "MulticopterPlant", "LQGController", "HoverScenario",
           "Perturbation", "nominal_closed_loop", "FailureInFlightParams", "SwitchedControllerParams",
           "FailureInFlightPlant", "SwitchedLQGController", "FailureInFlightScenario", "failure_in_flight_closed_loop",
           "control_instant", "montecarlo_stage"]


class PlantParams(NamedTuple):
    vehicle: MulticopterParams
    R_CB: jax.Array  # nominal C frame
    x_bar: jax.Array  # (n,) nominal equilibrium in the StateLayout order (s, v, attitude, rates, f)
    meas_std: jax.Array  # (m,)
    act_std: jax.Array  # ()
    thrust_gain: jax.Array  # (N,) 1 + thrust-coefficient error
    inertia_inv: jax.Array  # (3, 3) I_eff^-1


class ControllerParams(NamedTuple):
    A_d: jax.Array
    B_d: jax.Array
    C_d: jax.Array
    K_d: jax.Array
    K_f: jax.Array
    f_bar: jax.Array  # (N,)
    max_thrust: jax.Array  # (N,)
    active: jax.Array  # (N,)
    s_bar_C: jax.Array


@dataclasses.dataclass(frozen=True)
class Perturbation:
    """Relative half-ranges of the uniform perturbations (see the module docstring)."""

    mass: float = 0.05
    inertia: float = 0.03
    drag: float = 0.2
    thrust_coefficient: float = 0.05

    def apply(self, v: MulticopterParams, key):
        dt = v.inertia_B.dtype
        k1, k2, k3, k4 = jax.random.split(key, 4)
        u = lambda k, shape, a: 1.0 + a * jax.random.uniform(k, shape, dt, -1.0, 1.0)  # noqa: E731
        lam, Q = jnp.linalg.eigh(v.inertia_B)
        lam = jnp.sort(lam * u(k1, (3,), self.inertia))
        lam = lam.at[2].set(jnp.minimum(lam[2], lam[0] + lam[1]))
        inertia = (Q * lam) @ Q.T
        gain = u(k4, v.active.shape, self.thrust_coefficient)
        v = v._replace(mass=v.mass * u(k2, (), self.mass), drag_B=v.drag_B * u(k3, (3,), self.drag),
                       inertia_B=0.5 * (inertia + inertia.T), thrust_coefficient=v.thrust_coefficient * gain)
        return v, gain


@dataclasses.dataclass(frozen=True)
class MulticopterPlant:
    """Plant (1)-(8) + motors (42); state: the inertial (13 + N)-vector of :mod:`mcdesign.multicopter.dynamics`."""

    layout: StateLayout
    opts: ModelOptions = DEFAULT_OPTIONS
    perturbation: Perturbation = Perturbation()
    noise: bool = True

    def dynamics(self, params: PlantParams, x, u):
        return inertial_dynamics(params.vehicle, x, u, self.opts, params.inertia_inv)

    def actuate(self, params: PlantParams, command, key):
        N = self.layout.n_rotors
        w = params.act_std * jax.random.normal(key, (N,), command.dtype) if self.noise else 0.0
        v = params.vehicle
        return v.active * jnp.clip(params.thrust_gain * (command + w), 0.0, v.max_thrust)

    def measure(self, params: PlantParams, x, key):
        L = self.layout
        cl = inertial_to_cl(x, params.R_CB, jnp.zeros((), x.dtype))
        full = jnp.concatenate([cl[0:12], cl[12:]])  # (32) order + thrusts
        order = np.array(L.body[:6] + L.attitude + (9, 10, 11) + tuple(range(12, 12 + L.n_rotors)))
        state = full[order]  # the StateLayout order
        m = len(L.measured)
        noise = params.meas_std * jax.random.normal(key, (m,), x.dtype) if self.noise else jnp.zeros(m, x.dtype)
        rest = state[np.array(L.measured[3:])] - params.x_bar[np.array(L.measured[3:])]
        return {"s_C": state[0:3] + noise[0:3], "rest": rest + noise[3:],
                "R_CE": params.R_CB @ quat_to_rotmat(x[6:10]).T}

    def perturb(self, params: PlantParams, key):
        v, gain = self.perturbation.apply(params.vehicle, key)
        return params._replace(vehicle=v, thrust_gain=gain, inertia_inv=inv3(effective_inertia(v)))


@dataclasses.dataclass(frozen=True)
class LQGController:
    """Steady-state Kalman filter (49) + discrete LQR (50). State ``(x_hat (n), u_prev (N))``."""

    def _z(self, p: ControllerParams, y, ref):
        ds = y["s_C"] - y["R_CE"] @ jnp.asarray(ref, y["s_C"].dtype) - p.s_bar_C
        return jnp.concatenate([ds, y["rest"]])

    def init(self, p: ControllerParams, y0, ref0):
        z = self._z(p, y0, ref0)
        return (p.C_d.T @ z, jnp.zeros(p.f_bar.shape, z.dtype))

    def step(self, p: ControllerParams, state, y, ref, t):
        x_hat, u_prev = state
        z = self._z(p, y, ref)
        pred = p.A_d @ x_hat + p.B_d @ u_prev
        x_hat = pred + p.K_f @ (z - p.C_d @ pred)
        u = -p.K_d @ x_hat
        f_com = p.active * jnp.clip(p.f_bar + u, 0.0, p.max_thrust)
        return (x_hat, f_com - p.f_bar), p.active * (p.f_bar + u)


@dataclasses.dataclass(frozen=True)
class HoverScenario:
    """Hover at the nominal relaxed hover for ``n_steps`` control steps of ``dt`` [s]; a vehicle fails when its
    final distance to the origin exceeds ``failure_distance`` [m]."""

    dt: float = 2e-3
    n_steps: int = 2500
    substeps: int = 1
    record_every: int = 10
    failure_distance: float = 5.0
    omega_bar: float = 0.0  # rad/s, only to build the initial state

    def initial_state(self, params: PlantParams, key):
        v = params.vehicle
        N = v.active.shape[0]
        dt = params.x_bar.dtype
        xb = params.x_bar
        nb = xb.shape[0] - N
        rates = xb[nb - 3:nb]
        cl = jnp.concatenate([xb[0:6], jnp.zeros(3, dt), rates, xb[nb:]])
        return cl_to_inertial(cl, params.R_CB, jnp.zeros((), dt))

    def reference(self, t):
        return jnp.zeros(3)

    def step_stats(self, params: PlantParams, x, command, u, t):
        v = params.vehicle
        sat = jnp.any((v.active > 0) & ((u >= v.max_thrust) | (u <= 0)))
        return {"saturated": sat.astype(x.dtype)}

    def final_stats(self, params: PlantParams, x, ref):
        dist = jnp.linalg.norm(x[0:3] - ref)
        return {"failed": ~(dist <= self.failure_distance), "distance": dist}

    def diverged(self, params: PlantParams, x):
        return (jnp.linalg.norm(x[0:3]) > 1e4) | (jnp.linalg.norm(x[10:13]) > 1e4)

    def record(self, params: PlantParams, x, command, t):
        return {"s_E": x[0:3], "omega_B": x[10:13], "f": x[13:], "f_com": command}


@functools.partial(jax.jit, static_argnums=(0,))
def nominal_closed_loop(layout: StateLayout, d, noise: dict, control: dict):
    """Plant and controller parameters of a :class:`mcdesign.multicopter.analysis.NominalDesign` (jitted)."""
    v = d.params
    dtype = d.lin.A_c.dtype
    meas = measurement_std(layout, noise["measurement"], dtype)
    dc = discrete_controller(layout, d.lin.A_c, d.lin.B_c, 1.0 / control["rate_hz"], control["lqr_costs"], meas,
                             noise["actuator"], noise["extra_rate_process_noise"])
    eq = d.eq
    x_bar = jnp.concatenate([eq.x[np.array(layout.body)], eq.f])
    pp = PlantParams(v, eq.R_CB, x_bar, meas, jnp.asarray(noise["actuator"], dtype), jnp.ones_like(v.active),
                     inv3(effective_inertia(v)))
    cp = ControllerParams(dc.A_d, dc.B_d, dc.C_d, dc.K_d, dc.K_f, eq.f, v.max_thrust, v.active, eq.s_C)
    return pp, cp, dc.ok


class FailureInFlightParams(NamedTuple):
    """Plant parameters of a failure in flight: the healthy and the failed-set designs' :class:`PlantParams` (the
    same physical vehicle: their vehicles differ only in ``active``), and the failure instant ``fail_time`` [s]."""

    healthy: PlantParams
    failed: PlantParams
    fail_time: jax.Array


class SwitchedControllerParams(NamedTuple):
    """Controller parameters of a failure in flight: the healthy and the failed-set designs'
    :class:`ControllerParams` and the switching instant ``detect_time`` [s]."""

    healthy: ControllerParams
    failed: ControllerParams
    detect_time: jax.Array


def _after(t, instant, dt: float):
    """``t >= instant`` for control instants ``t`` and ``instant`` (multiples of ``dt`` [s]), robust to rounding."""
    return t >= instant - 0.5 * dt


@dataclasses.dataclass(frozen=True)
class FailureInFlightPlant:
    """Plant (1)-(8) + motors (42) whose failed set stops at ``fail_time`` (see the module docstring).

    ``healthy`` and ``failed`` are the :class:`MulticopterPlant` of the two designs (their layouts; the same model
    options, perturbation and noise switch); ``dt`` [s] is the control period. The command is
    ``{"f": thrusts (N,), "t": its control instant}``; the input ``{"f": thrusts, "failed": bool}`` carries
    whether the failed set has failed. The measurement holds both designs' measurements (47)-(48), with the noise
    of the same key: the controller reads one of them per step.
    """

    healthy: MulticopterPlant
    failed: MulticopterPlant
    dt: float

    def _vehicle(self, params: FailureInFlightParams, failed):
        pick = lambda a, b: jnp.where(failed, a, b)  # noqa: E731
        return (jax.tree.map(pick, params.failed.vehicle, params.healthy.vehicle),
                pick(params.failed.inertia_inv, params.healthy.inertia_inv))

    def dynamics(self, params: FailureInFlightParams, x, u):
        v, inertia_inv = self._vehicle(params, u["failed"])
        x_dot = inertial_dynamics(v, x, u["f"], self.healthy.opts, inertia_inv)
        motors = jnp.where(v.active > 0, x_dot[13:], -x[13:] / v.motor_time_constant)
        return jnp.concatenate([x_dot[:13], motors])

    def actuate(self, params: FailureInFlightParams, command, key):
        failed = _after(command["t"], params.fail_time, self.dt)
        f = jnp.where(failed, self.failed.actuate(params.failed, command["f"], key),
                      self.healthy.actuate(params.healthy, command["f"], key))
        return {"f": f, "failed": failed}

    def measure(self, params: FailureInFlightParams, x, key):
        return {"healthy": self.healthy.measure(params.healthy, x, key),
                "failed": self.failed.measure(params.failed, x, key)}

    def perturb(self, params: FailureInFlightParams, key):
        healthy = self.healthy.perturb(params.healthy, key)
        v = healthy.vehicle._replace(active=params.failed.vehicle.active)
        failed = params.failed._replace(vehicle=v, thrust_gain=healthy.thrust_gain,
                                        inertia_inv=inv3(effective_inertia(v)))
        return params._replace(healthy=healthy, failed=failed)


@dataclasses.dataclass(frozen=True)
class SwitchedLQGController:
    """The healthy design's :class:`LQGController` until ``detect_time``, the failed set's from then on (its
    estimator started at ``detect_time`` by :meth:`LQGController.init` from that step's measurement); ``dt`` [s]
    is the control period. State: both designs' ``(x_hat, u_prev)``, each frozen while the other controls."""

    dt: float

    def init(self, p: SwitchedControllerParams, y0, ref0):
        lqg = LQGController()
        return lqg.init(p.healthy, y0["healthy"], ref0), lqg.init(p.failed, y0["failed"], ref0)

    def step(self, p: SwitchedControllerParams, state, y, ref, t):
        lqg = LQGController()
        healthy, failed = state
        detected = _after(t, p.detect_time, self.dt)
        switching = detected & ~_after(t, p.detect_time + self.dt, self.dt)
        restart = lqg.init(p.failed, y["failed"], ref)
        failed_from = jax.tree.map(lambda a, b: jnp.where(switching, a, b), restart, failed)
        healthy_new, f_healthy = lqg.step(p.healthy, healthy, y["healthy"], ref, t)
        failed_new, f_failed = lqg.step(p.failed, failed_from, y["failed"], ref, t)
        keep = lambda flag, new, old: jax.tree.map(lambda a, b: jnp.where(flag, a, b), new, old)  # noqa: E731
        state = (keep(~detected, healthy_new, healthy), keep(detected, failed_new, failed))
        return state, {"f": jnp.where(detected, f_failed, f_healthy), "t": jnp.asarray(t, f_healthy.dtype)}


@dataclasses.dataclass(frozen=True)
class FailureInFlightScenario:
    """The :class:`HoverScenario` ``hover`` (its period, steps and failure test) started in the healthy hover of
    a :class:`FailureInFlightPlant`."""

    hover: HoverScenario = HoverScenario()

    @property
    def dt(self) -> float:
        return self.hover.dt

    @property
    def n_steps(self) -> int:
        return self.hover.n_steps

    @property
    def substeps(self) -> int:
        return self.hover.substeps

    @property
    def record_every(self) -> int:
        return self.hover.record_every

    def initial_state(self, params: FailureInFlightParams, key):
        return self.hover.initial_state(params.healthy, key)

    def reference(self, t):
        return self.hover.reference(t)

    def step_stats(self, params: FailureInFlightParams, x, command, u, t):
        active = jnp.where(u["failed"], params.failed.vehicle.active, params.healthy.vehicle.active)
        f_max = params.healthy.vehicle.max_thrust
        sat = jnp.any((active > 0) & ((u["f"] >= f_max) | (u["f"] <= 0)))
        return {"saturated": sat.astype(x.dtype)}

    def final_stats(self, params: FailureInFlightParams, x, ref):
        return self.hover.final_stats(params.healthy, x, ref)

    def diverged(self, params: FailureInFlightParams, x):
        return self.hover.diverged(params.healthy, x)

    def record(self, params: FailureInFlightParams, x, command, t):
        return self.hover.record(params.healthy, x, command["f"], t)


def control_instant(time_s: float, dt: float) -> float:
    """The first control instant (a multiple of ``dt`` [s]) at or after ``time_s`` [s]."""
    return math.ceil(round(time_s / dt, 9)) * dt


def failure_in_flight_closed_loop(healthy: tuple, failed: tuple, noise: dict, control: dict, fail_time: float,
                                  detect_time: float):
    """Plant and controller parameters of a failure in flight from the ``(layout, NominalDesign)`` pairs of the
    healthy vehicle and of the failed set (:func:`nominal_closed_loop` of each), the failure and switching
    instants ``fail_time <= detect_time`` [s]; ``ok``: both designs' controllers exist."""
    pp_h, cp_h, ok_h = nominal_closed_loop(*healthy, noise, control)
    pp_f, cp_f, ok_f = nominal_closed_loop(*failed, noise, control)
    dtype = pp_h.x_bar.dtype
    pp = FailureInFlightParams(pp_h, pp_f, jnp.asarray(fail_time, dtype))
    cp = SwitchedControllerParams(cp_h, cp_f, jnp.asarray(detect_time, dtype))
    return pp, cp, ok_h & ok_f


@functools.lru_cache(maxsize=16)
def _program(plant, scen):
    ctrl = SwitchedLQGController(scen.dt) if isinstance(plant, FailureInFlightPlant) else LQGController()

    def run(pp, cp, keys):
        res = monte_carlo(plant, ctrl, scen, pp, cp, keys)
        dist = res.final_stats["distance"]
        return {"failures": jnp.sum(res.failed).astype(jnp.int32),
                "median_final_distance": jnp.nanmedian(jnp.where(res.finite, dist, jnp.inf)),
                "saturated_fraction": jnp.mean(res.step_stats["saturated"]) / scen.n_steps}

    return jax.jit(run)


def montecarlo_stage(study):
    """The Monte Carlo :class:`~mcdesign.sweeps.Stage` of a :class:`~mcdesign.multicopter.study.MulticopterStudy`
    (its one cell, where the design has a hover and is controllable), and ``record(n)``."""
    cfg = study.config
    mc = cfg.montecarlo
    dt = 1.0 / cfg.control.rate_hz
    n_steps = max(10, int(round(mc.duration_s / dt)) // 10 * 10)
    pert = Perturbation(**{k: float(v) for k, v in mc.perturbation})
    noise = {"measurement": jnp.asarray(np.asarray(cfg.noise.measurement, np.float64)),
             "actuator": float(cfg.noise.actuator), "extra_rate_process_noise": float(cfg.noise.extra_rate_process_noise)}
    control = {"rate_hz": float(cfg.control.rate_hz), "lqr_costs": cfg.control.costs()}
    in_flight = mc.fails_in_flight
    hover = HoverScenario(dt=dt, n_steps=n_steps, substeps=mc.substeps, failure_distance=mc.failure_distance)
    scen: HoverScenario | FailureInFlightScenario = FailureInFlightScenario(hover) if in_flight else hover

    def closed_loop():
        p, h, d, keep = study.design
        opts = cfg.vehicle.model_options()
        layout = StateLayout(p.active.shape[0], keep)
        plant = MulticopterPlant(layout, opts, pert, mc.noise)
        if not in_flight:
            pp, cp, ok = nominal_closed_loop(layout, d, noise, control)
            return plant, pp, cp, bool(ok)
        healthy = cfg.model_copy(update={"vehicle": cfg.vehicle.model_copy(update={"failed_rotors": []})})
        p_h, h_h, d_h, keep_h = design_of(healthy)
        layout_h = StateLayout(p.active.shape[0], keep_h)
        at, delay = mc.failure.at_s, mc.failure.detection_delay_s
        pp, cp, ok = failure_in_flight_closed_loop((layout_h, d_h), (layout, d), noise, control,
                                                   control_instant(at, dt), control_instant(at + delay, dt))
        plant = FailureInFlightPlant(MulticopterPlant(layout_h, opts, pert, mc.noise), plant, dt)
        return plant, pp, cp, bool(ok) and bool(h_h.ok) and bool(d_h.controllable)

    def compute(cells, done):
        plant, pp, cp, ok = closed_loop()
        keys = vehicle_keys(study.seed, jnp.asarray(cells[:1]), mc.vehicles)[0]
        out = jax.tree.map(np.asarray, _program(plant, scen)(pp, cp, keys))
        if not ok:
            out = {k: np.full_like(np.asarray(v, float), np.nan) for k, v in out.items()}
        return {k: np.repeat(np.asarray(v)[None], len(cells), axis=0) for k, v in out.items()}

    def select(done):
        return np.flatnonzero(done["hover_ok"] & done["controllable"])

    def record(n: int) -> dict:
        plant, pp, cp, _ = closed_loop()
        keys = vehicle_keys(study.seed, jnp.arange(1), n)[0]  # the first n of the sweep's own vehicles (cell 0)
        ctrl = SwitchedLQGController(dt) if in_flight else LQGController()
        res = jax.jit(lambda pp, cp, k: monte_carlo(plant, ctrl, scen, pp, cp, k, record=True))(pp, cp, keys)
        tr = jax.tree.map(np.asarray, res.trajectory)
        return {"t": np.arange(tr["f"].shape[1]) * scen.dt * scen.record_every, **tr,
                "failed": np.asarray(res.failed), "cell": np.int64(0)}

    stage = Stage("montecarlo", f"Monte Carlo ({mc.vehicles} vehicles x {n_steps} steps)", 1, compute,
                  select=select)
    return stage, record
