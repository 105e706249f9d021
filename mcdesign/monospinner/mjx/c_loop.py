"""MuJoCo C (float64) with the force law at every RK4 stage: ``mj_step`` with MuJoCo's RK4 integrator and the
force law in an ``mjcb_control`` callback, which MuJoCo calls at each of the four stages. An open loop
(:func:`simulate_open_loop_c`) and the engine's closed loop with its key schedule (:func:`closed_loop_c`),
comparable lane by lane with :func:`mcdesign.engine.rollout`."""

from __future__ import annotations

import functools
import math

import jax
import jax.numpy as jnp
import numpy as np

from ...rotations import quat_to_rotmat
from ..dynamics import DEFAULT_OPTIONS, ModelOptions
from ..vehicle import VehicleParams
from .forces import SPIN_TIME_CONSTANT, numpy_vehicle, state_to_mujoco
from .install import mujoco_module
from .model import MOTOR, SPIN, THRUST, airframe_com

__all__ = ["StageForces", "set_state", "get_state", "simulate_open_loop_c", "closed_loop_c"]

_TINY = float(np.finfo(float).tiny)


class StageForces:
    """Context manager installing the force law as MuJoCo's control callback (called at every RK4 stage).
    Plain Python floats: it runs four times per ``mj_step``."""

    def __init__(self, p: VehicleParams, opts: ModelOptions, spin_time_constant: float):
        pv = numpy_vehicle(p)
        self.n = [float(a) for a in pv["n"]]
        self.K = [float(a) for a in pv["K"]]
        self.kf, self.kap, self.IP, self.tau = pv["kf"], pv["kap"], pv["IP"], pv["tau"]
        self.norm = opts.drag == "norm"
        self.k_s = self.IP / spin_time_constant

    def __call__(self, m, d):
        w0, w1, w2, Om = d.qvel[3:7].tolist()
        fm, u = float(d.act[0]), float(d.ctrl[MOTOR])
        n, K = self.n, self.K
        rel = Om - (n[0] * w0 + n[1] * w1 + n[2] * w2)
        thrust = self.kf * rel * abs(rel)
        safe = math.sqrt(max(self.kf * fm, _TINY))
        spin = math.sqrt(max(fm, 0.0) / self.kf)
        d.ctrl[SPIN] = self.kap * thrust + self.IP * (u - fm) / self.tau / (2.0 * safe) + self.k_s * (spin - rel)
        d.ctrl[THRUST] = thrust
        if self.norm:
            s = math.sqrt(w0 * w0 + w1 * w1 + w2 * w2 + _TINY)
            d.qfrc_applied[3:6] = (-s * K[0] * w0, -s * K[1] * w1, -s * K[2] * w2)
        else:
            d.qfrc_applied[3:6] = (-K[0] * w0 * abs(w0), -K[1] * w1 * abs(w1), -K[2] * w2 * abs(w2))

    def __enter__(self):
        mujoco_module().set_mjcb_control(self)
        return self

    def __exit__(self, *exc):
        mujoco_module().set_mjcb_control(None)



def set_state(d, x14, p: VehicleParams, c) -> None:
    """Write our 14-state into the MuJoCo data ``d`` (``c``: the CoM in the airframe frame)."""
    xm = np.asarray(state_to_mujoco(jnp.asarray(x14, jnp.float64), p, jnp.asarray(c)))
    d.qpos[:] = xm[0:8]
    d.qvel[:] = xm[8:15]
    d.act[:] = xm[15:16]


def get_state(d, c) -> np.ndarray:
    """numpy :func:`state_from_mujoco`."""
    q = np.array(d.qpos[3:7])
    R = np.asarray(quat_to_rotmat(jnp.asarray(q, jnp.float64))) if np.any(c) else None
    p, pd, w = np.array(d.qpos[0:3]), np.array(d.qvel[0:3]), np.array(d.qvel[3:6])
    if R is not None:
        p = p + R @ c
        pd = pd + R @ np.cross(w, c)
    return np.concatenate([p, pd, q, w, np.array(d.act[0:1])])


