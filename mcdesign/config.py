"""Config machinery shared by every model: YAML loading, ``--set`` overrides, typed frozen config models
and one-line located errors.

Each model declares its schema as :class:`ConfigModel` subclasses (pydantic v2, unknown keys rejected, frozen,
strict numbers: ``true`` or ``"1.5"`` is not a number). :func:`validate_config` turns the first validation
error into a :class:`ConfigError` whose ``field`` is the dotted path of the offending key
(``vehicle.components.rods[1]``); the CLI prints ``mcdesign: config error: FIELD: MESSAGE`` and exits with 2.
"""

from __future__ import annotations

import difflib
import os
import re
import types
import typing
from collections.abc import Iterable
from pathlib import Path
from typing import Annotated, Any, Mapping, TypeVar

import pydantic
import yaml
from pydantic_core import ErrorDetails, PydanticUndefined

__all__ = ["ConfigError", "ResultsError", "OutputError", "ConfigModel", "Seed", "SEED_MAX", "load_yaml",
           "parse_scalar", "apply_overrides", "set_paths", "validate_config", "field_name", "keys_at", "unknown_key_message",
           "described"]


class ConfigError(ValueError):
    """A bad config value: ``field`` is a dotted path such as ``vehicle.inertia_B``."""

    def __init__(self, field: str, message: str):
        self.field = field
        self.message = message
        super().__init__(f"{field}: {message}")


class ResultsError(ConfigError):
    """Missing or unreadable sweep results: ``field`` is the path (the CLI exits 2 with ``mcdesign: error:``)."""


class OutputError(ConfigError):
    """An output folder that cannot be used as it is: locked by another sweep, or holding another config's
    checkpoints or results (the CLI exits 2 with ``mcdesign: error:``)."""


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


def load_yaml(path: str | os.PathLike[str]) -> dict[str, Any]:
    """The mapping at the top of the YAML file ``path`` (``1e-5`` read as a float); a missing file, invalid YAML
    or another top level is a :class:`ConfigError` naming the file."""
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


# ----------------------------------------------------------------------------------------------------------
# typed configs and --set overrides
# ----------------------------------------------------------------------------------------------------------

class ConfigModel(pydantic.BaseModel):
    """Base of every config block: unknown keys are errors, instances are frozen, numbers are strict."""

    model_config = pydantic.ConfigDict(extra="forbid", frozen=True, strict=True, arbitrary_types_allowed=True)

    def to_dict(self) -> dict:
        """The resolved config (defaults filled in) as plain YAML-able data."""
        return self.model_dump(mode="json", by_alias=True)


def described(description: str, units: str, default: Any = PydanticUndefined, **field: Any) -> Any:
    """A config field with its meaning and units, both in the JSON Schema (``description``; ``units``, a key of
    its own). ``units`` are SI symbols (``"m"``, ``"kg m^2"``, ``"rad/s"``), ``"1"`` for a dimensionless number
    or a count, ``"n/a"`` for names, choices, switches and nested blocks. Without ``default`` the key is required;
    ``field`` passes on to :func:`pydantic.Field` (``default_factory``, ``validate_default``)."""
    return pydantic.Field(default, description=description, json_schema_extra={"units": units}, **field)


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
        elif _is_branch_label(part):
            continue
        else:
            out = f"{out}.{part}" if out else str(part)
    return out


def unknown_key_message(key: Any, allowed: Iterable[str]) -> str:
    """``unknown key (did you mean vehicle?)`` for the closest allowed keys (:func:`difflib.get_close_matches`),
    else ``unknown key (allowed: ...)``; ``unknown key`` when the allowed keys are not known."""
    allowed = sorted(set(allowed))
    close = difflib.get_close_matches(str(key), allowed, n=2, cutoff=0.6)
    if close:
        return f"unknown key (did you mean {' or '.join(close)}?)"
    return f"unknown key (allowed: {', '.join(allowed)})" if allowed else "unknown key"


def _alternatives(annotation: Any) -> list:
    """The types a field annotation admits: ``Annotated`` unwrapped, unions (``X | None``) split."""
    origin = typing.get_origin(annotation)
    if origin is typing.Annotated:
        return _alternatives(typing.get_args(annotation)[0])
    if origin in (typing.Union, types.UnionType):
        return [t for arg in typing.get_args(annotation) for t in _alternatives(arg)]
    return [annotation]


def _is_model(t: Any) -> bool:
    return isinstance(t, type) and issubclass(t, pydantic.BaseModel)


def _keys_of(model: type[pydantic.BaseModel]) -> dict[str, Any]:
    """A model's keys (field names and aliases) -> their annotations."""
    out = {}
    for name, info in model.model_fields.items():
        out[name] = info.annotation
        if info.alias:
            out[info.alias] = info.annotation
    return out


def _is_branch_label(part: Any) -> bool:
    """pydantic's names of validator/union branches in an error location, which are not config keys."""
    return isinstance(part, str) and (part.startswith(("function-", "union[", "tagged-union["))
                                      or part in ("list", "dict"))


