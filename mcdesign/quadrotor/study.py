"""Quadrotor thrust-direction tracking (Fritsch, "Fast Tracking Control for the Thrust Direction of a Quadrotor
Helicopter") in the Monte Carlo engine: closed loops, scenarios, :func:`simulate` and the design sweep
(:class:`QuadrotorStudy`, run by :func:`mcdesign.sweeps.run_sweep`).

Two closed loops are offered, both run by :func:`mcdesign.engine.rollout`:

``continuous``
    the paper's setting: the control law is evaluated at every RK4 stage, expressed as a closed-loop "plant"
    (:class:`ContinuousClosedLoop`) whose parameters carry the controller's; the engine's controller sends
    nothing (:class:`NoCommand`). Used to check the paper's continuous-time claims (V (15) non-increasing,
    identical error trajectories for every reference, almost global convergence).
``sampled``
    the deployable form: :class:`~mcdesign.quadrotor.controller.ThrustDirectionController` samples the state
    every ``dt`` and holds the torque (zero-order hold), integrating Omega (14) by forward Euler.

Frames and units: inertial north-east-down; ``R_BI`` maps inertial to body coordinates; angles in rad (config
keys ending in ``_deg`` excepted), times in s, torques in N m. Fixed initial errors (z_dB(0), omega_tilde(0),
Omega(0)) become explicit initial states (``x0`` of the engine); random starts (attitudes uniform on SO(3),
error rates uniform in a ball) are the scenario's ``initial_state``.
"""

from __future__ import annotations

import functools
import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import xarray as xr

from ..config import ConfigError
from ..engine import monte_carlo, rollout, vehicle_keys
from ..metrics import last_exit_time, to_jsonable
from ..rotations import rotation_about_axis, rotation_to_direction, uniform_rotation
from ..sweeps import Axis, Grid, Stage, check_limit, check_memory, shard
from . import controller as td
from .plant import QuadrotorAttitude, nominal_params
from .plots import plot_identity, plot_montecarlo, plot_setpoint, plot_sweep, plot_tracking
from .schema import SWEEP_PARAMS, InitialError, QuadrotorConfig, cell_gains

__all__ = ["ContinuousClosedLoop", "NoCommand", "Loop", "TrackingScenario", "error_attitude", "error_starts",
           "build_loop", "build_scenario", "run_fixed", "run_batch", "simulate", "QuadrotorStudy", "sweep_study"]


# ----------------------------------------------------------------------------------------------------------
# Closed loops behind the engine seam
# ----------------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class ContinuousClosedLoop:
    """Plant (6)-(7) with the control law (10), (23) inside the vector field; state ``{R, w, Omega, t}``,
    parameters ``{"plant": ..., "ctrl": ...}``; ``perturb`` perturbs the vehicle only.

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

    def law(self, params, x, t):
        return td.control_law(x["R"], x["w"], x["Omega"], self.reference(t), params["ctrl"],
                              self.controller.integral, self.controller.k_fn)

    def dynamics(self, params, x, u):
        out = self.law(params, x, x["t"])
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
    """One closed loop (mode ``continuous`` or ``sampled``) of plant, controller and reference z_dI(t)."""

    mode: str
    plant: QuadrotorAttitude
    controller: td.ThrustDirectionController
    reference: Any

    def engine(self):
        """``(plant, controller)`` as the engine sees them."""
        if self.mode == "continuous":
            return ContinuousClosedLoop(self.plant, self.controller, self.reference), NoCommand()
        return self.plant, self.controller

    def params(self, plant_params, ctrl_params):
        """(engine plant params, engine controller params)."""
        if self.mode == "continuous":
            return {"plant": plant_params, "ctrl": ctrl_params}, {}
        return plant_params, ctrl_params

    def vehicle(self, eparams):
        """The plant parameters inside the engine's plant parameters."""
        return eparams["plant"] if self.mode == "continuous" else eparams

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


