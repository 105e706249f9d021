"""The Monospinner design study (Section 5.2): a grid over the position of one component point (the
electronics, Figs. 6 and 7), or the one design of an explicit vehicle (a 0-dimensional study, e.g.
``configs/monospinner_paper.yaml``, which ``grid:`` blocks over noise, perturbation or control settings extend),
run by the shared driver :func:`mcdesign.sweeps.run_sweep`.

Stages:

1. ``hover1``: the hover solution (11)-(12) of every cell from the closed-form initial guesses;
2. ``design``: hover again with the pass-1 solutions of the four neighbouring cells as extra starts
   (continuation: the lowest-thrust physical solution wins, so the map shows no spurious branch jumps), then
   the linear model (43), controllability (35)-(39) and the saturation probability (46)-(54);
3. ``montecarlo`` (``montecarlo_mjx`` on MJX): the nonlinear Monte Carlo test of Section 5.2.2
   (:func:`mcdesign.monospinner.loop.montecarlo_stage`) in every cell with a hover solution.

Cells are the row-major flattening of the (y, x) grid (one cell for an explicit vehicle); vehicle keys come from the sweep seed and the global cell
index (:func:`mcdesign.engine.vehicle_keys`).
"""

from __future__ import annotations

import contextlib
import functools
import json
from pathlib import Path
from typing import Any, cast

import jax
import jax.numpy as jnp
import numpy as np
import xarray as xr

from ..binomial import clopper_pearson
from ..cache import exported_program
from ..config import ConfigError
from ..plots import cell_of
from ..sweeps import Axis, Grid, Stage, shard
from . import loop, mjx
from .analysis import design
from .analyze import Setup
from .hover import HOVER_REASONS, solve_hover
from .metadata import RENAMES, attrs_of
from .plots import plot_results
from .saturation import saturation_of_design
from .schema import DesignConfig, MonospinnerConfig
from .vehicle import vehicle_with_point

__all__ = ["MonospinnerStudy", "design_cells_fn", "evaluate_design_cells", "neighbours"]


def float64_mode():
    """A context in which float64 arrays are float64: JAX's x64 mode, entered where the process runs without it
    (``MCDESIGN_X64=0``); nothing to do otherwise."""
    return contextlib.nullcontext() if jax.config.read("jax_enable_x64") else jax.enable_x64(True)


def neighbours(shape: tuple[int, int]) -> np.ndarray:
    """Indices of the 4 neighbours of every cell of a row-major ``(ny, nx)`` grid (-1 outside): ``(n, 4)``."""
    ny, nx = shape
    j, i = np.divmod(np.arange(ny * nx), nx)
    out = []
    for dj, di in ((0, -1), (0, 1), (-1, 0), (1, 0)):
        jj, ii = j + dj, i + di
        ok = (jj >= 0) & (jj < ny) & (ii >= 0) & (ii < nx)
        out.append(np.where(ok, jj * nx + ii, -1))
    return np.stack(out, axis=1)


def _position(xy, z):
    return jnp.stack([xy[0], xy[1], jnp.asarray(z, xy.dtype)])


def _numbers(comp, aero, z):
    """The traced numbers of a cell function: the components (a pytree whose static fields are its
    structure), the aerodynamic constants and the design-frame z (m), as arrays; for an explicit vehicle
    (``vary=None`` in the programs) ``comp`` is its VehicleParams and ``aero`` None."""
    return comp, None if aero is None else jax.tree.map(jnp.asarray, aero), jnp.asarray(z)


def _cell_vehicle(numbers, vary: str | None, xy, dtype):
    """The VehicleParams of one cell: the components with the point ``vary`` at ``xy`` (m, design frame), or the
    explicit vehicle itself when ``vary`` is None."""
    comp, aero, z = numbers[:3]
    if vary is None:
        return comp.astype(dtype)
    return vehicle_with_point(comp, aero, vary, _position(xy, z), dtype)


@functools.lru_cache(maxsize=64)
def _hover_program(opts, vary: str, dtype):
    def hover_cells(numbers, xy):
        comp, aero, z = numbers
        h = solve_hover(vehicle_with_point(comp, aero, vary, _position(xy, z), dtype), opts)
        return {"omega_BE_B": h.omega_BE_B, "code": h.code.astype(jnp.int32)}

    return exported_program(jax.jit(jax.vmap(hover_cells, in_axes=(None, 0))),
                            "monospinner-hover",
                            f"{opts!r}-{vary}-{jnp.dtype(dtype).name}")


