"""Config machinery shared by every model: YAML loading, ``--set`` overrides, typed frozen config models
and one-line located errors.

Each model declares its schema as :class:`ConfigModel` subclasses (pydantic v2, unknown keys rejected, frozen,
strict numbers: ``true`` or ``"1.5"`` is not a number). :func:`validate_config` turns the first validation
error into a :class:`ConfigError` whose ``field`` is the dotted path of the offending key
(``vehicle.components.rods[1]``); the CLI prints ``mcdesign: config error: FIELD: MESSAGE`` and exits with 2.
"""

from __future__ import annotations

import re
from pathlib import Path
import copy
from collections.abc import Iterable
from typing import Annotated, Any, Mapping, TypeVar

import numpy as np
import pydantic
import yaml

__all__ = ["ConfigError", "ConfigModel", "Seed", "SEED_MAX", "load_yaml", "parse_scalar", "apply_overrides",
           "validate_config", "field_name", "check_keys", "get_number", "get_array", "get_int", "get_bool"]


class ConfigError(ValueError):
    """A bad config value: ``field`` is a dotted path such as ``vehicle.inertia_B``."""

    def __init__(self, field: str, message: str):
        self.field = field
        self.message = message
        super().__init__(f"{field}: {message}")


class ResultsError(ConfigError):
    """Missing or unreadable sweep results: ``field`` is the path (the CLI exits 2 with ``mcdesign: error:``)."""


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


# ----------------------------------------------------------------------------------------------------------
# typed configs and --set overrides
# ----------------------------------------------------------------------------------------------------------

class ConfigModel(pydantic.BaseModel):
    """Base of every config block: unknown keys are errors, instances are frozen, numbers are strict."""

    model_config = pydantic.ConfigDict(extra="forbid", frozen=True, strict=True, arbitrary_types_allowed=True)

    def to_dict(self) -> dict:
        """The resolved config (defaults filled in) as plain YAML-able data."""
        return self.model_dump(mode="json", by_alias=True)


SEED_MAX = 2**63 - 1
"""The largest seed ``jax.random.PRNGKey`` takes (a signed 64-bit integer)."""

Seed = Annotated[int, pydantic.Field(ge=0, le=SEED_MAX)]
"""A random seed: an integer in ``[0, 2**63 - 1]``, the range of ``jax.random.PRNGKey``."""

M = TypeVar("M", bound=pydantic.BaseModel)


def field_name(loc: Iterable, prefix: str = "") -> str:
    """A pydantic error location as a dotted path, list indices in brackets: ``vehicle.components.rods[1]``."""
    out = prefix
    for part in loc:
        if isinstance(part, int):
            out += f"[{part}]"
        elif str(part).startswith(("function-", "union[", "tagged-union[")) or part in ("list", "dict"):
            continue  # pydantic's names of validator/union branches are not config keys
        else:
            out = f"{out}.{part}" if out else str(part)
    return out


def _message(err: dict) -> str:
    kind, msg = err["type"], err["msg"]
    if kind == "missing":
        return "missing required key"
    if kind == "extra_forbidden":
        return "unknown key"
    if kind in ("value_error", "assertion_error"):
        return msg.removeprefix("Value error, ").removeprefix("Assertion failed, ")
    got = err.get("input")
    if isinstance(got, (str, int, float, bool, type(None))) or (isinstance(got, list) and len(got) < 10):
        return f"{msg[:1].lower()}{msg[1:]}, got {got!r}"
    return f"{msg[:1].lower()}{msg[1:]}"


def validate_config(model: type[M], data: Any, prefix: str = "") -> M:
    """``model.model_validate(data)``, with the first error raised as a :class:`ConfigError` naming its field.

    A :class:`ConfigError` raised inside a validator (a check that needs several fields) passes through."""
    try:
        return model.model_validate(data)
    except pydantic.ValidationError as e:
        err = e.errors(include_url=False)[0]
        ctx = err.get("ctx", {})
        inner = ctx.get("error")
        if isinstance(inner, ConfigError):
            name = ".".join(p for p in (field_name(err["loc"], prefix), inner.field) if p)
            raise ConfigError(name, inner.message) from None
        name = field_name(err["loc"], prefix) or prefix or model.__name__
        raise ConfigError(name, _message(err)) from None


def parse_scalar(text: str) -> Any:
    """A ``--set`` value read as a YAML scalar (or flow sequence/mapping): ``1e-3`` and ``0.2`` are floats,
    ``true`` a bool, ``[1, 2]`` a list, anything else a string."""
    try:
        return yaml.load(text, Loader=_Loader) if text.strip() else ""
    except yaml.YAMLError as e:
        raise ConfigError(text, f"not a valid YAML value ({str(e).splitlines()[0]})") from None


def apply_overrides(cfg: Mapping, overrides: Iterable[str]) -> dict:
    """A copy of ``cfg`` with each ``dotted.key=value`` set (``--set``). Integer parts index lists
    (``vehicle.components.points.electronics.position.0=-0.3``); missing mappings are created, so the schema
    then names any unknown key; an index outside its list, or a path through a scalar, is an error naming it."""
    if isinstance(overrides, (str, bytes)) or not isinstance(overrides, Iterable):
        raise ConfigError("overrides", f"must be a list of 'dotted.key=value' strings, got {type(overrides).__name__}")
    out = copy.deepcopy(dict(cfg))
    for item in overrides:
        if not isinstance(item, str):
            raise ConfigError("overrides", f"each override must be a 'dotted.key=value' string, got {item!r}")
        key, eq, text = item.partition("=")
        key = key.strip()
        if not eq or not key or any(not p for p in key.split(".")):
            raise ConfigError(item, "--set needs the form dotted.key=value")
        parts = key.split(".")
        node: Any = out
        for i, part in enumerate(parts):
            last = i == len(parts) - 1
            here = ".".join(parts[: i + 1])
            if isinstance(node, list):
                if not part.lstrip("-").isdigit() or not -len(node) <= int(part) < len(node):
                    raise ConfigError(here, f"no list entry {part!r} (the list has {len(node)} entries)")
                idx = int(part)
                if last:
                    node[idx] = parse_scalar(text)
                else:
                    node = node[idx]
            elif isinstance(node, dict):
                if last:
                    node[part] = parse_scalar(text)
                else:
                    if node.get(part) is None:
                        node[part] = {}
                    node = node[part]
            else:
                raise ConfigError(".".join(parts[:i]), f"is a value ({node!r}), it has no key {part!r}")
    return out
