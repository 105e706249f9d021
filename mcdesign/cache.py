"""The two disk caches of compiled work, both verified before use.

* JAX's persistent compilation cache, on by default: a second run of the same sweep loads its compiled programs
  (the fused GPU kernel's too) instead of compiling them again. Its entries are stored through
  :class:`VerifiedCompilationCache`: each holds the key it was written for and a SHA-256 digest of its bytes, is
  written atomically, and one that fails either check is deleted with a warning and compiled again (the next
  write repairs it).
* A cache of lowered programs (:func:`exported_program`), so that a later run does not trace them either. Each
  entry holds its full key and a digest, checked before it is deserialized.

The caches live in the user cache directory, ``$XDG_CACHE_HOME/mcdesign/jax`` and ``.../mcdesign/programs``
(default ``~/.cache/mcdesign``); ``MCDESIGN_CACHE=0`` turns them off, and a cache directory chosen through JAX's
own ``JAX_COMPILATION_CACHE_DIR`` is kept as it is (the lowered programs then go to its ``mcdesign-programs``
subfolder).
"""

from __future__ import annotations

import enum
import functools
import hashlib
import json
import logging
import os
from pathlib import Path
from types import ModuleType

import jax
import jax.numpy as jnp
from jax import export

from .results import atomic_write_bytes

jax_compilation_cache: ModuleType | None
jax_config_states: ModuleType | None
try:  # not public API: without them JAX's cache runs unverified and only TRACE_FLAGS enter the program key
    from jax._src import compilation_cache as jax_compilation_cache, config as jax_config_states
except ImportError:  # pragma: no cover - another JAX layout
    jax_compilation_cache = jax_config_states = None

__all__ = ["VerifiedCompilationCache", "cache_directory", "enable_compilation_cache", "exported_program",
           "programs_directory", "trace_flags"]

logger = logging.getLogger("mcdesign")

#: First line of a lowered-program entry; a JSON header line (``key``, ``sha256``, ``bytes``) follows, then the
#: serialized :class:`jax.export.Exported`.
PROGRAM_MAGIC = b"mcdesign-program 1\n"
#: Start of a verified compilation-cache entry: then the key's length (4 bytes, big-endian), the key, the
#: SHA-256 of the payload (32 bytes) and JAX's payload (its compressed executable and compile time).
COMPILED_MAGIC = b"mcdesign-compiled 1\n"
#: Suffix of the verified entries' keys in JAX's cache folder (``KEY-mcdesign-cache``): a plain JAX process
#: sharing the folder neither reads them nor overwrites them.
COMPILED_KEY_SUFFIX = "-mcdesign"

#: ``jax.config`` flags that change what a traced function lowers to, read from ``jax.config.values`` in
#: addition to those JAX itself counts in its trace context (:func:`trace_flags`).
TRACE_FLAGS = (
    "jax_enable_x64", "jax_threefry_partitionable", "jax_default_matmul_precision", "jax_numpy_dtype_promotion",
    "jax_numpy_rank_promotion", "jax_default_prng_impl", "jax_enable_custom_prng", "jax_legacy_prng_key",
    "jax_softmax_custom_jvp", "jax_dynamic_shapes", "jax_enable_checks", "jax_debug_nans", "jax_debug_infs",
    "jax_disable_jit", "jax_use_shardy_partitioner", "jax_export_calling_convention_version",
    "jax_random_seed_offset", "jax_explicit_x64_dtypes", "jax_high_dynamic_range_gumbel",
    "jax_allow_f16_reductions", "jax_use_simplified_jaxpr_constants", "jax_embedded_constants_max_bytes",
)


def cache_directory() -> Path:
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "mcdesign" / "jax"


def enable_compilation_cache() -> Path | None:
    """Point JAX's persistent compilation cache at :func:`cache_directory` (unless ``MCDESIGN_CACHE=0`` or a
    directory is already configured) and store its entries through :class:`VerifiedCompilationCache`; returns
    the directory in use, or None when the cache is off."""
    if os.environ.get("MCDESIGN_CACHE", "1") == "0":
        return None
    install_verified_compilation_cache()
    current = _configured_cache_dir()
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


