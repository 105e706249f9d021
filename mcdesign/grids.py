"""Sweeps over any config value: a ``grid:`` block maps dotted config paths to axes, and every model's study runs
once per combination of their values, through the one driver (:func:`mcdesign.sweeps.run_sweep`).

.. code-block:: yaml

    grid:
      noise.actuator: {values: [0.1, 0.2, 0.4]}                        # N
      montecarlo.perturbation.inertia: {start: 0.0, stop: 0.1, step: 0.05}
      control.rate_hz: {start: 250, stop: 2000, num: 4, log: true}       # Hz
      vehicle.components.points.electronics.position.0: {values: [-0.36, -0.32]}   # list entries by index

The results are N-dimensional: one dim per ``grid`` path (named by :func:`dim_name`, the path with ``_`` for
``.``: ``noise_actuator``; its coordinate carries the path as ``grid_path`` and ``long_name``, and the units),
followed by the model's own grid dims (the Monospinner's design ``y``, ``x``).

How the work is organised: each combination of ``grid`` values is a *group*, the model's study of the config
with those values set (the same config a single run with ``--set PATH=VALUE`` would get). A group's cells are one
contiguous block of the N-D grid, its stages are checkpointed under their own names, and its random keys come
from the seed and the cell index inside the model's own grid: a cell's numbers do not depend on the grid it sits
in, and equal those of the single run. A value that changes shapes or static structure (the control rate changes
the step count; the vehicle count) gets its own compiled program; values that are traced numbers (noise levels,
perturbation sizes, LQR costs, component masses and positions in the Monospinner study) are arguments of the
same program, so groups that differ only in them compile once.
"""

from __future__ import annotations

import itertools
import json
import math
import re
from pathlib import Path
from typing import Any

import numpy as np
import pydantic
import xarray as xr

from .config import ConfigError, ConfigModel, described, set_paths, validate_config
from .plots import heatmap, line_plot, save_figure
from .sweeps import Axis, Grid, Stage

__all__ = ["AxisSpec", "GridStudy", "axis_units", "schema_units", "dim_name", "stepped_count", "stepped_values", "decimals", "PREFERRED_VARIABLES"]

MAX_GROUPS = 100_000
"""The most combinations of ``grid`` values one sweep takes (each is a validated config and a study)."""

#: Variables the generic N-D figures draw when a results file has them (first the Monte Carlo, then the closed form).
PREFERRED_VARIABLES = ("failure_fraction", "failures", "log10_p_sat")

_UNITS_BY_SUFFIX = (("_hz", "Hz"), ("_s", "s"), ("_m", "m"), ("_deg", "degree"), ("_rad", "rad"), ("_n", "N"),
                    ("_kg", "kg"), ("_rel", "1"), ("vehicles", "1"), ("seed", "1"))
_UNITS_BY_PATH = {"noise.actuator": "N", "noise.measurement": "m, rad, rad/s or N (by entry)", "vehicle.mass": "kg",
                  "vehicle.max_thrust": "N", "vehicle.gravity": "m/s^2", "vehicle.motor_time_constant": "s",
                  "control.rate_hz": "Hz"}

_CF_UNITS = {"deg": "degree"}  # the schema's short symbols as UDUNITS writes them (CF-1.10 3.1)


def dim_name(path: str) -> str:
    """The dim (and coordinate) name of a ``grid:`` path in the results: the path with every character other than
    a letter, digit or ``_`` as ``_`` (``noise.actuator`` -> ``noise_actuator``), a CF-1.10 name (2.3); the path
    itself is the coordinate's ``grid_path`` attribute."""
    name = re.sub(r"[^0-9A-Za-z_]", "_", path)
    return name if name[:1].isalpha() else f"grid_{name}"


