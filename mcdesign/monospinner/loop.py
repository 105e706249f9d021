"""The Monospinner's Monte Carlo sweep stage (Section 5.2.2): the per-cell summaries of a batch of rollouts and
the model's parts of the chunk programs (the engine's :func:`mcdesign.engine.montecarlo_chunk` and
:func:`mcdesign.engine.chunk_designs` own the chunk: cells, vehicle keys, vmaps), which design each cell (hover,
linear model, LQG controller) and fly its perturbed vehicles with the engine (:func:`mcdesign.engine.monte_carlo`)
or the fused driver (:mod:`mcdesign.monospinner.fused`), both on the step functions of
:mod:`~mcdesign.monospinner.plant`, :mod:`~mcdesign.monospinner.controller` and :mod:`~mcdesign.monospinner.scenarios`.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, PartitionSpec

from ..cache import exported_program
from ..config import ConfigError
from ..engine import chunk_designs, monte_carlo, montecarlo_chunk
from ..sweeps import Stage, shard
from .analysis import design
from .controller import ControllerParams, LQGController, nominal_closed_loop
from .dynamics import DEFAULT_OPTIONS, ModelOptions
from .fused import FusedRun, fused_advance, fused_result, fused_start
from .plant import MonospinnerPerturbation, MonospinnerPlant, PlantParams, inertia_nonphysical
from .saturation import ControlParams, NoiseParams
from .scenarios import MonospinnerScenario, build
from .schema import DesignConfig, MonteCarloConfig
from .vehicle import vehicle_with_point

__all__ = ["choose_implementation", "nonphysical_count", "summarize", "vehicle_outcomes", "perturbation_draws",
           "cell_montecarlo", "montecarlo_stage"]


def summarize(res, n_steps: int) -> dict:
    """Per-cell numbers from a batch of rollouts with a leading vehicle axis."""
    dist = res.final_stats["distance"]
    return {"failures": jnp.sum(res.failed).astype(jnp.int32),
            "median_final_distance": jnp.nanmedian(jnp.where(res.finite, dist, jnp.inf)),
            "saturated_fraction": jnp.mean(res.step_stats["saturated"]) / n_steps,
            "u_std": jnp.sqrt(jnp.mean(res.step_stats["u2"] / n_steps - (res.step_stats["u"] / n_steps) ** 2)),
            "nonfinite": jnp.sum(~res.finite).astype(jnp.int32)}


def vehicle_outcomes(res) -> dict:
    """Per-vehicle outcomes of a batch of rollouts (leading vehicle axis): ``final_distance`` (m) from the
    reference at the end of the run and ``failed`` (the failure criterion of Section 5.2.2)."""
    return {"final_distance": res.final_stats["distance"], "failed": res.failed}


def perturbation_draws(plant: MonospinnerPlant, pp: PlantParams, keys) -> dict:
    """The perturbed parameters of the vehicles ``keys`` (``(V, 2)``) of one cell, drawn as the engine draws them
    (:func:`mcdesign.engine.monte_carlo` splits each key into a perturbation key and a rollout key):
    ``vehicle_mass`` (kg), ``vehicle_inertia_moments`` (the principal moments of I_B in ascending order, kg m^2)
    and ``vehicle_drag_factor`` (the factor on each diagonal entry of K_d^B in (7), 1; NaN where the nominal
    entry is zero)."""
    nominal_drag = pp.vehicle.drag_B

    def one(key):
        kp, _ = jax.random.split(key)
        v = plant.perturb(pp, kp).vehicle
        factor = jnp.where(nominal_drag != 0, v.drag_B / jnp.where(nominal_drag != 0, nominal_drag, 1.0), jnp.nan)
        return {"vehicle_mass": v.mass, "vehicle_inertia_moments": jnp.linalg.eigvalsh(v.inertia_B),
                "vehicle_drag_factor": factor}

    return jax.vmap(one)(keys)


def nonphysical_count(plant: MonospinnerPlant, pp: PlantParams, keys) -> jax.Array:
    """How many of the vehicles ``keys`` (``(V, 2)``) of one cell get a perturbed inertia that is not physical
    (:func:`inertia_nonphysical`), drawn as the engine draws them (perturbation key = first half of each key's
    split); int32. Zero for the ``principal`` and ``rotated`` models by construction."""
    def one(key):
        kp, _ = jax.random.split(key)
        return inertia_nonphysical(plant.perturb(pp, kp).vehicle.inertia_B)

    return jnp.sum(jax.vmap(one)(keys)).astype(jnp.int32)


def cell_montecarlo(plant, controller, scenario, pp: PlantParams, cp: ControllerParams, keys, mc_dtype,
                    record: bool = False):
    """All vehicles of one cell (cast to ``mc_dtype`` for the simulation)."""
    pp = jax.tree.map(lambda a: a.astype(mc_dtype) if jnp.issubdtype(a.dtype, jnp.floating) else a, pp)
    cp = jax.tree.map(lambda a: a.astype(mc_dtype), cp)
    res = monte_carlo(plant, controller, scenario, pp, cp, keys, record=record)
    return summarize(res, scenario.n_steps), res


def _over_local_devices(fn, in_specs):
    """``fn`` split over the local devices along its cells axis with ``shard_map`` (the fused kernel is one
    custom call that XLA cannot partition); ``fn`` itself on one device."""
    devs = jax.local_devices()
    if len(devs) == 1:
        return fn
    return jax.shard_map(fn, mesh=Mesh(np.array(devs), ("cells",)), in_specs=in_specs,
                         out_specs=PartitionSpec("cells"))


def choose_implementation(requested: str, opts: ModelOptions, native: bool) -> str:
    """The Monte Carlo implementation a sweep uses: ``engine`` or ``fused`` as requested; for ``auto`` the fused
    step wherever it applies (the native plant with the default model options) and the engine elsewhere (the
    MJX simulator, other model options).

    The choice does not depend on the machine: the fused step runs as a Triton kernel on GPUs and under
    ``lax.scan`` elsewhere (:func:`mcdesign.monospinner.fused.default_impl`), with the same noise stream in
    both, so a sweep gives the same draws on a laptop and on a GPU, and a resumed sweep never mixes the
    engine's stream with the kernel's. It is also the faster one end to end on both: 2-5x the engine's
    vehicle-steps/s on a 2-core CPU, 10x and more on an H100 (``benchmarks/RESULTS.md``)."""
    if requested != "auto":
        return requested
    return "fused" if native and opts == DEFAULT_OPTIONS else "engine"


class DesignNumbers(NamedTuple):
    """The numbers of the nominal designs of a Monte Carlo chunk (arguments of its programs): ``vehicle`` (the
    explicit vehicle ``{"params"}``, or a components model ``{"components", "aero", "z"}`` whose varied point
    sits at each cell's position), the controller's design numbers ``control`` and the noise levels ``noise``."""

    vehicle: dict
    control: ControlParams
    noise: NoiseParams


def _nominal_fn(opts: ModelOptions, vary: str | None, dtype):
    """``(numbers: DesignNumbers, xy (2,), guess) -> (PlantParams, ControllerParams, ok)``: the nominal design
    of one cell (the varied point at ``xy``, m; with ``vary=None`` the explicit vehicle, ``xy`` unused) and its
    discrete controller (46), (49), (50) at ``numbers.control.period_s``. Every number, the control rate included,
    is an argument (traced inside the chunk programs, which vmap it over the chunk's cells)."""
    def nominal(numbers: DesignNumbers, xy, guess):
        vehicle = numbers.vehicle
        if vary is None:
            p = vehicle["params"].astype(dtype)
        else:
            z = jnp.asarray(vehicle["z"], xy.dtype)
            p = vehicle_with_point(vehicle["components"], vehicle["aero"], vary, jnp.stack([xy[0], xy[1], z]), dtype)
        control = numbers.control._replace(period_s=jnp.asarray(numbers.control.period_s, dtype))
        d = design(p, control.lqr_costs, opts, omega_guess=guess)
        pp, cp, ok = nominal_closed_loop(d, numbers.noise, control)
        return pp, cp, ok & d.hover.ok

    return nominal


PROGRESS_PARTS = 10
"""Consecutive parts of the horizon in which a fused Monte Carlo chunk runs, reporting progress after each."""


def _cast(tree, dtype):
    """The floating leaves of ``tree`` cast to ``dtype``."""
    return jax.tree.map(lambda a: a.astype(dtype) if jnp.issubdtype(a.dtype, jnp.floating) else a, tree)


def _perturbed(plant: MonospinnerPlant, numbers) -> MonospinnerPlant:
    """``plant`` with the perturbation sizes ``numbers["perturbation"]`` (arguments of the programs)."""
    return dataclasses.replace(plant, perturbation=dataclasses.replace(plant.perturbation, **numbers["perturbation"]))


def _cell_draws(plant_n: MonospinnerPlant, pp: PlantParams, keys, mc_dtype, per_vehicle: bool) -> dict:
    """The outputs of one cell that come from the vehicles drawn (``keys``, ``(V, 2)``), not from their rollouts:
    ``inertia_draws_nonphysical`` and with ``per_vehicle`` the :func:`perturbation_draws`."""
    s = {"inertia_draws_nonphysical": nonphysical_count(plant_n, _cast(pp, mc_dtype), keys)}
    if per_vehicle:
        s.update(perturbation_draws(plant_n, pp, keys))
    return s


OK_NAME = "mc_controller_ok"
"""The chunk output holding each cell's design flag (hover found, controller designed)."""


def _static_key(opts, vary, dtype, plant, scen, nveh, mc_dtype, per_vehicle) -> str:
    """The compile key of the Monte Carlo programs: exactly the static structure their traces read."""
    return f"{opts!r}-{vary}-{dtype.name}-{plant!r}-{scen!r}-{nveh}-{mc_dtype.name}-{per_vehicle}"


@functools.lru_cache(maxsize=32)
def _chunk_program(opts: ModelOptions, vary: str | None, dtype, plant: MonospinnerPlant,
                   scen: MonospinnerScenario, nveh: int, mc_dtype, per_vehicle: bool, simulate=None):
    """The engine's Monte Carlo chunk (:func:`mcdesign.engine.montecarlo_chunk`) as one program: the nominal
    designs (:func:`_nominal_fn`), the keys of their vehicles and the rollouts (``simulate``, default
    :func:`cell_montecarlo`) with their summaries and :func:`_cell_draws`,
    ``(design_numbers, mc_numbers, xy (n, 2), guess (n, 3), cells (n,)) -> dict``. The perturbation sizes
    (``mc_numbers["perturbation"]``, replacing those of ``plant``) and the seed's root key
    (``mc_numbers["root_key"]``) are arguments, so sweeps and grid groups that differ only in them share one
    compilation. With the native plant it is an :func:`mcdesign.cache.exported_program` (a later run skips
    tracing it)."""
    nominal = _nominal_fn(opts, vary, dtype)
    ctrl = LQGController()

    def montecarlo_cells(design_numbers, mc_numbers, xy, guess, cells):
        plant_n = _perturbed(plant, mc_numbers)
        if simulate is None:
            def sim(pp, cp, keys, mc_dtype, record=False):
                return cell_montecarlo(plant_n, ctrl, scen, pp, cp, keys, mc_dtype, record=record)
        else:
            sim = simulate

        def simulate_cell(pp, cp, keys):
            summary, res = sim(pp, cp, keys, mc_dtype)
            return {**summary, **(vehicle_outcomes(res) if per_vehicle else {}),
                    **_cell_draws(plant_n, pp, keys, mc_dtype, per_vehicle)}

        return montecarlo_chunk(functools.partial(nominal, design_numbers), simulate_cell, mc_numbers["root_key"],
                                cells, nveh, xy, guess, ok_name=OK_NAME)

    program = jax.jit(montecarlo_cells)
    if simulate is not None:
        return program
    return exported_program(program, "monospinner-montecarlo", _static_key(opts, vary, dtype, plant, scen, nveh,
                                                                           mc_dtype, per_vehicle))


class _FusedPrograms(NamedTuple):
    """A fused Monte Carlo chunk as three programs (each an :func:`mcdesign.cache.exported_program` where it can
    be exported), so that the horizon runs in parts with progress between them:

    * ``start(design_numbers, mc_numbers, xy (n, 2), guess (n, 3), cells (n,)) -> {"run", "draws"}``: the
      nominal designs and vehicle keys (:func:`mcdesign.engine.chunk_designs`), the perturbed vehicles and the
      initial carry (:func:`mcdesign.monospinner.fused.fused_start`, as a dict of its fields) and the per-cell
      :func:`_cell_draws` with the design flag (:data:`OK_NAME`);
    * ``advance(run, start_step, stop_step) -> run``: :func:`mcdesign.monospinner.fused.fused_advance`, split over
      the local devices with ``shard_map``;
    * ``finish(run) -> dict``: the per-cell :func:`summarize` (and with ``per_vehicle`` the :func:`vehicle_outcomes`).
    """
    start: Callable[..., Any]
    advance: Callable[..., Any]
    finish: Callable[..., Any]


@functools.lru_cache(maxsize=32)
def _fused_programs(opts: ModelOptions, vary: str | None, dtype, plant: MonospinnerPlant,
                    scen: MonospinnerScenario, nveh: int, mc_dtype, per_vehicle: bool) -> _FusedPrograms:
    """The :class:`_FusedPrograms` of one static structure (arguments as :func:`_chunk_program`'s)."""
    nominal = _nominal_fn(opts, vary, dtype)
    key = _static_key(opts, vary, dtype, plant, scen, nveh, mc_dtype, per_vehicle)

    def montecarlo_start(design_numbers, mc_numbers, xy, guess, cells):
        pp, cp, ok, keys = chunk_designs(functools.partial(nominal, design_numbers), mc_numbers["root_key"], cells,
                                         nveh, xy, guess)
        plant_n = _perturbed(plant, mc_numbers)
        run = fused_start(plant_n, scen, pp, cp, keys, mc_dtype)
        draws = jax.vmap(lambda p, k: _cell_draws(plant_n, p, k, mc_dtype, per_vehicle))(pp, keys)
        return {"run": run._asdict(), "draws": {**draws, OK_NAME: ok}}

    def montecarlo_advance(run, first, stop):
        return fused_advance(plant, scen, FusedRun(**run), first, stop, mc_dtype)._asdict()

    advance = _over_local_devices(montecarlo_advance, (PartitionSpec("cells"), PartitionSpec(), PartitionSpec()))

    def montecarlo_finish(run):
        def per_cell(r):
            return {**summarize(r, scen.n_steps), **(vehicle_outcomes(r) if per_vehicle else {})}

        return jax.vmap(per_cell)(fused_result(scen, FusedRun(**run)))

    return _FusedPrograms(exported_program(jax.jit(montecarlo_start), "monospinner-montecarlo-start", key),
                          exported_program(jax.jit(advance), "monospinner-montecarlo-advance", key),
                          exported_program(jax.jit(montecarlo_finish), "monospinner-montecarlo-finish", key))


def _fused_chunk(programs: _FusedPrograms, design_numbers, mc_numbers, n_steps: int, args):
    """A generator over the :data:`PROGRESS_PARTS` parts of a fused chunk's horizon (``args``: the sharded
    ``(xy, guess, cells)``): it yields the fraction of the steps done after each part and returns the chunk's
    arrays (numpy).

    Why parts and not a callback from inside the one program (``jax.debug.callback`` in the time loop): a
    callback cannot be exported (:mod:`mcdesign.cache` would trace the program in every run, seconds on a
    CPU), has no counterpart inside the Triton kernel's own time loop, and is a side effect in the loop body.
    Why not smaller chunks: each chunk repeats the whole loop's per-step overhead, which is what the default
    config's single chunk saves (``montecarlo.chunk_cells``). The parts run the same step function over
    consecutive step ranges (the step index sets the time and the noise draws), so the carry, and every
    result, is the one of a single call; each part reads and writes the lanes' carry once (31 numbers per
    lane). The next part is dispatched before waiting for the last, so the device never waits for the host."""
    out = programs.start(design_numbers, mc_numbers, *args)
    run = out["run"]
    bounds = np.unique(np.round(np.linspace(0, n_steps, PROGRESS_PARTS + 1)).astype(np.int64))
    pending = None
    for first, stop in zip(bounds[:-1], bounds[1:]):
        run = programs.advance(run, np.int32(first), np.int32(stop))
        if pending is not None:
            jax.block_until_ready(pending[0])
            yield pending[1] / n_steps
        pending = (run, int(stop))
    result = {**programs.finish(run), **out["draws"]}
    result = jax.device_get(result)  # one transfer of every array
    yield 1.0
    return result


def montecarlo_stage(setup, dcfg: DesignConfig | None, mc: MonteCarloConfig, xy_all: np.ndarray, seed: int, dtype, *,
                     simulate=None, name: str = "montecarlo", label: str = "Monte Carlo", per_vehicle: bool = False):
    """Sweep stage 3 (:class:`mcdesign.sweeps.Stage`): the Monte Carlo of every cell with a hover solution and a
    controllable linear model, and ``record(n, cell, guess) -> dict`` replaying the first ``n`` of the sweep's
    own vehicles of the global cell ``cell`` (same keys, same nominal design).

    ``xy_all`` (n_cells, 2) holds every cell's position (m). With ``dcfg=None`` the one cell is the explicit
    vehicle of ``setup`` (``xy_all`` unused). ``simulate(pp, cp, keys, mc_dtype, record) ->
    (summary, rollouts)`` runs the vehicles of one cell; the default is the native engine
    (:func:`cell_montecarlo`); :mod:`mcdesign.monospinner.mjx` passes its MJX simulator.

    With ``per_vehicle`` each cell's arrays also hold one row per vehicle (shape ``(V,)`` or ``(V, 3)`` per
    cell): :func:`vehicle_outcomes` (``final_distance``, ``failed``) and :func:`perturbation_draws`
    (``vehicle_mass``, ``vehicle_inertia_moments``, ``vehicle_drag_factor``); the stage name gets the suffix
    ``_per_vehicle`` so checkpoints of a run without them are never reused.
    """
    mc_dtype = jnp.float32 if mc.precision == "float32" else jnp.float64
    fused = choose_implementation(mc.implementation, setup.opts, simulate is None) == "fused"
    if fused and (simulate is not None or setup.opts != DEFAULT_OPTIONS):
        raise ConfigError("montecarlo.implementation", "fused runs the native backend with the default model "
                          "options (norm drag, spin-up torque); use implementation: engine here")
    plant, ctrl, scen = build(mc, setup.control, setup.opts)
    nveh = mc.vehicles
    sizes = {k: v for k, v in mc.settings()["perturbation"].items() if k != "inertia_model"}
    if dcfg is None:
        vary, vehicle_numbers = None, {"params": setup.params()}
    else:
        comp, aero = setup.vehicle_data
        vary = dcfg.vary
        vehicle_numbers = {"components": comp, "aero": jax.tree.map(jnp.asarray, aero), "z": jnp.asarray(dcfg.z)}
    design_numbers = DesignNumbers(vehicle_numbers, jax.tree.map(jnp.asarray, setup.control.params()),
                                   jax.tree.map(jnp.asarray, setup.noise))
    mc_numbers = {"perturbation": jax.tree.map(jnp.asarray, sizes), "root_key": jax.random.PRNGKey(seed)}
    structure = dataclasses.replace(plant, perturbation=MonospinnerPerturbation(inertia_model=plant.perturbation.inertia_model))

    statics = (setup.opts, vary, jnp.dtype(dtype), structure, scen, nveh, jnp.dtype(mc_dtype), bool(per_vehicle))

    def chunk_arguments(cells, done):
        xy = jnp.asarray(xy_all[cells], dtype)
        g = jnp.asarray(done["omega_BE_B"][cells], dtype)
        return shard((xy, g, jnp.asarray(cells, jnp.int32)))

    if fused:
        programs = _fused_programs(*statics)

        def compute(cells, done):
            return _fused_chunk(programs, design_numbers, mc_numbers, scen.n_steps, chunk_arguments(cells, done))
    else:
        program = _chunk_program(*statics, simulate)

        def compute(cells, done):
            return jax.device_get(program(design_numbers, mc_numbers, *chunk_arguments(cells, done)))

    def select(done):
        return np.flatnonzero(done["hover_ok"] & done["controllable"])

    if per_vehicle:
        name, label = f"{name}_per_vehicle", f"{label}, per vehicle"
    stage = Stage(name, f"{label} ({nveh} vehicles x {scen.n_steps} steps per cell)", mc.chunk_cells, compute,
                  select=select)

    nominal = _nominal_fn(setup.opts, vary, dtype)
    plant_recorded = _perturbed(structure, mc_numbers)

    def recorded_cell(xy, guess, cells, n: int):
        pp, cp, _, keys = chunk_designs(functools.partial(nominal, design_numbers), mc_numbers["root_key"], cells, n,
                                        xy, guess)

        def one(pp, cp, keys):
            if simulate is not None:
                _, res = simulate(pp, cp, keys, mc_dtype, record=True)
            else:
                _, res = cell_montecarlo(plant_recorded, ctrl, scen, pp, cp, keys, mc_dtype, record=True)
            return res.trajectory, vehicle_outcomes(res), perturbation_draws(plant_recorded, pp, keys)

        return jax.vmap(one)(pp, cp, keys)

    def record(n: int, cell: int, guess) -> dict:
        """The first ``n`` vehicles of the global cell ``cell`` (keys of :func:`mcdesign.engine.chunk_designs`,
        ``vehicle_keys(PRNGKey(seed), [cell], n)``, the sweep's own: vehicle ``v``'s key does not depend on ``n``)
        flown by the cell's nominal design (at ``xy_all[cell]``, the hover solve started from ``guess``, (3,) rad/s,
        as the chunk program starts it) with the engine (or ``simulate``), recorded every ``record_every`` control
        periods: ``t`` (s), the scenario's records with leading axes (vehicle, sample), ``failed``,
        ``final_distance`` (m) and the :func:`perturbation_draws` of the ``n`` vehicles."""
        args = (jnp.asarray(xy_all[cell], dtype)[None], jnp.asarray(guess, dtype)[None],
                jnp.asarray([cell], jnp.int32))
        tr, outcomes, draws = jax.device_get(jax.jit(recorded_cell, static_argnums=3)(*args, n))
        tr, outcomes, draws = jax.tree.map(lambda a: np.asarray(a)[0], (tr, outcomes, draws))
        t = np.arange(tr["f"].shape[1]) * scen.dt * scen.record_every
        return {"t": t, **tr, **outcomes, **draws}

    return stage, record
