"""The cache of lowered programs (mcdesign.cache.exported_program): a second wrapper, as in a later process,
loads the saved program instead of tracing the function, and gives the jitted function's results exactly; a
damaged, truncated or foreign entry, or one traced under other jax.config flags, is never loaded; concurrent runs
share an empty cache, and a damaged entry of JAX's compilation cache is repaired. And the stage timer, which
counts the nested compile events of those programs once."""

import logging
import os
import subprocess
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import mcdesign.cache
from mcdesign.cache import exported_program
from mcdesign.timing import Timer

ROOT = Path(__file__).resolve().parents[1]


def test_second_use_loads_instead_of_tracing_and_equals_jit(tmp_path):
    traces = []

    def f(params, x):
        traces.append(1)  # runs only while tracing
        return {"y": jnp.linalg.solve(params["A"], x.T).T * params["s"], "n": jnp.sum(x > 0, axis=1)}

    jitted = jax.jit(f)
    params = {"A": jnp.eye(3) * 2.0 + 0.1, "s": jnp.asarray(1.5)}
    x = jnp.asarray(np.random.default_rng(0).normal(size=(5, 3)))
    static = f"test-{tmp_path}"  # a key no earlier run saved
    first = exported_program(jitted, "test-solve", static)(params, x)
    n_traced = len(traces)
    assert n_traced >= 1
    second = exported_program(jitted, "test-solve", static)(params, x)  # a fresh wrapper: no in-memory memo
    assert len(traces) == n_traced  # loaded from disk, not traced
    ref = jitted(params, x)
    for k in ref:
        np.testing.assert_array_equal(np.asarray(first[k]), np.asarray(ref[k]))
        np.testing.assert_array_equal(np.asarray(second[k]), np.asarray(ref[k]))
    exported_program(jitted, "test-solve", static)(params, x[:4])  # another shape: its own program
    assert len(traces) > n_traced


def test_nested_compile_events_are_counted_once():
    """A section's compile time is the union of JAX's compile-event intervals: two events that end together
    (one nested in the other, as a cache lookup inside a compile) count once, never beyond the wall time."""
    timer = Timer()
    with timer.section("stage"):
        time.sleep(0.05)
        jax.monitoring.record_event_duration_secs("/jax/compilation_cache/cache_retrieval_time_sec", 0.04)
        jax.monitoring.record_event_duration_secs("/jax/core/compile/backend_compile_duration", 0.05)
    entry = timer.sections["stage"]
    assert 0.049 <= entry["compile_s"] <= entry["wall_s"]
    assert entry["compile_s"] < 0.08  # not 0.09, the sum


def test_an_unexportable_program_runs_as_jitted_and_is_not_exported_again(tmp_path, monkeypatch):
    """A function that ``jax.export`` refuses (here: a host callback) runs as the jitted function; a later
    wrapper (a later run) does not attempt (and trace for) the export again."""
    attempts = []
    real_export = jax.export.export
    monkeypatch.setattr(jax.export, "export", lambda *a, **k: attempts.append(1) or real_export(*a, **k))

    def f(x):
        return jax.pure_callback(lambda a: np.asarray(a) * 2.0, jax.ShapeDtypeStruct(x.shape, x.dtype), x)

    jitted = jax.jit(f)
    x = jnp.arange(3.0)
    static = f"test-{tmp_path}"
    np.testing.assert_array_equal(np.asarray(exported_program(jitted, "test-callback", static)(x)), [0.0, 2.0, 4.0])
    assert len(attempts) == 1
    np.testing.assert_array_equal(np.asarray(exported_program(jitted, "test-callback", static)(x)), [0.0, 2.0, 4.0])
    assert len(attempts) == 1  # the marker of the failed export: no second attempt


# --- verification of what the caches load -------------------------------------------------------------------

class _Records(logging.Handler):
    def __init__(self):
        super().__init__(logging.WARNING)
        self.messages = []

    def emit(self, record):
        self.messages.append(record.getMessage())


@pytest.fixture
def warnings_logged():
    """The WARNING messages of the ``mcdesign`` logger while the test runs (a handler on that logger: the CLI's
    ``configure`` turns its propagation to the root logger off)."""
    handler = _Records()
    logger = logging.getLogger("mcdesign")
    logger.addHandler(handler)
    yield handler.messages
    logger.removeHandler(handler)


