"""Fused Monospinner Monte Carlo: the whole closed loop of a vehicle in one GPU kernel (Section 5.2.2 workload).

The engine (:mod:`mcdesign.engine`) is the general seam: ``vmap`` + ``lax.scan`` over any plant/controller pair.
On a GPU that formulation runs several kernels per control step and moves every lane's state through HBM at each
step; at 1e5 lanes it reaches ~1.6e8 vehicle-steps/s on an H100 (benchmarks/RESULTS.md), far from the arithmetic
rate. This module is a second driver of the same closed loop for the one workload that sweeps spend their time
on, the Monospinner with its LQG controller: the step functions of :mod:`~mcdesign.monospinner.plant`,
:mod:`~mcdesign.monospinner.controller` and :mod:`~mcdesign.monospinner.scenarios` are written in
*struct-of-arrays* form (every scalar of the state a scalar on one engine lane, a vector over lanes here), so a
step is pure elementwise arithmetic. This module holds what is the driver's own: the packing of the numbers
into per-cell constants and per-lane rows (:func:`layout`, generated from the parameter pytrees), the
counter-based noise, the RK4 stage loop, and two loops over the step:

* ``"pallas"``: a Pallas (Triton) kernel, grid ``(cells, vehicle blocks)``. The per-cell constants (controller
  matrices, nominal frame, geometry) are scalar loads shared by a block; each lane's state stays in registers for
  all the control steps of a call; HBM is read once at the start of a call and written once at its end.
* ``"xla"``: ``lax.scan`` over the same step on ``(cells, vehicles)`` arrays (CPU, and the reference for the
  kernel: tests compare the two, and both against the engine), with the Kalman update as two batched matrix
  products instead of scalar multiply-adds (a smaller XLA program; the same numbers up to rounding).

A rollout is three steps: :func:`fused_start` (perturbed vehicles, initial states, packing and the initial
carry, in XLA for both drivers), :func:`fused_advance` (the loop over a range of control steps, with either
driver; the horizon may be split into consecutive calls, which give the same carry as one call, so a sweep
can report progress between them) and :func:`fused_result`; :func:`fused_monte_carlo` runs all three.

Same closed loop as the engine (measurement (47)-(48) in the nominal C frame, Kalman filter (49), LQR (50),
actuator noise, clipping, first-order motor (42), nonlinear plant (1)-(8) with ``substeps`` RK4 steps per
period, frozen and failed lanes on divergence), from the same functions. Perturbed vehicles and initial states come from the engine's own functions with the same keys, so the same
seeds give the same vehicles. The one difference is the noise stream: the kernel draws its Gaussian noise from
a counter-based hash (murmur3's 32-bit finalizer: one per lane and step on ``(lane key, step)``, then one per
draw) and Box-Muller, because ``jax.random`` cannot run inside a Triton kernel. The noise has the same
distribution (24-bit uniforms, so |n| <= 5.9 sigma) but other draws: failure counts agree with the engine
statistically, not draw for draw. The stream depends only on each lane's key, so results do not depend on
chunking, block size or device count.

The step is written so that the Triton program stays small (compile time): the time loop and the 4 RK4 stages
are loops (one traced copy of the dynamics, stage coefficients as exact polynomials of the stage index), the
stage loop's bound is read from the per-cell constants so that neither LLVM nor ptxas unrolls it, and
Box-Muller's angle is a quadrant (2 hash bits) plus an offset in (-pi/4, pi/4) whose sine and cosine are
Taylor polynomials (no libdevice sin/cos with their large-argument reduction).
"""

from __future__ import annotations

import functools
from typing import Callable, NamedTuple

import jax
import jax.extend
import jax.numpy as jnp
import numpy as np

from ..engine import RolloutResult
from .controller import ControllerParams, Products, controller_params_like, deviation, lqg_init, lqg_step, multiply_add
from .dynamics import ModelOptions, inertial_derivative, tiny
from .plant import PlantTerms, actuation, measurement, plant_params_like, plant_terms
from .scenarios import MonospinnerScenario, thrust_stats, within_bounds

