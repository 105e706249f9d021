"""The Python API: every command of the CLI as a function that takes a config and returns data.

A config argument may be a path to a YAML file, a mapping, or a config already returned by
:func:`load_config`; ``overrides`` are ``dotted.key=value`` strings applied before validation (the CLI's
``--set``). Nothing is written unless ``out`` is given.
"""

from __future__ import annotations

import os
from importlib import resources
from pathlib import Path
from typing import TYPE_CHECKING, Any, Callable, Iterable, Mapping

from .config import ConfigError, ConfigModel, ResultsError, apply_overrides, load_yaml, validate_config
from .grids import GridStudy, plot_grid
from .models import ModelSpec
from .registry import MODELS, model_of, model_spec, spec_of
from .results import read_dataset
from .sweeps import check_output_folder, run_sweep
from .timing import Timer

if TYPE_CHECKING:
    import xarray as xr

__all__ = ["load_config", "analyze", "sweep", "simulate", "optimize", "open_results", "plot", "example_config",
           "example_configs"]

PathLike = str | os.PathLike[str]
"""A file or folder name: a string or a :class:`pathlib.Path`."""

ConfigLike = PathLike | Mapping[str, Any] | ConfigModel
"""A config: the path of a YAML file, its content as a mapping, or a config returned by :func:`load_config`."""


def example_configs() -> list[str]:
    """The names of the example configs that ship with the package (``configs/*.yaml``)."""
    return sorted(p.name.removesuffix(".yaml") for p in resources.files("mcdesign").joinpath("configs").iterdir()
                  if p.name.endswith(".yaml"))


def example_config(name: str) -> Path:
    """The path of a shipped example config, e.g. ``example_config("default")`` (see :func:`example_configs`);
    it works from an installed package as from a checkout."""
    path = resources.files("mcdesign").joinpath("configs", f"{name.removesuffix('.yaml')}.yaml")
    if not path.is_file():
        raise ConfigError("config", f"no example config {name!r} (known: {', '.join(example_configs())})")
    return Path(str(path))


def load_config(source: ConfigLike, overrides: Iterable[str] = ()) -> ConfigModel:
    """The validated, frozen config of ``source`` (a YAML path or a mapping) with ``overrides`` applied.

    Raises :class:`mcdesign.config.ConfigError` naming the first bad field."""
    if isinstance(source, ConfigModel):
        if not overrides:
            return source
        source = source.to_dict()
    if not isinstance(source, (str, os.PathLike, Mapping)):
        raise ConfigError("config", f"must be a path to a YAML file, a mapping or a config from load_config, "
                          f"got {type(source).__name__}")
    data = load_yaml(source) if isinstance(source, (str, os.PathLike)) else dict(source)
    data = apply_overrides(data, overrides)
    spec = model_of(data)
    return validate_config(spec.schema, data)


def _resolve(config: ConfigLike, overrides: Iterable[str]) -> tuple[ModelSpec, ConfigModel]:
    cfg = load_config(config, overrides)
    return spec_of(cfg), cfg


def _offered(spec: ModelSpec, command: str) -> Callable[..., Any]:
    fn = getattr(spec, command)
    if fn is None:
        offered = [c for c in ("analyze", "sweep", "simulate", "optimize")
                   if getattr(spec, "study" if c == "sweep" else c) is not None]
        raise ConfigError("model", f"{spec.name} has no {command} command (it offers: {', '.join(offered)})")
    return fn


def analyze(config: ConfigLike, overrides: Iterable[str] = ()) -> dict[str, Any]:
    """One design's report (Monospinner: hover (11)-(12), equilibrium (27), A_c/B_c (43), eigenvalues,
    controllability (35)-(39), LQR gain (44) and, with a ``noise`` block, the saturation probability
    (46)-(54)), as JSON-able data."""
    spec, cfg = _resolve(config, overrides)
    return _offered(spec, "analyze")(cfg)


