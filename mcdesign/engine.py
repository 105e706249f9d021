"""The Monte Carlo engine's one seam: plant, controller, scenario -> rollout.

Every vehicle/controller pair of the project (the Monospinner with its LQG controller, a quadrotor with a
thrust-direction tracker, a tilted hexarotor with a zero-moment-direction controller) is three small, static
objects that satisfy the Protocols below, plus parameter pytrees. The engine only ever calls these methods, so
a new pair plugs in without touching this file.

Time: control step ``k`` happens at ``t = k * dt`` (s). The measurement is taken from the state at ``t``; the
command computed from it is applied (zero-order hold) over ``[t, t + dt)`` and integrated with ``substeps``
classical RK4 steps (:func:`mcdesign.integrate.rk4_step`). The time is an explicit argument of every method that
needs it, so no plant carries a clock in its state.

Initial states: by default ``scenario.initial_state(plant_params, key)``; :func:`rollout` and
:func:`monte_carlo` also take explicit initial states ``x0`` (one per lane), for studies that start each lane
from a given attitude or error.

Randomness: ``rollout`` takes one key. Per control step the engine derives ``fold_in(noise_key, k)`` and splits
it into a measurement and an actuation key, so a lane's noise depends only on its own key: results do not
depend on batch layout, chunking or device count. :func:`vehicle_keys` derives the per-vehicle keys of a sweep
from the seed and global (cell, vehicle) indices.

Sweep chunks: :func:`montecarlo_chunk` is the Monte Carlo of a chunk of cells for every model (the nominal design
of each cell, the keys of its vehicles, the vmapped per-cell simulation); :func:`chunk_designs` is its first
half, for drivers that fly the vehicles some other way (the Monospinner's fused kernel).

Non-finite or diverged lanes are frozen at their last finite state and reported failed: a NaN never leaves
its lane.
"""

from __future__ import annotations

from typing import Any, Callable, NamedTuple, Protocol, runtime_checkable

import jax
import jax.numpy as jnp
from jaxtyping import Array, Bool, Float, PRNGKeyArray

from .integrate import rk4

PyTree = Any
State = PyTree  # the plant's continuous state (a pytree of arrays)
Time = Float[Array, ""] | float  # s

__all__ = ["Plant", "Controller", "Scenario", "RolloutResult", "rollout", "vehicle_keys", "monte_carlo",
           "ChunkDesigns", "chunk_designs", "montecarlo_chunk"]


@runtime_checkable
class Plant(Protocol):
    """A vehicle: hashable and static; the numbers that vary per vehicle live in ``params`` (a pytree)."""

    def dynamics(self, params: PyTree, x: State, u: PyTree) -> State:
        """Continuous-time dynamics ``x_dot`` (SI units per second) with the input ``u`` held constant."""

    def actuate(self, params: PyTree, command: PyTree, key: PRNGKeyArray) -> PyTree:
        """The input the plant really receives for one control period (noise, clipping, quantization)."""

    def measure(self, params: PyTree, x: State, key: PRNGKeyArray) -> PyTree:
        """The (noisy) measurement the controller sees."""

    def perturb(self, params: PyTree, key: PRNGKeyArray) -> PyTree:
        """A randomly perturbed vehicle (Monte Carlo)."""


@runtime_checkable
class Controller(Protocol):
    """A feedback law: hashable and static; gains live in ``params``."""

    def init(self, params: PyTree, y0: PyTree, ref0: PyTree) -> PyTree:
        """The controller state at the first control instant."""

    def step(self, params: PyTree, state: PyTree, y: PyTree, ref: PyTree, t: Time) -> tuple[PyTree, PyTree]:
        """``(new state, command)`` from the measurement ``y`` at time ``t``."""