__all__ = ["Layout", "layout", "pack", "normals", "FusedRun", "fused_start", "fused_advance", "fused_result",
           "fused_monte_carlo", "default_impl"]

# ------------------------------------------------------------------------------------------------------------
# packing: per-cell constants (scalars inside the kernel) and per-lane values (vectors), generated from the
# controller's and the plant's parameter pytrees
# ------------------------------------------------------------------------------------------------------------

N_DRAWS = 10  # normals per control step: 9 measurement (47)-(48) + 1 actuator
N_STAGES = "n_stages"  # the RK4 stage loop's bound (4), read inside the kernel so that it is not a compile-time constant


def _size(shape):
    return int(np.prod(shape)) if shape else 1


def _pow2(n):
    return 1 << int(np.ceil(np.log2(max(n, 1))))


def _leaves(tree, prefix: str):
    """``(name, shape)`` of the leaves of a pytree of ``ShapeDtypeStruct``, in tree order."""
    flat, _ = jax.tree_util.tree_flatten_with_path(tree)
    return [(prefix + jax.tree_util.keystr(path), tuple(leaf.shape)) for path, leaf in flat]


def _depends_on_last_input(closed) -> list[bool]:
    """For each output of a closed jaxpr: whether it depends on its last input (a forward walk; an equation
    with a sub-program counts as depending on all its inputs)."""
    jaxpr = closed.jaxpr
    dep = {jaxpr.invars[-1]}
    is_var = lambda v: not isinstance(v, jax.extend.core.Literal)  # noqa: E731
    for eqn in jaxpr.eqns:
        if any(is_var(v) and v in dep for v in eqn.invars):
            dep.update(eqn.outvars)
    return [is_var(v) and v in dep for v in jaxpr.outvars]


class Layout(NamedTuple):
    """Where each number of the closed loop sits in the packed arrays (static): ``cell`` the ``(name, shape)``
    of the per-cell vector (the :class:`~mcdesign.monospinner.controller.ControllerParams` leaves, the
    :class:`~mcdesign.monospinner.plant.PlantTerms` leaves that no perturbation changes, the RK4 stage bound),
    ``lane`` those of the per-lane rows (the PlantTerms leaves that ``plant.perturb`` changes), ``lane_terms``
    for each PlantTerms leaf (tree order) whether it is a lane row."""

    cell: tuple
    lane: tuple
    lane_terms: tuple

    @property
    def cell_width(self) -> int:
        return _pow2(sum(_size(s) for _, s in self.cell))

    @property
    def lane_width(self) -> int:
        return _pow2(sum(_size(s) for _, s in self.lane))

    def offset(self, name: str) -> int:
        """Flat position of the first scalar of the per-cell entry ``name``."""
        i = 0
        for n, shape in self.cell:
            if n == name:
                return i
            i += _size(shape)
        raise KeyError(name)


def layout(plant) -> Layout:
    """The :class:`Layout` of a plant: a PlantTerms leaf is a lane row exactly when it depends on the
    perturbation key of ``plant.perturb`` (found by tracing ``plant_terms(plant.perturb(pp, key))``), so every
    field that a perturbation draws reaches the kernel per vehicle, and the others are read once per cell."""
    like = plant_params_like(jnp.float32)
    closed = jax.make_jaxpr(lambda pp, key: plant_terms(plant.perturb(pp, key)))(
        like, jax.ShapeDtypeStruct((2,), jnp.uint32))
    lane_terms = tuple(_depends_on_last_input(closed))
    terms = _leaves(jax.eval_shape(plant_terms, like), "plant")
    cell = _leaves(controller_params_like(jnp.float32), "controller")
    cell += [t for t, lane in zip(terms, lane_terms) if not lane] + [(N_STAGES, ())]
    return Layout(tuple(cell), tuple(t for t, lane in zip(terms, lane_terms) if lane), lane_terms)


def _read(get, shape, i):
    """The entry of ``shape`` at flat position ``i`` as nested lists of scalars ``get(j)``."""
    if not shape:
        return get(i)
    step = _size(shape[1:])
    return [_read(get, shape[1:], i + a * step) for a in range(shape[0])]


