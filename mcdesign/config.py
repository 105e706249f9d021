"""Config loading and validation helpers shared by all studies.

A malformed config raises :class:`ConfigError` naming the offending field; the CLI prints its one-line
message and exits with status 2.
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

import numpy as np
import yaml

__all__ = ["ConfigError", "load_yaml", "check_keys", "get_number", "get_array", "get_int", "get_bool"]


class ConfigError(ValueError):
    """A bad config value: ``field`` is a dotted path such as ``vehicle.inertia_B``."""

    def __init__(self, field: str, message: str):
        self.field = field
        super().__init__(f"{field}: {message}")


class _Loader(yaml.SafeLoader):
    """SafeLoader that also reads ``6e-06`` / ``1E5`` as floats (YAML 1.1 needs a dot; YAML 1.2 does not)."""


_Loader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"""^(?:[-+]?(?:[0-9][0-9_]*)\.[0-9_]*(?:[eE][-+]?[0-9]+)?
    |[-+]?(?:[0-9][0-9_]*)(?:[eE][-+]?[0-9]+)
    |\.[0-9_]+(?:[eE][-+]?[0-9]+)?
    |[-+]?\.(?:inf|Inf|INF)
    |\.(?:nan|NaN|NAN))$""", re.X),
    list("-+0123456789."),
)


def load_yaml(path: str | Path) -> dict:
    path = Path(path)
    if not path.is_file():
        raise ConfigError(str(path), "config file not found")
    try:
        data = yaml.load(path.read_text(), Loader=_Loader)
    except yaml.YAMLError as e:
        raise ConfigError(str(path), f"not valid YAML ({str(e).splitlines()[0]})") from None
    if not isinstance(data, dict):
        raise ConfigError(str(path), "top level must be a mapping")
    return data


def check_keys(block: Any, field: str, allowed, required=()) -> dict:
    """``block`` must be a mapping with keys from ``allowed`` including all of ``required``."""
    if not isinstance(block, dict):
        raise ConfigError(field, f"must be a mapping, got {type(block).__name__}")
    for key in block:
        if key not in allowed:
            raise ConfigError(f"{field}.{key}" if field else str(key),
                              f"unknown key (allowed: {', '.join(sorted(allowed))})")
    for key in required:
        if key not in block:
            raise ConfigError(f"{field}.{key}" if field else key, "missing required key")
    return block


def _lookup(block: dict, key: str, field: str, default):
    """``(dotted name, value)``: the configured value, else ``default``; a missing key without default is an error."""
    name = f"{field}.{key}" if field else key
    if key not in block:
        if default is None:
            raise ConfigError(name, "missing required key")
        return name, default
    return name, block[key]


def get_number(block: dict, key: str, field: str, *, default=None, positive=False, nonnegative=False,
               minimum=None, maximum=None) -> float:
    name, v = _lookup(block, key, field, default)
    if key not in block:
        return float(v)
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise ConfigError(name, f"must be a number, got {v!r}")
    v = float(v)
    if not np.isfinite(v):
        raise ConfigError(name, f"must be finite, got {v}")
    if positive and v <= 0:
        raise ConfigError(name, f"must be positive, got {v}")
    if nonnegative and v < 0:
        raise ConfigError(name, f"must be non-negative, got {v}")
    if minimum is not None and v < minimum:
        raise ConfigError(name, f"must be >= {minimum}, got {v}")
    if maximum is not None and v > maximum:
        raise ConfigError(name, f"must be <= {maximum}, got {v}")
    return v


def get_int(block: dict, key: str, field: str, *, default=None, minimum=None) -> int:
    name, v = _lookup(block, key, field, default)
    if key not in block:
        return int(v)
    if isinstance(v, bool) or not isinstance(v, int):
        raise ConfigError(name, f"must be an integer, got {v!r}")
    if minimum is not None and v < minimum:
        raise ConfigError(name, f"must be >= {minimum}, got {v}")
    return v


def get_bool(block: dict, key: str, field: str, *, default: bool) -> bool:
    name = f"{field}.{key}" if field else key
    v = block.get(key, default)
    if not isinstance(v, bool):
        raise ConfigError(name, f"must be true or false, got {v!r}")
    return v


def get_array(block: dict, key: str, field: str, shape: tuple, *, default=None) -> np.ndarray:
    name = f"{field}.{key}" if field else key
    if key not in block:
        if default is None:
            raise ConfigError(name, "missing required key")
        return np.asarray(default, dtype=float)
    try:
        a = np.asarray(block[key], dtype=float)
    except (TypeError, ValueError):
        raise ConfigError(name, f"must be a numeric array of shape {shape}") from None
    if a.shape != tuple(shape):
        raise ConfigError(name, f"must have shape {tuple(shape)}, got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ConfigError(name, "must be finite")
    return a