def schema_units(schema: type[pydantic.BaseModel], path: str) -> str | None:
    """The units a config schema declares (:func:`mcdesign.config.described`) for the field that the dotted
    ``path`` names or indexes into (``vehicle.com_offset_B.0``: the units of ``com_offset_B``); None where the
    schema declares none or the path leaves it, and for names, choices and blocks (``n/a``)."""
    root = schema.model_json_schema()
    defs = root.get("$defs", {})

    def branches(node: dict):
        """The node and every branch it refers to (``$ref``, ``anyOf``, ``oneOf``, ``allOf``)."""
        stack, seen = [node], []
        while stack:
            n = stack.pop()
            if "$ref" in n:
                stack.append(defs.get(n["$ref"].rsplit("/", 1)[-1], {}))
            for key in ("anyOf", "oneOf", "allOf"):
                stack.extend(n.get(key, []))
            seen.append(n)
        return seen

    nodes, units = [root], None
    for part in path.split("."):
        found = []
        for n in (b for node in nodes for b in branches(node)):
            if part in n.get("properties", {}):
                found.append(n["properties"][part])
            elif part.isdigit():
                items = n.get("prefixItems")
                found += [items[int(part)]] if items and int(part) < len(items) else []
                found += [n["items"]] if isinstance(n.get("items"), dict) else []
        if not found:
            return None
        nodes = found
        declared = {b["units"] for node in found for b in branches(node) if "units" in b}
        units = next(iter(declared)) if len(declared) == 1 else units
    return None if units in (None, "n/a") else _CF_UNITS.get(units, units)


def axis_units(path: str, schema: type[pydantic.BaseModel] | None = None) -> str:
    """Units of a grid path: those the config ``schema`` declares (:func:`schema_units`), else best knowledge
    (positions and offsets m, ``*_hz`` Hz, relative perturbations and costs 1)."""
    if path in _UNITS_BY_PATH:
        return _UNITS_BY_PATH[path]
    declared = None if schema is None else schema_units(schema, path)
    if declared is not None:
        return declared
    parts = path.split(".")
    if any("position" in q or "offset" in q for q in parts):
        return "m"
    if parts[0] == "montecarlo" and "perturbation" in parts:
        return "degree" if parts[-1].endswith("_deg") else "1"
    if "lqr_costs" in parts:
        return "1"
    for suffix, unit in _UNITS_BY_SUFFIX:
        if parts[-1].endswith(suffix):
            return unit
    return "1"


class AxisSpec(ConfigModel):
    """One grid axis: ``{values: [...]}``, ``{start, stop, step}`` (``stop`` included when it falls on the
    grid), or ``{start, stop, num}`` with ``log: true`` for logarithmic spacing."""

    values: list[Any] | None = described("the axis values, in the units of the swept key", "as the swept key", None)
    start: float | None = described("first value of a start/stop axis", "as the swept key", None)
    stop: float | None = described("last value (included when it falls on the grid)", "as the swept key", None)
    step: float | None = described("spacing of a linear axis", "as the swept key", None)
    num: int | None = described("number of values (linear, or logarithmic with log)", "1", None)
    log: bool = described("logarithmic spacing (with num)", "n/a", False)

    @pydantic.model_validator(mode="after")
    def _one_form(self):
        if self.values is not None:
            if self.start is not None or self.stop is not None or self.step is not None or self.num is not None:
                raise ValueError("give either values, or start/stop with step or num")
            if not self.values:
                raise ValueError("values must not be empty")
            return self
        if self.start is None or self.stop is None or (self.step is None) == (self.num is None):
            raise ValueError("give values, or start and stop with exactly one of step and num")
        if self.step is not None and (self.step <= 0 or self.log):
            raise ValueError("step must be positive (and log spacing needs num)")
        if self.num is not None and not 1 <= self.num <= 100_000:
            raise ValueError("num must be between 1 and 100000")
        if self.log and (self.start <= 0 or self.stop <= 0):
            raise ValueError("log spacing needs positive start and stop")
        if self.stop < self.start:
            raise ValueError(f"stop ({self.stop}) is below start ({self.start})")
        if self.step is not None and (self.stop - self.start) / self.step > 100_000:
            raise ValueError("more than 100000 values")
        return self

    def grid_values(self) -> np.ndarray:
        if self.values is not None:
            return np.asarray(self.values)
        assert self.start is not None and self.stop is not None  # the validator's start/stop form
        if self.num is not None:
            f = np.geomspace if self.log else np.linspace
            return f(self.start, self.stop, self.num)
        assert self.step is not None
        return stepped_values(self.start, self.stop, self.step)


def decimals(x: float) -> int:
    """The number of decimals of ``x`` written in its shortest form: 0.04 -> 2, 0.001 -> 3, 250 -> 0."""
    text = np.format_float_positional(float(x), trim="-")
    return len(text.split(".")[1]) if "." in text else 0


