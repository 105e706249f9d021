"""The engine seam on a system with a closed-form answer: a double integrator under state feedback."""

from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np
import scipy.linalg

import mcdesign  # noqa: F401  (float64)
from mcdesign.engine import Controller, Plant, Scenario, monte_carlo, montecarlo_chunk, rollout, vehicle_keys


@dataclass(frozen=True)
class DoubleIntegrator:
    noise: float = 0.0

    def dynamics(self, params, x, u):
        return jnp.array([x[1], u / params["m"]])

    def actuate(self, params, command, key):
        return command + self.noise * jax.random.normal(key, ())

    def measure(self, params, x, key):
        return x

    def perturb(self, params, key):
        return {"m": params["m"] * (1.0 + 0.1 * jax.random.uniform(key, (), minval=-1, maxval=1))}


@dataclass(frozen=True)
class StateFeedback:
    def init(self, params, y0, ref0):
        return jnp.zeros(())

    def step(self, params, state, y, ref, t):
        return state + 1.0, -params["K"] @ (y - jnp.array([ref, 0.0]))


@dataclass(frozen=True)
class Step:
    dt: float = 0.01
    n_steps: int = 200
    substeps: int = 2
    record_every: int = 10
    x0: tuple = (1.0, 0.0)

    def initial_state(self, params, key):
        return jnp.array(self.x0)

    def reference(self, t):
        return jnp.zeros(())

    def step_stats(self, params, x, command, u, t):
        return {"steps": jnp.ones(()), "u2": u**2, "t": t}

    def final_stats(self, params, x, ref):
        return {"failed": jnp.abs(x[0] - ref) > 0.5, "distance": jnp.abs(x[0] - ref)}

    def diverged(self, params, x):
        return jnp.abs(x[0]) > 1e3

    def record(self, params, x, command, t):
        return x[0]


