"""The quadrotor design study (Fritsch, "Fast Tracking Control for the Thrust Direction of a Quadrotor
Helicopter") for the shared driver :func:`mcdesign.sweeps.run_sweep`: a grid over two controller parameters
(``sweep.x``, ``sweep.y``), one stage ``montecarlo`` of ``sweep.vehicles`` perturbed vehicles per cell from random
starts (the engine's chunk program :func:`mcdesign.engine.montecarlo_chunk`: keys
:func:`mcdesign.engine.vehicle_keys` of ``sweep.seed`` and the global cell index), and the results
vocabulary of ``docs/results.md`` (``failures``, ``failure_fraction``, per-vehicle ``failed``).
"""

from __future__ import annotations

import functools
import json
import math
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import xarray as xr

from ..binomial import failure_variables
from ..config import ConfigError
from ..engine import monte_carlo, montecarlo_chunk, vehicle_keys
from ..metrics import last_exit_time
from ..sweeps import Axis, Grid, Stage, shard
from . import controller as td
from .plant import QuadrotorParams
from .plots import plot_sweep
from .scenarios import Loop, TrackingScenario, build_loop, build_scenario
from .schema import SWEEP_PARAMS, QuadrotorConfig, Sweep, cell_gains
from .simulate import run_batch

__all__ = ["QuadrotorStudy", "sweep_study"]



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
def _sweep_runner(loop: Loop, scenario: TrackingScenario, xname: str, yname: str, n_vehicles: int):
    """Jitted: the engine's Monte Carlo chunk (:func:`mcdesign.engine.montecarlo_chunk`),
    ``(root_key, cells (n,), nominal, gains, x values (n,), y values (n,)) -> dict``: per cell the per-vehicle
    metrics and phi records of ``n_vehicles`` perturbed vehicles flown with the cell's gains."""
    ep, ec = loop.engine()

    def simulate_cell(epp, ecp, keys):
        res = monte_carlo(ep, ec, scenario, epp, ecp, keys, record=True)
        return {"failed": res.failed, "phi": res.trajectory["phi"], "time_outside": res.step_stats["time_outside"],
                "final_phi": res.final_stats["phi"], "excess_tau_tilde_xy": res.step_stats["excess_xy"],
                "excess_tau_tilde_z": res.step_stats["excess_z"], "torque_sq": res.step_stats["torque_sq"]}

    def chunk(root_key, cells, nominal: QuadrotorParams, gains: td.ThrustDirectionGains, xval, yval):
        def nominal_cell(x, y):  # every cell's design exists: the sweep varies controller gains only
            epp, ecp = loop.params(nominal, cell_gains(gains, {xname: x, yname: y}))
            return epp, ecp, jnp.array(True)

        return montecarlo_chunk(nominal_cell, simulate_cell, root_key, cells, n_vehicles, xval, yval, ok_name=None)

    return jax.jit(chunk)


