"""``mcdesign simulate`` for the Monospinner: the closed-loop scenarios of Figs. 8 and 9 of the paper.

* ``"step"`` (Fig. 8): the vehicle hovers at the nominal equilibrium; at ``montecarlo.step.time_s`` the position
  reference ``s_ref^E`` moves by ``montecarlo.step.size_m`` (m, E frame, z up; default 1 m in y) as a linear
  ramp over ``montecarlo.step.ramp_s`` seconds (:class:`mcdesign.monospinner.MonospinnerScenario`);
* ``"launch"`` (Fig. 9, hand launch): each vehicle starts at rest at the hover position with its body rates
  off by ``montecarlo.launch.rate_fraction`` of |omega_bar| (random direction) and roll/pitch off by
  ``montecarlo.launch.roll_pitch_deg`` (random direction); the controller is on from ``t = 0``.

Each scenario simulates lane 0, the nominal vehicle without measurement (47)-(48) or actuator noise, plus
``vehicles`` perturbed vehicles (:class:`mcdesign.monospinner.plant.MonospinnerPerturbation`) with the configured noise,
under the nominal LQG controller (49)-(50) of the unperturbed design, at the control rate, for
``montecarlo.duration_s`` seconds, by the engine's :func:`mcdesign.engine.rollout`. The nonlinear plant is
(1)-(8) with the motor (42).

Summary per scenario (``simulate.json`` in ``out``): settle time (s after the event: the step's start or the
launch at ``t = 0``) until the CoM position stays within ``settle_tol_m`` of the reference, the largest distance
|s^E - s_ref^E| (m) after the event, the step's overshoot along the step direction (m), and the recovered
fraction (final distance below ``montecarlo.failure_distance`` and a finite, non-diverged lane).
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from ..config import ConfigError, validate_config
from ..engine import rollout, vehicle_keys
from ..metrics import settling_time, to_jsonable
from ..plots import save_figure
from ..results import atomic_write_bytes
from ..sweeps import check_limit, check_memory
from . import analyze
from .analysis import design
from .controller import LQGController, nominal_closed_loop
from .plant import MonospinnerPlant
from .plots import plot_time_history
from .scenarios import MonospinnerScenario, build
from .schema import MonospinnerConfig

__all__ = ["simulate", "resolve", "run_scenarios", "summarize_scenario", "plot_scenario", "SCENARIOS"]

SCENARIOS = ("step", "launch")
FIGURES = {"step": ("fig8_step", "Reference step (Fig. 8)"), "launch": ("fig9_launch", "Hand launch (Fig. 9)")}


def _nominal_design(setup: analyze.Setup, dtype):
    """Plant and controller parameters of the configured vehicle (hover (11)-(12), LQR (44), Kalman filter (49))."""
    if setup.noise is None:
        raise ConfigError("noise", "simulate needs a noise block (the Kalman filter (49) is designed for it)")
    d = jax.jit(design, static_argnums=(2,))(setup.params(dtype), setup.control.lqr_costs.weights(), setup.opts)
    if not bool(d.hover.ok):
        raise ConfigError("vehicle", "the vehicle has no hover solution (11)-(12); nothing to simulate")
    pp, cp, ok = nominal_closed_loop(d, setup.noise, setup.control.params())
    if not bool(ok):
        raise ConfigError("control", "the discrete LQR/Kalman design (49)-(50) failed for this vehicle")
    return pp, cp


def _batch_runner(plant: MonospinnerPlant, ctrl: LQGController, scen: MonospinnerScenario,
                  perturb: bool):
    """Jitted ``(pp, cp, keys (n, 2)) -> RolloutResult`` with a leading lane axis; lane 0 is the nominal
    vehicle without noise (its ``meas_std``/``act_std`` set to zero, no perturbation), so one compiled program
    runs the nominal and the perturbed lanes."""

    def lane(pp, cp, key, index):
        kp, kr = jax.random.split(key)
        nominal = index == 0
        if perturb:
            pert = plant.perturb(pp, kp)
            params = jax.tree.map(lambda a, b: jnp.where(nominal, a, b), pp, pert)
        else:
            params = pp
        zero = lambda a: jnp.where(nominal, jnp.zeros_like(a), a)  # noqa: E731
        params = params._replace(meas_std=zero(params.meas_std), act_std=zero(params.act_std))
        return rollout(plant, ctrl, scen, params, cp, kr, record=True)

    return jax.jit(lambda pp, cp, keys: jax.vmap(lambda k, i: lane(pp, cp, k, i))(keys, jnp.arange(keys.shape[0])))


def run_scenarios(setup: analyze.Setup, mc_base: dict, *, vehicles: int = 20, seed: int = 0,
                  scenarios: tuple[str, ...] = SCENARIOS, perturb: bool = True, noise: bool | None = None,
                  duration_s: float | None = None, dtype=jnp.float64) -> dict:
    """Recorded closed loops of the Fig. 8 step and the Fig. 9 hand launch (numpy arrays).

    ``setup``: the resolved :class:`mcdesign.monospinner.analyze.Setup` (``.params()``, ``.opts``, ``.control``,
    ``.noise``); ``mc_base``: the flat ``montecarlo`` settings that :func:`mcdesign.monospinner.scenarios.build` takes
    (:meth:`mcdesign.monospinner.schema.MonteCarloConfig.settings`: duration, step, launch, perturbation, failure distance,
    record interval, noise on/off); ``vehicles``: perturbed vehicles per scenario (lanes 1..vehicles; lane 0 is
    the noise-free nominal vehicle); ``seed``: the lane keys are ``vehicle_keys(seed, [scenario index], n)``
    (lane ``v`` of scenario ``s`` gets ``fold_in(fold_in(PRNGKey(seed), s), v)``; the rollout splits it into a
    perturbation and a rollout key, the latter into the launch state and the noise). ``perturb=False``: every
    lane is the nominal vehicle; ``noise`` overrides ``mc_base["noise"]`` for lanes 1.. (None: keep it);
    ``duration_s`` overrides ``mc_base["duration_s"]``.

    Returns ``{scenario: {"t" (n_t,) s, "ref" (n_t, 3) m (E frame), "s_E" (n, n_t, 3) m, "roll_pitch"
    (n, n_t, 2) rad (Euler (1,2,3) from E to B), "omega_B" (n, n_t, 3) rad/s (omega_BE^B), "f" (n, n_t) N
    (thrust, motor state (42)), "f_com" (n, n_t) N (command before clipping), "failed", "finite" (n,) bool,
    "final_distance" (n,) m, "event_time" s, "step_size" (3,) m, "f_max" N, "f_bar" N}}``, ``n = vehicles + 1``.
    """
    pp, cp = _nominal_design(setup, dtype)
    out = {}
    for s_index, kind in enumerate(SCENARIOS):
        if kind not in scenarios:
            continue
        mc = dict(mc_base, scenario=kind)
        if noise is not None:
            mc["noise"] = bool(noise)
        if duration_s is not None:
            mc["duration_s"] = float(duration_s)
        plant, ctrl, scen = build(mc, setup.control, setup.opts)
        # noise on in the compiled plant; lane 0 (and every lane when noise is off) gets zero noise std
        plant = dataclasses.replace(plant, noise=True)
        pp_s = pp if mc["noise"] else pp._replace(meas_std=jnp.zeros_like(pp.meas_std),
                                                  act_std=jnp.zeros_like(pp.act_std))
        keys = vehicle_keys(seed, jnp.asarray([s_index]), vehicles + 1)[0]
        res = _batch_runner(plant, ctrl, scen, perturb)(pp_s, cp, keys)
        tr = jax.tree.map(np.asarray, res.trajectory)
        n_t = tr["f"].shape[1]
        t = np.arange(n_t) * scen.dt * scen.record_every
        ref = np.asarray(jax.vmap(scen.reference)(jnp.asarray(t)))
        out[kind] = {"t": t, "ref": ref, **tr, "failed": np.asarray(res.failed), "finite": np.asarray(res.finite),
                     "final_distance": np.asarray(res.final_stats["distance"]),
                     "event_time": float(scen.step_time) if kind == "step" else 0.0,
                     "step_size": np.asarray(scen.step_size, float), "step_ramp_s": float(scen.step_ramp_s),
                     "failure_distance": float(scen.failure_distance), "dt": float(scen.dt),
                     "duration_s": float(scen.n_steps * scen.dt), "f_max": float(pp.vehicle.max_thrust),
                     "f_bar": float(cp.f_bar), "noise": bool(mc["noise"]), "perturb": bool(perturb)}
    return out


def _stats(v: np.ndarray) -> dict:
    """Nominal (lane 0) value and median/max over the perturbed lanes whose value is finite (a lane that never
    settles has an infinite settle time and is left out: see ``settled_fraction``)."""
    rest = v[1:]
    fin = rest[np.isfinite(rest)]
    return {"nominal": v[0], "median": np.median(fin) if fin.size else np.nan,
            "max": np.max(fin) if fin.size else np.nan}


def summarize_scenario(run: dict, *, settle_tol_m: float = 0.05) -> dict:
    """The summary numbers of one scenario of :func:`run_scenarios` (SI units; see the module docstring).

    ``settle_time_s``: per lane, :func:`mcdesign.metrics.settling_time` of ``|s^E - s_ref^E| <= settle_tol_m``
    from the event time (``inf`` -> null in JSON when the last sample is outside), ``settled_fraction`` the share
    of perturbed lanes with a finite one; ``max_deviation_m``: the
    largest ``|s^E - s_ref^E|`` at or after the event; ``overshoot_m`` (step only): the largest excursion along
    the step direction beyond the final reference, ``max_t (s^E(t) - s^E(0)) . d - |size|`` with ``d`` the unit
    step direction (0 when it never passes it); ``recovered_fraction``: share of the perturbed lanes that did not
    fail (final distance to the reference below the failure distance and finite).
    """
    t, ref, s = run["t"], run["ref"], run["s_E"]
    t0 = run["event_time"]
    after = t >= t0
    err = np.linalg.norm(s - ref[None], axis=-1)  # (n, n_t), m
    settle = np.array([settling_time(t[after], e[after] <= settle_tol_m, t_start=t0) if np.all(np.isfinite(e))
                       else np.inf for e in err])
    max_dev = np.max(np.where(np.isfinite(err[:, after]), err[:, after], np.inf), axis=1)
    recovered = ~run["failed"]
    n = recovered.shape[0] - 1
    out = {"vehicles": n, "duration_s": run["duration_s"], "event_time_s": t0, "settle_tol_m": settle_tol_m,
           "noise": run["noise"], "perturbed": run["perturb"],
           "settle_time_s": _stats(settle),
           "settled_fraction": float(np.mean(np.isfinite(settle[1:]))) if n else float("nan"),
           "max_deviation_m": _stats(max_dev),
           "final_distance_m": _stats(run["final_distance"]),
           "nominal_recovered": bool(recovered[0]),
           "recovered_fraction": float(np.mean(recovered[1:])) if n else float("nan"),
           "failure_distance_m": run["failure_distance"],
           "thrust_saturated_fraction": _stats(np.mean((run["f_com"] >= run["f_max"]) | (run["f_com"] <= 0), axis=1))}
    if np.linalg.norm(run["step_size"]) > 0 and "step_ramp_s" in run and t0 > 0:
        size = run["step_size"]
        d = size / np.linalg.norm(size)
        along = (s - s[:, :1]) @ d  # (n, n_t), m
        out["step_size_m"] = size
        out["step_ramp_s"] = run["step_ramp_s"]
        out["overshoot_m"] = _stats(np.maximum(0.0, np.max(np.where(np.isfinite(along), along, -np.inf), axis=1)
                                               - np.linalg.norm(size)))
    return out


def plot_scenario(run: dict, title: str):
    """Figs. 8-9 style time histories of one scenario: position x/y/z against the reference (m, E frame),
    roll/pitch (deg, Euler (1,2,3) from E to B), body rates p/q/r (rad/s, omega_BE^B), thrust command vs thrust
    (N). The nominal vehicle is drawn bold, the perturbed ones thin. Returns the Figure."""
    t = run["t"]
    n = run["s_E"].shape[0] - 1
    nom = {"lw": 2.0, "zorder": 3}
    thin = {"lw": 0.6, "alpha": 0.45}
    colors = ["C0", "C1", "C2"]

    def pair(values, color, name):
        lines = {f"{name} nominal": {"values": values[0], "color": color, **nom}}
        if n:
            lines[f"{name} perturbed ({n})"] = {"values": values[1:], "color": color, **thin}
        return lines

    series = {}
    for i, ax in enumerate("xyz"):
        series[f"{ax} [m]"] = {**pair(run["s_E"][..., i], colors[i], ax),
                               f"{ax} reference": {"values": run["ref"][:, i], "color": "k", "ls": "--", "lw": 1.2}}
    rp = np.degrees(run["roll_pitch"])
    series["roll, pitch [deg]"] = {**pair(rp[..., 0], "C0", "roll"), **pair(rp[..., 1], "C3", "pitch")}
    series["body rates [rad/s]"] = {**pair(run["omega_B"][..., 0], "C0", "p"), **pair(run["omega_B"][..., 1], "C1", "q"),
                                    **pair(run["omega_B"][..., 2], "C2", "r")}
    f_com = np.clip(run["f_com"], 0.0, run["f_max"])  # what the motor is asked for (before actuator noise)
    series["thrust [N]"] = {**pair(f_com, "C1", "f command (clipped)"), **pair(run["f"], "C0", "f"),
                            "max thrust": {"values": np.full_like(t, run["f_max"]), "color": "k", "ls": ":", "lw": 1.0}}
    noise = "with noise" if run["noise"] else "without noise"
    full = (f"{title}: nominal vehicle without noise (bold), {n} perturbed vehicles {noise} (thin)\n"
            f"position s^E of the CoM (E frame, z up), Euler (1,2,3) roll/pitch E->B, body rates omega_BE^B")
    return plot_time_history(t, series, full)


def resolve(config: Any) -> tuple[analyze.Setup, dict, MonospinnerConfig]:
    """``(setup, mc_base, config)`` of a Monospinner config: a :class:`MonospinnerConfig`, or a mapping (or an
    object with ``to_dict()``) validated into one."""
    if not isinstance(config, MonospinnerConfig):
        data = config.to_dict() if hasattr(config, "to_dict") else config
        config = validate_config(MonospinnerConfig, data)
    return analyze.Setup.of(config), config.montecarlo.settings(), config


RECORD_SAMPLE_BYTES = 10 * 8 * 6
"""One recorded sample of one lane [B]: 10 numbers (position, roll/pitch, body rates, thrust, its command), on
the device, in numpy, and the summary's errors and distances."""