# --- JAX's persistent compilation cache ------------------------------------------------------------------------

def _configured_cache_dir() -> str | None:
    """JAX's ``jax_compilation_cache_dir`` setting (a dynamic attribute of ``jax.config``, hence ``getattr``)."""
    return getattr(jax.config, "jax_compilation_cache_dir")


def _compilation_cache_module():
    """JAX's compilation-cache module (``jax._src.compilation_cache``), or None where this JAX has none of the
    expected shape."""
    module = jax_compilation_cache
    if module is None or not (hasattr(module, "get_file_cache") and hasattr(module, "_cache")):
        return None
    return module


def _frame_compiled(key: str, value: bytes) -> bytes:
    k = key.encode()
    return COMPILED_MAGIC + len(k).to_bytes(4, "big") + k + hashlib.sha256(value).digest() + value


def _unframe_compiled(key: str, blob: bytes) -> tuple[bytes | None, str]:
    """JAX's payload of a verified entry and "", or None and what is wrong with it."""
    if not blob.startswith(COMPILED_MAGIC):
        return None, "not an mcdesign entry"
    at = len(COMPILED_MAGIC)
    n = int.from_bytes(blob[at:at + 4], "big")
    stored_key = blob[at + 4:at + 4 + n]
    digest = blob[at + 4 + n:at + 36 + n]
    value = blob[at + 36 + n:]
    if len(digest) != 32:
        return None, "truncated"
    if stored_key != key.encode():
        return None, "written for another key"
    if hashlib.sha256(value).digest() != digest:
        return None, "content does not match its digest"
    return value, ""


class VerifiedCompilationCache:
    """A cache for JAX's persistent compilation cache, over JAX's own file cache ``base`` (an ``LRUCache``).

    Entries are stored under ``KEY-mcdesign`` as ``COMPILED_MAGIC, len(KEY), KEY, sha256(payload), payload``.
    :meth:`get` returns the payload only when the stored key is the one asked for and the digest matches, so a
    damaged, truncated or swapped file never reaches XLA's deserializer; otherwise it deletes the file, logs one
    warning and returns None (JAX compiles, and :meth:`put` writes the entry again). :meth:`put` writes with
    :func:`mcdesign.results.atomic_write_bytes` (a reader never sees half an entry; concurrent writers of one key
    leave one of their complete entries) and replaces what is there, except under an eviction limit
    (``jax_compilation_cache_max_size``) or on a remote filesystem, where JAX's own ``put`` keeps its atime
    bookkeeping and locks."""

    def __init__(self, base):
        self.base = base

    @property
    def _path(self):
        return self.base._path

    @_path.setter
    def _path(self, value):
        self.base._path = value

    def _file(self, key: str) -> Path | None:
        path = getattr(self.base, "path", None)
        if path is None or "://" in str(path):
            return None
        return Path(str(path)) / f"{key}{COMPILED_KEY_SUFFIX}-cache"

    def get(self, key: str) -> bytes | None:
        blob = self.base.get(key + COMPILED_KEY_SUFFIX)
        if blob is None:
            return None
        value, problem = _unframe_compiled(key, bytes(blob))
        if value is None:
            file = self._file(key)
            logger.warning("compilation cache: discarding %s (%s); compiling it again",
                           file if file is not None else key, problem)
            self._remove(key)
        return value

    def put(self, key: str, value: bytes) -> None:
        blob = _frame_compiled(key, bytes(value))
        file = self._file(key)
        if file is None or getattr(self.base, "eviction_enabled", False):
            self.base.put(key + COMPILED_KEY_SUFFIX, blob)
            return
        atomic_write_bytes(file, blob)

    def _remove(self, key: str) -> None:
        file = self._file(key)
        if file is None:
            return
        for path in (file, file.with_name(f"{key}{COMPILED_KEY_SUFFIX}-atime")):
            try:
                path.unlink(missing_ok=True)
            except OSError as e:
                logger.debug("cannot remove %s (%s)", path, e)

    def clear(self):
        clear = getattr(self.base, "clear", None)
        if clear is not None:
            clear()