def error_attitude(err: InitialError, ref0) -> jax.Array:
    """R_BI(0) with R_BI(0) z_dI(0) = z_dB(0) at ``err.phi0_deg`` from e_z (exact at 180 deg), turned by
    ``err.yaw_deg`` about z_d."""
    phi, beta = math.radians(err.phi0_deg), math.radians(err.azimuth_deg)
    s, c = (0.0, -1.0) if err.phi0_deg == 180.0 else (math.sin(phi), math.cos(phi))
    n = jnp.array([-math.sin(beta), math.cos(beta), 0.0])
    A = rotation_about_axis(n, s, c)  # e_z -> z_dB0, exact at phi0 = 180 deg
    return A @ _rot_z(math.radians(err.yaw_deg)) @ rotation_to_direction(ref0["z"]).T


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
            pp = plant_params["plant"]
            V = td.energy(d["zdB"], d["Omega"], d["wt"], pp["J"], pp["tau_dist"][2], plant_params["ctrl"],
                          self.loop.controller.integral)
            return {"t": t, "phi": d["phi"], "V": V, "tt_xy": jnp.linalg.norm(d["tau_tilde"][:2]),
                    "tt_z": jnp.abs(d["tau_tilde"][2])}
        return {"t": t, "phi": d["phi"], "zdB": d["zdB"], "wt": d["wt"], "Omega": d["Omega"], "tau": d["tau"],
                "tau_tilde": d["tau_tilde"], "z_I": x["R"][2, :]}


# ----------------------------------------------------------------------------------------------------------
# Building and running
# ----------------------------------------------------------------------------------------------------------