def _read_all(get, entries) -> dict:
    out, i = {}, 0
    for name, shape in entries:
        out[name] = _read(get, shape, i)
        i += _size(shape)
    return out


def _assemble(lay: Layout, cell: dict, lane: dict):
    """``(PlantTerms, ControllerParams, n_stages)`` with struct-of-arrays leaves from the read entries."""
    terms = jax.eval_shape(plant_terms, plant_params_like(jnp.float32))
    names = [n for n, _ in _leaves(terms, "plant")]
    pt = jax.tree.unflatten(jax.tree.structure(terms), [(lane if m else cell)[n] for n, m in zip(names, lay.lane_terms)])
    ctrl = controller_params_like(jnp.float32)
    cp = jax.tree.unflatten(jax.tree.structure(ctrl), [cell[n] for n, _ in _leaves(ctrl, "controller")])
    return pt, cp, cell[N_STAGES]


def pack(lay: Layout, pt: PlantTerms, cp: ControllerParams, lane_pt: PlantTerms, dtype):
    """Packed arrays of one cell: ``(cell (lay.cell_width,), lanes (lay.lane_width, V))``.

    ``pt``, ``cp``: the nominal :class:`~mcdesign.monospinner.plant.PlantTerms` / ``ControllerParams`` of the
    cell; ``lane_pt``: the perturbed vehicles' PlantTerms with a leading vehicle axis (float64 preferred: the
    terms are formed before the cast to ``dtype``)."""
    cell_leaves = jax.tree.leaves(cp) + [a for a, m in zip(jax.tree.leaves(pt), lay.lane_terms) if not m]
    flat = jnp.concatenate([jnp.ravel(a).astype(cp.K_d.dtype) for a in cell_leaves] + [jnp.array([4.0], cp.K_d.dtype)])
    flat = jnp.pad(flat, (0, lay.cell_width - flat.size)).astype(dtype)
    V = jax.tree.leaves(lane_pt)[0].shape[0]
    rows = [a.reshape(V, -1) for a, m in zip(jax.tree.leaves(lane_pt), lay.lane_terms) if m]
    lanes = jnp.concatenate(rows, axis=1) if rows else jnp.zeros((V, 0), cp.K_d.dtype)
    lanes = jnp.pad(lanes.astype(dtype), ((0, 0), (0, lay.lane_width - lanes.shape[1]))).T
    return flat, lanes


# ------------------------------------------------------------------------------------------------------------
# the step, on scalars-or-vectors (struct of arrays)
# ------------------------------------------------------------------------------------------------------------

def _fmix(h):
    """murmur3's 32-bit finalizer (a bijection of uint32 with full avalanche)."""
    h = h ^ (h >> 16)
    h = h * jnp.uint32(0x85EBCA6B)
    h = h ^ (h >> 13)
    h = h * jnp.uint32(0xC2B2AE35)
    return h ^ (h >> 16)


_GOLDEN = 0x9E3779B9  # 2^32 / golden ratio: the counter increment of the per-draw hashes


def _step_hash(k0, k1, step):
    """One 32-bit word per lane and control step ``step`` (0: the initial measurement): the seed of its draws."""
    return _fmix(k0 ^ (step.astype(jnp.uint32) * jnp.uint32(_GOLDEN))) + k1


def _taylor(x2, coefs):
    acc = coefs[-1]
    for a in coefs[-2::-1]:
        acc = a + x2 * acc
    return acc


# Taylor coefficients of sin(t)/t and cos(t) in t^2, |t| <= pi/4: truncation error < 2e-10 (float32 set) and
# < 5e-17 (float64 set), below the rounding of each dtype.
_SIN = {4: [(-1.0) ** i / float(np.prod(np.arange(1, 2 * i + 2))) for i in range(5)],
        8: [(-1.0) ** i / float(np.prod(np.arange(1, 2 * i + 2))) for i in range(9)]}