def check_workload(config: MonospinnerConfig, vehicles: int) -> None:
    """Refuse, before any simulation, a run whose steps exceed :data:`mcdesign.sweeps.LIMITS` or whose recorded
    closed loops (``vehicles + 1`` lanes per scenario) do not fit in memory, and a step that starts after the end."""
    mc, rate = config.montecarlo, config.control.rate_hz
    control_steps = mc.duration_s * rate
    check_limit("steps", control_steps * mc.substeps, "control.rate_hz", forceable=False)
    samples = int(round(control_steps)) // mc.record_every  # recorded at t = k * record_every / rate_hz
    last_sample_s = (samples - 1) * mc.record_every / rate
    if last_sample_s < mc.step.time_s:
        raise ConfigError("montecarlo.duration_s", f"{mc.duration_s:g} s records nothing at or after the step's "
                          f"event time montecarlo.step.time_s = {mc.step.time_s:g} s (last sample at "
                          f"{last_sample_s:g} s); make it longer")
    check_memory(len(SCENARIOS) * (vehicles + 1) * samples * RECORD_SAMPLE_BYTES, "montecarlo.record_every",
                 f"recording {vehicles + 1} closed loops of {samples:.3g} samples")


def simulate(config: Any, out: Path | None = None, *, vehicles: int | None = None, seed: int | None = None,
             settle_tol_m: float | None = None) -> dict:
    """``mcdesign simulate`` for a Monospinner config: the Fig. 8 step and the Fig. 9 hand launch.

    ``config``: a :class:`mcdesign.monospinner.schema.MonospinnerConfig` or a config mapping. Its ``montecarlo``
    block sets the duration (s), the step (time s, size m in the E frame, ramp s), the launch (rate fraction,
    roll/pitch deg), the perturbation, the failure distance (m), the noise switch, the record interval and the
    precision; its ``simulate`` block the number of perturbed vehicles per scenario, their seed (default:
    ``sweep.seed``) and the settling band (m); the keyword arguments override that block.
    With ``out``: ``fig8_step`` and ``fig9_launch`` (png + svg) and ``simulate.json`` there.
    Returns the JSON-able summary ``{"model", "seed", "vehicles", "duration_s", "control_rate_hz", "step": {...},
    "launch": {...}}`` (see :func:`summarize_scenario`; plus ``"figures"`` with ``out``).
    """
    setup, mc_base, config = resolve(config)
    sim = config.simulate
    vehicles = sim.vehicles if vehicles is None else int(vehicles)
    settle_tol_m = sim.settle_tol_m if settle_tol_m is None else float(settle_tol_m)
    seed = (config.sweep.seed if sim.seed is None else sim.seed) if seed is None else int(seed)
    dtype = jnp.float32 if mc_base["precision"] == "float32" else jnp.float64
    check_workload(config, vehicles)
    runs = run_scenarios(setup, mc_base, vehicles=vehicles, seed=seed, dtype=dtype)
    summary = {"model": "monospinner", "seed": seed, "vehicles": vehicles, "duration_s": mc_base["duration_s"],
               "control_rate_hz": float(setup.control.rate_hz)}
    for kind, run in runs.items():
        summary[kind] = summarize_scenario(run, settle_tol_m=settle_tol_m)
    summary = to_jsonable(summary)
    if out is not None:
        out = Path(out)
        figures = []
        for kind, run in runs.items():
            stem, title = FIGURES[kind]
            figures += [p.name for p in save_figure(plot_scenario(run, title), out / stem)]
        summary["figures"] = figures
        atomic_write_bytes(out / "simulate.json", (json.dumps(summary, indent=2) + "\n").encode())
    return summary