def hover_cells_fn(setup: Setup, vary: str, z: float, dtype):
    """Jitted ``xy (n, 2) -> {omega_BE_B, code}``: hover from the closed-form guesses at each position.

    The compiled program depends only on the model options, the varied point, the dtype and the shapes; the
    vehicle's numbers are its arguments, so configs that differ only in numbers share one compilation."""
    prog = _hover_program(setup.opts, vary, jnp.dtype(dtype))
    numbers = _numbers(*setup.vehicle_data, z)
    return lambda xy: prog(numbers, xy)


@functools.lru_cache(maxsize=64)
def _design_program(opts, vary: str | None, dtype, saturation: bool, estimator_input: str):
    def design_cells(numbers, xy, guesses):
        control, noise = numbers[3:]
        control = control._replace(period_s=control.period_s.astype(dtype))
        p = _cell_vehicle(numbers, vary, xy, dtype)
        d = design(p, control.lqr_costs, opts, omega_guess=guesses)
        h = d.hover
        out = {
            "omega_BE_B": h.omega_BE_B, "hover_code": h.code.astype(jnp.int32), "hover_ok": h.ok,
            "f_bar": h.f, "omega_bar": h.omega, "Omega_bar": h.Omega, "thrust_fraction": h.f / p.max_thrust,
            "mass": p.mass, "r_P_x": p.r_P_B[0], "r_P_y": p.r_P_B[1],
            "controllable": d.controllable, "lqr_ok": d.lqr_ok,
        }
        if saturation:
            s = saturation_of_design(d, noise, control, estimator_input)
            ok = s.ok & h.ok
            nan = jnp.asarray(jnp.nan, dtype)
            out.update({"std_u": jnp.where(ok, s.std_u, nan), "log10_p_sat": jnp.where(ok, s.log10_p_sat, nan),
                        "log10_p_below_zero": jnp.where(ok, s.log10_p_below_zero, nan),
                        "spectral_radius": jnp.where(ok, s.spectral_radius, nan), "saturation_ok": ok})
        return out

    return exported_program(jax.jit(jax.vmap(design_cells, in_axes=(None, 0, 0))),
                            "monospinner-design",
                            f"{opts!r}-{vary}-{jnp.dtype(dtype).name}-{saturation}-{estimator_input}")


def design_cells_fn(setup: Setup, vary: str | None, z: float, dtype, noise=None, components=None):
    """Jitted ``(xy (n, 2), guesses (n, k, 3)) -> dict``: hover (with extra starts), the linear model,
    controllability, LQR and (with ``noise``) the saturation metrics (46)-(54) at each position; with
    ``vary=None``, of the explicit vehicle of ``setup`` in every cell (``xy`` unused).

    As for :func:`hover_cells_fn`, the vehicle's numbers, the LQR costs and the noise are arguments of one
    program per (model options, point, dtype, estimator input); the control period (s) is an argument too."""
    if vary is None:
        comp, aero = setup.params(), None
    else:
        comp, aero = setup.vehicle_data if components is None else (components, setup.vehicle_data[1])
    control = setup.control
    prog = _design_program(setup.opts, vary, jnp.dtype(dtype), noise is not None,
                           control.estimator_input if noise is not None else "true")
    numbers = (*_numbers(comp, aero, z), jax.tree.map(jnp.asarray, control.params()),
               None if noise is None else jax.tree.map(jnp.asarray, noise))
    return lambda xy, guesses: prog(numbers, xy, guesses)


def evaluate_design_cells(setup: Setup, design_cfg: DesignConfig, xy: np.ndarray, guesses: np.ndarray | None = None,
                          dtype=jnp.float64) -> dict:
    """Design + saturation metrics for positions ``xy`` (n, 2), m (no chunking)."""
    fn = design_cells_fn(setup, design_cfg.vary, design_cfg.z, dtype, setup.noise)
    if guesses is None:
        guesses = np.full((xy.shape[0], 1, 3), np.nan)
    return jax.tree.map(np.asarray, fn(jnp.asarray(xy, dtype), jnp.asarray(guesses, dtype)))