@pytest.fixture
def programs(tmp_path, monkeypatch):
    """An empty folder of lowered programs for this test, and a counter of ``jax.export.deserialize`` calls."""
    folder = tmp_path / "programs"
    monkeypatch.setattr(mcdesign.cache, "programs_directory", lambda: folder)
    calls = []
    real = jax.export.deserialize
    monkeypatch.setattr(jax.export, "deserialize", lambda *a, **k: calls.append(1) or real(*a, **k))
    return folder, calls


def _solve(params, x):
    return {"y": jnp.linalg.solve(params["A"], x.T).T * params["s"], "n": jnp.sum(x > 0, axis=1)}


_PARAMS = {"A": jnp.eye(3) * 2.0 + 0.1, "s": jnp.asarray(1.5)}
_X = jnp.asarray(np.random.default_rng(1).normal(size=(4, 3)))


def _assert_equal_to_jit(out, jitted, *args):
    ref = jitted(*args)
    for k in ref:
        np.testing.assert_array_equal(np.asarray(out[k]), np.asarray(ref[k]))


def _flip(data: bytes, at: int) -> bytes:
    b = bytearray(data)
    b[at] ^= 0x01
    return bytes(b)


def _damages(entry: bytes):
    """(label, damaged entry) pairs: single flipped bits in the magic line, the header (its key and its digest)
    and the program, and truncations (inside the header, half, one byte short, empty)."""
    header_end = entry.index(b"\n", entry.index(b"\n") + 1)
    digest_at = entry.index(b'"sha256": "') + 12
    return [("flip magic", _flip(entry, 3)), ("flip key", _flip(entry, 40)), ("flip digest", _flip(entry, digest_at)),
            ("flip program", _flip(entry, (header_end + len(entry)) // 2)), ("flip last", _flip(entry, len(entry) - 1)),
            ("cut header", entry[:header_end // 2]), ("cut half", entry[:len(entry) // 2]),
            ("cut last byte", entry[:-1]), ("empty", b"")]


def test_a_damaged_program_is_discarded_with_a_warning_and_exported_again(programs, warnings_logged):
    """Every damaged form of a saved program is refused before ``jax.export.deserialize`` sees it: one warning
    naming the file, the program exported again, results identical to the jitted function; the rewritten entry
    loads in the next wrapper without a warning."""
    folder, deserialized = programs
    jitted = jax.jit(_solve)
    exported_program(jitted, "test-solve", "damage")(_PARAMS, _X)
    (path,) = folder.glob("test-solve-*.jaxexport")
    good = path.read_bytes()
    for label, damaged in _damages(good):
        path.write_bytes(damaged)
        warnings_logged.clear()
        del deserialized[:]
        out = exported_program(jitted, "test-solve", "damage")(_PARAMS, _X)
        assert deserialized == [], label  # refused before deserializing
        assert len(warnings_logged) == 1 and str(path) in warnings_logged[0], (label, warnings_logged)
        _assert_equal_to_jit(out, jitted, _PARAMS, _X)
        assert path.read_bytes() != damaged, label  # written again
        warnings_logged.clear()
        exported_program(jitted, "test-solve", "damage")(_PARAMS, _X)
        assert deserialized == [1] and warnings_logged == [], label  # the repaired entry loads


def test_another_configs_program_under_this_name_is_not_loaded(programs, warnings_logged):
    """Two programs with the same name and shapes but other static choices (here: the factor 2 or 3 they close
    over); the first one's file replaced by the second's is refused (its stored key differs) and the first is
    exported again, so the result is 2 x, not the foreign 3 x."""
    folder, deserialized = programs
    x = jnp.arange(4.0)
    double, triple = jax.jit(lambda a: a * 2.0), jax.jit(lambda a: a * 3.0)
    exported_program(double, "test-scale", "factor=2")(x)
    (double_path,) = folder.glob("test-scale-*.jaxexport")
    exported_program(triple, "test-scale", "factor=3")(x)
    (triple_path,) = set(folder.glob("test-scale-*.jaxexport")) - {double_path}
    double_path.write_bytes(triple_path.read_bytes())
    del deserialized[:]
    out = exported_program(double, "test-scale", "factor=2")(x)
    np.testing.assert_array_equal(np.asarray(out), [0.0, 2.0, 4.0, 6.0])
    assert deserialized == []
    assert len(warnings_logged) == 1 and "another key" in warnings_logged[0]


def test_the_program_key_covers_trace_flags(programs):
    """``jax_threefry_partitionable`` changes the random bits a traced function draws; a program saved under
    one setting is not reused under the other: each setting gives what ``jax.jit`` gives under it."""

    def draw(x):
        return jax.random.uniform(jax.random.key(7), (5, 3), x.dtype) + x

    x = jnp.zeros((5, 3))
    flag = bool(jax.config.jax_threefry_partitionable)
    flags_default = mcdesign.cache.trace_flags()
    first = np.asarray(exported_program(jax.jit(draw), "test-draw", "flags")(x))
    try:
        jax.config.update("jax_threefry_partitionable", not flag)
        assert mcdesign.cache.trace_flags() != flags_default
        other = np.asarray(exported_program(jax.jit(draw), "test-draw", "flags")(x))
        np.testing.assert_array_equal(other, np.asarray(jax.jit(draw)(x)))
    finally:
        jax.config.update("jax_threefry_partitionable", flag)
    assert not np.array_equal(first, other)  # the flag does change this program
    np.testing.assert_array_equal(first, np.asarray(jax.jit(draw)(x)))
    names = dict(flags_default)
    for name in ("jax_enable_x64", "jax_threefry_partitionable", "jax_default_matmul_precision",
                 "jax_numpy_dtype_promotion"):
        assert name in names


_RUN = """
import logging, sys
import jax, jax.numpy as jnp, numpy as np
import mcdesign
from mcdesign.cache import exported_program
from mcdesign.logs import configure
configure(logging.WARNING)
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0)
def f(a, x):
    return jnp.sin(jnp.linalg.solve(a, x.T).T) @ x.T
a = jnp.eye(3) * 2.0 + 0.1
x = jnp.asarray(np.random.default_rng(2).normal(size=(6, 3)))
out = np.asarray(exported_program(jax.jit(f), "test-run", "subprocess")(a, x))
np.testing.assert_array_equal(out, np.asarray(jax.jit(f)(a, x)))
print(out.tobytes().hex())
"""


def _start(cache_home):
    env = {k: v for k, v in os.environ.items() if k not in ("JAX_COMPILATION_CACHE_DIR", "MCDESIGN_CACHE")}
    env.update(XDG_CACHE_HOME=str(cache_home), PYTHONPATH=str(ROOT))
    return subprocess.Popen([sys.executable, "-c", _RUN], env=env, cwd=ROOT, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)


def _finish(proc):
    out, err = proc.communicate(timeout=600)
    assert proc.returncode == 0, err
    return out.strip(), err


@pytest.mark.slow
def test_concurrent_runs_share_an_empty_cache_and_a_damaged_compiled_entry_is_repaired(tmp_path):
    """Two processes started together on one empty cache both write every entry (the same keys) and give
    identical results. A flipped bit in a compiled entry of JAX's cache
    (``jax/``) gives one warning in the next run, which writes it again; the run after that is silent (JAX
    alone would warn "Error reading persistent compilation cache entry" in every run)."""
    first, second = _start(tmp_path), _start(tmp_path)
    (out1, _), (out2, _) = _finish(first), _finish(second)
    assert out1 == out2 and out1
    compiled = sorted((tmp_path / "mcdesign" / "jax").glob("*-cache"))
    assert compiled and list((tmp_path / "mcdesign" / "programs").glob("test-run-*.jaxexport"))
    assert not list(tmp_path.rglob("*.tmp"))  # no half-written entry left behind
    target = max(compiled, key=lambda p: p.stat().st_size)  # the exported program's executable
    target.write_bytes(_flip(target.read_bytes(), target.stat().st_size // 2))
    out4, err4 = _finish(_start(tmp_path))
    assert out4 == out1
    lines = [ln for ln in err4.splitlines() if ln.strip()]  # every other entry loads without a word
    assert len(lines) == 1 and "discarding" in lines[0] and target.name in lines[0], err4
    out5, err5 = _finish(_start(tmp_path))
    assert out5 == out1 and err5.strip() == ""
