"""The cache of lowered programs (mcdesign.cache.exported_program): a second wrapper, as in a later process,
loads the saved program instead of tracing the function, and gives the jitted function's results exactly."""

import jax
import jax.numpy as jnp
import numpy as np

from mcdesign.cache import exported_program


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
