"""The cache of lowered programs (mcdesign.cache.exported_program): a second wrapper, as in a later process,
loads the saved program instead of tracing the function, and gives the jitted function's results exactly; and
the stage timer, which counts the nested compile events of those programs once."""

import time

import jax
import jax.numpy as jnp
import numpy as np

from mcdesign.cache import exported_program
from mcdesign.timing import Timer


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