class MonospinnerStudy:
    """The :class:`mcdesign.sweeps.Study` of a Monospinner config: the grid of its ``design:`` block over a
    components vehicle (dims ``(y, x)``), or the one design of an explicit vehicle (no dims: one cell, no
    ``design:`` block).

    ``per_vehicle``: keep every Monte Carlo vehicle's final distance (m), failure and perturbation draws in the
    results (dims ``(y, x, vehicle)``; see :func:`mcdesign.monospinner.loop.montecarlo_stage`)."""

    model = "monospinner"

    def __init__(self, config: MonospinnerConfig, per_vehicle: bool = False):
        self.config = config
        self.per_vehicle = bool(per_vehicle)
        self.setup = setup = Setup.of(config)
        self.explicit = setup.vehicle_kind != "components"
        if self.explicit:
            if config.design is not None:
                raise ConfigError("design", "grids the position of a component point: it needs vehicle.components "
                                  "(an explicit vehicle is swept as its one design, without a design block)")
            self.design_cfg = dcfg = None
        else:
            if config.design is None:
                raise ConfigError("design", "missing required block (the grid over the varied point)")
            self.design_cfg = dcfg = config.design
            if dcfg.vary not in setup.components.names:
                raise ConfigError("design.vary",
                                  f"unknown point {dcfg.vary!r} (points: {', '.join(setup.components.names)})")
        self.sweep_cfg = scfg = config.sweep
        self.seed = scfg.seed
        metrics = scfg.metrics
        if "saturation" in metrics and setup.noise is None:
            raise ConfigError("noise", "the saturation metric needs a noise block")
        self.backend = config.backend
        if self.backend == "mjx":
            mjx.require_mujoco()
        self.mc_cfg = None
        if "montecarlo" in metrics:
            if setup.noise is None:
                raise ConfigError("noise", "the montecarlo metric needs a noise block")
            self.mc_cfg = config.montecarlo
            if self.backend == "mjx" and self.mc_cfg.precision == "float32":
                raise ConfigError("montecarlo.precision", "float32 is not available with backend: mjx (MJX "
                                  "integrates the plant in float64); use float64 or backend: native")
            if self.mc_cfg.implementation == "fused" and self.backend != "native":
                raise ConfigError("montecarlo.implementation", "fused is a native-backend kernel; use "
                                  "implementation: engine with backend: mjx")
            self.mc_implementation = loop.choose_implementation(self.mc_cfg.implementation, setup.opts,
                                                                self.backend == "native")
        if self.per_vehicle and self.mc_cfg is None:
            raise ConfigError("--per-vehicle", "keeps the vehicles of the Monte Carlo: it needs the montecarlo "
                              "metric (sweep.metrics)")
        #: The precision the grid stages run in: ``sweep.precision``, except that float64 needs JAX's x64 mode;
        #: without it (``MCDESIGN_X64=0``) they run in float32 with the per-cell float64 fallback of
        #: :meth:`_precision_fallback`, and the results say float32.
        self.precision = scfg.precision if jax.config.read("jax_enable_x64") else "float32"
        self.dtype = jnp.float32 if self.precision == "float32" else jnp.float64
        self._record = None

    DESIGN_CELL_BYTES = 256 * 1024
    """Working set of one design cell [B]: hover starts, the 12-state linear model, Riccati (44) and Lyapunov
    (46)-(54) iterations, with XLA's temporaries (an upper estimate)."""
    VEHICLE_BYTES = 4096
    """Working set of one Monte Carlo vehicle [B]: plant, controller and noise state with their RK4 stages."""
    RESULT_CELL_BYTES = 256
    """Per-cell results of the design stages [B] (about 20 numbers and the equilibrium rates, 8 B each)."""
    PER_VEHICLE_BYTES = 128
    """Per-vehicle results of ``--per-vehicle`` [B]: final distance, failure and the perturbation draws."""
    RECORD_SAMPLE_BYTES = 2 * 10 * 8
    """One recorded sample of one closed loop [B]: position, roll/pitch, body rates, thrust and its command
    (10 numbers), on the device and in numpy."""

    def workload(self, grid: Grid) -> dict:
        """The size of this sweep for :func:`mcdesign.sweeps.check_workload`: ``cells``; ``vehicle_steps``
        = cells x vehicles x duration_s x rate_hz x substeps (every cell counted, as hover is unknown before
        the run) and ``steps`` per vehicle; ``bytes_per_chunk`` [B], the larger of a design chunk
        (``sweep.chunk_size`` cells) and a Monte Carlo chunk (``montecarlo.chunk_cells`` x ``vehicles``);
        ``bytes_per_cell_run`` (one cell's vehicles), ``bytes_per_cell`` and ``bytes_per_record`` [B];
        ``fields``: the config fields behind them."""
        itemsize = 4 if self.precision == "float32" else 8
        design_bytes = min(self.sweep_cfg.chunk_size, grid.n) * self.DESIGN_CELL_BYTES * itemsize // 8
        out: dict[str, Any] = {"cells": grid.n, "bytes_per_chunk": design_bytes, "bytes_per_cell": self.RESULT_CELL_BYTES,
               "fields": {"cells": "design.resolution", "bytes_per_chunk": "sweep.chunk_size",
                          "vehicle_steps": "montecarlo.vehicles", "bytes_per_cell": "design.resolution",
                          "steps": "control.rate_hz"}}
        mc = self.mc_cfg
        if mc is not None:
            control_steps = int(round(mc.duration_s * self.setup.control.rate_hz))
            steps = control_steps * mc.substeps
            out["steps"] = steps
            out["vehicle_steps"] = grid.n * mc.vehicles * steps
            out["bytes_per_record"] = (control_steps // mc.record_every + 1) * self.RECORD_SAMPLE_BYTES \
                + self.VEHICLE_BYTES
            if self.per_vehicle:
                out["bytes_per_cell"] += mc.vehicles * self.PER_VEHICLE_BYTES
                out["fields"]["bytes_per_cell"] = "montecarlo.vehicles"
            out["bytes_per_cell_run"] = mc.vehicles * self.VEHICLE_BYTES
            out["fields"]["bytes_per_cell_run"] = "montecarlo.vehicles"
            mc_bytes = min(mc.chunk_cells, grid.n) * mc.vehicles * self.VEHICLE_BYTES
            if mc_bytes > design_bytes:
                out["bytes_per_chunk"] = mc_bytes
                out["fields"]["bytes_per_chunk"] = "montecarlo.chunk_cells"
        return out

    def axes(self):
        if self.explicit:
            return []
        v = self.design_cfg.vary
        return [Axis("y", self.design_cfg.y_values, {"units": "m", "long_name": f"{v} y (design frame)"}),
                Axis("x", self.design_cfg.x_values, {"units": "m", "long_name": f"{v} x (design frame)"})]

    def stages(self, grid: Grid):
        dcfg, scfg, setup, dtype = self.design_cfg, self.sweep_cfg, self.setup, self.dtype
        if self.explicit:  # one cell; its position is unused
            vary, z, xy_all = None, 0.0, np.zeros((grid.n, 2))
        else:
            assert dcfg is not None  # a components vehicle has a design block (__init__)
            vary, z, xy_all = dcfg.vary, dcfg.z, np.stack([grid.values("x"), grid.values("y")], axis=1)
        chunk = scfg.chunk_size
        stages = []
        if scfg.hover_continuation and vary is not None:
            f1 = hover_cells_fn(setup, vary, z, dtype)
            stages.append(Stage("hover1", "hover (pass 1)", chunk,
                                lambda cells, done: jax.device_get(f1(shard(jnp.asarray(xy_all[cells], dtype))))))
        nb = neighbours(cast("tuple[int, int]", grid.shape if not self.explicit else (1, 1)))
        f2 = design_cells_fn(setup, vary, z, dtype,
                             setup.noise if "saturation" in scfg.metrics else None)

        def compute2(cells, done):
            if "code" in done:
                ok1 = done["code"] == 0
                n = np.maximum(nb[cells], 0)
                g = np.where((nb[cells] >= 0)[..., None] & ok1[n][..., None], done["omega_BE_B"][n], np.nan)
            else:
                g = np.full((cells.size, 1, 3), np.nan)
            r = jax.device_get(f2(*shard((jnp.asarray(xy_all[cells], dtype), jnp.asarray(g, dtype)))))
            return self._precision_fallback(r, f64, xy_all[cells], g)

        # float32 designs whose Riccati, Lyapunov or controllability test did not converge are evaluated
        # again in float64 (built and run in x64 mode, which a process without it enters for these cells)
        f64 = None
        if dtype != jnp.float64:
            comp_cfg = self.config.vehicle.components
            with float64_mode():  # the components' arrays again, from the config's float64 numbers
                f64 = design_cells_fn(setup, vary, z, jnp.float64,
                                      setup.noise if "saturation" in scfg.metrics else None,
                                      components=None if vary is None or comp_cfg is None else comp_cfg.components())
        stages.append(Stage("design", "design + saturation", chunk, compute2))
        if self.mc_cfg is not None:
            simulate = mjx.montecarlo_simulator(setup, self.mc_cfg, dtype) if self.backend == "mjx" else None
            name, label = ("montecarlo_mjx", "Monte Carlo on MJX") if self.backend == "mjx" else \
                ("montecarlo", "Monte Carlo")
            stage, self._record = loop.montecarlo_stage(setup, dcfg, self.mc_cfg, xy_all, self.seed, dtype,
                                                        simulate=simulate, name=name, label=label,
                                                        per_vehicle=self.per_vehicle)
            stages.append(stage)
        return stages

    def _precision_fallback(self, r: dict, f64, xy: np.ndarray, guesses: np.ndarray) -> dict:
        """Merge float64 designs into the float32 results ``r`` of one chunk where the float32 solve failed.

        A cell with a hover solution whose LQR (44) (Riccati), saturation (46)-(54) (Lyapunov) or
        controllability (35)-(39) test failed in float32 is evaluated again in float64 (``f64``, the same design
        function at float64) and takes those values, cast to the float32 dtypes. ``design_precision`` [bit]
        records the precision each cell's design came from (32 or 64)."""
        prec = np.full(np.shape(r["hover_ok"]), np.finfo(self.dtype).bits, np.int32)
        if f64 is not None:
            good = r["controllable"] & r["lqr_ok"] & r.get("saturation_ok", np.ones_like(r["lqr_ok"]))
            bad = r["hover_ok"] & ~good
            if bad.any():
                with float64_mode():
                    r64 = jax.device_get(f64(*shard((jnp.asarray(xy, jnp.float64),
                                                                jnp.asarray(guesses, jnp.float64)))))
                for k, v in r.items():
                    mask = bad.reshape(bad.shape + (1,) * (v.ndim - 1))
                    r[k] = np.where(mask, r64[k].astype(v.dtype), v)
                prec[bad] = 64
        r["design_precision"] = prec
        return r

    def record_cell(self) -> tuple[int, float, float]:
        """``(cell, x, y)``: the global index of the cell ``--record`` replays and its position (m, design frame
        D): the grid cell of ``design.chosen`` (:func:`mcdesign.plots.cell_of` along x and y, the nearest grid
        point, the cell the maps mark), or cell 0 at (NaN, NaN) for an explicit vehicle."""
        if self.explicit:
            return 0, float("nan"), float("nan")
        dcfg = self.design_cfg
        assert dcfg is not None and dcfg.chosen is not None  # a components vehicle has a design block (__init__)
        xs, ys = dcfg.x_values, dcfg.y_values
        ix, iy = cell_of(xs, float(dcfg.chosen[0])), cell_of(ys, float(dcfg.chosen[1]))
        return iy * xs.size + ix, float(xs[ix]), float(ys[iy])  # axes (y, x), x fastest (Grid)

    def trajectories(self, n: int, results):
        """``n`` recorded closed loops: the first ``n`` of the sweep's own vehicles (same keys, same nominal
        design) of :meth:`record_cell`, flown by the engine (or MJX), with ``cell``, ``x_value``, ``y_value``
        (m). With ``montecarlo.implementation: engine`` their ``failed`` and ``final_distance`` are the sweep's
        per-vehicle outcomes of the cell; after a ``fused`` sweep the vehicles (perturbed parameters, initial
        states) are the sweep's but the replay draws the engine's noise, not the kernel's
        (:mod:`mcdesign.monospinner.fused`), so its outcomes are those of other noise on the same vehicles. A cell the Monte Carlo skipped (no hover, not controllable) is flown all
        the same."""
        if self._record is None or (not self.explicit and self.design_cfg.chosen is None):
            raise ConfigError("--record", "recording needs the montecarlo metric and design.chosen")
        cell, x, y = self.record_cell()
        out = self._record(n, cell, np.asarray(results["omega_BE_B"])[cell])
        return {**out, "cell": np.asarray(cell), "x_value": np.asarray(x), "y_value": np.asarray(y)}

    def to_dataset(self, grid: Grid, res):
        data_vars = {}
        for k, v in res.items():
            if k == "code":  # the first hover pass only seeds the second
                continue
            name = RENAMES.get(k, k)
            data_vars[name] = (_dims(k, v, grid.dims), grid.reshape(v), attrs_of(name))
        if "failures" in res:
            data_vars.update(self._failure_fraction(grid, res["failures"]))
        coords = {**grid.coords(), "axis": ("axis", np.array(["x", "y", "z"]), attrs_of("axis"))}
        if self.per_vehicle and self.mc_cfg is not None:
            coords["vehicle"] = ("vehicle", np.arange(self.mc_cfg.vehicles), attrs_of("vehicle"))
            coords["principal"] = ("principal", np.arange(1, 4), attrs_of("principal"))
        ds = xr.Dataset(data_vars, coords=coords)
        setup, dcfg, scfg = self.setup, self.design_cfg, self.sweep_cfg
        ds.attrs.update({
            "title": "mcdesign sweep of one explicit vehicle" if dcfg is None else
            "mcdesign sweep over the " + dcfg.vary + " position",
            "metrics": ",".join(scfg.metrics),
            "precision": self.precision,
            "control_rate_hz": float(setup.control.rate_hz),
            "noise_measurement_std": json.dumps(np.asarray(setup.noise.measurement).tolist()) if setup.noise else "",
            "noise_actuator_std": float(setup.noise.actuator) if setup.noise else float("nan"),
            "chosen_x": float(dcfg.chosen[0]) if dcfg is not None and dcfg.chosen is not None else float("nan"),
            "chosen_y": float(dcfg.chosen[1]) if dcfg is not None and dcfg.chosen is not None else float("nan"),
            "hover_codes": json.dumps({str(k): v for k, v in HOVER_REASONS.items()}),
        })
        if self.mc_cfg is not None:
            settings = self.mc_cfg.settings()
            if not jax.config.read("jax_enable_x64"):  # float64 is float32 without x64 mode
                settings["precision"] = "float32"
            ds.attrs["montecarlo"] = json.dumps(settings, default=str)
            ds.attrs["montecarlo_implementation"] = self.mc_implementation
        return ds

    def _failure_fraction(self, grid: Grid, failures: np.ndarray) -> dict:
        """``failure_fraction = failures / vehicles`` of each cell and its 95 % Clopper-Pearson interval
        (:func:`mcdesign.binomial.clopper_pearson`); NaN where no Monte Carlo ran (``failures`` NaN)."""
        assert self.mc_cfg is not None  # called only with a Monte Carlo block
        n = self.mc_cfg.vehicles
        k = grid.reshape(failures).astype(float)
        lower, upper = clopper_pearson(k, n, 0.95)
        frac = np.where(k >= 0, k / n, np.nan)
        return {name: (grid.dims, v, attrs_of(name)) for name, v in
                (("failure_fraction", frac), ("failure_fraction_lower", lower), ("failure_fraction_upper", upper))}

    def plot(self, ds, out: Path):
        """The maps of a design grid (:func:`plot_results`); one explicit vehicle has no map."""
        return [] if self.explicit else plot_results(ds, out)


_VEHICLE_DIMS = {"final_distance": ("vehicle",), "failed": ("vehicle",), "vehicle_mass": ("vehicle",),
                 "vehicle_inertia_moments": ("vehicle", "principal"), "vehicle_drag_factor": ("vehicle", "axis")}


def _dims(name: str, v: np.ndarray, grid_dims: tuple[str, ...]) -> tuple[str, ...]:
    """The dims of a per-cell output ``v`` (leading axis: cells) in the results: the grid's (``(y, x)``, none for
    one explicit vehicle) and its own."""
    if name == "omega_BE_B":
        return (*grid_dims, "axis")
    extra = _VEHICLE_DIMS.get(name, ())
    if len(extra) != np.ndim(v) - 1:
        raise ValueError(f"results variable {name}: per-cell shape {np.shape(v)[1:]} does not fit dims {extra}")
    return (*grid_dims, *extra)
