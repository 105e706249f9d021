"""The vehicle models the API and the CLI know, by the name a config gives in its ``model:`` key."""

from __future__ import annotations

from typing import Any, Mapping

from .config import ConfigError, ConfigModel
from .hexarotor import MODEL as HEXAROTOR
from .models import ModelSpec
from .monospinner import MODEL as MONOSPINNER
from .multicopter import MODEL as MULTICOPTER
from .quadrotor import MODEL as QUADROTOR

__all__ = ["MODELS", "DEFAULT_MODEL", "model_spec", "model_of", "spec_of"]

MODELS: dict[str, ModelSpec] = {m.name: m for m in (MONOSPINNER, QUADROTOR, HEXAROTOR, MULTICOPTER)}
DEFAULT_MODEL = MONOSPINNER.name


def model_spec(name: Any) -> ModelSpec:
    """The :class:`ModelSpec` called ``name``; a :class:`ConfigError` on ``model`` for an unknown one."""
    if not isinstance(name, str) or name not in MODELS:
        raise ConfigError("model", f"unknown model {name!r} (known: {', '.join(MODELS)})")
    return MODELS[name]


def model_of(data: Mapping[str, Any]) -> ModelSpec:
    """The model of a raw config mapping (``model:``, default the Monospinner)."""
    return model_spec(data.get("model", DEFAULT_MODEL))


def spec_of(config: ConfigModel) -> ModelSpec:
    """The model of a validated config: the :class:`ModelSpec` whose ``schema`` it is an instance of."""
    for spec in MODELS.values():
        if isinstance(config, spec.schema):
            return spec
    raise ConfigError("config", f"{type(config).__name__} is not the config of a known model (known: "
                      f"{', '.join(MODELS)})")
