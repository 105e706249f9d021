"""MuJoCo and MJX, imported on first use: the rest of mcdesign runs without them (the core install leaves them
out; ``mcdesign[mjx]`` adds them)."""

from __future__ import annotations

import importlib.metadata
from types import ModuleType

from ...config import ConfigError

__all__ = ["INSTALL", "mujoco_module", "mjx_module", "require_mujoco", "versions"]

INSTALL = "backend: mjx needs MuJoCo and MJX, which the core install leaves out: install mcdesign[mjx]"


def mujoco_module() -> ModuleType:
    """``mujoco``, or a :class:`mcdesign.config.ConfigError` naming ``backend`` when it is not installed."""
    try:
        import mujoco
    except ImportError:
        raise ConfigError("backend", INSTALL) from None
    return mujoco


def mjx_module() -> ModuleType:
    """``mujoco.mjx``, or a :class:`mcdesign.config.ConfigError` naming ``backend`` when it is not installed."""
    try:
        from mujoco import mjx
    except ImportError:
        raise ConfigError("backend", INSTALL) from None
    return mjx


def require_mujoco() -> None:
    """Raise a :class:`mcdesign.config.ConfigError` naming ``backend`` when MuJoCo or MJX is not installed."""
    mujoco_module()
    mjx_module()


def versions() -> dict[str, str | None]:
    """The MuJoCo / MJX versions in use."""
    out: dict[str, str | None] = {"mujoco": mujoco_module().__version__}
    try:
        out["mujoco-mjx"] = importlib.metadata.version("mujoco-mjx")
    except importlib.metadata.PackageNotFoundError:  # pragma: no cover
        out["mujoco-mjx"] = None
    return out