@runtime_checkable
class Scenario(Protocol):
    """What is simulated and how it is judged; hashable and static (a frozen dataclass is ideal).

    Fields: ``dt`` (control period, s), ``n_steps`` (control steps), ``substeps`` (RK4 steps per period),
    ``record_every`` (control steps between recorded samples).
    """

    @property
    def dt(self) -> float: ...

    @property
    def n_steps(self) -> int: ...

    @property
    def substeps(self) -> int: ...

    @property
    def record_every(self) -> int: ...

    def initial_state(self, plant_params: PyTree, key: PRNGKeyArray) -> State:
        """The initial state when no explicit ``x0`` is given."""

    def reference(self, t: Time) -> PyTree:
        """The reference at time ``t``, handed to the controller and to the tests below."""

    def step_stats(self, plant_params: PyTree, x: State, command: PyTree, u: PyTree, t: Time) -> PyTree:
        """Scalars summed over the control steps (of a live lane)."""

    def final_stats(self, plant_params: PyTree, x: State, ref: PyTree) -> dict:
        """Numbers of the final state; must contain ``"failed"`` (bool)."""

    def diverged(self, plant_params: PyTree, x: State) -> Bool[Array, ""]:
        """A lane that diverges is frozen and counted as failed."""

    def record(self, plant_params: PyTree, x: State, command: PyTree, t: Time) -> PyTree:
        """What a recorded trajectory keeps every ``record_every`` steps."""


class RolloutResult(NamedTuple):
    """What one rollout returns (leaves get leading batch axes under vmap)."""

    final_state: State
    failed: Bool[Array, ""]  # diverged, non-finite, or the scenario's final failure test
    finite: Bool[Array, ""]  # the lane stayed finite and did not diverge
    step_stats: PyTree  # sums over the control steps of ``scenario.step_stats``
    final_stats: PyTree  # ``scenario.final_stats`` of the final state
    trajectory: PyTree  # ``scenario.record`` every ``record_every`` steps, or None


def _all_finite(tree) -> jax.Array:
    leaves = jax.tree.leaves(tree)
    return jnp.all(jnp.stack([jnp.all(jnp.isfinite(leaf)) for leaf in leaves]))


def rollout(plant: Plant, controller: Controller, scenario: Scenario, plant_params: PyTree,
            controller_params: PyTree, key: PRNGKeyArray, *, x0: State | None = None,
            record: bool = False) -> RolloutResult:
    """Simulate one closed loop for ``scenario.n_steps`` control steps.

    ``plant``, ``controller``, ``scenario`` are static (close over them or mark them static under jit);
    ``plant_params``, ``controller_params``, ``key`` and ``x0`` are traced, so ``jax.vmap`` over them gives a
    Monte Carlo batch. ``x0`` (optional) replaces ``scenario.initial_state``.
    """
    init_key, noise_key = jax.random.split(key)
    dt = scenario.dt
    h = dt / scenario.substeps
    if x0 is None:
        x0 = scenario.initial_state(plant_params, init_key)
    k0m, _ = jax.random.split(jax.random.fold_in(noise_key, 0))
    t0 = jnp.zeros(())
    y0 = plant.measure(plant_params, x0, k0m)
    c0 = controller.init(controller_params, y0, scenario.reference(t0))
    stats0 = _zero_stats(plant, controller, scenario, plant_params, controller_params, x0, c0, y0, k0m)

    def one_step(carry, k):
        x, c, alive, stats = carry
        t = k * dt
        km, ka = jax.random.split(jax.random.fold_in(noise_key, k))
        y = plant.measure(plant_params, x, km)
        ref = scenario.reference(t)
        c_new, command = controller.step(controller_params, c, y, ref, t)
        u = plant.actuate(plant_params, command, ka)
        x_new = rk4(lambda s: plant.dynamics(plant_params, s, u), x, h, scenario.substeps)
        ok = alive & _all_finite(x_new) & _all_finite(c_new) & ~scenario.diverged(plant_params, x_new)
        keep = lambda new, old: jnp.where(ok, new, old)  # noqa: E731
        x_new = jax.tree.map(keep, x_new, x)
        c_new = jax.tree.map(keep, c_new, c)
        st = scenario.step_stats(plant_params, x, command, u, t)
        stats = jax.tree.map(lambda a, b: a + jnp.where(alive, b, jnp.zeros_like(b)), stats, st)
        out = scenario.record(plant_params, x, command, t) if record else None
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
    return zeros(jax.eval_shape(lambda: scenario.step_stats(plant_params, x0, cmd, u, t0)))


def vehicle_keys(seed: int | jax.Array, cell_index: jax.Array, n_vehicles: int) -> jax.Array:
    """Keys for the vehicles of the cells ``cell_index`` (shape ``(n_cells,)``): ``(n_cells, n_vehicles)``.

    The key of vehicle ``v`` of cell ``c`` is ``fold_in(fold_in(PRNGKey(seed), c), v)``: it depends only on the
    sweep seed and the global indices, never on chunking, sharding or resume points.
    """
    root = jax.random.PRNGKey(seed) if not isinstance(seed, jax.Array) else seed
    per_cell = jax.vmap(lambda c: jax.random.fold_in(root, c))(cell_index)
    return jax.vmap(lambda kc: jax.vmap(lambda v: jax.random.fold_in(kc, v))(jnp.arange(n_vehicles)))(per_cell)


