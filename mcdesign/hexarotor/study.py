"""The tilt-angle Monte Carlo study of the hexarotor (Michieletto et al., Section 7) for the shared driver
:func:`mcdesign.sweeps.run_sweep`: the grid over the rotor tilt angles ``(|alpha|, beta)`` (deg), the stages
``analysis`` (Assumption 1, nominal hover) and ``montecarlo`` (``sweep.vehicles`` perturbed vehicles per cell,
keys from ``sweep.seed`` and the global cell index), and the results vocabulary of ``docs/results.md``.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import math
import warnings
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import xarray as xr

from mcdesign.binomial import failure_variables
from mcdesign.config import ConfigError
from mcdesign.engine import monte_carlo, vehicle_keys
from mcdesign.sweeps import Axis, Grid, Stage, config_hash, shard

from . import plots
from .controller import AssumptionError, ZeroMomentParams
from .plant import HZ, MultirotorParams, MultirotorPerturbation
from .scenarios import loop_objects, sweep_scenario, vehicle_controller_params, vehicle_plant_params
from .schema import NAME, HexarotorConfig, tilted_direction, vehicle_analysis
from .simulate import trajectory_arrays

__all__ = ["HexarotorStudy"]


_DIMS = ("alpha", "beta")


def _jit_sweep_chunk(plant, ctrl, scenario):
    """One flat vmap over the lanes (cell, vehicle) of a chunk: ``(n_cells, n_vehicles, ...)`` outputs.

    Each lane is ``monte_carlo`` of one vehicle (its key split into perturbation and rollout keys, as the engine
    does); a flat batch compiles several times faster on CPU than a vmap over cells of a vmap over vehicles.
    This is why the chunk is not the engine's :func:`mcdesign.engine.montecarlo_chunk` (which vmaps a per-cell
    simulation over the cells), nor are the cells' nominal designs traced (the analysis of Assumption 1 runs on
    the host and raises :class:`AssumptionError`); the keys are the same
    :func:`mcdesign.engine.vehicle_keys` of the seed and the global cell index.
    """
    def lane(pp, cp, key):
        r = jax.tree.map(lambda a: a[0], monte_carlo(plant, ctrl, scenario, pp, cp, key[None]))
        st = r.step_stats
        return {"failed": r.failed, "finite": r.finite, "sat_fraction": st["sat"] / st["steps"],
                "ss_rate_hz": st["rate_sum"] / jnp.maximum(st["win"], 1.0) / HZ,
                "ss_steps": st["win"], "pos_err": r.final_stats["pos_err"], "tilt_err": r.final_stats["tilt_err"]}

    def chunk(pp, cp, keys):  # pp, cp: leading cell axis; keys: (cells, vehicles, 2)
        nc, nv = keys.shape[:2]
        rep = lambda a: jnp.repeat(a, nv, axis=0)  # noqa: E731
        out = jax.vmap(lane)(jax.tree.map(rep, pp), jax.tree.map(rep, cp), keys.reshape(nc * nv, -1))
        return jax.tree.map(lambda a: a.reshape((nc, nv) + a.shape[1:]), out)

    return jax.jit(chunk)


@functools.lru_cache(maxsize=8)
def _jit_record(plant, ctrl, scenario):
    return jax.jit(lambda pp, cp, keys: monte_carlo(plant, ctrl, scenario, pp, cp, keys, record=True))



class HexarotorStudy:
    """The tilt-angle Monte Carlo study (a :class:`mcdesign.sweeps.Study`).

    Grid: ``alpha`` = ``|alpha_i|`` (deg; the signs alternate as in ``vehicle.alpha_deg``) by ``beta`` (deg, common
    to all rotors), alpha-major. Stages: ``analysis`` (every cell: Assumption 1 with the tilted ``d*`` of
    ``sweep.tilt_roll_deg``, nominal hover rates) and ``montecarlo`` (cells where Assumption 1 holds:
    ``sweep.vehicles`` perturbed vehicles fly the sweep manoeuvre; in the others no vehicle flies, and their
    ``failures`` are missing (NaN), the reason in ``assumption1`` and the ``reasons`` attribute).
    """

    model = NAME

    def __init__(self, config: HexarotorConfig):
        self.config = config
        self.seed = config.sweep.seed
        sw = config.sweep
        self.n_rotors = len(config.vehicle.spin_sign)
        self.d_star = tilted_direction(sw.tilt_roll_deg)
        sign = np.sign(np.asarray(config.vehicle.alpha_deg, float))
        sign[sign == 0] = 1.0
        self.alpha_sign = sign
        self.realistic = bool(sw.realistic)
        pt = sw.perturbation
        self.perturbation = MultirotorPerturbation(mass_rel=pt.mass_rel, inertia_rel=pt.inertia_rel, c_f_rel=pt.c_f_rel,
                                         c_tau_rel=pt.c_tau_rel, position_std_m=pt.position_std_m,
                                         axis_std_rad=math.radians(pt.axis_std_deg))
        self.plant, self.ctrl = loop_objects(config, self.realistic, self.perturbation)
        self.scenario = sweep_scenario(config)

    # -- cells ----------------------------------------------------------------------------------------------
    def cell_vehicle(self, alpha: float, beta: float):
        """``(positions, axes, analysis)`` of the nominal vehicle of one cell (raises ``AssumptionError``)."""
        pos, axes, _, _, an = vehicle_analysis(self.config.vehicle, self.alpha_sign * alpha, beta, self.d_star)
        return pos, axes, an

    def _cell_params(self, alpha: float, beta: float) -> tuple[MultirotorParams, ZeroMomentParams]:
        pos, axes, an = self.cell_vehicle(alpha, beta)
        return (vehicle_plant_params(self.config, pos, axes, self.realistic),
                vehicle_controller_params(self.config, an, 1.0))

    def design_tilt(self) -> tuple[float, float]:
        """``(|alpha|, beta)`` (deg) of the configured vehicle (by default the paper's 30, 10)."""
        veh = self.config.vehicle
        return float(np.max(np.abs(veh.alpha_deg))), float(np.mean(veh.beta_deg))

    # -- Study protocol -------------------------------------------------------------------------------------
    def axes(self):
        sw = self.config.sweep
        return [Axis("alpha", np.asarray(sw.alpha_deg, float),
                     {"long_name": "rotor tilt |alpha_i| about the arm (signs alternate as in vehicle.alpha_deg)",
                      "units": "degree"}),
                Axis("beta", np.asarray(sw.beta_deg, float),
                     {"long_name": "rotor tilt beta_i about the tangential axis (all rotors)", "units": "degree"})]

    VEHICLE_BYTES = 8192
    """Working set of one Monte Carlo vehicle [B]: state, controller memory, RK4 stages and step statistics."""
    RECORD_SAMPLE_BYTES = 2 * 48 * 8
    """One recorded sample of one closed loop of ``--record`` [B]: position, attitude, rates, rotor speeds and
    commands, forces and the desired attitude (48 numbers), on the device and in numpy."""

    def workload(self, grid: Grid) -> dict:
        """The size of this sweep for :func:`mcdesign.sweeps.check_workload`: ``cells``, ``vehicle_steps`` (cells
        x ``sweep.vehicles`` x control steps x RK4 substeps), ``steps`` per vehicle, ``bytes_per_cell_run`` and
        ``bytes_per_chunk`` [B] (one cell's or ``sweep.chunk_cells`` cells' vehicles x 8 KiB of state, controller
        memory, RK4 stages and step statistics per vehicle), ``bytes_per_cell`` (the per-vehicle outcomes) and
        ``bytes_per_record`` [B]."""
        sw, sc = self.config.sweep, self.scenario
        steps = sc.n_steps * max(1, sc.substeps)
        return {"cells": grid.n, "vehicle_steps": grid.n * sw.vehicles * steps, "steps": steps,
                "bytes_per_cell_run": sw.vehicles * self.VEHICLE_BYTES,
                "bytes_per_chunk": min(sw.chunk_cells, grid.n) * sw.vehicles * self.VEHICLE_BYTES,
                "bytes_per_cell": sw.vehicles * 16 * 8 + 256,
                "bytes_per_record": (sc.n_steps // sc.record_every + 1) * self.RECORD_SAMPLE_BYTES
                + self.VEHICLE_BYTES,
                "fields": {"cells": "sweep.alpha_deg", "vehicle_steps": "sweep.vehicles", "steps": "sweep.duration_s",
                           "bytes_per_cell_run": "sweep.vehicles", "bytes_per_chunk": "sweep.chunk_cells",
                           "bytes_per_cell": "sweep.vehicles"}}

    def stages(self, grid: Grid):
        alphas, betas = grid.values("alpha"), grid.values("beta")
        n, nv = self.n_rotors, self.config.sweep.vehicles

        def one_cell(i):
            try:
                an = self.cell_vehicle(alphas[i], betas[i])[2]
            except AssumptionError as e:
                return False, np.full(n, np.nan), np.full(n, np.nan), str(e)
            return True, an.hover_rates_hz, an.hover_u, ""

        def analysis(cells, done):
            ok, rates, us, reasons = zip(*(one_cell(i) for i in cells))
            return {"assumption1": np.array(ok), "hover_rate_hz": np.stack(rates), "hover_u": np.stack(us),
                    "reason": np.array(reasons, dtype=str)}

        def select(done):
            cells = np.nonzero(done["assumption1"])[0]
            if cells.size == 0:
                raise ConfigError("sweep", "Assumption 1 (or the tilted d*) fails in every cell of the grid")
            return cells

        # records are not kept here: simulation.record_every (a --record setting) does not key the program
        fn = _jit_sweep_chunk(self.plant, self.ctrl, dataclasses.replace(self.scenario, record_every=1))

        def montecarlo(cells, done):
            params = [self._cell_params(alphas[i], betas[i]) for i in cells]
            stack = lambda ts: jax.tree.map(lambda *a: jnp.stack(a), *ts)  # noqa: E731
            pp, cp = stack([p for p, _ in params]), stack([c for _, c in params])
            keys = vehicle_keys(self.seed, jnp.asarray(cells), nv)
            return {k: np.asarray(v) for k, v in fn(*shard((pp, cp, keys))).items()}

        return [Stage("analysis", "hexarotor analysis", grid.n, analysis),
                Stage("montecarlo", "hexarotor Monte Carlo", self.config.sweep.chunk_cells, montecarlo,
                      select=select)]

    def to_dataset(self, grid: Grid, results) -> xr.Dataset:
        sw = self.config.sweep
        nv, n = sw.vehicles, self.n_rotors
        ok = np.asarray(results["assumption1"], bool)
        failed = np.asarray(results["failed"], bool)
        sat = results["sat_fraction"]
        ss = results["ss_rate_hz"]
        ss_ok = np.where(results["finite"][..., None].astype(bool), ss, np.nan)
        perr = results["pos_err"]
        hover, hover_u = results["hover_rate_hz"], results["hover_u"]
        with np.errstate(invalid="ignore"), warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN cells
            worst = np.nanmax(ss_ok, axis=(1, 2))
            lowest = np.nanmin(ss_ok, axis=(1, 2))
            sat_mean = np.nanmean(sat, 1)
            med_err = np.nanmedian(perr, 1)
        cell, veh = _DIMS, _DIMS + ("vehicle",)
        r = grid.reshape

        def var(dims, values, units, long_name):
            return (dims, values, {"units": units, "long_name": long_name})

        data = {
            **failure_variables(cell, r(np.where(ok, failed.sum(1), np.nan)), nv),
            "saturation_fraction": var(cell, r(sat_mean), "1",
                                       "mean fraction of control steps with a rotor command outside the rate limits"),
            "worst_steady_rate_hz": var(cell, r(worst), "Hz",
                                        "highest steady-state applied rotor-rate command (vehicles, rotors)"),
            "lowest_steady_rate_hz": var(cell, r(lowest), "Hz",
                                         "lowest steady-state applied rotor-rate command (vehicles, rotors)"),
            "median_position_error_m": var(cell, r(med_err), "m", "median final position error over the vehicles"),
            "nominal_min_hover_rate_hz": var(cell, r(np.min(hover, axis=1)), "Hz",
                                             "nominal vehicle: lowest static-hover rotor rate (NaN: some u < 0)"),
            "assumption1": var(cell, r(ok), "1", "Assumption 1 holds and the tilted d* is a zero-moment direction"),
            "hover_rate_hz": var(cell + ("rotor",), r(hover), "Hz",
                                 "nominal vehicle: static-hover rotor rates with the tilted d* (NaN: u < 0)"),
            "hover_feasible": var(cell, r(np.all(hover_u > 0, axis=1)), "1",
                                  "nominal vehicle: static hover with every u_i > 0 (unidirectional rotors)"),
            "failed": var(veh, r(failed), "1",
                          "vehicle lost: diverged, or final error above sweep.failure (False where no vehicle flew: "
                          "see assumption1)"),
            "vehicle_saturation_fraction": var(veh, r(sat), "1",
                                               "fraction of control steps with a rotor command outside the limits"),
            "steady_rate_hz": var(veh + ("rotor",), r(ss), "Hz",
                                  "applied rotor-rate commands averaged over sweep.steady_window_s"),
            "position_error_m": var(veh, r(perr), "m", "final position error"),
        }
        data["failures"][2]["ancillary_variables"] = "assumption1"  # the reason where no vehicle flew
        coords = {"alpha": ("alpha", grid.axes[0].values, dict(grid.axes[0].attrs)),
                  "beta": ("beta", grid.axes[1].values, dict(grid.axes[1].attrs)),
                  "vehicle": ("vehicle", np.arange(nv), {"units": "1", "long_name": "perturbed vehicle index"}),
                  "rotor": ("rotor", np.arange(1, n + 1), {"units": "1", "long_name": "rotor number i"})}
        a0, b0 = self.design_tilt()
        reasons = {f"{a},{b}": str(s) for a, b, s in zip(grid.values("alpha"), grid.values("beta"), results["reason"])
                   if str(s)}
        attrs = {"config_hash": config_hash(self.config), "vehicles": nv, "tilt_roll_deg": sw.tilt_roll_deg,
                 "realistic": int(self.realistic), "design_alpha_deg": a0, "design_beta_deg": b0,
                 "description": "alpha: |alpha_i| (signs alternate as in the config), beta: common beta_i; "
                                "steady rates are the applied (clipped, quantized) rotor-rate commands averaged "
                                "over the steady window",
                 "reasons": json.dumps(reasons)}
        return xr.Dataset(data, coords=coords, attrs=attrs)

    def trajectories(self, n: int, results) -> dict | None:
        """``n`` recorded closed loops (the cell's first ``n`` Monte Carlo vehicles, same keys as the sweep) of the
        configured vehicle's tilt (the paper's alpha = 30, beta = 10 deg by default) if it is in the grid and
        satisfies Assumption 1, else of the first cell with a feasible hover (else the first with Assumption 1).
        Arrays: ``t`` (s), ``p`` (m), ``q``, ``v`` (m/s), ``w`` (rad/s), ``rotor`` (rad/s), ``u`` ((rad/s)^2),
        ``f`` (N), ``q_d``, ``omega_d`` (rad/s) with leading axes (vehicle, sample), ``failed``, the cell."""
        grid = Grid(self.axes())
        alphas, betas = grid.values("alpha"), grid.values("beta")
        ok = np.asarray(results["assumption1"], bool)
        feasible = ok & np.all(np.asarray(results["hover_u"]) > 0, axis=1)
        a0, b0 = self.design_tilt()
        design = ok & np.isclose(alphas, a0, atol=1e-3) & np.isclose(betas, b0, atol=1e-3)
        for choice in (design, feasible, ok):
            if choice.any():
                c = int(np.argmax(choice))
                break
        else:
            return None
        sc = dataclasses.replace(self.scenario, record_every=self.config.simulation.record_every)
        pp, cp = self._cell_params(alphas[c], betas[c])
        keys = vehicle_keys(self.seed, jnp.asarray([c]), n)[0]
        res = _jit_record(self.plant, self.ctrl, sc)(pp, cp, keys)
        out = trajectory_arrays(res.trajectory)
        out["t"] = out["t"][0]
        out.update({"failed": np.asarray(res.failed), "cell": np.asarray(c), "alpha_deg": np.asarray(alphas[c]),
                    "beta_deg": np.asarray(betas[c])})
        return out

    def plot(self, ds: xr.Dataset, out: Path) -> list[Path]:
        return plots.plot_sweep(ds, out)