def install_verified_compilation_cache() -> bool:
    """Have JAX store its persistent compilation cache through :class:`VerifiedCompilationCache` (from its next
    initialization, and the cache in use if one is); False where this JAX's cache cannot be wrapped."""
    compilation_cache = _compilation_cache_module()
    if compilation_cache is None:
        logger.debug("JAX's compilation cache cannot be verified in this JAX version")
        return False
    original = compilation_cache.get_file_cache
    if not getattr(original, "mcdesign_verified", False):
        @functools.wraps(original)
        def get_file_cache(path):
            got = original(path)
            if got is None:
                return None
            cache, where = got
            if hasattr(cache, "_base_cache"):  # JAX's VerificationCache (jax_compilation_cache_check_contents)
                cache._base_cache = VerifiedCompilationCache(cache._base_cache)
                return cache, where
            return VerifiedCompilationCache(cache), where

        setattr(get_file_cache, "mcdesign_verified", True)
        compilation_cache.get_file_cache = get_file_cache
    current = compilation_cache._cache
    if current is not None and not isinstance(current, VerifiedCompilationCache):
        if hasattr(current, "_base_cache"):
            if not isinstance(current._base_cache, VerifiedCompilationCache):
                current._base_cache = VerifiedCompilationCache(current._base_cache)
        else:
            compilation_cache._cache = VerifiedCompilationCache(current)
    return True


# --- lowered programs ------------------------------------------------------------------------------------------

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


def _stable_repr(value) -> str:
    """``repr(value)`` for values that print the same in every process; the type's name for objects whose repr
    holds an address."""
    if isinstance(value, (tuple, list)):
        return "(" + ", ".join(_stable_repr(v) for v in value) + ")"
    if value is None or isinstance(value, (bool, int, float, str, enum.Enum)):
        return repr(value)
    text = repr(value)
    return type(value).__qualname__ if " at 0x" in text else text


def trace_flags() -> tuple[tuple[str, str], ...]:
    """The ``jax.config`` settings a trace depends on, as sorted ``(name, value repr)`` pairs: JAX's own trace
    context (the settings its ``jit`` cache is keyed by, thread-local overrides included) and :data:`TRACE_FLAGS`
    (x64, threefry partitionable, default matmul precision, dtype and rank promotion, the PRNG implementation,
    ...)."""
    flags: dict[str, str] = {}
    try:
        if jax_config_states is not None:
            flags.update((name, _stable_repr(value)) for name, value in
                         zip(jax_config_states.trace_context_names(), jax_config_states.trace_context())
                         if name != "axis_env_state")
    except Exception as e:  # noqa: BLE001 - another JAX version: the listed flags still count
        logger.debug("JAX's trace context unavailable (%s)", e)
    values = jax.config.values
    for name in TRACE_FLAGS:
        if name in values and name not in flags:
            flags[name] = _stable_repr(values[name])
    return tuple(sorted(flags.items()))


def programs_directory() -> Path | None:
    """The folder of the lowered programs: ``programs`` beside mcdesign's ``jax`` compilation cache, or
    ``mcdesign-programs`` inside a cache folder chosen through JAX; None when the cache is off."""
    current = _configured_cache_dir()
    if os.environ.get("MCDESIGN_CACHE", "1") == "0" or not current:
        return None
    return Path(current).parent / "programs" if Path(current).name == "jax" else Path(current) / "mcdesign-programs"