def sweep(config: ConfigLike, *, out: PathLike | None = None, overrides: Iterable[str] = (),
          resume: bool = True, record: int = 0, progress: bool = True, timer: Timer | None = None,
          per_vehicle: bool = False, force: bool = False, break_lock: bool = False,
          command: str | None = None) -> xr.Dataset:
    """Evaluate the config's grid study and return its ``xarray.Dataset``.

    With ``out``: checkpoints in ``OUT/checkpoints`` (a rerun continues; a folder holding another config's
    work is refused, ``resume=False`` discards it), ``OUT/results.nc``, figures, and ``record`` recorded closed
    loops in ``OUT/trajectories.npz``; ``break_lock`` removes the folder's lock whoever holds it.
    ``per_vehicle``: keep every Monte Carlo vehicle's outcome and perturbation draws (dims ``(y, x, vehicle)``;
    models that do not offer it raise a :class:`ConfigError` naming ``--per-vehicle``). ``force``: run beyond
    the sanity limits on cells, vehicle-steps and steps per vehicle (:data:`mcdesign.sweeps.LIMITS`). ``command``: what the results
    record as the command that made them (attribute ``command_line``; default: this call, as
    ``mcdesign.sweep('CONFIG', overrides=[...], ...)`` with the arguments given)."""
    timer = Timer() if timer is None else timer
    if record < 0:
        raise ConfigError("--record", f"must be a non-negative number of trajectories, got {record}")
    with timer.section("config"):
        spec, cfg = _resolve(config, overrides)
        make = _offered(spec, "study")
        options = _study_options(spec, per_vehicle=per_vehicle)
        study = GridStudy(spec, cfg, **options) if getattr(cfg, "grid", None) else make(cfg, **options)
    if command is None:
        command = _call_text("sweep", config, out=out, overrides=list(overrides), resume=resume, record=record,
                             per_vehicle=per_vehicle, force=force, break_lock=break_lock)
    return run_sweep(study, None if out is None else os.fspath(out), restart=not resume, record=record, progress=progress, timer=timer, force=force,
                     break_lock=break_lock, command=command)


_DEFAULTS: dict[str, Any] = {"out": None, "overrides": [], "resume": True, "record": 0, "per_vehicle": False, "force": False, "break_lock": False}


def _call_text(function: str, config: ConfigLike, **arguments: Any) -> str:
    """An API call as Python text: ``mcdesign.FUNCTION('CONFIG', NAME=VALUE, ...)`` with the arguments that differ
    from their defaults (a config given as data shows as ``<dict>`` or ``<MonospinnerConfig>``: the results hold
    it in full as ``config_yaml``)."""
    source = repr(str(config)) if isinstance(config, (str, os.PathLike)) else f"<{type(config).__name__}>"
    given = [f"{k}={repr(str(v)) if isinstance(v, os.PathLike) else repr(v)}" for k, v in arguments.items()
             if v != _DEFAULTS.get(k)]
    return f"mcdesign.{function}({', '.join([source, *given])})"


def _study_options(spec: ModelSpec, **options: bool) -> dict[str, bool]:
    """The options set (true) among ``options``, checked against what the model's study takes
    (``ModelSpec.study_options``)."""
    chosen: dict[str, bool] = {k: v for k, v in options.items() if v}
    for k in chosen:
        if k not in spec.study_options:
            flag = "--" + k.replace("_", "-")
            raise ConfigError(flag, f"{spec.name} sweeps do not offer {flag}")
    return chosen


def simulate(config: ConfigLike, *, out: PathLike | None = None, overrides: Iterable[str] = ()) -> dict[str, Any]:
    """The model's closed-loop scenarios (Monospinner: the Fig. 8 reference step and the Fig. 9 hand launch);
    returns a JSON-able summary; time-history figures go to ``out`` when given."""
    spec, cfg = _resolve(config, overrides)
    run = _offered(spec, "simulate")
    return run(cfg, None if out is None else check_output_folder(os.fspath(out), entries={}))