def simulate_open_loop_c(m, p: VehicleParams, x0, f_com: float, duration: float, *,
                         opts: ModelOptions = DEFAULT_OPTIONS, spin_time_constant: float = SPIN_TIME_CONSTANT,
                         record_every: int = 1):
    """Open-loop MuJoCo C run from our 14-state ``x0`` with a constant thrust command: ``(t, X (k, 14),
    thrust (k,))`` every ``record_every`` steps of ``m.opt.timestep``, the thrust from the propeller speed."""
    mujoco = mujoco_module()
    d = mujoco.MjData(m)
    c = airframe_com(m)
    set_state(d, x0, p, c)
    d.ctrl[MOTOR] = f_com
    n = int(round(duration / m.opt.timestep))
    ts, xs, fs = [0.0], [get_state(d, c)], []
    pv = numpy_vehicle(p)
    thrust = lambda: pv["kf"] * (d.qvel[6] - d.qvel[3:6] @ pv["n"]) ** 2  # noqa: E731
    fs.append(thrust())
    with StageForces(p, opts, spin_time_constant):
        for k in range(1, n + 1):
            mujoco.mj_step(m, d)
            if k % record_every == 0:
                ts.append(d.time)
                xs.append(get_state(d, c))
                fs.append(thrust())
    return np.array(ts), np.array(xs), np.array(fs)


@functools.lru_cache(maxsize=16)
def _c_init(plant, controller, scenario):
    @jax.jit
    def init(pp, cp, init_key, noise_key):
        x0 = scenario.initial_state(pp, init_key)
        k0m, _ = jax.random.split(jax.random.fold_in(noise_key, 0))
        y0 = plant.measure(pp, x0, k0m)
        return x0, controller.init(cp, y0, scenario.reference(jnp.zeros(())))

    return init


@functools.lru_cache(maxsize=16)
def _c_step(plant, controller, scenario):
    @jax.jit
    def step(pp, cp, c, x, noise_key, k):
        bad = ~jnp.all(jnp.isfinite(x)) | scenario.diverged(pp, x)
        km, ka = jax.random.split(jax.random.fold_in(noise_key, k))
        y = plant.measure(pp, x, km)
        t = k * scenario.dt
        c_new, command = controller.step(cp, c, y, scenario.reference(t), t)
        return c_new, plant.actuate(pp, command, ka), bad

    return step


def closed_loop_c(m, plant, controller, scenario, pp, cp, key, *, spin_time_constant: float = SPIN_TIME_CONSTANT,
                  record: bool = False):
    """One closed loop of the engine's scenario on MuJoCo C (``m``: the model of the vehicle ``pp.vehicle``,
    timestep ``dt / substeps``), with the engine's key schedule, so it is comparable lane by lane with
    :func:`mcdesign.engine.rollout`. Returns ``(final 14-state, failed, final_stats, trajectory)``."""
    mujoco = mujoco_module()
    if abs(m.opt.timestep - scenario.dt / scenario.substeps) > 1e-15:
        raise ValueError("model timestep must be scenario.dt / scenario.substeps")
    init_key, noise_key = jax.random.split(key)
    x0, cstate = _c_init(plant, controller, scenario)(pp, cp, init_key, noise_key)
    step = _c_step(plant, controller, scenario)
    d = mujoco.MjData(m)
    com = airframe_com(m)
    set_state(d, np.asarray(x0), pp.vehicle, com)
    x = x_prev = get_state(d, com)
    alive = True
    traj = []
    with StageForces(pp.vehicle, plant.opts, spin_time_constant):
        for k in range(scenario.n_steps + 1):
            cstate_new, u, bad = step(pp, cp, cstate, x, noise_key, k)
            if bad:  # x is non-finite or diverged: keep the last good state (the engine freezes the lane)
                alive = False
                x = x_prev
                break
            if k == scenario.n_steps:
                break
            cstate = cstate_new
            if record and k % scenario.record_every == 0:
                traj.append(x)
            d.ctrl[MOTOR] = float(u)
            for _ in range(scenario.substeps):
                mujoco.mj_step(m, d)
            x_prev, x = x, get_state(d, com)
    ref = scenario.reference(scenario.n_steps * scenario.dt)
    fs = jax.tree.map(np.asarray, scenario.final_stats(pp, jnp.asarray(x), ref))
    return x, (not alive) or bool(fs["failed"]), fs, (np.array(traj) if record else None)