def test_rollout_matches_exact_discretization():
    # With u held over each period, the sampled closed loop is exactly x+ = (Ad - Bd K) x.
    K = jnp.array([2.0, 3.0])
    plant, ctrl, sc = DoubleIntegrator(), StateFeedback(), Step(substeps=4)
    res = jax.jit(lambda: rollout(plant, ctrl, sc, {"m": 1.0}, {"K": K}, jax.random.PRNGKey(0), record=True))()
    A = np.array([[0, 1], [0, 0.0]])
    B = np.array([[0], [1.0]])
    M = scipy.linalg.expm(np.block([[A, B], [np.zeros((1, 3))]]) * sc.dt)
    Ad, Bd = M[:2, :2], M[:2, 2:]
    Acl = Ad - Bd @ np.asarray(K)[None]
    x = np.array(sc.x0)
    xs = []
    for k in range(sc.n_steps):
        if k % sc.record_every == 0:
            xs.append(x[0])
        x = Acl @ x
    np.testing.assert_allclose(res.final_state, x, rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(res.trajectory, xs, rtol=1e-6, atol=1e-9)
    assert float(res.step_stats["steps"]) == sc.n_steps
    assert not bool(res.failed)


def test_divergence_is_contained_and_counted():
    plant, ctrl, sc = DoubleIntegrator(), StateFeedback(), Step()
    keys = vehicle_keys(0, jnp.arange(1), 8)[0]
    good = {"K": jnp.array([2.0, 3.0])}
    bad = {"K": jnp.array([-50.0, -50.0])}  # destabilizing
    r_good = monte_carlo(plant, ctrl, sc, {"m": 1.0}, good, keys)
    r_bad = monte_carlo(plant, ctrl, sc, {"m": 1.0}, bad, keys)
    assert int(r_good.failed.sum()) == 0
    assert int(r_bad.failed.sum()) == 8
    assert bool(jnp.all(jnp.isfinite(r_bad.final_state)))


def test_keys_do_not_depend_on_layout():
    a = vehicle_keys(3, jnp.arange(10), 5)
    b = vehicle_keys(3, jnp.arange(4, 7), 5)
    np.testing.assert_array_equal(np.asarray(a[4:7]), np.asarray(b))


def test_the_pairs_satisfy_the_protocols_and_time_is_explicit():
    """The seam's Protocols are checkable; step_stats sees t = k dt (the sum over k of k dt is known in closed
    form), and explicit per-lane initial states replace the scenario's."""
    plant, ctrl, sc = DoubleIntegrator(), StateFeedback(), Step()
    assert isinstance(plant, Plant) and isinstance(ctrl, Controller) and isinstance(sc, Scenario)
    res = rollout(plant, ctrl, sc, {"m": 1.0}, {"K": jnp.array([2.0, 3.0])}, jax.random.PRNGKey(0))
    np.testing.assert_allclose(float(res.step_stats["t"]), sc.dt * sc.n_steps * (sc.n_steps - 1) / 2, rtol=1e-12)
    keys = vehicle_keys(0, jnp.arange(1), 3)[0]
    x0 = jnp.array([[1.0, 0.0], [0.0, 0.0], [-2.0, 1.0]])
    both = monte_carlo(plant, ctrl, sc, {"m": 1.0}, {"K": jnp.array([2.0, 3.0])}, keys, x0=x0, perturb=False,
                       record=True)
    np.testing.assert_allclose(both.trajectory[:, 0], x0[:, 0])  # the first record is the given state
    np.testing.assert_allclose(both.trajectory[1, :], 0.0, atol=1e-15)  # a lane at rest stays at rest
    np.testing.assert_allclose(both.final_state[0], res.final_state, rtol=1e-12)  # x0 = the scenario's state


def test_montecarlo_chunk_does_not_depend_on_chunking():
    """Cells 3 and 7 in one chunk give what they give in two chunks of one cell, and what a direct
    ``monte_carlo`` of each cell's design gives with the keys fold_in(fold_in(PRNGKey(seed), cell), vehicle)."""
    plant, ctrl, sc = DoubleIntegrator(noise=0.5), StateFeedback(), Step(n_steps=50)
    seed, n = 11, 4

    def nominal_cell(gain):  # the design of a cell: its position gain (1/s^2); ok where the gain stabilizes
        return {"m": jnp.ones(())}, {"K": jnp.stack([gain, jnp.ones(())])}, gain > 0

    def simulate_cell(pp, cp, keys):
        r = monte_carlo(plant, ctrl, sc, pp, cp, keys)
        return {"x": r.final_state[:, 0], "u2": r.step_stats["u2"]}

    chunk = jax.jit(lambda cells, gains: montecarlo_chunk(nominal_cell, simulate_cell, seed, cells, n, gains))
    both = chunk(jnp.array([3, 7]), jnp.array([2.0, -1.0]))
    one = [chunk(jnp.array([c]), jnp.array([g])) for c, g in ((3, 2.0), (7, -1.0))]
    for i, single in enumerate(one):
        for name in ("x", "u2", "ok"):
            np.testing.assert_array_equal(np.asarray(both[name][i]), np.asarray(single[name][0]))
    np.testing.assert_array_equal(np.asarray(both["ok"]), [True, False])
    for i, (cell, gain) in enumerate(((3, 2.0), (7, -1.0))):
        root = jax.random.fold_in(jax.random.PRNGKey(seed), cell)
        keys = jnp.stack([jax.random.fold_in(root, v) for v in range(n)])
        direct = monte_carlo(plant, ctrl, sc, {"m": 1.0}, {"K": jnp.array([gain, 1.0])}, keys)
        np.testing.assert_allclose(np.asarray(both["x"][i]), np.asarray(direct.final_state[:, 0]), rtol=1e-12)
        np.testing.assert_allclose(np.asarray(both["u2"][i]), np.asarray(direct.step_stats["u2"]), rtol=1e-12)
    assert not np.allclose(np.asarray(both["x"][0]), np.asarray(both["x"][0][0]))  # the vehicles differ