def exported_program(jitted, name: str, static: str = ""):
    """``jitted`` (a ``jax.jit`` function of arrays and pytrees of arrays) behind a disk cache of its lowered
    program, so that a later process skips tracing and lowering it.

    The persistent compilation cache saves XLA's compile time, but every process still traces each program
    and lowers it to StableHLO before it can look the compiled program up (for the Monospinner design program
    that takes longer than loading its exported form; ``benchmarks/RESULTS.md`` has the timings). Here the first
    call with a given argument structure exports the program (:func:`jax.export.export`) and saves it; later
    calls, in this process or another, deserialize it and run it through ``Exported.call``, whose compilation the
    persistent cache holds. Results are identical to ``jitted``'s (the same StableHLO).

    ``name`` names the file (``NAME-HASH.jaxexport``); ``static`` describes what the traced function closes over
    (its static choices: model options, scenario, dtype, ...). The key is ``name``, ``static``, the argument
    tree, shapes and dtypes, the jax and jaxlib versions, the backend and device kind, the ``jax.config`` flags
    that change a trace (:func:`trace_flags`) and a digest of the package's source files; the file name holds
    its hash, the file the key itself and the SHA-256 of the program. Both are checked before the program is
    deserialized: a damaged or truncated entry, or another key's entry under this name, is deleted with a
    warning and exported again. Entries are written atomically, so concurrent runs never read half an entry.

    The cache lives in :func:`programs_directory` and is off when the compilation cache is off
    (``MCDESIGN_CACHE=0``), over several devices or processes (sharded arguments), and for programs that cannot
    be exported (a custom call outside JAX's stable set, such as a Triton kernel): those run ``jitted`` as it
    is, and a ``.unexportable`` marker beside the would-be file keeps later runs from tracing them once more
    for a failed export."""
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


def program_key(name: str, static: str, signature) -> str:
    """The full key of a lowered program (see :func:`exported_program`), as text."""
    device = jax.devices()[0]
    return repr((PROGRAM_MAGIC.decode().strip(), name, static, signature, jax.__version__, jax.lib.__version__,
                 jax.default_backend(), device.platform, getattr(device, "device_kind", ""), trace_flags(),
                 _source_digest()))


def _program_entry(key: str, blob: bytes) -> bytes:
    header = json.dumps({"key": key, "sha256": hashlib.sha256(blob).hexdigest(), "bytes": len(blob)})
    return PROGRAM_MAGIC + header.encode() + b"\n" + blob


def _program_of_entry(key: str, entry: bytes) -> tuple[bytes | None, str]:
    """The serialized program of an entry and "", or None and what is wrong with it."""
    if not entry.startswith(PROGRAM_MAGIC):
        return None, "not an mcdesign program"
    end = entry.find(b"\n", len(PROGRAM_MAGIC))
    if end < 0:
        return None, "truncated"
    try:
        header = json.loads(entry[len(PROGRAM_MAGIC):end])
        stored_key, digest, size = header["key"], header["sha256"], header["bytes"]
    except (ValueError, TypeError, KeyError):
        return None, "unreadable header"
    blob = entry[end + 1:]
    if stored_key != key:
        return None, "written for another key"
    if size != len(blob):
        return None, f"truncated ({len(blob)} of {size} bytes)" if isinstance(size, int) else "unreadable header"
    if hashlib.sha256(blob).hexdigest() != digest:
        return None, "content does not match its digest"
    return blob, ""


def _load_or_export(jitted, name, static, tree, leaves, signature):
    def plain(*flat):
        return jitted(*jax.tree.unflatten(tree, flat))

    folder = programs_directory()
    if folder is None or jax.local_device_count() > 1 or jax.process_count() > 1:
        return plain
    key = program_key(name, static, signature)
    path = folder / f"{name}-{hashlib.sha256(key.encode()).hexdigest()[:32]}.jaxexport"
    unexportable = path.with_suffix(".unexportable")  # an earlier run's export failed: do not trace twice
    if unexportable.exists():
        return plain
    try:
        entry = path.read_bytes()
    except FileNotFoundError:
        entry = None
    except OSError as e:
        logger.debug("lowered program %s unreadable (%s); exporting it again", path, e)
        entry = None
    if entry is not None:
        blob, problem = _program_of_entry(key, entry)
        if blob is not None:
            try:
                return export.deserialize(bytearray(blob)).call
            except Exception as e:  # noqa: BLE001 - verified bytes another jaxlib cannot read: export again
                problem = f"{type(e).__name__}: {e}"
        logger.warning("program cache: discarding %s (%s); tracing it again", path, problem)
        try:
            path.unlink(missing_ok=True)
        except OSError:
            pass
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
        atomic_write_bytes(path, _program_entry(key, bytes(blob)))
    except OSError as e:
        logger.debug("lowered program %s not saved (%s)", path, e)
    return exp.call
