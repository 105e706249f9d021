"""What a vehicle model offers the API and the CLI: one :class:`ModelSpec` per model package.

A model package (``mcdesign.monospinner``, ``mcdesign.quadrotor``, ``mcdesign.hexarotor``) exports ``MODEL``, a
:class:`ModelSpec`; :mod:`mcdesign.registry` collects them. A command that a model does not offer is ``None``
here, and the API answers it with a :class:`mcdesign.config.ConfigError` naming ``model``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Callable, NamedTuple

from .config import ConfigModel

__all__ = ["ModelSpec"]


class ModelSpec(NamedTuple):
    """One vehicle model: its config schema and the functions behind each command.

    ``schema``: the top-level :class:`~mcdesign.config.ConfigModel` (its ``model`` field names the model);
    ``analyze(config) -> dict`` and ``format_report(dict) -> str``: one design's report (``mcdesign analyze``);
    ``study(config, **options) -> mcdesign.sweeps.Study``: the grid study that :func:`mcdesign.sweeps.run_sweep`
    runs; ``study_options``: the keyword options it takes (``per_vehicle``: ``mcdesign sweep --per-vehicle``);
    ``simulate(config, out: Path | None) -> dict``: closed-loop scenarios (JSON-able summary; figures in ``out``);
    ``optimize(config, out: Path | None) -> dict``: continuous design optimization;
    ``plot(dataset, out: Path) -> list[Path]``: the figures of a sweep's results (``mcdesign plot``).
    """

    name: str
    description: str
    schema: type[ConfigModel]
    plot: Callable[[Any, Path], list[Path]]
    study: Callable[..., Any] | None = None
    simulate: Callable[[Any, Path | None], dict] | None = None
    analyze: Callable[[Any], dict] | None = None
    format_report: Callable[[dict], str] | None = None
    optimize: Callable[[Any, Path | None], dict] | None = None
    study_options: tuple[str, ...] = ()
