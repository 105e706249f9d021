"""The Monte Carlo engine's one seam: plant, controller, scenario -> rollout.

Every vehicle/controller pair of the project (the Monospinner with its LQG controller, a quadrotor with a
thrust-direction tracker, a tilted hexarotor with a zero-moment-direction controller) is three small, static
objects plus parameter pytrees. The engine only ever calls the methods below, so a new pair plugs in without
touching this file.

Plant (a hashable, static object; numbers that vary per vehicle live in ``params``, a pytree)
    ``dynamics(params, x, u) -> x_dot``           continuous-time dynamics, input ``u`` held constant
    ``actuate(params, command, key) -> u``        the input the plant really receives for one control
                                                  period (actuator noise, clipping, quantization ...)
    ``measure(params, x, key) -> y``              the (noisy) measurement the controller sees
    ``perturb(params, key) -> params``            a randomly perturbed vehicle (Monte Carlo)

Controller (hashable, static)
    ``init(params, y0, ref0) -> state``           controller state at the first control instant
    ``step(params, state, y, ref, t) -> (state, command)``

Scenario (hashable, static; a frozen dataclass is ideal)
    fields ``dt`` (control period, s), ``n_steps`` (control steps), ``substeps`` (RK4 steps per period),
    ``record_every`` (control steps between recorded samples)
    ``initial_state(plant_params, key) -> x0``
    ``reference(t) -> ref``                       any pytree; handed to the controller and the tests below
    ``step_stats(plant_params, x, command, u) -> pytree of scalars``   summed over the control steps
    ``final_stats(plant_params, x, ref) -> dict``  must contain ``"failed"`` (bool)
    ``diverged(plant_params, x) -> bool``         a lane that diverges is frozen and counted as failed
    ``record(plant_params, x, command) -> pytree``  what a recorded trajectory keeps

Time: control step ``k`` happens at ``t = k * dt``; the measurement is taken from the state at ``t``, the
command computed from it is applied (zero-order hold) over ``[t, t + dt)``, integrated with ``substeps``
classical RK4 steps.

Randomness: ``rollout`` takes one key. Per control step the engine derives ``fold_in(noise_key, k)`` and
splits it into a measurement and an actuation key, so a lane's noise depends only on its own key: results
do not depend on batch layout, chunking or device count.

Non-finite or diverged lanes are frozen at their last finite state and reported failed: a NaN never leaves
its lane.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

PyTree = Any

__all__ = ["RolloutResult", "rk4_step", "rollout", "vehicle_keys", "monte_carlo"]


class RolloutResult(NamedTuple):
    """What one rollout returns (leaves get leading batch axes under vmap)."""

    final_state: PyTree
    failed: jax.Array  # bool: diverged, non-finite, or the scenario's final failure test
    finite: jax.Array  # bool: the lane stayed finite and did not diverge
    step_stats: PyTree  # sums over the control steps of ``scenario.step_stats``
    final_stats: PyTree  # ``scenario.final_stats`` of the final state
    trajectory: PyTree  # ``scenario.record`` every ``record_every`` steps, or None


def rk4_step(f, x, dt):
    """One classical Runge-Kutta 4 step of ``x_dot = f(x)`` (x any pytree)."""
    k1 = f(x)
    k2 = f(jax.tree.map(lambda a, b: a + 0.5 * dt * b, x, k1))
    k3 = f(jax.tree.map(lambda a, b: a + 0.5 * dt * b, x, k2))
    k4 = f(jax.tree.map(lambda a, b: a + dt * b, x, k3))
    return jax.tree.map(lambda a, b1, b2, b3, b4: a + dt / 6.0 * (b1 + 2 * b2 + 2 * b3 + b4), x, k1, k2, k3, k4)


def _all_finite(tree) -> jax.Array:
    leaves = jax.tree.leaves(tree)
    return jnp.all(jnp.stack([jnp.all(jnp.isfinite(leaf)) for leaf in leaves]))


def rollout(plant, controller, scenario, plant_params, controller_params, key, *, record: bool = False):
    """Simulate one closed loop for ``scenario.n_steps`` control steps.

    ``plant``, ``controller``, ``scenario`` are static (close over them or mark them static under jit);
    ``plant_params``, ``controller_params`` and ``key`` are traced, so ``jax.vmap`` over them gives a
    Monte Carlo batch.
    """
    init_key, noise_key = jax.random.split(key)
    dt = scenario.dt
    h = dt / scenario.substeps
    x0 = scenario.initial_state(plant_params, init_key)
    k0m, _ = jax.random.split(jax.random.fold_in(noise_key, 0))
    y0 = plant.measure(plant_params, x0, k0m)
    c0 = controller.init(controller_params, y0, scenario.reference(jnp.zeros(())))
    stats0 = _zero_stats(plant, controller, scenario, plant_params, controller_params, x0, c0, y0, k0m)

    def one_step(carry, k):
        x, c, alive, stats = carry
        t = k * dt
        km, ka = jax.random.split(jax.random.fold_in(noise_key, k))
        y = plant.measure(plant_params, x, km)
        ref = scenario.reference(t)
        c_new, command = controller.step(controller_params, c, y, ref, t)
        u = plant.actuate(plant_params, command, ka)
        f = lambda s: plant.dynamics(plant_params, s, u)  # noqa: E731
        x_new = jax.lax.fori_loop(0, scenario.substeps, lambda _, s: rk4_step(f, s, h), x)
        ok = alive & _all_finite(x_new) & _all_finite(c_new) & ~scenario.diverged(plant_params, x_new)
        keep = lambda new, old: jnp.where(ok, new, old)  # noqa: E731
        x_new = jax.tree.map(keep, x_new, x)
        c_new = jax.tree.map(keep, c_new, c)
        st = scenario.step_stats(plant_params, x, command, u)
        stats = jax.tree.map(lambda a, b: a + jnp.where(alive, b, jnp.zeros_like(b)), stats, st)
        out = scenario.record(plant_params, x, command) if record else None
        return (x_new, c_new, ok, stats), out

    carry0 = (x0, c0, jnp.array(True), stats0)
    if record:
        every = scenario.record_every
        n_outer = scenario.n_steps // every

        def outer(carry, j):
            carry, outs = jax.lax.scan(one_step, carry, j * every + jnp.arange(every))
            return carry, jax.tree.map(lambda a: a[0], outs)

        (xf, _, alive, stats), traj = jax.lax.scan(outer, carry0, jnp.arange(n_outer))
    else:
        (xf, _, alive, stats), traj = jax.lax.scan(one_step, carry0, jnp.arange(scenario.n_steps))
    ref_f = scenario.reference(scenario.n_steps * dt)
    final = scenario.final_stats(plant_params, xf, ref_f)
    failed = jnp.logical_or(~alive, final["failed"])
    return RolloutResult(xf, failed, alive, stats, final, traj)


def _zero_stats(plant, controller, scenario, plant_params, controller_params, x0, c0, y0, key):
    """Zeros shaped like ``scenario.step_stats`` (shapes found with ``jax.eval_shape``, nothing computed)."""
    zeros = lambda tree: jax.tree.map(lambda s: jnp.zeros(s.shape, s.dtype), tree)  # noqa: E731
    t0 = jnp.zeros(())
    cmd = zeros(jax.eval_shape(lambda: controller.step(controller_params, c0, y0, scenario.reference(t0), t0)[1]))
    u = zeros(jax.eval_shape(lambda: plant.actuate(plant_params, cmd, key)))
    return zeros(jax.eval_shape(lambda: scenario.step_stats(plant_params, x0, cmd, u)))


def vehicle_keys(seed: int | jax.Array, cell_index: jax.Array, n_vehicles: int) -> jax.Array:
    """Keys for the vehicles of the cells ``cell_index`` (shape ``(n_cells,)``): ``(n_cells, n_vehicles)``.

    The key of vehicle ``v`` of cell ``c`` is ``fold_in(fold_in(PRNGKey(seed), c), v)``: it depends only on the
    sweep seed and the global indices, never on chunking, sharding or resume points.
    """
    root = jax.random.PRNGKey(seed) if not isinstance(seed, jax.Array) else seed
    per_cell = jax.vmap(lambda c: jax.random.fold_in(root, c))(cell_index)
    return jax.vmap(lambda kc: jax.vmap(lambda v: jax.random.fold_in(kc, v))(jnp.arange(n_vehicles)))(per_cell)


def monte_carlo(plant, controller, scenario, nominal_params, controller_params, keys, *, perturb: bool = True,
                record: bool = False):
    """Rollouts of perturbed copies of one nominal vehicle: ``keys`` has shape ``(n_vehicles, 2)``.

    Each key is split into a perturbation key (``plant.perturb``) and a rollout key. vmap this over
    candidates (nominal_params, controller_params and keys with a leading cell axis) for a sweep.
    """

    def one(key):
        kp, kr = jax.random.split(key)
        params = plant.perturb(nominal_params, kp) if perturb else nominal_params
        return rollout(plant, controller, scenario, params, controller_params, kr, record=record)

    return jax.vmap(one)(keys)
