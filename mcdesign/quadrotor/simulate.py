"""The quadrotor's time histories (``mcdesign simulate``): the paper's claims in one run, and the compiled
recorded rollouts behind them (:func:`run_fixed` from given starts, :func:`run_batch` for a Monte Carlo batch,
which the sweep's ``--record`` also uses).

:func:`simulate` returns a JSON-able summary: the linearizations (45), (48), (49), one fixed start per
reference, the error identity (tracking error = set-point error), the undesired equilibrium against its
linearization and the random-start Monte Carlo (``montecarlo.vehicles`` vehicles, keys from
``montecarlo.seed``); with ``out``, the figures (PNG + SVG) and ``quadrotor_summary.json`` there.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import math
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from ..engine import RolloutResult, monte_carlo, rollout, vehicle_keys
from ..metrics import last_exit_time, to_jsonable
from ..sweeps import check_limit, check_memory
from . import controller as td
from .plant import QuadrotorParams
from .plots import plot_identity, plot_montecarlo, plot_setpoint, plot_tracking
from .scenarios import Loop, TrackingScenario, build_loop, build_scenario, error_starts
from .schema import InitialError, QuadrotorConfig

__all__ = ["run_fixed", "run_batch", "check_simulate_workload", "simulate", "SIMULATE_SAMPLE_BYTES"]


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
            V = jax.vmap(lambda z, O, w: td.energy(z, O, w, plant_params.J, plant_params.tau_dist[2],
                                                   ctrl_params, integral))(tr["zdB"], tr["Omega"], tr["wt"])
            return res, V

        return jax.vmap(one)(starts["R"], starts["wt"], starts["Omega"])

    return go


def run_fixed(loop: Loop, scenario: TrackingScenario, plant_params: QuadrotorParams,
              ctrl_params: td.ThrustDirectionGains, starts: dict) -> tuple[RolloutResult, np.ndarray]:
    """Recorded rollouts of one unperturbed vehicle from a batch of starts (:func:`error_starts`). One compile
    per (loop, scenario) up to the fields it does not read. Returns (RolloutResult, V (n, n_rec)) as numpy."""
    loop = loop.unperturbed()  # the program's key holds what its trace reads: no perturbation, no random starts
    res, V = _fixed_runner(loop, dataclasses.replace(scenario, loop=loop, rate_max=0.0))(plant_params, ctrl_params,
                                                                                        starts)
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
            tr["zdB"], tr["Omega"], tr["wt"]))(res.trajectory, veh.J, veh.tau_dist[:, 2])
        return res, V, veh

    return go


def run_batch(loop: Loop, scenario: TrackingScenario, nominal: QuadrotorParams, ctrl_params: td.ThrustDirectionGains,
              keys: jax.Array, perturb: bool = True) -> tuple[RolloutResult, np.ndarray, QuadrotorParams]:
    """A recorded Monte Carlo batch (engine ``monte_carlo``, random starts); returns (result, V (n, n_rec),
    vehicles) as numpy."""
    if not perturb:  # the perturbation sizes are not read then, and do not key the program
        loop = loop.unperturbed()
        scenario = dataclasses.replace(scenario, loop=loop)
    res, V, veh = _mc_runner(loop, scenario, perturb)(nominal, ctrl_params, keys)
    return jax.tree.map(np.asarray, res), np.asarray(V), jax.tree.map(np.asarray, veh)


def _max_increase(V):
    """Largest step-to-step increase of V along the time axis (last)."""
    return float(np.max(np.diff(V, axis=-1))) if V.shape[-1] > 1 else 0.0


def _time_optimal(phi0, J1, tau):
    """Rest-to-rest time-optimal eigen-axis rotation by phi0 (rad) with |torque| <= tau (bang-bang), s."""
    return 2.0 * math.sqrt(phi0 * J1 / tau)




SIMULATE_SAMPLE_BYTES = 4 * 24 * 8
"""One recorded sample of one closed loop of ``simulate`` [B]: 24 numbers, on the device, in numpy, in the
summary's and the figures' arrays."""


def check_simulate_workload(config: QuadrotorConfig) -> None:
    """Refuse, before any simulation, fixed starts (recorded every step, four lanes per reference) and a Monte
    Carlo (``montecarlo.vehicles`` lanes) whose steps exceed :data:`mcdesign.sweeps.LIMITS` or whose records do not fit
    in memory."""
    sim, mc = config.simulation, config.montecarlo
    steps = sim.horizon / sim.dt
    check_limit("steps", steps * sim.substeps, "simulation.dt", forceable=False)
    check_memory(3 * 4 * (steps + 1) * SIMULATE_SAMPLE_BYTES, "simulation.dt",
                 f"recording 12 closed loops of {steps:.3g} steps")
    mc_steps = mc.resolved_horizon / sim.dt
    check_limit("steps", mc_steps * sim.substeps, "montecarlo.horizon", forceable=False)
    check_limit("vehicle_steps", mc.vehicles * mc_steps * sim.substeps, "montecarlo.vehicles", forceable=False)
    check_memory(mc.vehicles * (mc_steps / sim.record_every + 1) * SIMULATE_SAMPLE_BYTES, "montecarlo.vehicles",
                 f"recording {mc.vehicles} closed loops")


def simulate(config: QuadrotorConfig, out: Path | None = None) -> dict:
    """Run the scenarios of a config and return a JSON-able summary: linearizations (45), (48), (49), one fixed
    start per reference, the error identity, the undesired equilibrium, the random-start Monte Carlo. With
    ``out``: figures (PNG + SVG) and ``quadrotor_summary.json`` there."""
    check_simulate_workload(config)
    cp, sim, integral = config.parameters.gains(), config.simulation, config.integral
    pp = config.parameters.plant_params()
    J = np.asarray(pp.J)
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
    sp["time_optimal_bound"] = _time_optimal(math.radians(sp["phi0_deg"]) - 3 * tol, float(cp.J1_hat),
                                             float(cp.tau_xy))

    # --- the central claim: identical error trajectories for a fixed and a moving reference
    dev = {name: float(max(np.abs(ident[name][k] - ident["setpoint"][k]).max() for k in ("zdB", "wt", "Omega")))
           for name in ("cone", "lissajous")}
    summary["error_identity"] = {"max_abs_difference": dev, "loop": sim.loop, "phi0_deg": ident_err.phi0_deg}

    # --- the undesired equilibrium
    und: dict[str, Any] = {}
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
    sc = build_scenario(config, loop, horizon=mc.resolved_horizon, rate_max=mc.rate_max)
    keys = vehicle_keys(mc.seed, jnp.arange(1), mc.vehicles)[0]
    res, V, _ = run_batch(loop, sc, pp, cp, keys)
    ts = last_exit_time(res.trajectory["phi"] >= tol, sc.dt * sc.record_every)
    ok = ~res.failed
    summary["montecarlo"] = {
        "vehicles": mc.vehicles, "seed": mc.seed, "loop": mc.loop, "reference": type(loop.reference).__name__,
        "rate_max": mc.rate_max, "inertia_rel": mc.inertia_rel, "axis_tilt_deg": mc.axis_tilt_deg,
        "disturbance_z": mc.disturbance_z, "failures": int(res.failed.sum()),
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
        grid = np.linspace(float(cp.phi_l), math.pi, 200)
        curve = (grid, np.asarray(jax.vmap(lambda f: td.switching_curve(f, cp))(jnp.asarray(grid))))
        _, _, r_sp, V_sp = runs["setpoint"]
        plot_setpoint(r_sp.trajectory, V_sp, cp, curve, sim.tol_deg, out / "quadrotor_setpoint")
        tracking = {}
        for name in ("cone", "lissajous"):
            loop_n, _, r_n, _ = runs[name]
            tr = r_n.trajectory
            tracking[name] = (tr, np.asarray(jax.vmap(lambda s: loop_n.reference(s)["z"])(jnp.asarray(tr["t"]))))
        plot_tracking(tracking, sim.tol_deg, out / "quadrotor_tracking")
        plot_identity(ident, sim.loop, out / "quadrotor_error_identity")
        plot_montecarlo(res.trajectory["t"][0], res.trajectory["phi"], V, ts, np.asarray(res.failed), sim.tol_deg,
                        out / "quadrotor_montecarlo")
        (out / "quadrotor_summary.json").write_text(json.dumps(summary, indent=2))
    return summary

