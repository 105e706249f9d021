"""MJX behind the engine seam: :class:`MjxPlant` (``mjx.forward`` plus the force law as the rigid-body dynamics,
integrated by the engine's RK4; state: the MuJoCo 16-vector ``(qpos, qvel, act)``), :class:`MjxScenario` (the
native scenario seen through that state) and :func:`mjx_closed_loop` (the engine's Monte Carlo on them)."""

from __future__ import annotations

import dataclasses
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ...engine import monte_carlo
from ...rotations import quat_derivative
from ..vehicle import VehicleParams
from .forces import SPIN_TIME_CONSTANT, force_law, state_from_mujoco, state_to_mujoco
from .install import mjx_module
from .model import model_fields, model_from_vehicle, nominal_fields

__all__ = ["MjxParams", "MjxPlant", "MjxScenario", "mjx_closed_loop", "smooth_forward", "cast_floats"]


class MjxParams(NamedTuple):
    """The parameters of :class:`MjxPlant`: the native plant's and the model fields of its vehicle."""

    pp: Any
    """The :class:`mcdesign.monospinner.loop.PlantParams`."""
    fields: dict
    """:func:`~mcdesign.monospinner.mjx.model.model_fields` of ``pp.vehicle``."""


def cast_floats(tree, dtype):
    """``tree`` with its floating-point arrays cast to ``dtype`` (the MJX model and data in the rollout's
    precision)."""
    def f(a):
        if isinstance(a, (jax.Array, np.ndarray)) and jnp.issubdtype(a.dtype, jnp.floating):
            return a.astype(dtype)
        return a

    return jax.tree.map(f, tree)


def smooth_forward(m, d):
    """``mjx.forward`` without the stages this model has nothing for (collision, constraints, sensors, cameras,
    tendons): kinematics, CoM, composite inertia, factorized mass matrix, transmission, velocity stage (CoM
    velocities, passive forces, RNE bias), actuation, ``qacc = M^-1 qfrc_smooth`` (no constraint rows, so
    ``qacc = qacc_smooth``). A test checks it equals ``mjx.forward`` and MuJoCo C's ``mj_forward``."""
    mjx = mjx_module()
    d = mjx.kinematics(m, d)
    d = mjx.com_pos(m, d)
    d = mjx.crb(m, d)
    d = mjx.factor_m(m, d)
    d = mjx.transmission(m, d)
    d = mjx.fwd_velocity(m, d)
    d = mjx.fwd_actuation(m, d)
    d = mjx.fwd_acceleration(m, d)
    return d.qacc_smooth, d


class MjxPlant:
    """The Monospinner plant with MJX doing the rigid-body dynamics; state: the MuJoCo 16-vector
    ``(qpos, qvel, act)``. Wraps a :class:`mcdesign.monospinner.loop.MonospinnerPlant` for measurement,
    actuation and perturbation (so noise, clipping and the perturbed vehicles are the native engine's)."""

    def __init__(self, base, nominal_vehicle: VehicleParams, *, timestep: float = 1e-3,
                 spin_time_constant: float = SPIN_TIME_CONSTANT, pipeline: str = "forward"):
        mjx = mjx_module()
        if pipeline not in ("smooth", "forward"):
            raise ValueError(f"pipeline must be 'smooth' or 'forward', got {pipeline!r}")
        self.pipeline = pipeline
        self.base = base
        self.opts = base.opts
        self.spin_time_constant = spin_time_constant
        self.mj_model = model_from_vehicle(nominal_vehicle, timestep=timestep)
        self.nominal = nominal_fields(self.mj_model)
        self._model64 = mjx.put_model(self.mj_model)
        self._data64 = mjx.make_data(self._model64)
        self._cache: dict[str, tuple[Any, Any]] = {}  # dtype name -> (mjx.Model, mjx.Data) cast to it

    def _model_data(self, dtype):
        key = jnp.dtype(dtype).name
        if key not in self._cache:
            self._cache[key] = (cast_floats(self._model64, dtype), cast_floats(self._data64, dtype))
        return self._cache[key]

    def params(self, pp) -> MjxParams:
        return MjxParams(pp, model_fields(self.nominal, pp.vehicle))

    def dynamics(self, params: MjxParams, x, u):
        mjx = mjx_module()
        model, data = self._model_data(x.dtype)
        model = model.replace(**{k: v.astype(x.dtype) for k, v in params.fields.items()})
        v = params.pp.vehicle
        w, Om, fm = x[11:14], x[14], x[15]
        tau, thrust, drag = force_law(v, w, Om, fm, u, self.opts, self.spin_time_constant)
        qfrc = jnp.zeros(7, x.dtype).at[3:6].set(drag)
        d = data.replace(qpos=x[0:8], qvel=x[8:15], act=x[15:16], ctrl=jnp.stack([u, tau, thrust]).astype(x.dtype),
                         qfrc_applied=qfrc)
        if self.pipeline == "forward":
            d = mjx.forward(model, d)
            qacc = d.qacc
        else:
            qacc, d = smooth_forward(model, d)
        q = x[3:7]
        q_dot = quat_derivative(q, w) + 0.5 * (1.0 - q @ q) * q  # as mcdesign.monospinner.dynamics: keeps |q| = 1
        return jnp.concatenate([x[8:11], q_dot, x[14:15], qacc, d.act_dot])

    def actuate(self, params: MjxParams, command, key):
        return self.base.actuate(params.pp, command, key)

    def measure(self, params: MjxParams, x, key):
        return self.base.measure(params.pp, state_from_mujoco(x), key)

    def perturb(self, params: MjxParams, key):
        pp = self.base.perturb(params.pp, key)
        return MjxParams(pp, model_fields(self.nominal, pp.vehicle))


@dataclasses.dataclass(frozen=True)
class MjxScenario:
    """A :class:`mcdesign.monospinner.loop.MonospinnerScenario` seen through the MuJoCo state."""

    base: Any

    @property
    def dt(self):
        return self.base.dt

    @property
    def n_steps(self):
        return self.base.n_steps

    @property
    def substeps(self):
        return self.base.substeps

    @property
    def record_every(self):
        return self.base.record_every

    def initial_state(self, params: MjxParams, key):
        return state_to_mujoco(self.base.initial_state(params.pp, key), params.pp.vehicle)

    def reference(self, t):
        return self.base.reference(t)

    def step_stats(self, params, x, command, u, t):
        return self.base.step_stats(params.pp, state_from_mujoco(x), command, u, t)

    def final_stats(self, params, x, ref):
        return self.base.final_stats(params.pp, state_from_mujoco(x), ref)

    def diverged(self, params, x):
        return self.base.diverged(params.pp, state_from_mujoco(x))

    def record(self, params, x, command, t):
        return self.base.record(params.pp, state_from_mujoco(x), command, t)


def mjx_closed_loop(plant: MjxPlant, controller, scenario, pp, cp, keys, *, perturb: bool = True,
                    record: bool = False):
    """:func:`mcdesign.engine.monte_carlo` on MJX (vmapped over ``keys``, shape ``(n, 2)``); final states are
    returned as our 14-state."""
    res = monte_carlo(plant, controller, MjxScenario(scenario), plant.params(pp), cp, keys, perturb=perturb,
                      record=record)
    return res._replace(final_state=jax.vmap(state_from_mujoco)(res.final_state))