def monte_carlo(plant: Plant, controller: Controller, scenario: Scenario, nominal_params: PyTree,
                controller_params: PyTree, keys: PRNGKeyArray, *, x0: State | None = None, perturb: bool = True,
                record: bool = False) -> RolloutResult:
    """Rollouts of perturbed copies of one nominal vehicle: ``keys`` has shape ``(n_vehicles, 2)``; ``x0``
    (optional) holds one initial state per vehicle (leading axis ``n_vehicles``).

    Each key is split into a perturbation key (``plant.perturb``) and a rollout key. vmap this over
    candidates (nominal_params, controller_params and keys with a leading cell axis) for a sweep.
    """

    def one(key, x0_lane):
        kp, kr = jax.random.split(key)
        params = plant.perturb(nominal_params, kp) if perturb else nominal_params
        return rollout(plant, controller, scenario, params, controller_params, kr, x0=x0_lane, record=record)

    if x0 is None:
        return jax.vmap(lambda k: one(k, None))(keys)
    return jax.vmap(one)(keys, x0)


NominalCell = Callable[..., tuple[PyTree, PyTree, Bool[Array, ""]]]
"""``(*cell_args) -> (plant_params, controller_params, ok)``: the nominal vehicle and controller of one cell from
that cell's arguments (traced), and whether the design succeeded (bool)."""

SimulateCell = Callable[[PyTree, PyTree, PRNGKeyArray], dict]
"""``(plant_params, controller_params, keys (n_vehicles, 2)) -> dict``: the per-cell summaries of one cell's
vehicles (typically :func:`monte_carlo` and reductions over its vehicle axis)."""


class ChunkDesigns(NamedTuple):
    """The nominal designs of a chunk of cells and their vehicles' keys (leading axis: the chunk's cells)."""

    plant_params: PyTree
    controller_params: PyTree
    ok: Bool[Array, " cells"]
    keys: PRNGKeyArray  # (n_cells, n_vehicles, 2): vehicle_keys(root_key, cells, n_vehicles)


def chunk_designs(nominal_cell: NominalCell, root_key: int | jax.Array, cells: jax.Array, n_vehicles: int,
                  *cell_args: PyTree) -> ChunkDesigns:
    """The nominal design of each cell of a chunk and the keys of its vehicles.

    ``nominal_cell``: the model's design of one cell (:data:`NominalCell`), vmapped over the leading axis of every
    ``cell_args`` leaf; ``root_key``: the sweep's seed or its ``PRNGKey`` (a traced argument, so sweeps that
    differ only in the seed share one compilation); ``cells``: the chunk's global cell indices ``(n_cells,)``;
    ``n_vehicles``: vehicles per cell (static). The keys are :func:`vehicle_keys` of the global indices, so a
    cell's vehicles do not depend on which chunk, or which other cells, it runs with.
    """
    pp, cp, ok = jax.vmap(nominal_cell)(*cell_args)
    return ChunkDesigns(pp, cp, ok, vehicle_keys(root_key, cells, n_vehicles))


def montecarlo_chunk(nominal_cell: NominalCell, simulate_cell: SimulateCell, root_key: int | jax.Array,
                     cells: jax.Array, n_vehicles: int, *cell_args: PyTree, ok_name: str | None = "ok") -> dict:
    """The Monte Carlo of a chunk of sweep cells: per cell ``simulate_cell`` of its nominal design and its
    vehicles' keys (:func:`chunk_designs`; arguments as there), vmapped over the cells.

    ``simulate_cell``: the model's per-cell simulation (:data:`SimulateCell`). Returns its summaries with a
    leading cell axis and, under the name ``ok_name`` (none with ``None``), each cell's design flag ``ok``. The
    cells are flown whatever their flag (a driver selects the cells worth flying before it builds the chunk).
    Jit this with the model's static objects closed over; ``root_key``, ``cells`` and ``cell_args`` may be
    traced.
    """
    d = chunk_designs(nominal_cell, root_key, cells, n_vehicles, *cell_args)
    out = jax.vmap(simulate_cell)(d.plant_params, d.controller_params, d.keys)
    return out if ok_name is None else {**out, ok_name: d.ok}