def keys_at(model: type[pydantic.BaseModel], loc: Iterable) -> set[str]:
    """The keys the block at error location ``loc`` (a pydantic ``loc`` below ``model``) may have: the fields of
    every model the location can reach through fields, list items, mapping values and union alternatives."""
    current: list = [model]
    for part in loc:
        if _is_branch_label(part):
            continue
        reached = []
        for t in (a for tp in current for a in _alternatives(tp)):
            origin, args = typing.get_origin(t), typing.get_args(t)
            if _is_model(t) and part in _keys_of(t):
                reached.append(_keys_of(t)[part])
            elif origin in (list, tuple) and isinstance(part, int) and args:
                reached.append(args[0])
            elif origin is dict and isinstance(part, str) and len(args) == 2:
                reached.append(args[1])
        if reached:  # otherwise a label of a union member (a class name): the same block
            current = reached
    return {k for tp in current for t in _alternatives(tp) if _is_model(t) for k in _keys_of(t)}


def _message(err: ErrorDetails, model: type[pydantic.BaseModel]) -> str:
    kind, msg = err["type"], err["msg"]
    if kind == "missing":
        return "missing required key"
    if kind == "extra_forbidden":
        return unknown_key_message(err["loc"][-1], keys_at(model, err["loc"][:-1]))
    if kind in ("value_error", "assertion_error"):
        return msg.removeprefix("Value error, ").removeprefix("Assertion failed, ")
    got = err.get("input")
    if isinstance(got, (str, int, float, bool, type(None))) or (isinstance(got, list) and len(got) < 10):
        return f"{msg[:1].lower()}{msg[1:]}, got {got!r}"
    return f"{msg[:1].lower()}{msg[1:]}"


def validate_config(model: type[M], data: Any, prefix: str = "") -> M:
    """``model.model_validate(data)``, with the first error raised as a :class:`ConfigError` naming its field.

    An unknown key is reported before any other error (a misspelt key is also the likely cause of a "missing
    required key"), with the closest allowed keys. A :class:`ConfigError` raised inside a validator (a check that
    needs several fields) passes through."""
    try:
        return model.model_validate(data)
    except pydantic.ValidationError as e:
        errors = e.errors(include_url=False)
        err = next((x for x in errors if x["type"] == "extra_forbidden"), errors[0])
        ctx = err.get("ctx", {})
        inner = ctx.get("error")
        if isinstance(inner, ConfigError):
            name = ".".join(p for p in (field_name(err["loc"], prefix), inner.field) if p)
            raise ConfigError(name, inner.message) from None
        name = field_name(err["loc"], prefix) or prefix or model.__name__
        raise ConfigError(name, _message(err, model)) from None


def parse_scalar(text: str) -> Any:
    """A ``--set`` value read as a YAML scalar (or flow sequence/mapping): ``1e-3`` and ``0.2`` are floats,
    ``true`` a bool, ``[1, 2]`` a list, anything else a string."""
    try:
        return yaml.load(text, Loader=_Loader) if text.strip() else ""
    except yaml.YAMLError as e:
        raise ConfigError(text, f"not a valid YAML value ({str(e).splitlines()[0]})") from None


def apply_overrides(cfg: Mapping, overrides: Iterable[str]) -> dict:
    """A copy of ``cfg`` with each ``dotted.key=value`` set (``--set``; the value read as YAML, see
    :func:`set_paths`)."""
    if isinstance(overrides, (str, bytes)) or not isinstance(overrides, Iterable):
        raise ConfigError("overrides", f"must be a list of 'dotted.key=value' strings, got {type(overrides).__name__}")
    pairs = []
    for item in overrides:
        if not isinstance(item, str):
            raise ConfigError("overrides", f"each override must be a 'dotted.key=value' string, got {item!r}")
        key, eq, text = item.partition("=")
        key = key.strip()
        if not eq or not key or any(not p for p in key.split(".")):
            raise ConfigError(item, "--set needs the form dotted.key=value")
        pairs.append((key, parse_scalar(text)))
    return set_paths(cfg, pairs)


def set_paths(cfg: Mapping, pairs: Iterable[tuple[str, Any]]) -> dict:
    """A copy of ``cfg`` with each ``dotted.key`` of ``pairs`` set to its value. Integer parts index lists
    (``vehicle.components.points.electronics.position.0=-0.3``); missing mappings are created, so the schema
    then names any unknown key; an index outside its list, or a path through a scalar, is an error naming it.
    Only the mappings and lists along the paths are copied; the rest is shared with ``cfg`` (neither is changed
    later: validation reads them), so a ``grid:`` sweep's many cells cost a few small copies each."""
    out = dict(cfg)
    for key, value in pairs:
        parts = key.split(".")
        node: Any = out
        for i, part in enumerate(parts):
            last = i == len(parts) - 1
            here = ".".join(parts[: i + 1])
            if isinstance(node, list):
                if not part.lstrip("-").isdigit() or not -len(node) <= int(part) < len(node):
                    raise ConfigError(here, f"no list entry {part!r} (the list has {len(node)} entries)")
                slot: Any = int(part)
            elif isinstance(node, dict):
                slot = part
                if not last and node.get(part) is None:
                    node[part] = {}
            else:
                raise ConfigError(".".join(parts[:i]), f"is a value ({node!r}), it has no key {part!r}")
            if last:
                node[slot] = value
            else:
                child = node[slot]
                node[slot] = list(child) if isinstance(child, list) else dict(child) if isinstance(child, dict) \
                    else child
                node = node[slot]
    return out
