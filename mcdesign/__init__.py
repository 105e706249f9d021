"""mcdesign: Monte Carlo robustness design of highly underactuated flying vehicles, in JAX.

The Python API (each function takes a config: a YAML path, a mapping, or the result of :func:`load_config`):

* :func:`load_config` ``(source, overrides=()) -> config``: the validated, frozen config (``--set`` overrides);
* :func:`analyze` ``(config) -> dict``: one design's report (Monospinner: hover (11)-(12), equilibrium (27),
  A_c/B_c (43), controllability (35)-(39), LQR (44), saturation probability (46)-(54));
* :func:`sweep` ``(config, *, out=None, overrides=(), resume=True) -> xarray.Dataset``: the grid study
  (Figs. 6-7: closed-form saturation map and Monte Carlo failure counts of Section 5.2.2);
* :func:`simulate` ``(config, *, out=None) -> dict``: closed-loop scenarios (Figs. 8-9 for the Monospinner);
* :func:`optimize` ``(config, *, out=None) -> dict``: gradient-based design optimization (optax);
* :func:`open_results` ``(path) -> xarray.Dataset`` and :func:`plot` ``(results, out=None) -> list[Path]``;
* :func:`example_config` ``(name) -> Path``: a shipped example config (``"default"``, ``"monospinner_paper"``, ...).

These names, :class:`ConfigError` and the submodules load on first use (module ``__getattr__``): ``import
mcdesign`` itself imports neither JAX nor the models, so ``mcdesign --version`` answers at once.

JAX runs in float64 mode (the reference precision of every computation here) from its first import on, whoever
imports it (:mod:`mcdesign.jax_settings`); set the environment variable ``MCDESIGN_X64=0`` before import to keep
JAX's float32 default. Float32 fast paths are selected explicitly (``precision: float32`` in configs). JAX's
persistent compilation cache is on (:mod:`mcdesign.cache`; ``MCDESIGN_CACHE=0`` turns it off).
"""

import importlib as _importlib
import importlib.util as _importlib_util
import os as _os
from typing import TYPE_CHECKING as _TYPE_CHECKING, Any as _Any

from . import interrupts as _interrupts

_interrupts.exit_during_startup()  # the ``mcdesign`` command: a signal while it imports ends it with one line

# XLA's CPU runtime can deadlock when several batched LAPACK kernels (LU, triangular solves, SVD) share a small
# thread pool (seen on 2-core machines: every thread waits on work queued behind itself). The concurrency-
# optimized scheduler is what interleaves them; turning it off removes the hang. The flag only concerns the CPU
# backend and is read when a backend starts, so it must be set before the first computation.
_FLAG = "--xla_cpu_enable_concurrency_optimized_scheduler=false"
if _os.environ.get("MCDESIGN_XLA_CPU_WORKAROUND", "1") != "0" and _FLAG not in _os.environ.get("XLA_FLAGS", ""):
    _os.environ["XLA_FLAGS"] = (_os.environ.get("XLA_FLAGS", "") + " " + _FLAG).strip()

from .jax_settings import apply_on_jax_import as _apply_on_jax_import  # noqa: E402
from .version import __version__  # noqa: E402

_apply_on_jax_import()

__all__ = ["__version__", "load_config", "analyze", "sweep", "simulate", "optimize", "open_results", "plot",
           "example_config", "example_configs", "ConfigError"]

if _TYPE_CHECKING:  # the signatures type checkers see; at run time the names load in __getattr__
    from .api import (
        analyze,
        example_config,
        example_configs,
        load_config,
        open_results,
        optimize,
        plot,
        simulate,
        sweep,
    )
    from .config import ConfigError

#: The public names and the submodule each is loaded from on first use.
_HOMES = {**{name: "api" for name in ("load_config", "analyze", "sweep", "simulate", "optimize", "open_results",
                                      "plot", "example_config", "example_configs")},
          "ConfigError": "config"}


def __getattr__(name: str) -> _Any:
    """The public API names (loaded from their module on first use), and submodules not yet imported."""
    if name in _HOMES:
        value = getattr(_importlib.import_module(f".{_HOMES[name]}", __name__), name)
        globals()[name] = value
        return value
    if not name.startswith("_") and _importlib_util.find_spec(f"{__name__}.{name}") is not None:
        return _importlib.import_module(f".{name}", __name__)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