def build_loop(config: QuadrotorConfig, reference, mode: str | None = None, batch=None) -> Loop:
    """The loop of a config; ``batch`` (its ``montecarlo`` or ``sweep`` block) sets the plant's perturbation
    magnitudes (none without it)."""
    plant = QuadrotorAttitude() if batch is None else QuadrotorAttitude(
        inertia_rel=batch.inertia_rel, axis_tilt_deg=batch.axis_tilt_deg, dist_z=batch.disturbance_z,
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


@functools.lru_cache(maxsize=64)
def _fixed_runner(loop: Loop, scenario: TrackingScenario):
    ep, ec = loop.engine()
    integral = loop.controller.integral

    @jax.jit
    def go(plant_params, ctrl_params, starts):
        epp, ecp = loop.params(plant_params, ctrl_params)

        def one(R0, wt0, Omega0):
            x0 = loop.initial_state(R0, wt0, Omega0)
            res = rollout(ep, ec, scenario, epp, ecp, jax.random.PRNGKey(0), x0=x0, record=True)
            tr = res.trajectory
            V = jax.vmap(lambda z, O, w: td.energy(z, O, w, plant_params["J"], plant_params["tau_dist"][2],
                                                   ctrl_params, integral))(tr["zdB"], tr["Omega"], tr["wt"])
            return res, V

        return jax.vmap(one)(starts["R"], starts["wt"], starts["Omega"])

    return go


def run_fixed(loop: Loop, scenario: TrackingScenario, plant_params, ctrl_params, starts: dict):
    """Recorded rollouts of one unperturbed vehicle from a batch of starts (:func:`error_starts`). One compile
    per (loop, scenario). Returns (RolloutResult, V (n, n_rec)) as numpy."""
    res, V = _fixed_runner(loop, scenario)(plant_params, ctrl_params, starts)
    return jax.tree.map(np.asarray, res), np.asarray(V)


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
    """A recorded Monte Carlo batch (engine ``monte_carlo``, random starts); returns (result, V (n, n_rec),
    vehicles) as numpy."""
    res, V, veh = _mc_runner(loop, scenario, perturb)(nominal, ctrl_params, keys)
    return jax.tree.map(np.asarray, res), np.asarray(V), jax.tree.map(np.asarray, veh)


def _max_increase(V):
    """Largest step-to-step increase of V along the time axis (last)."""
    return float(np.max(np.diff(V, axis=-1))) if V.shape[-1] > 1 else 0.0


def _time_optimal(phi0, J1, tau):
    """Rest-to-rest time-optimal eigen-axis rotation by phi0 (rad) with |torque| <= tau (bang-bang), s."""
    return 2.0 * math.sqrt(phi0 * J1 / tau)


# ----------------------------------------------------------------------------------------------------------
# simulate: the paper's claims in one run
# ----------------------------------------------------------------------------------------------------------


SIMULATE_SAMPLE_BYTES = 4 * 24 * 8
"""One recorded sample of one closed loop of ``simulate`` [B]: 24 numbers, on the device, in numpy, in the
summary's and the figures' arrays."""


def check_simulate_workload(config: QuadrotorConfig) -> None:
    """Refuse, before any simulation, fixed starts (recorded every step, four lanes per reference) and a Monte
    Carlo (``montecarlo.n`` lanes) whose steps exceed :data:`mcdesign.sweeps.LIMITS` or whose records do not fit
    in memory."""
    sim, mc = config.simulation, config.montecarlo
    steps = sim.horizon / sim.dt
    check_limit("steps", steps * sim.substeps, "simulation.dt", forceable=False)
    check_memory(3 * 4 * (steps + 1) * SIMULATE_SAMPLE_BYTES, "simulation.dt",
                 f"recording 12 closed loops of {steps:.3g} steps")
    mc_steps = mc.horizon / sim.dt
    check_limit("steps", mc_steps * sim.substeps, "montecarlo.horizon", forceable=False)
    check_limit("vehicle_steps", mc.n * mc_steps * sim.substeps, "montecarlo.n", forceable=False)
    check_memory(mc.n * (mc_steps / sim.record_every + 1) * SIMULATE_SAMPLE_BYTES, "montecarlo.n",
                 f"recording {mc.n} closed loops")


def simulate(config: QuadrotorConfig, out: Path | None = None) -> dict:
    """Run the scenarios of a config and return a JSON-able summary: linearizations (45), (48), (49), one fixed
    start per reference, the error identity, the undesired equilibrium, the random-start Monte Carlo. With
    ``out``: figures (PNG + SVG) and ``quadrotor_summary.json`` there."""
    check_simulate_workload(config)
    cp, sim, integral = config.parameters.gains(), config.simulation, config.integral
    pp = nominal_params(config.parameters.inertia)
    J = np.asarray(pp["J"])
    tol = math.radians(sim.tol_deg)
    summary: dict[str, Any] = {"model": "quadrotor_fritsch", "loop": sim.loop, "dt": sim.dt, "horizon": sim.horizon,
                               "integral": integral, "tol_deg": sim.tol_deg}

    # --- linearizations (45), (48), (49)
    Ad = td.linearization_desired(cp, J, integral=integral)
    Au = td.linearization_undesired(cp, J, integral=integral)
    ev_d, ev_u = np.linalg.eigvals(Ad), np.linalg.eigvals(Au)
    summary["linearization"] = {
        "eig_desired": [[float(e.real), float(e.imag)] for e in np.sort_complex(ev_d)],
        "eig_undesired": [[float(e.real), float(e.imag)] for e in np.sort_complex(ev_u)],
        "n_unstable_undesired": int(np.sum(ev_u.real > 0)), "max_real_desired": float(ev_d.real.max()),
        "min_abs_real_undesired": float(np.abs(ev_u.real).min())}

    # --- one batch per reference: its scenario, the error-identity start (the error dynamics do not depend on
    # z_dI, so any fixed reference is the set-point case) and, for the set point, the undesired equilibrium
    # exactly at phi = pi and 1e-6 rad away. One compiled rollout per reference.
    ident_err = config.scenarios.error_identity
    exact = InitialError(phi0_deg=180.0, azimuth_deg=0.0)
    offset = InitialError(phi0_deg=180.0 - math.degrees(1e-6), azimuth_deg=0.0)
    runs, ident, und_runs = {}, {}, {}
    for name in ("setpoint", "cone", "lissajous"):
        scen = getattr(config.scenarios, name)
        loop = build_loop(config, scen.reference.build())
        sc = build_scenario(config, loop, record_every=1)
        errors = [scen, ident_err] + ([exact, offset] if name == "setpoint" else [])
        res, V = run_fixed(loop, sc, pp, cp, error_starts(loop, errors))
        one = lambda i: (jax.tree.map(lambda a: a[i], res), V[i])  # noqa: E731
        runs[name] = (loop, sc) + one(0)
        ident[name] = one(1)[0].trajectory
        if name == "setpoint":  # exactly at w_u when z_d = e_z (R_BI(0) z_dI = -e_z has no rounding then)
            und_runs = {"exact": one(2), "offset_1e-6": one(3)}
        r0, V0 = one(0)
        tt = r0.trajectory["tau_tilde"]
        summary[name] = {
            "phi0_deg": scen.phi0_deg,
            "settle_time": float(last_exit_time(r0.trajectory["phi"] >= tol, sc.dt)),
            "final_phi_deg": float(np.degrees(r0.final_stats["phi"])), "failed": bool(r0.failed),
            "max_V_increase": _max_increase(V0), "V0": float(V0[0]),
            "max_tau_tilde_xy": float(np.linalg.norm(tt[:, :2], axis=1).max()),
            "max_tau_tilde_z": float(np.abs(tt[:, 2]).max()),
            "max_tau_xy": float(np.linalg.norm(r0.trajectory["tau"][:, :2], axis=1).max()),
            "max_tau_z": float(np.abs(r0.trajectory["tau"][:, 2]).max()),
            "reference": type(loop.reference).__name__}
    sp = summary["setpoint"]
    # rest-to-rest bang-bang eigen-axis time over phi0 - 3 tol (a trajectory that settles inside the tol cone
    # must have come to rest within it): no law with |tau_xy| <= tau_xy can settle faster (planar motion)
    sp["time_optimal_bound"] = _time_optimal(math.radians(sp["phi0_deg"]) - 3 * tol, float(cp["J1_hat"]),
                                             float(cp["tau_xy"]))

    # --- the central claim: identical error trajectories for a fixed and a moving reference
    dev = {name: float(max(np.abs(ident[name][k] - ident["setpoint"][k]).max() for k in ("zdB", "wt", "Omega")))
           for name in ("cone", "lissajous")}
    summary["error_identity"] = {"max_abs_difference": dev, "loop": sim.loop, "phi0_deg": ident_err.phi0_deg}

    # --- the undesired equilibrium
    und = {}
    for label, (res, V) in und_runs.items():
        phi = res.trajectory["phi"]
        leave = int(np.argmax(phi < math.pi - 0.1)) if np.any(phi < math.pi - 0.1) else -1
        und[label] = {"final_phi_deg": float(np.degrees(res.final_stats["phi"])),
                      "min_phi_deg": float(np.degrees(phi.min())),
                      "time_to_leave_0.1rad": leave * sim.dt if leave >= 0 else None}
    lam = float(ev_u.real.max())
    und["predicted_leave_time"] = math.log(0.1 / 1e-6) / lam if lam > 0 else None
    summary["undesired_equilibrium"] = und

    # --- Monte Carlo over initial attitudes uniform on SO(3)
    mc = config.montecarlo
    loop = build_loop(config, mc.reference.build(), mode=mc.loop, batch=mc)
    sc = build_scenario(config, loop, horizon=mc.horizon, rate_max=mc.rate_max)
    keys = vehicle_keys(config.seed, jnp.arange(1), mc.n)[0]
    res, V, _ = run_batch(loop, sc, pp, cp, keys)
    ts = last_exit_time(res.trajectory["phi"] >= tol, sc.dt * sc.record_every)
    ok = ~res.failed
    summary["montecarlo"] = {
        "n": mc.n, "loop": mc.loop, "reference": type(loop.reference).__name__,
        "rate_max": mc.rate_max, "inertia_rel": mc.inertia_rel, "axis_tilt_deg": mc.axis_tilt_deg,
        "disturbance_z": mc.disturbance_z, "n_failed": int(res.failed.sum()),
        "settle_time_percentiles": {str(q): float(np.percentile(ts[ok], q)) if ok.any() else None
                                    for q in (50, 90, 99, 100)},
        "max_V_increase": _max_increase(V), "max_V_increase_rel": float(np.max(np.diff(V, axis=1) / V[:, :1])),
        "max_excess_tau_tilde_xy": float(res.step_stats["excess_xy"].max()),
        "max_excess_tau_tilde_z": float(res.step_stats["excess_z"].max()),
        "max_final_phi_deg": float(np.degrees(res.final_stats["phi"].max()))}
    summary = to_jsonable(summary)

    if out is not None:
        out = Path(out)
        out.mkdir(parents=True, exist_ok=True)
        gains = {k: float(v) for k, v in cp.items() if np.ndim(v) == 0}
        grid = np.linspace(gains["phi_l"], math.pi, 200)
        curve = (grid, np.asarray(jax.vmap(lambda f: td.switching_curve(f, cp))(jnp.asarray(grid))))
        _, _, r_sp, V_sp = runs["setpoint"]
        plot_setpoint(r_sp.trajectory, V_sp, gains, curve, sim.tol_deg, out / "quadrotor_setpoint")
        tracking = {}
        for name in ("cone", "lissajous"):
            loop_n, _, r_n, _ = runs[name]
            tr = r_n.trajectory
            tracking[name] = (tr, np.asarray(jax.vmap(lambda s: loop_n.reference(s)["z"])(jnp.asarray(tr["t"]))))
        plot_tracking(tracking, sim.tol_deg, out / "quadrotor_tracking")
        plot_identity(ident, sim.loop, out / "quadrotor_error_identity")
        plot_montecarlo(res.trajectory["t"][0], res.trajectory["phi"], V, ts, res.failed, sim.tol_deg,
                        out / "quadrotor_montecarlo")
        (out / "quadrotor_summary.json").write_text(json.dumps(summary, indent=2))
    return summary


# ----------------------------------------------------------------------------------------------------------
# The design study: a grid over two controller parameters, a Monte Carlo per cell
# ----------------------------------------------------------------------------------------------------------

_METRICS = {  # per-vehicle variable: (units, long name)
    "failed": ("1", "failed: phi >= tol at the horizon, diverged or non-finite"),
    "settle_time": ("s", "convergence time: last recorded sample with phi >= tol plus one record period"),
    "time_outside": ("s", "time with phi > tol"),
    "final_phi": ("rad", "thrust-direction error phi at the horizon"),
    "excess_tau_tilde_xy": ("N m", "sum over the control steps of the excess of |tau~_xy| over tau_xy (12)"),
    "excess_tau_tilde_z": ("N m", "sum over the control steps of the excess of |tau~_z| over tau_z (12)"),
    "torque_sq": ("N^2 m^2 s", "integral of |tau|^2 over the horizon (applied torque (10))"),
}


@functools.lru_cache(maxsize=8)
def _sweep_runner(loop: Loop, scenario: TrackingScenario, xname: str, yname: str):
    """Jitted: per cell (x value, y value, vehicle keys) the per-vehicle metrics and phi records of one Monte
    Carlo."""
    ep, ec = loop.engine()

    def cell(nominal, gains, xval, yval, keys):
        epp, ecp = loop.params(nominal, cell_gains(gains, {xname: xval, yname: yval}))
        res = monte_carlo(ep, ec, scenario, epp, ecp, keys, record=True)
        return {"failed": res.failed, "phi": res.trajectory["phi"], "time_outside": res.step_stats["time_outside"],
                "final_phi": res.final_stats["phi"], "excess_tau_tilde_xy": res.step_stats["excess_xy"],
                "excess_tau_tilde_z": res.step_stats["excess_z"], "torque_sq": res.step_stats["torque_sq"]}

    return jax.jit(jax.vmap(cell, in_axes=(None, None, 0, 0, 0)))


class QuadrotorStudy:
    """The design sweep as a :class:`mcdesign.sweeps.Study`: axes ``sweep.x`` and ``sweep.y`` (controller
    parameters, cells row-major over (x, y)), one stage ``montecarlo`` of ``n_vehicles`` perturbed vehicles
    per cell from random starts (keys :func:`mcdesign.engine.vehicle_keys` of the seed and the global cell
    index)."""

    model = "quadrotor_fritsch"

    def __init__(self, config: QuadrotorConfig):
        if config.sweep is None:
            raise ConfigError("sweep", "missing required key")
        self.config = config
        self.seed = config.seed
        sw = config.sweep
        self.loop = build_loop(config, sw.reference.build(), mode=sw.loop, batch=sw)
        self.scenario = build_scenario(config, self.loop, horizon=sw.horizon, rate_max=sw.rate_max)
        self.nominal = nominal_params(config.parameters.inertia)
        self.gains = config.parameters.gains()
        self.tol = math.radians(config.simulation.tol_deg)
        self.record_dt = self.scenario.dt * self.scenario.record_every

    VEHICLE_BYTES = 4096
    """Working set of one Monte Carlo vehicle [B]: state, RK4 stages and step statistics."""
    RECORD_SAMPLE_BYTES = 2 * 24 * 8
    """One recorded sample of one closed loop of ``--record`` [B]: phi, the thrust direction, rates, motor
    speeds, torques and the integral state (24 numbers), on the device and in numpy."""

    def workload(self, grid: Grid) -> dict:
        """The size of this sweep for :func:`mcdesign.sweeps.check_workload`: ``cells``, ``vehicle_steps`` (cells
        x ``sweep.n_vehicles`` x control steps x RK4 substeps), ``steps`` per vehicle, ``bytes_per_cell_run`` and
        ``bytes_per_chunk`` [B] (one cell's or ``sweep.chunk_cells`` cells' vehicles x their state and recorded
        phi), ``bytes_per_cell`` (the per-vehicle metrics) and ``bytes_per_record`` [B]."""
        sw, sc = self.config.sweep, self.scenario
        steps = sc.n_steps * max(1, sc.substeps)
        samples = sc.n_steps // sc.record_every + 1
        return {"cells": grid.n, "vehicle_steps": grid.n * sw.n_vehicles * steps, "steps": steps,
                "bytes_per_cell_run": sw.n_vehicles * (self.VEHICLE_BYTES + 8 * samples),
                "bytes_per_chunk": min(sw.chunk_cells, grid.n) * sw.n_vehicles * (self.VEHICLE_BYTES + 8 * samples),
                "bytes_per_cell": sw.n_vehicles * 8 * (len(_METRICS) + len(sw.percentiles)) + 64,
                "bytes_per_record": samples * self.RECORD_SAMPLE_BYTES + self.VEHICLE_BYTES,
                "fields": {"cells": "sweep.x", "vehicle_steps": "sweep.n_vehicles", "steps": "simulation.dt",
                           "bytes_per_cell_run": "sweep.n_vehicles", "bytes_per_chunk": "sweep.chunk_cells",
                           "bytes_per_cell": "sweep.n_vehicles"}}

    def axes(self) -> list[Axis]:
        sw = self.config.sweep
        return [Axis(a.param, np.asarray(a.values, dtype=float),
                     {"units": SWEEP_PARAMS[a.param].units, "long_name": SWEEP_PARAMS[a.param].long_name})
                for a in (sw.x, sw.y)]

    def stages(self, grid: Grid) -> list[Stage]:
        return [Stage("montecarlo", "quadrotor sweep", self.config.sweep.chunk_cells,
                      lambda cells, done: self._compute(grid, cells))]

    def _compute(self, grid: Grid, cells: np.ndarray) -> dict:
        sw = self.config.sweep
        run = _sweep_runner(self.loop, self.scenario, sw.x.param, sw.y.param)
        xv, yv = (jnp.asarray(grid.values(a.param)[cells]) for a in (sw.x, sw.y))
        keys = vehicle_keys(self.seed, jnp.asarray(cells), sw.n_vehicles)
        out = jax.tree.map(np.asarray, run(self.nominal, self.gains, *shard((xv, yv, keys))))
        out["settle_time"] = last_exit_time(out.pop("phi") >= self.tol, self.record_dt)
        return out

    def to_dataset(self, grid: Grid, results) -> xr.Dataset:
        sw = self.config.sweep
        xn, yn = grid.dims
        nv = sw.n_vehicles
        full = {k: grid.reshape(results[k]) for k in _METRICS}
        failed = full["failed"].astype(bool)
        ts = np.where(failed, np.inf, full["settle_time"])
        pct = np.asarray(sw.percentiles, dtype=float)
        perc = np.moveaxis(np.percentile(ts, pct, axis=-1, method="inverted_cdf"), 0, -1)  # inf-safe
        dims = (xn, yn, "vehicle")
        data = {k: (dims, failed if k == "failed" else full[k], {"units": u, "long_name": ln})
                for k, (u, ln) in _METRICS.items()}
        data["failure_fraction"] = ((xn, yn), failed.mean(-1),
                                    {"units": "1", "long_name": "fraction of the cell's vehicles that failed"})
        data["settle_time_percentile"] = ((xn, yn, "percentile"), perc, {
            "units": "s", "long_name": "percentile of the convergence time over the vehicles (failed = +inf)"})
        coords = {**grid.coords(),
                  "vehicle": ("vehicle", np.arange(nv), {"units": "1", "long_name": "vehicle index in its cell"}),
                  "percentile": ("percentile", pct, {"units": "%", "long_name": "percentile over the vehicles"})}
        sc = self.scenario
        return xr.Dataset(data, coords=coords, attrs={
            "loop": sw.loop, "dt": sc.dt, "horizon": sc.n_steps * sc.dt, "tol_deg": sc.tol_deg, "n_vehicles": nv,
            "rate_max": sw.rate_max, "inertia_rel": sw.inertia_rel, "axis_tilt_deg": sw.axis_tilt_deg,
            "disturbance_z": sw.disturbance_z, "disturbance_xy": sw.disturbance_xy,
            "reference": type(self.loop.reference).__name__, "out_name": sw.out_name,
            "parameters": json.dumps(self.config.parameters.to_dict())})

    def record_cell(self) -> int:
        """The global index of the cell ``--record`` keeps: ``sweep.record_cell`` or the first cell."""
        sw = self.config.sweep
        if sw.record_cell is None:
            return 0
        ix, iy = sw.x.values.index(sw.record_cell[0]), sw.y.values.index(sw.record_cell[1])
        return ix * len(sw.y.values) + iy

    def trajectories(self, n: int, results) -> dict[str, np.ndarray]:
        """Recorded closed loops of the first ``n`` vehicles of the record cell (the sweep's vehicles: same keys
        and gains): ``t`` (n_rec,) s, and per vehicle ``phi``, ``zdB``, ``wt``, ``Omega``, ``tau``,
        ``tau_tilde``, ``z_I``, ``V`` (n, n_rec, ...), ``J``, ``tau_dist``, ``failed``, ``final_phi``."""
        sw = self.config.sweep
        cell = self.record_cell()
        xval = sw.x.values[cell // len(sw.y.values)]
        yval = sw.y.values[cell % len(sw.y.values)]
        gains = cell_gains(self.gains, {sw.x.param: xval, sw.y.param: yval})
        keys = vehicle_keys(self.seed, jnp.asarray([cell]), n)[0]
        res, V, veh = run_batch(self.loop, self.scenario, self.nominal, gains, keys)
        tr = res.trajectory
        out = {k: v for k, v in tr.items() if k != "t"}
        out.update(t=tr["t"][0], V=V, J=veh["J"], tau_dist=veh["tau_dist"], failed=res.failed,
                   final_phi=res.final_stats["phi"], cell=np.asarray(cell), x_value=np.asarray(xval),
                   y_value=np.asarray(yval))
        return out

    def plot(self, ds, out: Path) -> list[Path]:
        return plot_sweep(ds, out)


def sweep_study(config: QuadrotorConfig) -> QuadrotorStudy:
    """The :class:`~mcdesign.sweeps.Study` of a config's ``sweep`` block (:class:`ConfigError` without one)."""
    return QuadrotorStudy(config)
