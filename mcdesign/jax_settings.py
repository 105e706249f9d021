"""The package's JAX settings, applied when JAX is first imported (not when :mod:`mcdesign` is): float64 mode
and the persistent compilation cache (:func:`mcdesign.cache.enable_compilation_cache`).

``import mcdesign`` does not import JAX, so that ``mcdesign --version`` and ``--help`` answer at once. The settings
must still hold before any JAX computation, whichever module imports JAX first (``mcdesign.api``, a model
module, or the user's own ``import jax``): :func:`apply_on_jax_import` applies them at once when JAX is already
imported, and otherwise registers a finder (:data:`sys.meta_path`) that applies them right after JAX's own
module has run, then removes itself.

``MCDESIGN_X64=0`` keeps JAX's float32 default; ``MCDESIGN_CACHE=0`` turns the compilation cache off.
"""

from __future__ import annotations

import importlib.util
import os
import sys
from types import ModuleType

__all__ = ["apply_on_jax_import", "apply_settings"]


def apply_settings(jax: ModuleType) -> None:
    """float64 mode (unless ``MCDESIGN_X64=0``) and the persistent compilation cache, on the imported ``jax``."""
    if os.environ.get("MCDESIGN_X64", "1") != "0":
        jax.config.update("jax_enable_x64", True)
    from .cache import enable_compilation_cache  # imports JAX: only once JAX is imported

    enable_compilation_cache()


class JaxImportFinder:
    """A :data:`sys.meta_path` finder: finds ``jax`` through the other finders and makes its loader call
    :func:`apply_settings` once the module has run. Finding without importing (``importlib.util.find_spec("jax")``)
    leaves the finder in place."""

    def __init__(self):
        self.searching = False

    def find_spec(self, name, path=None, target=None):
        if name != "jax" or self.searching:
            return None
        self.searching = True
        try:
            spec = importlib.util.find_spec(name)
        finally:
            self.searching = False
        if spec is None or spec.loader is None or not hasattr(spec.loader, "exec_module"):
            return spec
        run_module = spec.loader.exec_module

        def exec_module(module):
            run_module(module)
            if self in sys.meta_path:
                sys.meta_path.remove(self)
            apply_settings(module)

        spec.loader.exec_module = exec_module  # the loader object is this spec's own
        return spec


def apply_on_jax_import() -> None:
    """:func:`apply_settings` now if JAX is imported, else right after its import."""
    jax = sys.modules.get("jax")
    if jax is not None:
        apply_settings(jax)
    elif not any(isinstance(f, JaxImportFinder) for f in sys.meta_path):
        sys.meta_path.insert(0, JaxImportFinder())