_COS = {4: [(-1.0) ** i / float(np.prod(np.arange(1, 2 * i + 1))) for i in range(6)],
        8: [(-1.0) ** i / float(np.prod(np.arange(1, 2 * i + 1))) for i in range(10)]}


def _pair(seed, p, dtype):
    """Normals ``2p`` and ``2p + 1`` of the draws seeded by ``seed`` (Box-Muller: one log, one sqrt, no sin/cos).

    The radius comes from a 24-bit uniform in (0, 1); the angle from a second hash, as a quadrant (2 bits) plus
    an offset t in (-pi/4, pi/4) (24 bits) whose sine and cosine are polynomials."""
    c = jnp.asarray(p).astype(jnp.uint32) * jnp.uint32((2 * _GOLDEN) & 0xFFFFFFFF)
    h1 = _fmix(seed + c)
    h2 = _fmix(seed + c + jnp.uint32(_GOLDEN))
    scale = 1.0 / 16777216.0
    u1 = ((h1 >> 8).astype(jnp.int32).astype(dtype) + 0.5) * scale
    t = (((h2 & jnp.uint32(0xFFFFFF)).astype(jnp.int32).astype(dtype) + 0.5) * scale - 0.5) * (0.5 * np.pi)
    q = (h2 >> 30).astype(jnp.int32)
    key = 8 if jnp.dtype(dtype).itemsize == 8 else 4
    t2 = t * t
    sn = t * _taylor(t2, _SIN[key])
    cs = _taylor(t2, _COS[key])
    swap = (q & 1) == 1
    s_a = jnp.where(swap, cs, sn)
    c_a = jnp.where(swap, sn, cs)
    s_a = jnp.where(q >= 2, -s_a, s_a)  # sin(t + q pi/2)
    c_a = jnp.where((q == 1) | (q == 2), -c_a, c_a)  # cos(t + q pi/2)
    r = jnp.sqrt(-2.0 * jnp.log(u1))
    return r * c_a, r * s_a


