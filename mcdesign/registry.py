"""The vehicle models the API and the CLI know, by the name a config gives in its ``model:`` key."""

from __future__ import annotations

from typing import Any, Mapping

from .config import ConfigError
from .hexarotor import MODEL as HEXAROTOR
from .models import ModelSpec
from .monospinner import MODEL as MONOSPINNER
from .multicopter import MODEL as MULTICOPTER
from .quadrotor import MODEL as QUADROTOR

__all__ = ["MODELS", "DEFAULT_MODEL", "model_spec", "model_of"]

MODELS: dict[str, ModelSpec] = {m.name: m for m in (MONOSPINNER, QUADROTOR, HEXAROTOR, MULTICOPTER)}
DEFAULT_MODEL = MONOSPINNER.name


def model_spec(name: Any) -> ModelSpec:
    """The :class:`ModelSpec` called ``name``; a :class:`ConfigError` on ``model`` for an unknown one."""
    if not isinstance(name, str) or name not in MODELS:
        raise ConfigError("model", f"unknown model {name!r} (known: {', '.join(MODELS)})")
    return MODELS[name]


def model_of(data: Mapping) -> ModelSpec:
    """The model of a raw config mapping (``model:``, default the Monospinner)."""
    return model_spec(data.get("model", DEFAULT_MODEL))
