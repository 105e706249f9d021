"""JAX's persistent compilation cache, on by default: a second run of the same sweep loads its compiled
programs (the fused GPU kernel's too) instead of compiling them again; and a cache of lowered programs
(:func:`exported_program`), so that it does not trace them again either.

The cache lives in the user cache directory, ``$XDG_CACHE_HOME/mcdesign/jax`` (default ``~/.cache/mcdesign/jax``);
``MCDESIGN_CACHE=0`` turns it off, and a cache directory chosen through JAX's own ``JAX_COMPILATION_CACHE_DIR``
is kept as it is.
"""

from __future__ import annotations

import functools
import hashlib
import logging
import os
from pathlib import Path

import jax
import jax.numpy as jnp
from jax import export

from .results import atomic_write_bytes

__all__ = ["cache_directory", "enable_compilation_cache", "exported_program"]

logger = logging.getLogger("mcdesign")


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


@functools.lru_cache(maxsize=1)
def _source_digest() -> str:
    """SHA-256 of every Python source file of the package: a lowered program is reused only by the code that
    lowered it (an edited checkout lowers its programs again)."""
    h = hashlib.sha256()
    root = Path(__file__).resolve().parent
    for path in sorted(root.rglob("*.py")):
        h.update(str(path.relative_to(root)).encode())
        h.update(path.read_bytes())
    return h.hexdigest()


def _programs_directory() -> Path | None:
    current = jax.config.jax_compilation_cache_dir
    if os.environ.get("MCDESIGN_CACHE", "1") == "0" or not current:
        return None
    return Path(current).parent / "programs" if Path(current).name == "jax" else Path(current) / "mcdesign-programs"


def exported_program(jitted, name: str, static: str = ""):
    """``jitted`` (a ``jax.jit`` function of arrays and pytrees of arrays) behind a disk cache of its lowered
    program, so that a later process skips tracing and lowering it.

    The persistent compilation cache saves XLA's compile time, but every process still traces each program
    and lowers it to StableHLO before it can look the compiled program up (about 2.5 s for the Monospinner
    design program on a 2-core CPU, against 0.9 s for loading its exported form). Here the first call with a
    given argument structure exports the program (:func:`jax.export.export`) and saves it; later calls, in this
    process or another, deserialize it and run it through ``Exported.call``, whose compilation the persistent
    cache holds. Results are identical to ``jitted``'s (the same StableHLO).

    ``name`` names the file (``NAME-KEY.jaxexport``); ``static`` describes what the traced function closes over
    (its static choices: model options, scenario, dtype, ...). The saved program is keyed by both, the argument tree, shapes and dtypes, the jax and jaxlib versions,
    the backend, the float64 mode and a digest of the package's source files. It lives beside the compilation
    cache (``$XDG_CACHE_HOME/mcdesign/programs``) and is off when that cache is off (``MCDESIGN_CACHE=0``), over
    several devices or processes (sharded arguments), and for programs that cannot be exported (a custom call
    outside JAX's stable set, such as a Triton kernel): those run ``jitted`` as it is, and a ``.unexportable``
    marker beside the would-be file keeps later runs from tracing them once more for a failed export."""
    memo: dict = {}

    def call(*args):
        leaves, tree = jax.tree.flatten(args)
        leaves = [jnp.asarray(a) for a in leaves]
        signature = (str(tree), tuple((a.shape, str(a.dtype)) for a in leaves))
        fn = memo.get(signature)
        if fn is None:
            fn = memo[signature] = _load_or_export(jitted, name, static, tree, leaves, signature)
        return fn(*leaves)

    return call


def _load_or_export(jitted, name, static, tree, leaves, signature):
    def plain(*flat):
        return jitted(*jax.tree.unflatten(tree, flat))

    folder = _programs_directory()
    if folder is None or jax.local_device_count() > 1 or jax.process_count() > 1:
        return plain
    key = hashlib.sha256(repr((name, static, signature, jax.__version__, jax.lib.__version__, jax.default_backend(),
                               bool(jax.config.jax_enable_x64), _source_digest())).encode()).hexdigest()[:32]
    path = folder / f"{name}-{key}.jaxexport"
    unexportable = path.with_suffix(".unexportable")  # an earlier run's export failed: do not trace twice
    if unexportable.exists():
        return plain
    try:
        exp = export.deserialize(bytearray(path.read_bytes()))
        return exp.call
    except FileNotFoundError:
        pass
    except Exception as e:  # a damaged or foreign file: export again
        logger.debug("lowered program %s unreadable (%s); exporting it again", path, e)
    try:
        exp = export.export(jax.jit(plain))(*[jax.ShapeDtypeStruct(a.shape, a.dtype) for a in leaves])
        blob = exp.serialize()
    except Exception as e:  # e.g. a custom call outside JAX's stable set
        logger.debug("program %s not exported (%s); tracing it in each run", name, e)
        try:
            atomic_write_bytes(unexportable, str(e).encode()[:4096])
        except OSError:
            pass
        return plain
    try:
        atomic_write_bytes(path, bytes(blob))
    except OSError as e:
        logger.debug("lowered program %s not saved (%s)", path, e)
    return exp.call
