"""The multicopter study: the one design of a config's vehicle (a 0-dimensional study that ``grid:`` blocks over
any config path extend: arm length, rotor tilt, centre-of-mass offset, the failed set, noise), run by the shared
driver :func:`mcdesign.sweeps.run_sweep`.

Stages per cell: ``design`` (relaxed hover, linear model, PBH, LQR and, with the saturation metric, (46)-(54)
per rotor and for any rotor) and, with the montecarlo metric, ``montecarlo``
(:func:`mcdesign.multicopter.loop.montecarlo_stage`) where the design has a hover and is controllable: the
failed set from the start, or (``montecarlo.failure.at_s``) failing at a time during the healthy hover.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import xarray as xr

from ..binomial import clopper_pearson
from ..cf import bool_attrs, flag_attrs
from ..config import ConfigError
from ..grids import plot_grid
from ..sweeps import Stage
from .analyze import design_of, design_rows
from .hover import HOVER_REASONS
from .loop import montecarlo_stage
from .schema import MulticopterConfig

__all__ = ["MulticopterStudy"]



def _q(long_name: str, units: str) -> dict:
    return {"long_name": long_name, "units": units}


VARIABLES = {
    "hover_ok": ("", bool_attrs("a relaxed hover exists", "no relaxed hover", "relaxed hover")),
    "hover_code": ("", flag_attrs("relaxed hover status", {0: "hover found", **{k: v for k, v in
                                                                                  HOVER_REASONS.items() if k}})),
    "omega_bar_BE_B": ("axis", _q("hover body rate omega_bar_BE^B in B", "rad/s")),
    "omega_bar": ("", _q("signed hover spin rate about the vertical n_a", "rad/s")),
    "f_bar": ("rotor", _q("hover thrust of each rotor (0 for failed rotors)", "N")),
    "Omega_bar": ("rotor", _q("hover propeller speed relative to the body (0 for failed rotors)", "rad/s")),
    "failed_count": ("", _q("number of failed rotors", "1")),
    "controllable": ("", bool_attrs("(A_c, B_c) passes the PBH test (35)", "not controllable", "controllable")),
    "lqr_ok": ("", bool_attrs("the LQR gain (44) exists", "no LQR gain", "LQR gain")),
    "log10_p_sat": ("", _q("log10 of the union bound of the probability per control step that any working rotor "
                           "leaves [0, f_max], (46)-(54)", "1")),
    "log10_p_sat_lower": ("", _q("log10 of the largest per-rotor probability of leaving [0, f_max] (a lower "
                                 "bound of the any-rotor probability)", "1")),
    "log10_p_leave_rotor": ("rotor", _q("log10 of the probability per control step that the rotor leaves "
                                        "[0, f_max], (46)-(54) (NaN for failed rotors)", "1")),
    "std_u_rotor": ("rotor", _q("standard deviation of the rotor's thrust input u_true, (54)", "N")),
    "failures": ("", {**_q("Monte Carlo vehicles that failed", "1"),
                      "comment": "NaN where no Monte Carlo ran (the design has no hover or is not controllable)"}),
    "median_final_distance": ("", _q("median final distance to the reference of the Monte Carlo vehicles", "m")),
    "saturated_fraction": ("", _q("fraction of the Monte Carlo vehicles' control steps with a working rotor's "
                                  "command at 0 or f_max", "1")),
}


class MulticopterStudy:
    """The :class:`mcdesign.sweeps.Study` of a multicopter config: one cell (no dims of its own)."""

    model = "multicopter"

    def __init__(self, config: MulticopterConfig):
        self.config = config
        self.seed = config.sweep.seed
        metrics = config.sweep.metrics
        if "saturation" in metrics and config.noise is None:
            raise ConfigError("noise", "the saturation metric needs a noise block")
        self.montecarlo = "montecarlo" in metrics
        self._record = None
        self._design = None

    def axes(self):
        return []

    def workload(self, grid) -> dict:
        mc = self.config.montecarlo
        steps = int(round(mc.duration_s * self.config.control.rate_hz)) * mc.substeps
        out = {"cells": grid.n, "bytes_per_cell": 1024, "fields": {"cells": "grid"}}
        if self.montecarlo:
            out.update(steps=steps, vehicle_steps=grid.n * mc.vehicles * steps,
                       bytes_per_cell_run=mc.vehicles * 8192)
            out["fields"].update(vehicle_steps="montecarlo.vehicles", steps="montecarlo.duration_s",
                                 bytes_per_cell_run="montecarlo.vehicles")
        return out

    @property
    def design(self):
        """``(params, hover, design, keep_yaw)`` of the config's vehicle (:func:`design_of`), computed once, for the
        Monte Carlo stage and the recording."""
        if self._design is None:
            self._design = design_of(self.config)
        return self._design

    def _design_stage(self, studies) -> Stage:
        """One stage of the design rows (:func:`design_rows`) of ``studies``' cells, cell ``i`` the one of
        ``studies[i]``, in chunks of ``sweep.chunk_size`` designs per vmapped call."""
        configs = [s.config for s in studies]

        def compute(cells, done):
            return design_rows([configs[i] for i in np.asarray(cells)])

        return Stage("design", "multicopter design + saturation", self.config.sweep.chunk_size, compute)

    def stages(self, grid, *, grouped: bool = False):
        """The stages of this study's one cell; ``grouped``: without the design stage, which
        :meth:`grouped_stages` runs for every group of a ``grid:`` sweep at once."""
        stages = [] if grouped else [self._design_stage([self])]
        if self.montecarlo:
            stage, self._record = montecarlo_stage(self)
            stages.append(stage)
        return stages

    @staticmethod
    def grouped_stages(studies) -> list[Stage] | None:
        """The stages that run the cells of many studies (a ``grid:`` sweep's groups, one cell each) together: the
        design stage, vmapped over the groups (:func:`design_rows`); None where the groups' rotor counts or metrics
        differ (their rows differ in shape), which leaves every group its own design stage."""
        shapes = {(len(s.config.vehicle.rotors), tuple(s.config.sweep.metrics)) for s in studies}
        return [studies[0]._design_stage(studies)] if len(shapes) == 1 else None

    def to_dataset(self, grid, results) -> xr.Dataset:
        return self._dataset(grid, results, self.config.montecarlo.vehicles)

    @staticmethod
    def grouped_dataset(studies, grid, results) -> xr.Dataset:
        """The Dataset of :meth:`grouped_stages`' sweep in one go (``grid``: the groups' dims, cell ``i`` the one of
        ``studies[i]``), equal to combining every study's :meth:`to_dataset`."""
        vehicles = np.array([s.config.montecarlo.vehicles for s in studies])
        return studies[0]._dataset(grid, results, vehicles)

    def _dataset(self, grid, results, vehicles) -> xr.Dataset:
        """``vehicles``: the Monte Carlo's vehicle count, one, or one per cell."""
        data = {}
        for k, v in results.items():
            extra, attrs = VARIABLES.get(k, ("", _q(k, "1")))
            dims = (*grid.dims, *((extra,) if extra else ()))
            data[k] = (dims, grid.reshape(v), attrs)
        if "failures" in results:
            n = grid.reshape(vehicles) if np.ndim(vehicles) else vehicles
            k = grid.reshape(results["failures"]).astype(float)
            lower, upper = clopper_pearson(k, n, 0.95)
            data["failure_fraction"] = (grid.dims, np.where(k >= 0, k / n, np.nan),
                                        _q("fraction of the Monte Carlo vehicles that failed", "1"))
            data["failure_fraction_lower"] = (grid.dims, lower, _q("95 % Clopper-Pearson lower bound", "1"))
            data["failure_fraction_upper"] = (grid.dims, upper, _q("95 % Clopper-Pearson upper bound", "1"))
        N = len(self.config.vehicle.rotors)
        coords = {**grid.coords(), "axis": ("axis", np.array(["x", "y", "z"]), {"long_name": "axis of B"}),
                  "rotor": ("rotor", np.arange(N), {"long_name": "rotor index", "units": "1"})}
        ds = xr.Dataset(data, coords=coords)
        ds.attrs.update({"title": "mcdesign multicopter study", "metrics": ",".join(self.config.sweep.metrics),
                         "hover_codes": json.dumps({str(k): v for k, v in HOVER_REASONS.items()})})
        return ds

    def trajectories(self, n: int, results):
        if self._record is None:
            raise ConfigError("--record", "recording needs the montecarlo metric")
        return self._record(n)

    def plot(self, ds, out: Path):
        return []  # one design has no map; grid: studies draw the generic N-D figures (mcdesign.grids.plot_grid)


def plot_results(ds, out: Path) -> list[Path]:
    """``mcdesign plot``: the generic N-D figures of a results file."""
    return plot_grid(ds, out)