def normals(k0, k1, step, n: int, dtype) -> list:
    """The first ``n`` standard normals of control step ``step`` (0: the initial measurement) of the lanes with
    keys ``(k0, k1)`` (uint32 words): the kernel's counter-based noise."""
    seed = _step_hash(k0, k1, step)
    out = []
    for p in range((n + 1) // 2):
        out += list(_pair(seed, p, dtype))
    return out[:n]


# ------------------------------------------------------------------------------------------------------------
# the closed loop of the drivers: the struct-of-arrays step functions of plant, controller and scenario
# ------------------------------------------------------------------------------------------------------------

def _finite(vals):
    tot = vals[0]
    for a in vals[1:]:
        tot = tot + a
    return jnp.abs(tot) < jnp.inf


class _Static(NamedTuple):
    n_steps: int
    substeps: int
    dt: float
    noise: bool
    opts: ModelOptions
    scenario: MonospinnerScenario


def _static(plant, scen) -> _Static:
    if scen.kind not in ("hover", "step", "launch"):
        raise ValueError(f"fused rollout: unknown scenario kind {scen.kind!r}")
    return _Static(scen.n_steps, scen.substeps, scen.dt, plant.noise, plant.opts, scen)


class _View(NamedTuple):
    """What the loops read of a cell: ``terms()`` the (PlantTerms, ControllerParams, RK4 stage bound) with
    struct-of-arrays leaves, ``products`` how the Kalman update's matrix-vector products are evaluated
    (:data:`mcdesign.monospinner.controller.Products`)."""
    terms: Callable[[], tuple[PlantTerms, ControllerParams, object]]
    products: Products = multiply_add


def _init(st: _Static, view: _View, x: list, k0, k1, dtype):
    """Initial carry: the state, the estimate from the first (noisy) measurement, ``u_prev = 0``, alive, sums."""
    pt, cp, _ = view.terms()
    nz = normals(k0, k1, jnp.int32(0), 9, dtype) if st.noise else None
    z = deviation(cp, measurement(pt, x, nz), st.scenario.reference_components(jnp.asarray(0.0, dtype)))
    xh, up = lqg_init(z)
    zero = jnp.zeros_like(x[0])
    return tuple(x) + tuple(xh) + (up, zero + 1.0, zero, zero, zero)


def _rk4(f, x, h, n_stages):
    """One classical RK4 step of ``x' = f(x)`` over ``h`` as a loop over its ``n_stages = 4`` stages (stage j:
    k_j = f(x + c_j h k_{j-1}), weights h/6 (1, 2, 2, 1)); the same step as :func:`mcdesign.integrate.rk4_step`
    up to rounding, traced once instead of four times."""
    def stage(j, carry):
        xs, acc = carry
        k = f(xs)
        jf = j.astype(x[0].dtype)  # weights as exact polynomials of j (0..3): b = h/6 (1, 2, 2, 1), a = h/2 (1, 1, 2, -)
        b = (h / 6.0) * (1.0 + 0.5 * jf * (3.0 - jf))
        a = (0.5 * h) * (1.0 + 0.5 * jf * (jf - 1.0))
        return [xi + a * ki for xi, ki in zip(x, k)], [ai + b * ki for ai, ki in zip(acc, k)]

    _, acc = jax.lax.fori_loop(0, n_stages, stage, (list(x), [jnp.zeros_like(a) for a in x]))
    return [xi + ai for xi, ai in zip(x, acc)]


def _step(st: _Static, view: _View, k0, k1, k, carry, dtype):
    """One control step of the closed loop (the engine's ``one_step`` for the Monospinner LQG pair): measurement
    (47)-(48), Kalman filter (49), LQR (50), actuator noise and clipping, RK4 of (1)-(8) + (42), the failure
    test and the step statistics."""
    pt, cp, n_stages = view.terms()
    x, xh, up = list(carry[0:14]), list(carry[14:26]), carry[26]
    alive, sat, su, su2 = carry[27:31]
    eps = tiny(dtype)
    t = k.astype(dtype) * st.dt
    nz = normals(k0, k1, k + 1, N_DRAWS, dtype) if st.noise else None
    z = deviation(cp, measurement(pt, x, nz[:9] if nz is not None else None), st.scenario.reference_components(t))
    xh_new, up_new, command = lqg_step(cp, xh, up, z, view.products)
    applied = actuation(pt, command, nz[9] if nz is not None else None)
    h = st.dt / st.substeps
    xn = jax.lax.fori_loop(0, st.substeps, lambda _, s: _rk4(
        lambda y: inertial_derivative(pt.body, y, applied, st.opts, eps), s, h, n_stages), x)
    ok = (alive > 0.5) & _finite(xn + xh_new + [up_new]) & within_bounds(xn)
    new = [jnp.where(ok, a, b) for a, b in zip(xn + xh_new + [up_new], x + xh + [up])]
    live = alive > 0.5
    saturated, du = thrust_stats(pt, applied)
    sat = sat + jnp.where(live, saturated.astype(dtype), 0.0)
    su = su + jnp.where(live, du, 0.0)
    su2 = su2 + jnp.where(live, du * du, 0.0)
    return tuple(new) + (ok.astype(dtype), sat, su, su2)


def _stacked(pairs, offset):
    """:data:`~mcdesign.monospinner.controller.Products` of the ``lax.scan`` driver: the cells' matrices as
    ``(C, rows, cols)`` arrays, the vectors ``(C, V)`` arrays, one batched product per matrix. XLA compiles the
    252 scalar multiply-adds of (49) into a dozen large fusions that each recompute the measurement; two dots
    keep the program about a third smaller (shorter compile) and give the same numbers up to rounding."""
    like = offset[0]
    out = None
    for A, v in pairs:
        term = jnp.einsum("cij,cjv->civ", A, jnp.stack([vi + jnp.zeros_like(like) for vi in v], axis=1))
        out = term if out is None else out + term
    return [out[:, i] + offset[i] for i in range(len(offset))]


CARRY_ROWS = 31  # the loop's carry: state (14), x_hat (12), u_prev, alive, sum saturated, sum du, sum du^2
CARRY_WIDTH = _pow2(CARRY_ROWS)


def _outputs(carry):
    return list(carry[0:14]) + [carry[27], carry[28], carry[29], carry[30]]


# ------------------------------------------------------------------------------------------------------------
# drivers
# ------------------------------------------------------------------------------------------------------------

def _xla_view(lay: Layout, cell, lanes) -> _View:
    """The view of the ``lax.scan`` driver (and of the initial carry): per-cell constants as ``(C, 1)`` columns,
    per-lane values as ``(C, V)`` rows (sliced once, outside the loop), the filter's matrices as ``(C, rows,
    cols)`` arrays for :func:`_stacked`; ``cell (C, cell_width)``, ``lanes (C, lane_width, V)``."""
    n_cells = cell.shape[0]
    pt, cp, n_stages = _assemble(lay, _read_all(lambda i: cell[:, i:i + 1], lay.cell),
                                 _read_all(lambda i: lanes[:, i, :], lay.lane))

    def mat(name):
        shape = dict(lay.cell)[name]
        i = lay.offset(name)
        return cell[:, i:i + _size(shape)].reshape(n_cells, *shape)

    cp = cp._replace(A_filter=mat("controller.A_filter"), K_f=mat("controller.K_f"))
    return _View(lambda: (pt, cp, 4), _stacked)


def _steps(st, view, k0, k1, carry, start, stop, dtype):
    """The carry after the control steps ``start, ..., stop - 1`` (static or traced bounds)."""
    return jax.lax.fori_loop(start, stop, lambda k, cr: _step(st, view, k0, k1, k, cr, dtype), carry)


def _advance_xla(st, lay, run, start, stop, dtype):
    """``lax.scan`` driver: the carry of ``run`` advanced over the control steps ``start, ..., stop - 1``."""
    view = _xla_view(lay, run.cell, run.lanes)
    carry = tuple(run.carry[:, i, :] for i in range(CARRY_ROWS))
    carry = _steps(st, view, run.keys[:, 0, :], run.keys[:, 1, :], carry, start, stop, dtype)
    return run._replace(carry=jnp.stack(carry, axis=1))


def _kernel(cell_ref, lane_ref, key_ref, carry_ref, bounds_ref, out_ref, *, st, lay, dtype, consts):
    """One program: ``block`` lanes of one cell, from the carry ``carry_ref`` over the control steps
    ``bounds_ref[0], ..., bounds_ref[1] - 1``. The per-lane values are loaded once; ``consts="reload"``: the
    per-cell scalars are loaded inside the time loop at each step (cached loads, nothing live across the loop);
    ``"hoist"``: loaded once before it (kept in registers or spilled, as the compiler decides)."""
    lane = _read_all(lambda i: lane_ref[i, :], lay.lane)
    n_stages = cell_ref[lay.offset(N_STAGES)].astype(jnp.int32)  # a loaded bound: opaque to unrolling

    def read_cell():
        cell = _read_all(lambda i: cell_ref[i], lay.cell[:-1])  # all but the stage bound, the last entry
        cell[N_STAGES] = n_stages
        return _assemble(lay, cell, lane)

    if consts == "hoist":
        terms = read_cell()
        view = _View(lambda: terms)
    else:
        view = _View(read_cell)
    carry = tuple(carry_ref[i, :] for i in range(CARRY_ROWS))
    carry = _steps(st, view, key_ref[0, :], key_ref[1, :], carry, bounds_ref[0], bounds_ref[1], dtype)
    for i, a in enumerate(carry):
        out_ref[i, :] = a
    for i in range(len(carry), CARRY_WIDTH):
        out_ref[i, :] = jnp.zeros_like(carry[0])


def _advance_pallas(st, lay, run, start, stop, dtype, block: int, num_warps: int, interpret: bool, consts: str):
    """Pallas (Triton) driver, grid ``(cells, vehicle blocks)``: as :func:`_advance_xla`. Vehicles are padded to
    a multiple of ``block`` (repeating the last) for the call and cut back after it."""
    from jax.experimental import pallas as pl

    n_cells, _, V = run.lanes.shape
    Vp = -(-V // block) * block
    pad = ((0, 0), (0, 0), (0, Vp - V))
    carry = jnp.pad(run.carry, ((0, 0), (0, CARRY_WIDTH - CARRY_ROWS), (0, 0)))
    bounds = jnp.stack([jnp.asarray(start, jnp.int32), jnp.asarray(stop, jnp.int32)])
    kern = functools.partial(_kernel, st=st, lay=lay, dtype=dtype, consts=consts)
    compiler_params = None
    if not interpret:
        from jax.experimental.pallas import triton as plt

        compiler_params = plt.CompilerParams(num_warps=num_warps, num_stages=1)
    out = pl.pallas_call(
        kern,
        out_shape=jax.ShapeDtypeStruct((n_cells, CARRY_WIDTH, Vp), dtype),
        grid=(n_cells, Vp // block),
        in_specs=[pl.BlockSpec((None, lay.cell_width), lambda i, j: (i, 0)),
                  pl.BlockSpec((None, lay.lane_width, block), lambda i, j: (i, 0, j)),
                  pl.BlockSpec((None, 2, block), lambda i, j: (i, 0, j)),
                  pl.BlockSpec((None, CARRY_WIDTH, block), lambda i, j: (i, 0, j)),
                  pl.BlockSpec((2,), lambda i, j: (0,))],
        out_specs=pl.BlockSpec((None, CARRY_WIDTH, block), lambda i, j: (i, 0, j)),
        interpret=interpret, compiler_params=compiler_params,
    )(run.cell, jnp.pad(run.lanes, pad, mode="edge"), jnp.pad(run.keys, pad, mode="edge"),
      jnp.pad(carry, pad, mode="edge"), bounds)
    return run._replace(carry=out[:, :CARRY_ROWS, :V])


def default_impl() -> str:
    """``"pallas"`` on GPUs, ``"xla"`` elsewhere."""
    return "pallas" if jax.default_backend() == "gpu" else "xla"


def _lane_keys(key):
    """Two uint32 words per lane from a JAX key (the rollout key of the engine's split)."""
    data = jax.random.key_data(key) if jnp.issubdtype(key.dtype, jax.dtypes.prng_key) else key
    return data.astype(jnp.uint32)


class FusedRun(NamedTuple):
    """A fused Monte Carlo between two control steps: ``cell (C, cell_width)`` the packed per-cell constants,
    ``lanes (C, lane_width, V)`` the packed per-lane values (:class:`Layout`), ``keys (C, 2, V)`` the lanes'
    noise keys (uint32), ``carry (C, CARRY_ROWS, V)`` the loop's carry (state, estimate, last command, alive,
    sums)."""
    cell: jax.Array
    lanes: jax.Array
    keys: jax.Array
    carry: jax.Array


def fused_start(plant, scenario, pp, cp, keys, dtype=jnp.float32) -> FusedRun:
    """The fused Monte Carlo of ``C`` nominal cells before its first control step: the perturbed vehicles and
    initial states (the engine's functions and key splits), packed (:func:`pack`, :func:`layout`), and the
    initial carry (the estimate from the first noisy measurement, ``u_prev = 0``, alive, zero sums).

    ``pp``, ``cp``: nominal PlantParams / ControllerParams with a leading cell axis ``C``; ``keys``: ``(C, V, 2)``
    vehicle keys (:func:`mcdesign.engine.vehicle_keys`), split as the engine does into a perturbation key and a
    rollout key."""
    st = _static(plant, scenario)
    lay = layout(plant)

    def per_cell(ppc, cpc, kc):
        kp, kr = jnp.moveaxis(jax.vmap(jax.random.split)(kc), 1, 0)
        lane_pp = jax.vmap(plant.perturb, in_axes=(None, 0))(ppc, kp)
        init_key, noise_key = jnp.moveaxis(jax.vmap(jax.random.split)(kr), 1, 0)  # as engine.rollout splits
        x0 = jax.vmap(scenario.initial_state)(lane_pp, init_key)
        cell, lanes = pack(lay, plant_terms(ppc), cpc, jax.vmap(plant_terms)(lane_pp), dtype)
        return cell, lanes, _lane_keys(noise_key).T, x0.astype(dtype)

    cell, lanes, lk, x0 = jax.vmap(per_cell)(pp, cp, keys)
    carry = _init(st, _xla_view(lay, cell, lanes), [x0[:, :, i] for i in range(14)], lk[:, 0, :], lk[:, 1, :], dtype)
    return FusedRun(cell, lanes, lk, jnp.stack(carry, axis=1))


def fused_advance(plant, scenario, run: FusedRun, start, stop, dtype=jnp.float32, *, impl: str | None = None,
                  block: int = 64, num_warps: int = 2, interpret: bool = False,
                  consts: str = "reload") -> FusedRun:
    """``run`` advanced over the control steps ``start, ..., stop - 1`` (ints or traced int32 scalars; the step
    index sets the time and the noise draws, so any split of ``0, ..., n_steps - 1`` into consecutive calls gives
    the same carry as one call). ``impl``: ``"pallas"`` / ``"xla"`` (default: pallas on GPU); ``block``: lanes
    per kernel program (a power of two); ``num_warps``: Triton warps per program; ``interpret``: run the kernel
    in Pallas's interpreter (CPU tests); ``consts``: ``"reload"`` (per-cell constants re-read at each control
    step) or ``"hoist"`` (read once)."""
    st = _static(plant, scenario)
    lay = layout(plant)
    impl = impl or default_impl()
    if impl not in ("pallas", "xla"):
        raise ValueError(f"fused rollout: impl must be 'pallas' or 'xla', got {impl!r}")
    if consts not in ("reload", "hoist"):
        raise ValueError(f"fused rollout: consts must be 'reload' or 'hoist', got {consts!r}")
    if block < 1 or block & (block - 1):
        raise ValueError(f"fused rollout: block must be a power of two, got {block}")
    if impl == "pallas":
        return _advance_pallas(st, lay, run, start, stop, dtype, block, num_warps, interpret, consts)
    return _advance_xla(st, lay, run, start, stop, dtype)


def fused_result(scenario, run: FusedRun) -> RolloutResult:
    """The :class:`~mcdesign.engine.RolloutResult` of a run after its last control step: leaves ``(C, V, ...)``
    (no trajectory), as :func:`mcdesign.monospinner.loop.summarize` accepts; the final test is the scenario's
    own ``final_stats``."""
    out = jnp.stack(_outputs([run.carry[:, i, :] for i in range(CARRY_ROWS)]), axis=2)  # (C, V, 18)
    dtype = run.carry.dtype
    xf = out[..., :14]
    alive = out[..., 14] > 0.5
    ref_f = scenario.reference(scenario.n_steps * scenario.dt).astype(dtype)
    final = jax.vmap(jax.vmap(lambda x: scenario.final_stats(None, x, ref_f)))(xf)
    failed = ~alive | final["failed"]
    stats = {"saturated": out[..., 15], "u": out[..., 16], "u2": out[..., 17]}
    return RolloutResult(xf, failed, alive, stats, final, None)


def fused_monte_carlo(plant, scenario, pp, cp, keys, dtype=jnp.float32, *, impl: str | None = None,
                      block: int = 64, num_warps: int = 2, interpret: bool = False,
                      consts: str = "reload") -> RolloutResult:
    """Rollouts of ``keys.shape[1]`` perturbed copies of each of ``C`` nominal cells over the whole horizon:
    :func:`fused_start`, :func:`fused_advance` over ``0, ..., n_steps - 1`` and :func:`fused_result` (arguments
    as theirs)."""
    run = fused_start(plant, scenario, pp, cp, keys, dtype)
    run = fused_advance(plant, scenario, run, 0, scenario.n_steps, dtype, impl=impl, block=block,
                        num_warps=num_warps, interpret=interpret, consts=consts)
    return fused_result(scenario, run)