class QuadrotorStudy:
    """The design sweep as a :class:`mcdesign.sweeps.Study`: axes ``sweep.x`` and ``sweep.y`` (controller
    parameters, cells row-major over (x, y)), one stage ``montecarlo`` of ``sweep.vehicles`` perturbed vehicles
    per cell from random starts (keys :func:`mcdesign.engine.vehicle_keys` of ``sweep.seed`` and the global cell
    index)."""

    model = "quadrotor_fritsch"

    def __init__(self, config: QuadrotorConfig):
        if config.sweep is None:
            raise ConfigError("sweep", "missing required key")
        self.config = config
        self.sweep: Sweep = config.sweep
        sw = self.sweep
        self.seed = sw.seed
        self.loop = build_loop(config, sw.reference.build(), mode=sw.loop, batch=sw)
        self.scenario = build_scenario(config, self.loop, horizon=sw.resolved_horizon, rate_max=sw.rate_max)
        self.nominal = config.parameters.plant_params()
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
        x ``sweep.vehicles`` x control steps x RK4 substeps), ``steps`` per vehicle, ``bytes_per_cell_run`` and
        ``bytes_per_chunk`` [B] (one cell's or ``sweep.chunk_cells`` cells' vehicles x their state and recorded
        phi), ``bytes_per_cell`` (the per-vehicle metrics) and ``bytes_per_record`` [B]."""
        sw, sc = self.sweep, self.scenario
        steps = sc.n_steps * max(1, sc.substeps)
        samples = sc.n_steps // sc.record_every + 1
        return {"cells": grid.n, "vehicle_steps": grid.n * sw.vehicles * steps, "steps": steps,
                "bytes_per_cell_run": sw.vehicles * (self.VEHICLE_BYTES + 8 * samples),
                "bytes_per_chunk": min(sw.chunk_cells, grid.n) * sw.vehicles * (self.VEHICLE_BYTES + 8 * samples),
                "bytes_per_cell": sw.vehicles * 8 * (len(_METRICS) + len(sw.percentiles)) + 64,
                "bytes_per_record": samples * self.RECORD_SAMPLE_BYTES + self.VEHICLE_BYTES,
                "fields": {"cells": "sweep.x", "vehicle_steps": "sweep.vehicles", "steps": "simulation.dt",
                           "bytes_per_cell_run": "sweep.vehicles", "bytes_per_chunk": "sweep.chunk_cells",
                           "bytes_per_cell": "sweep.vehicles"}}

    def axes(self) -> list[Axis]:
        sw = self.sweep
        return [Axis(a.param, np.asarray(a.values, dtype=float),
                     {"units": SWEEP_PARAMS[a.param].units, "long_name": SWEEP_PARAMS[a.param].long_name})
                for a in (sw.x, sw.y)]

    def stages(self, grid: Grid) -> list[Stage]:
        return [Stage("montecarlo", "quadrotor sweep", self.sweep.chunk_cells,
                      lambda cells, done: self._compute(grid, cells))]

    def _compute(self, grid: Grid, cells: np.ndarray) -> dict:
        sw = self.sweep
        run = _sweep_runner(self.loop, self.scenario, sw.x.param, sw.y.param, sw.vehicles)
        xv, yv = (jnp.asarray(grid.values(a.param)[cells]) for a in (sw.x, sw.y))
        cells_sharded, xv, yv = shard((jnp.asarray(cells), xv, yv))
        out = jax.tree.map(np.asarray, run(jax.random.PRNGKey(self.seed), cells_sharded, self.nominal, self.gains,
                                           xv, yv))
        out["settle_time"] = last_exit_time(out.pop("phi") >= self.tol, self.record_dt)
        return out

    def to_dataset(self, grid: Grid, results) -> xr.Dataset:
        sw = self.sweep
        xn, yn = grid.dims
        nv = sw.vehicles
        full = {k: grid.reshape(results[k]) for k in _METRICS}
        failed = full["failed"].astype(bool)
        ts = np.where(failed, np.inf, full["settle_time"])
        pct = np.asarray(sw.percentiles, dtype=float)
        perc = np.moveaxis(np.percentile(ts, pct, axis=-1, method="inverted_cdf"), 0, -1)  # inf-safe
        dims = (xn, yn, "vehicle")
        data = {k: (dims, failed if k == "failed" else full[k], {"units": u, "long_name": ln})
                for k, (u, ln) in _METRICS.items()}
        data.update(failure_variables((xn, yn), failed.sum(-1), nv))
        data["settle_time_percentile"] = ((xn, yn, "percentile"), perc, {
            "units": "s", "long_name": "percentile of the convergence time over the vehicles (failed = +inf)"})
        coords = {**grid.coords(),
                  "vehicle": ("vehicle", np.arange(nv), {"units": "1", "long_name": "vehicle index in its cell"}),
                  "percentile": ("percentile", pct, {"units": "%", "long_name": "percentile over the vehicles"})}
        sc = self.scenario
        return xr.Dataset(data, coords=coords, attrs={
            "loop": sw.loop, "dt": sc.dt, "horizon": sc.n_steps * sc.dt, "tol_deg": sc.tol_deg, "vehicles": nv,
            "rate_max": sw.rate_max, "inertia_rel": sw.inertia_rel, "axis_tilt_deg": sw.axis_tilt_deg,
            "disturbance_z": sw.disturbance_z, "disturbance_xy": sw.disturbance_xy,
            "reference": type(self.loop.reference).__name__, "out_name": sw.out_name,
            "parameters": json.dumps(self.config.parameters.to_dict())})

    def record_cell(self) -> int:
        """The global index of the cell ``--record`` keeps: ``sweep.record_cell`` or the first cell."""
        sw = self.sweep
        if sw.record_cell is None:
            return 0
        ix, iy = sw.x.values.index(sw.record_cell[0]), sw.y.values.index(sw.record_cell[1])
        return ix * len(sw.y.values) + iy

    def trajectories(self, n: int, results) -> dict[str, np.ndarray]:
        """Recorded closed loops of the first ``n`` vehicles of the record cell (the sweep's vehicles: same keys
        and gains): ``t`` (n_rec,) s, and per vehicle ``phi``, ``zdB``, ``wt``, ``Omega``, ``tau``,
        ``tau_tilde``, ``z_I``, ``V`` (n, n_rec, ...), ``J``, ``tau_dist``, ``failed``, ``final_phi``."""
        sw = self.sweep
        cell = self.record_cell()
        xval = sw.x.values[cell // len(sw.y.values)]
        yval = sw.y.values[cell % len(sw.y.values)]
        gains = cell_gains(self.gains, {sw.x.param: xval, sw.y.param: yval})
        keys = vehicle_keys(self.seed, jnp.asarray([cell]), n)[0]
        res, V, veh = run_batch(self.loop, self.scenario, self.nominal, gains, keys)
        tr = res.trajectory
        out = {k: v for k, v in tr.items() if k != "t"}
        out.update(t=tr["t"][0], V=V, J=veh.J, tau_dist=veh.tau_dist, failed=res.failed,
                   final_phi=res.final_stats["phi"], cell=np.asarray(cell), x_value=np.asarray(xval),
                   y_value=np.asarray(yval))
        return out

    def plot(self, ds: xr.Dataset, out: Path) -> list[Path]:
        return plot_sweep(ds, out)


def sweep_study(config: QuadrotorConfig) -> QuadrotorStudy:
    """The :class:`~mcdesign.sweeps.Study` of a config's ``sweep`` block (:class:`ConfigError` without one)."""
    return QuadrotorStudy(config)

