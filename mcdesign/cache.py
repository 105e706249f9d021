"""JAX's persistent compilation cache, on by default: a second run of the same sweep loads its compiled
programs (the fused GPU kernel's too) instead of compiling them again.

The cache lives in the user cache directory, ``$XDG_CACHE_HOME/mcdesign/jax`` (default ``~/.cache/mcdesign/jax``);
``MCDESIGN_CACHE=0`` turns it off, and a cache directory chosen through JAX's own ``JAX_COMPILATION_CACHE_DIR``
is kept as it is.
"""

from __future__ import annotations

import os
from pathlib import Path

import jax

__all__ = ["cache_directory", "enable_compilation_cache"]


def cache_directory() -> Path:
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "mcdesign" / "jax"


def enable_compilation_cache() -> Path | None:
    """Point JAX's persistent compilation cache at :func:`cache_directory` (unless ``MCDESIGN_CACHE=0`` or a
    directory is already configured); returns the directory in use, or None when the cache is off."""
    if os.environ.get("MCDESIGN_CACHE", "1") == "0":
        return None
    current = jax.config.jax_compilation_cache_dir
    if current:
        return Path(current)
    path = cache_directory()
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError:
        return None  # a read-only home: run without the cache
    jax.config.update("jax_compilation_cache_dir", str(path))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.2)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
    return path