def stepped_count(start: float, stop: float, step: float) -> int:
    """How many values ``start + step k`` (``k = 0, 1, ...``) lie up to ``stop``, which counts when it falls on the
    grid to 1e-9 of a step; nothing is allocated, so a size can be checked before the values are made."""
    return int(np.floor((stop - start) / step + 1e-9)) + 1


def stepped_values(start: float, stop: float, step: float) -> np.ndarray:
    """``start + step k`` for ``k = 0, 1, ...`` up to ``stop`` (included when it falls on the grid, to 1e-9 of a
    step), each rounded to the decimals of ``start`` and ``step``: the values a user types (``-0.04``, not
    ``-0.03999999999999998``), so that ``ds.sel(y=-0.04)`` finds them. Without rounding (beyond 15 decimals)
    the values are the plain products."""
    values = start + step * np.arange(stepped_count(start, stop, step))
    d = max(decimals(start), decimals(step))
    return np.round(values, d) if d <= 15 else values


def _group_label(paths, values) -> str:
    return ", ".join(f"{p}={v:g}" if isinstance(v, (int, float)) else f"{p}={v}" for p, v in zip(paths, values))


class GridStudy:
    """The :class:`mcdesign.sweeps.Study` of a config with a ``grid:`` block: the model's study of every
    combination of the grid values (see the module docstring)."""

    def __init__(self, spec, config, **study_options):
        self.spec, self.config, self.model = spec, config, spec.name
        grid = config.grid
        base = config.to_dict()
        base.pop("grid", None)
        self.paths = list(grid)
        self.dims = [dim_name(p) for p in self.paths]
        for p, d in zip(self.paths, self.dims):
            if self.dims.count(d) > 1:
                clash = [q for q, e in zip(self.paths, self.dims) if e == d]
                raise ConfigError(f"grid.{p}", f"the paths {' and '.join(clash)} have the same dim name {d}")
        self.values = [grid[p].grid_values() for p in self.paths]
        combinations = math.prod(v.size for v in self.values)
        if combinations > MAX_GROUPS:
            raise ConfigError("grid", f"{float(combinations):.3g} combinations of grid values "
                              f"({' x '.join(str(v.size) for v in self.values)}; at most {MAX_GROUPS})")
        self.groups = list(itertools.product(*[v.tolist() for v in self.values]))
        self.studies = []
        for combo in self.groups:
            try:
                cfg = validate_config(spec.schema, set_paths(base, zip(self.paths, combo)))
            except ConfigError as e:
                raise ConfigError(f"grid.{e.field}", f"{e.message} (at {_group_label(self.paths, combo)})") from None
            self.studies.append(spec.study(cfg, **study_options))
        self.seed = self.studies[0].seed
        self.inner_axes = list(self.studies[0].axes())
        for s, combo in zip(self.studies, self.groups):
            if [(a.name, np.asarray(a.values).shape) for a in s.axes()] != \
                    [(a.name, np.asarray(a.values).shape) for a in self.inner_axes]:
                raise ConfigError("grid", f"the model's own grid changes with {_group_label(self.paths, combo)}; "
                                          "grid values must not change the design block")
        self.n_inner = Grid(self.inner_axes).n
        grouped = getattr(self.studies[0], "grouped_stages", None)
        # the stages that run every group's cell at once (sweeps.GroupedStudy), or none
        self.grouped_stages = list(grouped(self.studies) or []) if self.n_inner == 1 and grouped else []
        for p, d in zip(self.paths, self.dims):
            if d in [a.name for a in self.inner_axes]:
                raise ConfigError(f"grid.{p}", f"its dim name {d} is a dim of the model's own grid")

    def workload(self, grid: Grid) -> dict:
        """The size of the whole sweep for :func:`mcdesign.sweeps.check_workload`: the model's workload of every
        group, cells, vehicle-steps and per-cell results summed, the largest chunk, steps and recorded loop."""
        total: dict = {"cells": grid.n, "fields": {"cells": "grid"}}
        for study in self.studies:
            if not callable(getattr(study, "workload", None)):
                break
            w = dict(study.workload(Grid(study.axes())))
            fields = w.pop("fields", {})
            for key, value in w.items():
                if key == "vehicle_steps":
                    total[key] = total.get(key, 0) + value
                elif key == "bytes_per_cell":
                    total["bytes_results"] = total.get("bytes_results", 0) + value * w.get("cells", self.n_inner)
                elif key != "cells":
                    total[key] = max(total.get(key, 0), value)
            for key, field in fields.items():
                total["fields"].setdefault(key, field)
        if "bytes_results" in total:
            total["bytes_per_cell"] = total.pop("bytes_results") / grid.n
        total["fields"]["cells"] = "grid"
        return total

    def axes(self):
        outer = [Axis(d, v, {"long_name": p, "units": axis_units(p, self.spec.schema), "grid_path": p})
                 for p, d, v in zip(self.paths, self.dims, self.values)]
        return outer + self.inner_axes

    def stages(self, grid: Grid):
        """Every group's stages, each on its block of cells; a model whose studies have one cell and offer
        ``grouped_stages(studies)`` (:class:`mcdesign.sweeps.GroupedStudy`) runs those over every group's cell at
        once (one vmapped program per chunk of groups) and the rest per group; its ``grouped_dataset`` then reads
        the results back in one go."""
        n = self.n_inner
        stages = list(self.grouped_stages)
        for g, (study, combo) in enumerate(zip(self.studies, self.groups)):
            inner_grid = Grid(study.axes())
            lo = g * n
            for st in (study.stages(inner_grid, grouped=True) if self.grouped_stages else study.stages(inner_grid)):
                stages.append(self._wrap(st, lo, n, _group_label(self.paths, combo), g))
        return stages

    @staticmethod
    def _wrap(st: Stage, lo: int, n: int, label: str, g: int) -> Stage:
        def part(done):
            return {k: v[lo:lo + n] for k, v in done.items()}

        def compute(cells, done):
            return st.compute(np.asarray(cells) - lo, part(done))

        def select(done):
            return np.asarray(st.select(part(done)), dtype=np.int64) + lo

        return Stage(f"{st.name}.g{g:05d}", f"{st.label} [{label}]", st.chunk_size, compute,
                     select=None if st.select is None else select, fill=st.fill, unit=st.unit, block=(lo, lo + n))

    def to_dataset(self, grid: Grid, results):
        n = self.n_inner
        if self.grouped_stages:
            out = self.studies[0].grouped_dataset(self.studies, grid, results)
        else:
            parts = []
            for g, (study, combo) in enumerate(zip(self.studies, self.groups)):
                ds = study.to_dataset(Grid(study.axes()), {k: v[g * n:(g + 1) * n] for k, v in results.items()})
                parts.append(ds.expand_dims({d: [v] for d, v in zip(self.dims, combo)}))
            out = xr.combine_by_coords(parts, combine_attrs="drop_conflicts")
            # combining sorts every coordinate; a categorical axis (names: failed sets, inertia models) keeps the
            # order the config gives
            out = out.sel({d: v for d, v in zip(self.dims, self.values) if not np.issubdtype(v.dtype, np.number)})
        for a in self.axes()[: len(self.paths)]:
            out[a.name].attrs.update(a.attrs)
        out = out.transpose(*self.dims, *[a.name for a in self.inner_axes], ...)
        out.attrs["grid_json"] = json.dumps({p: np.asarray(v).tolist() for p, v in zip(self.paths, self.values)})
        return out

    def trajectories(self, n: int, results):
        return self.studies[0].trajectories(n, {k: v[: self.n_inner] for k, v in results.items()})

    def plot(self, ds, out: Path) -> list[Path]:
        return plot_grid(ds, out)


def plot_grid(ds, out: Path, *, x: str | None = None, y: str | None = None, facet: str | None = None) -> list[Path]:
    """The generic figures of an N-D results file: for each preferred variable, a heatmap over two dims
    (default: the last two) faceted by a third, or a line plot with 95 % bands over a single varying dim."""
    made = []
    varying = [d for d in ds[next(iter(v for v in PREFERRED_VARIABLES if v in ds), list(ds.data_vars)[0])].dims
               if ds.sizes[d] > 1]
    for var in (v for v in PREFERRED_VARIABLES if v in ds):
        if x is not None and y is not None or len(varying) >= 2:
            xx = x or varying[-1]
            yy = y or varying[-2]
            ff = facet if facet is not None else next((d for d in varying if d not in (xx, yy)), None)
            fig = heatmap(ds, var, x=xx, y=yy, facet=ff)
        elif varying:
            fig = line_plot(ds, var, x=x or varying[0])
        else:
            continue
        made += save_figure(fig, Path(out) / f"grid_{var}")
    return made