def optimize(config: ConfigLike, *, out: PathLike | None = None, overrides: Iterable[str] = ()) -> dict[str, Any]:
    """Gradient-based design optimization (optax) of the config's ``optimize:`` variables; returns the summary."""
    spec, cfg = _resolve(config, overrides)
    run = _offered(spec, "optimize")
    return run(cfg, None if out is None else check_output_folder(os.fspath(out), entries={}))


def open_results(path: PathLike) -> xr.Dataset:
    """A sweep's results (``DIR`` or ``DIR/results.nc``) as an ``xarray.Dataset``."""
    p = Path(path)
    if p.is_dir():
        p = p / "results.nc"
    if not p.is_file():
        raise ResultsError(str(path), "no sweep results here (expected a results.nc written by mcdesign sweep)")
    return read_dataset(p)


def _dim_of(ds: xr.Dataset, option: str, name: str | None) -> str | None:
    """The dim ``name`` of ``ds``, given as a dim or as the dotted ``grid:`` path of one (its coordinate's
    ``grid_path``); a :class:`ConfigError` naming ``option`` when there is none."""
    if name is None or name in ds.dims:
        return name
    for d in ds.dims:
        if d in ds.coords and ds[d].attrs.get("grid_path") == name:
            return str(d)
    raise ConfigError(option, f"no dim {name!r} in these results (dims: {', '.join(map(str, ds.dims))})")


def plot(results: PathLike | xr.Dataset, out: PathLike | None = None, *, x: str | None = None, y: str | None = None,
         facet: str | None = None) -> list[Path]:
    """Redraw the figures of a sweep (a results folder, file or Dataset) into ``out`` (default: the folder).
    ``x``, ``y``, ``facet`` (dim names, or the dotted ``grid:`` paths of them) draw the generic N-D heatmaps of
    :func:`mcdesign.grids.plot_grid`."""
    if isinstance(results, (str, os.PathLike)):
        ds = open_results(results)
        folder = Path(results) if Path(results).is_dir() else Path(results).parent
    else:
        ds, folder = results, None
    target = Path(out) if out is not None else folder
    if target is None:
        raise ConfigError("out", "plotting a Dataset needs an output folder")
    source = str(results) if isinstance(results, (str, os.PathLike)) else "the Dataset"
    _check_results(ds, source)
    x, y, facet = (_dim_of(ds, name, d) for name, d in (("--x", x), ("--y", y), ("--facet", facet)))
    chosen = [(name, d) for name, d in (("--x", x), ("--y", y), ("--facet", facet)) if d is not None]
    for i, (name, d) in enumerate(chosen):
        for other, d_other in chosen[:i]:
            if d == d_other:
                raise ConfigError(name, f"must differ from {other} (both are {d!r})")
    target = check_output_folder(target, field="out" if out is not None else "dir", entries={})
    if x is not None or y is not None or facet is not None or "grid_json" in ds.attrs:
        made = plot_grid(ds, target, x=x, y=y, facet=facet)
    else:
        made = model_spec(ds.attrs["model"]).plot(ds, target)
    if not made:
        raise ResultsError(source, f"nothing to draw: these {ds.attrs['model']} results hold none of the "
                           f"variables its figures show (they hold: {', '.join(map(str, ds.data_vars)) or 'none'})")
    return made


def _check_results(ds: xr.Dataset, source: str) -> None:
    """Refuse (a :class:`ResultsError` naming ``source``) a Dataset that is not a sweep's results: the
    ``model`` (a known one) and ``config_yaml`` attributes that every sweep writes, and at least one variable."""
    for attr in ("model", "config_yaml"):
        if attr not in ds.attrs:
            raise ResultsError(source, f"not results of mcdesign sweep (no {attr!r} attribute)")
    if ds.attrs["model"] not in MODELS:
        raise ResultsError(source, f"results of an unknown model {ds.attrs['model']!r} (known: {', '.join(MODELS)})")
    if not ds.data_vars:
        raise ResultsError(source, "holds no variables")
