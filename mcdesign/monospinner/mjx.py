"""MuJoCo and MJX as an independent physics backend for the Monospinner.

Every ``mujoco`` import is inside a function of this module, so the rest of mcdesign runs without MuJoCo.

The MuJoCo model (MJCF written by :func:`vehicle_xml`)
------------------------------------------------------
* ``airframe``: a free body. From :class:`~mcdesign.monospinner.vehicle.VehicleParams` it carries an explicit
  ``<inertial>`` (mass m, full inertia I_B at the body origin = the CoM); from
  :class:`~mcdesign.monospinner.vehicle.Components` it carries one geom per component instead (tiny spheres with the
  point masses, thin cylinders with the rod masses rho L, radius 1e-6 m) and MuJoCo's compiler computes mass,
  CoM and inertia from them. Its frame is B (components: the design frame D, whose axes are B's).
* ``propeller``: a child body at r_P (components: at the propeller point), z axis along n_P, on a hinge whose
  axis is **-n_P**, so that the hinge velocity is the paper's Omega (the left-handed propeller spins at
  -Omega about n_P relative to the body). Its inertia is ``I_P n_P n_P^T`` and its mass 0, exactly mcdesign's
  idealized rotor. MuJoCo's compiler refuses a body whose principal moments violate A + B >= C, so the
  propeller is compiled as a thin disc (I_P/2, I_P/2, I_P; mass 1e-9) and the compiled ``body_inertia`` /
  ``body_mass`` / ``body_subtreemass`` are then set to the idealization (no constraint uses the stale
  ``invweight`` constants: contacts are off and there are no limits).
* actuators: ``motor`` (hinge, ``dyntype=filter`` with tau_mot, gain 0): its activation **is** the motor state
  f_P of (42), its control is the commanded thrust; ``spin`` (hinge torque motor); ``thrust`` (site
  transmission at the propeller site, gear ``(0, 0, 1, 0, 0, kappa)``: force f n_P and torque kappa f n_P,
  both on the propeller).
* forces evaluated at every integrator stage from the MuJoCo state (:func:`force_law`):
  thrust ``f = kappa_f rel |rel|`` with ``rel = Omega - n_P . omega`` (the propeller speed MuJoCo integrates);
  hinge torque ``kappa f + I_P f_dot / (2 sqrt(kappa_f f_P)) + k_s (sqrt(f_P / kappa_f) - rel)`` (feed-forward
  that keeps the propeller's absolute spin at ``sqrt(f_P / kappa_f)`` while f_P follows (42), plus a servo
  ``k_s = I_P / spin_time_constant`` that only removes integration drift: the manifold is invariant); airframe
  drag (7) as ``qfrc_applied`` on the free joint's rotational dofs (they are body-frame torques). The
  spin-up reaction and the gyroscopic torque of the spinning rotor on the airframe are MuJoCo's own.

State mapping (ours: 14-vector ``(s^E, v^E, q_EB, omega^B, f_P)``; MuJoCo: ``qpos (8) = (p, q, theta)``,
``qvel (7) = (p_dot (world), omega (body), Omega)``, ``act (1) = f_P``; ``c`` = the CoM in the airframe frame):
``s = p + R c``, ``v = p_dot + R (omega x c)``, ``q = q``, ``omega = omega``, ``f_P = act``; back:
``theta = 0`` (the rotor is axisymmetric), ``Omega = n_P . omega + sqrt(f_P / kappa_f)``.

Three ways to run it
--------------------
* MuJoCo C (float64): ``mj_step`` with MuJoCo's RK4 integrator; the force law runs in an ``mjcb_control``
  callback, which MuJoCo calls at each of the four RK4 stages (:func:`simulate_open_loop_c`,
  :func:`closed_loop_c`).
* MJX (jit + vmap): :class:`MjxPlant` behind the engine seam; its ``dynamics`` is ``mjx.forward`` (mass
  matrix, bias forces, actuation, qacc) plus the same force law, integrated by the engine's RK4; a 16-vector
  state ``(qpos, qvel, act)``. Perturbed vehicles are batched by **replacing the model fields that matter,
  consistently, per vehicle** (:func:`model_fields`: airframe ``body_mass``, ``body_subtreemass``,
  ``body_inertia`` + ``body_iquat`` from the eigendecomposition of I_B, ``body_ipos``; propeller
  ``body_pos`` = r_P and ``body_inertia``; ``actuator_gear`` (kappa) and ``actuator_dynprm`` (tau_mot)) instead
  of MJX recomputing derived fields (it cannot, mujoco#1607). A test checks this against models compiled by
  MuJoCo per candidate.
* MuJoCo C through ``mujoco.rollout`` (threads; :func:`rollout_closed_loop`, benchmark only): the force law
  and the controller are evaluated once per control period in numpy and held over it (``control_spec`` CTRL
  | QFRC_APPLIED), an approximation whose error is measured, not assumed.

:func:`montecarlo_simulator` is the per-cell simulator that :func:`mcdesign.monospinner.loop.montecarlo_stage` takes
for ``backend: mjx``.
"""

from __future__ import annotations

import copy
import dataclasses
import functools
import importlib.metadata
import math
import os
import time
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ..config import ConfigError
from ..engine import monte_carlo
from ..rotations import quat_derivative, quat_to_rotmat, rotmat_to_quat
from .dynamics import DEFAULT_OPTIONS, ModelOptions, drag_torque
from .loop import LQGController, build, summarize
from .schema import MonteCarloConfig
from .vehicle import Components, VehicleParams

__all__ = ["vehicle_xml", "model_from_vehicle", "model_from_components", "compiled_mass_properties",
           "state_to_mujoco", "state_from_mujoco", "force_law", "model_fields", "set_model_fields",
           "simulate_open_loop_c", "closed_loop_c", "MjxParams", "MjxPlant", "MjxScenario", "mjx_closed_loop",
           "rollout_closed_loop", "montecarlo_simulator", "versions", "require_mujoco"]

SPIN_TIME_CONSTANT = 0.005  # s: the drift-removing propeller speed servo (zero on the exact manifold)
_GEOM_RADIUS = 1e-6  # m: thin rods as cylinder geoms (inertia error ~ m r^2, below 1e-10 relative)
AIRFRAME, PROPELLER = 1, 2  # body ids
MOTOR, SPIN, THRUST = 0, 1, 2  # actuator ids


_INSTALL = "backend: mjx needs MuJoCo and MJX, which the core install leaves out: install mcdesign[mjx]"


def _mujoco():
    try:
        import mujoco
    except ImportError:
        raise ConfigError("backend", _INSTALL) from None
    return mujoco


def _mjx():
    try:
        from mujoco import mjx
    except ImportError:
        raise ConfigError("backend", _INSTALL) from None
    return mjx


def require_mujoco() -> None:
    """Raise a :class:`mcdesign.config.ConfigError` naming ``backend`` when MuJoCo or MJX is not installed."""
    _mujoco()
    _mjx()


def versions() -> dict:
    """The MuJoCo / MJX versions in use."""
    out = {"mujoco": _mujoco().__version__}
    try:
        out["mujoco-mjx"] = importlib.metadata.version("mujoco-mjx")
    except importlib.metadata.PackageNotFoundError:  # pragma: no cover
        out["mujoco-mjx"] = None
    return out


# ------------------------------------------------------------------------------------------------------------
# MJCF
# ------------------------------------------------------------------------------------------------------------

def _f(x) -> str:
    return " ".join(repr(float(v)) for v in np.ravel(np.asarray(x, float)))


def _quat_z_to(n) -> np.ndarray:
    """Unit quaternion (w, x, y, z) of the shortest rotation taking e_z to the unit vector n."""
    n = np.asarray(n, float) / np.linalg.norm(n)
    c = n[2]
    if c < -1 + 1e-12:
        return np.array([0.0, 1.0, 0.0, 0.0])
    axis = np.cross([0.0, 0.0, 1.0], n)
    q = np.array([1.0 + c, *axis])
    return q / np.linalg.norm(q)


def _principal(inertia):
    """Principal moments (ascending) and a proper rotation Q with ``inertia = Q diag(lam) Q^T``. A planar body
    (I3 = I1 + I2, e.g. every components vehicle with all points in one plane) is put exactly on the bound
    that MuJoCo's compiler checks (its eigendecomposition would otherwise miss it by rounding)."""
    lam, Q = np.linalg.eigh(0.5 * (inertia + inertia.T))
    if np.linalg.det(Q) < 0:
        Q[:, 2] = -Q[:, 2]
    if lam[2] > lam[0] + lam[1]:
        if lam[2] - (lam[0] + lam[1]) > 1e-9 * lam[2]:
            raise ValueError(f"inertia violates the triangle inequality: principal moments {lam.tolist()}")
        lam[2] = lam[0] + lam[1]
    return lam, Q


def vehicle_xml(p: VehicleParams, *, components: Components | None = None, timestep: float = 1e-3,
                integrator: str = "RK4") -> str:
    """MJCF of one vehicle (see the module docstring). With ``components``, the airframe is built from geoms
    in the design frame and ``p`` (e.g. :func:`mcdesign.monospinner.vehicle.vehicle_from_components`) only supplies the
    propeller, motor and aerodynamic numbers."""
    v = jax.tree.map(np.asarray, p)
    n = v.n_P_B / np.linalg.norm(v.n_P_B)
    I_P = float(v.propeller_inertia)
    lines = []
    if components is None:
        lam, Q = _principal(v.inertia_B)
        lines.append(f'<inertial pos="0 0 0" mass="{_f(v.mass)}" diaginertia="{_f(lam)}" '
                     f'quat="{_f(np.asarray(rotmat_to_quat(jnp.asarray(Q))))}"/>')
        prop_pos = v.r_P_B
    else:
        c = jax.tree.map(np.asarray, components)
        r = _GEOM_RADIUS
        for i, (pt, pm) in enumerate(zip(c.points, c.point_masses)):
            if pm > 0:  # a point mass: a jointless child body, fused into the airframe by the compiler
                name = c.names[i] if c.names else f"point{i}"
                lines.append(f'<body name="{name}" pos="{_f(pt)}"><inertial pos="0 0 0" mass="{_f(pm)}" '
                             'diaginertia="0 0 0"/></body>')
        for a, b in c.rods:
            length = float(np.linalg.norm(c.points[b] - c.points[a]))
            if length > 0:
                lines.append(f'<geom name="rod_{a}_{b}" type="cylinder" size="{r!r}" '
                             f'fromto="{_f(np.concatenate([c.points[a], c.points[b]]))}" '
                             f'mass="{_f(float(c.rod_density) * length)}"/>')
        prop_pos = c.points[c.propeller]
    body = "\n        ".join(lines)
    return f"""<mujoco model="monospinner">
  <compiler angle="radian" inertiafromgeom="auto" fusestatic="true"/>
  <option timestep="{timestep!r}" integrator="{integrator}" gravity="0 0 {-float(v.gravity)!r}">
    <flag contact="disable"/>
  </option>
  <default><geom contype="0" conaffinity="0"/></default>
  <worldbody>
    <body name="airframe">
      <freejoint name="root"/>
        {body}
      <body name="propeller" pos="{_f(prop_pos)}" quat="{_f(_quat_z_to(n))}">
        <joint name="spin" type="hinge" axis="0 0 -1"/>
        <inertial pos="0 0 0" mass="1e-9" diaginertia="{_f([I_P / 2, I_P / 2, I_P])}"/>
        <site name="propeller"/>
      </body>
    </body>
  </worldbody>
  <actuator>
    <general name="motor" joint="spin" dyntype="filter" dynprm="{_f(v.motor_time_constant)}" gainprm="0" biasprm="0 0 0"/>
    <motor name="spin" joint="spin"/>
    <motor name="thrust" site="propeller" gear="0 0 1 0 0 {_f(v.torque_to_thrust)}"/>
  </actuator>
</mujoco>
"""


def _idealize_propeller(m, I_P: float):
    """Set the compiled propeller to mcdesign's rotor: mass 0, inertia I_P about its axis only."""
    m.body_mass[PROPELLER] = 0.0
    m.body_inertia[PROPELLER] = [0.0, 0.0, I_P]
    m.body_subtreemass[PROPELLER] = 0.0
    m.body_subtreemass[AIRFRAME] = m.body_mass[AIRFRAME]
    m.body_subtreemass[0] = m.body_mass[AIRFRAME]
    return m


def model_from_vehicle(p: VehicleParams, *, timestep: float = 1e-3, integrator: str = "RK4"):
    """Compiled ``mujoco.MjModel`` of an explicit-parameter vehicle (airframe frame = B, origin at the CoM)."""
    m = _mujoco().MjModel.from_xml_string(vehicle_xml(p, timestep=timestep, integrator=integrator))
    return _idealize_propeller(m, float(p.propeller_inertia))


def model_from_components(c: Components, aero_params: VehicleParams, *, timestep: float = 1e-3,
                          integrator: str = "RK4"):
    """Compiled ``mujoco.MjModel`` whose airframe mass properties MuJoCo computes from component geoms."""
    xml = vehicle_xml(aero_params, components=c, timestep=timestep, integrator=integrator)
    m = _mujoco().MjModel.from_xml_string(xml)
    return _idealize_propeller(m, float(aero_params.propeller_inertia))


def _quat_to_rotmat_np(q) -> np.ndarray:
    return np.asarray(quat_to_rotmat(jnp.asarray(q, jnp.float64)))


def compiled_mass_properties(m):
    """Total mass, CoM (airframe frame) and inertia about the CoM without the rotor's spin inertia
    ``I_P n n^T``, from MuJoCo's compiled bodies (a composite over all bodies at ``qpos0``)."""
    mujoco = _mujoco()
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    masses = m.body_mass[1:]
    com = np.sum(masses[:, None] * d.xipos[1:], 0) / np.sum(masses)
    I = np.zeros((3, 3))
    for b in range(1, m.nbody):
        R = d.ximat[b].reshape(3, 3)
        r = d.xipos[b] - com
        I += R @ np.diag(m.body_inertia[b]) @ R.T + m.body_mass[b] * (r @ r * np.eye(3) - np.outer(r, r))
    n = d.xmat[PROPELLER].reshape(3, 3)[:, 2]
    I -= m.body_inertia[PROPELLER][2] * np.outer(n, n)
    return float(np.sum(masses)), com, I


def airframe_com(m) -> np.ndarray:
    """c: the CoM in the airframe frame (the propeller is massless)."""
    return np.array(m.body_ipos[AIRFRAME])


# ------------------------------------------------------------------------------------------------------------
# state mapping and force law (jnp; numpy variants for the C callback)
# ------------------------------------------------------------------------------------------------------------

def state_to_mujoco(x, p: VehicleParams, c=None):
    """Our 14-state -> MuJoCo ``(qpos (8), qvel (7), act (1))`` as one 16-vector."""
    c = jnp.zeros(3, x.dtype) if c is None else jnp.asarray(c, x.dtype)
    s, v, q, w, f = x[0:3], x[3:6], x[6:10], x[10:13], x[13]
    R = quat_to_rotmat(q)
    Om = p.n_P_B @ w + jnp.sqrt(jnp.maximum(f, 0.0) / p.thrust_coefficient)
    z = jnp.zeros((1,), x.dtype)
    return jnp.concatenate([s - R @ c, q, z, v - R @ jnp.cross(w, c), w, Om[None], f[None]])


def state_from_mujoco(xm, c=None):
    """MuJoCo 16-vector ``(qpos, qvel, act)`` -> our 14-state."""
    c = jnp.zeros(3, xm.dtype) if c is None else jnp.asarray(c, xm.dtype)
    p, q, pd, w, f = xm[0:3], xm[3:7], xm[8:11], xm[11:14], xm[15]
    R = quat_to_rotmat(q)
    return jnp.concatenate([p + R @ c, pd + R @ jnp.cross(w, c), q, w, f[None]])


def force_law(p: VehicleParams, omega_B, Omega, f_motor, f_com, opts: ModelOptions = DEFAULT_OPTIONS,
              spin_time_constant: float = SPIN_TIME_CONSTANT):
    """``(hinge torque, thrust, drag torque in B)`` from the MuJoCo state (see the module docstring)."""
    rel = Omega - p.n_P_B @ omega_B
    thrust = p.thrust_coefficient * rel * jnp.abs(rel)
    f_dot = (f_com - f_motor) / p.motor_time_constant
    tiny = jnp.finfo(omega_B.dtype).tiny
    safe = jnp.sqrt(jnp.maximum(p.thrust_coefficient * f_motor, tiny))
    spin = jnp.sqrt(jnp.maximum(f_motor, 0.0) / p.thrust_coefficient)
    k_s = p.propeller_inertia / spin_time_constant
    tau = p.torque_to_thrust * thrust + p.propeller_inertia * f_dot / (2.0 * safe) + k_s * (spin - rel)
    return tau, thrust, drag_torque(p, omega_B, opts)


def _np_vehicle(p: VehicleParams) -> dict:
    v = jax.tree.map(lambda a: np.asarray(a, float), p)
    return {"n": v.n_P_B / np.linalg.norm(v.n_P_B), "kf": float(v.thrust_coefficient), "kap": float(v.torque_to_thrust),
            "IP": float(v.propeller_inertia), "tau": float(v.motor_time_constant), "K": np.array(v.drag_B)}


def _force_law_np(pv: dict, w, Om, fm, u, drag: str, k_s: float):
    """numpy :func:`force_law` (batched over a leading axis or not)."""
    rel = Om - w @ pv["n"]
    thrust = pv["kf"] * rel * np.abs(rel)
    fdot = (u - fm) / pv["tau"]
    safe = np.sqrt(np.maximum(pv["kf"] * fm, np.finfo(float).tiny))
    spin = np.sqrt(np.maximum(fm, 0.0) / pv["kf"])
    tau = pv["kap"] * thrust + pv["IP"] * fdot / (2.0 * safe) + k_s * (spin - rel)
    K = pv["K"]
    if drag == "norm":
        dr = -np.sqrt(np.sum(w * w, -1, keepdims=True) + np.finfo(float).tiny) * K * w
    else:
        dr = -K * w * np.abs(w)
    return tau, thrust, dr


# ------------------------------------------------------------------------------------------------------------
# MuJoCo C (float64): mj_step + RK4, the force law at every stage through mjcb_control
# ------------------------------------------------------------------------------------------------------------

class _StageForces:
    """Context manager installing the force law as MuJoCo's control callback (called at every RK4 stage).
    Plain Python floats: it runs four times per ``mj_step``."""

    def __init__(self, p: VehicleParams, opts: ModelOptions, spin_time_constant: float):
        pv = _np_vehicle(p)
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
        _mujoco().set_mjcb_control(self)
        return self

    def __exit__(self, *exc):
        _mujoco().set_mjcb_control(None)


_TINY = float(np.finfo(float).tiny)


def _set_state(d, x14, p: VehicleParams, c):
    xm = np.asarray(state_to_mujoco(jnp.asarray(x14, jnp.float64), p, jnp.asarray(c)))
    d.qpos[:] = xm[0:8]
    d.qvel[:] = xm[8:15]
    d.act[:] = xm[15:16]


def _get_state(d, c) -> np.ndarray:
    """numpy :func:`state_from_mujoco`."""
    q = np.array(d.qpos[3:7])
    R = _quat_to_rotmat_np(q) if np.any(c) else None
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
    mujoco = _mujoco()
    d = mujoco.MjData(m)
    c = airframe_com(m)
    _set_state(d, x0, p, c)
    d.ctrl[MOTOR] = f_com
    n = int(round(duration / m.opt.timestep))
    ts, xs, fs = [0.0], [_get_state(d, c)], []
    pv = _np_vehicle(p)
    thrust = lambda: pv["kf"] * (d.qvel[6] - d.qvel[3:6] @ pv["n"]) ** 2  # noqa: E731
    fs.append(thrust())
    with _StageForces(p, opts, spin_time_constant):
        for k in range(1, n + 1):
            mujoco.mj_step(m, d)
            if k % record_every == 0:
                ts.append(d.time)
                xs.append(_get_state(d, c))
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
    mujoco = _mujoco()
    if abs(m.opt.timestep - scenario.dt / scenario.substeps) > 1e-15:
        raise ValueError("model timestep must be scenario.dt / scenario.substeps")
    init_key, noise_key = jax.random.split(key)
    x0, cstate = _c_init(plant, controller, scenario)(pp, cp, init_key, noise_key)
    step = _c_step(plant, controller, scenario)
    d = mujoco.MjData(m)
    com = airframe_com(m)
    _set_state(d, np.asarray(x0), pp.vehicle, com)
    x = x_prev = _get_state(d, com)
    alive = True
    traj = []
    with _StageForces(pp.vehicle, plant.opts, spin_time_constant):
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
            x_prev, x = x, _get_state(d, com)
    ref = scenario.reference(scenario.n_steps * scenario.dt)
    fs = jax.tree.map(np.asarray, scenario.final_stats(pp, jnp.asarray(x), ref))
    return x, (not alive) or bool(fs["failed"]), fs, (np.array(traj) if record else None)


# ------------------------------------------------------------------------------------------------------------
# batched model fields (MJX, and per-vehicle C models for rollout)
# ------------------------------------------------------------------------------------------------------------

FIELDS = ("body_mass", "body_subtreemass", "body_inertia", "body_iquat", "body_ipos", "body_pos",
          "actuator_gear", "actuator_dynprm")


def model_fields(nominal: dict, p: VehicleParams) -> dict:
    """The model fields that depend on the vehicle, computed consistently from ``p`` (jnp; vmappable).

    ``nominal`` holds the nominal arrays of :data:`FIELDS` (numpy or jnp). The airframe frame is B with the
    origin at the CoM (the layout of :func:`model_from_vehicle`); n_P and gravity stay the nominal model's.
    """
    dt = p.inertia_B.dtype
    lam, Q = jnp.linalg.eigh(0.5 * (p.inertia_B + p.inertia_B.T))
    Q = Q.at[:, 2].multiply(jnp.sign(jnp.linalg.det(Q)))  # a proper rotation
    iquat = rotmat_to_quat(Q)
    g = {k: jnp.asarray(nominal[k], dt) for k in FIELDS}
    m = p.mass
    return {
        "body_mass": g["body_mass"].at[AIRFRAME].set(m).at[PROPELLER].set(0.0),
        "body_subtreemass": g["body_subtreemass"].at[0].set(m).at[AIRFRAME].set(m).at[PROPELLER].set(0.0),
        "body_inertia": g["body_inertia"].at[AIRFRAME].set(lam).at[PROPELLER].set(
            jnp.stack([jnp.zeros((), dt), jnp.zeros((), dt), p.propeller_inertia])),
        "body_iquat": g["body_iquat"].at[AIRFRAME].set(iquat),
        "body_ipos": g["body_ipos"].at[AIRFRAME].set(jnp.zeros(3, dt)),
        "body_pos": g["body_pos"].at[PROPELLER].set(p.r_P_B),
        "actuator_gear": g["actuator_gear"].at[THRUST, 5].set(p.torque_to_thrust),
        "actuator_dynprm": g["actuator_dynprm"].at[MOTOR, 0].set(p.motor_time_constant),
    }


def nominal_fields(m) -> dict:
    return {k: np.array(getattr(m, k)) for k in FIELDS}


def set_model_fields(m, fields: dict):
    """A copy of the C model ``m`` with ``fields`` (numpy-convertible) written in."""
    m2 = copy.deepcopy(m)
    for k, v in fields.items():
        getattr(m2, k)[...] = np.asarray(v, float)
    return m2


# ------------------------------------------------------------------------------------------------------------
# MJX behind the engine seam
# ------------------------------------------------------------------------------------------------------------

class MjxParams(NamedTuple):
    pp: Any  # mcdesign.monospinner.loop.PlantParams
    fields: dict  # model_fields of pp.vehicle


def _cast_floats(tree, dtype):
    def f(a):
        if isinstance(a, (jax.Array, np.ndarray)) and jnp.issubdtype(a.dtype, jnp.floating):
            return a.astype(dtype)
        return a

    return jax.tree.map(f, tree)


def _smooth_forward(m, d):
    """``mjx.forward`` without the stages this model has nothing for (collision, constraints, sensors, cameras,
    tendons): kinematics, CoM, composite inertia, factorized mass matrix, transmission, velocity stage (CoM
    velocities, passive forces, RNE bias), actuation, ``qacc = M^-1 qfrc_smooth`` (no constraint rows, so
    ``qacc = qacc_smooth``). A test checks it equals ``mjx.forward`` and MuJoCo C's ``mj_forward``."""
    mjx = _mjx()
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
        mjx = _mjx()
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
        self._cache = {}

    def _model_data(self, dtype):
        key = jnp.dtype(dtype).name
        if key not in self._cache:
            self._cache[key] = (_cast_floats(self._model64, dtype), _cast_floats(self._data64, dtype))
        return self._cache[key]

    def params(self, pp) -> MjxParams:
        return MjxParams(pp, model_fields(self.nominal, pp.vehicle))

    def dynamics(self, params: MjxParams, x, u):
        mjx = _mjx()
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
            qacc, d = _smooth_forward(model, d)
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


# ------------------------------------------------------------------------------------------------------------
# MuJoCo C through mujoco.rollout (threads): controller and force law held over each control period
# ------------------------------------------------------------------------------------------------------------

def rollout_closed_loop(plant, controller, scenario, pp, cp, keys, *, n_threads: int | None = None,
                        spin_time_constant: float = SPIN_TIME_CONSTANT, timing: dict | None = None):
    """Closed loops of perturbed vehicles on MuJoCo C through ``mujoco.rollout`` (one call per control period,
    ``substeps`` steps each, ``n_threads`` threads; float64). The controller (jitted, vmapped), the force law and
    the drag are evaluated at the start of each control period and held over it (zero-order hold, unlike the
    per-stage force law of the other two paths). Returns ``(final 14-states (n, 14), failed (n,))``; ``timing``
    (a dict) collects seconds spent in the controller, the force law and ``rollout`` itself."""

    mujoco = _mujoco()
    from mujoco import rollout as mj_rollout

    n = keys.shape[0]
    n_threads = n_threads or os.cpu_count() or 1
    h = scenario.dt / scenario.substeps
    base = model_from_vehicle(pp.vehicle, timestep=h)
    nominal = nominal_fields(base)

    @jax.jit
    def vehicles(keys):
        kp, kr = jax.vmap(jax.random.split)(keys).transpose(1, 0, 2)
        v = jax.vmap(lambda k: plant.perturb(pp, k).vehicle)(kp)
        return v, kr, jax.vmap(lambda vv: model_fields(nominal, vv))(v)

    veh, kr, fields = vehicles(keys)
    fields = jax.tree.map(np.asarray, fields)
    models = [set_model_fields(base, {k: a[i] for k, a in fields.items()}) for i in range(n)]
    pps = jax.vmap(lambda v: pp._replace(vehicle=v))(veh)

    @jax.jit
    def init(pps, kr):
        def one(pp1, key):
            ik, nk = jax.random.split(key)
            x0 = scenario.initial_state(pp1, ik)
            k0m, _ = jax.random.split(jax.random.fold_in(nk, 0))
            y0 = plant.measure(pp1, x0, k0m)
            return state_to_mujoco(x0, pp1.vehicle), controller.init(cp, y0, scenario.reference(jnp.zeros(()))), nk
        return jax.vmap(one)(pps, kr)

    @jax.jit
    def ctrl(pps, c, xm, nk, k):
        def one(pp1, c1, xm1, nk1):
            km, ka = jax.random.split(jax.random.fold_in(nk1, k))
            y = plant.measure(pp1, state_from_mujoco(xm1), km)
            t = k * scenario.dt
            c_new, command = controller.step(cp, c1, y, scenario.reference(t), t)
            return c_new, plant.actuate(pp1, command, ka)
        return jax.vmap(one)(pps, c, xm, nk)

    xm, cstate, nk = init(pps, kr)
    xm = np.asarray(xm)
    spec_state = mujoco.mjtState.mjSTATE_FULLPHYSICS
    spec_ctrl = mujoco.mjtState.mjSTATE_CTRL | mujoco.mjtState.mjSTATE_QFRC_APPLIED
    nstate = mujoco.mj_stateSize(base, spec_state)
    # the full physics state starts with time (1), qpos (8), qvel (7), act (1), in mjtState bit order
    head = (mujoco.mjtState.mjSTATE_TIME | mujoco.mjtState.mjSTATE_QPOS | mujoco.mjtState.mjSTATE_QVEL
            | mujoco.mjtState.mjSTATE_ACT)
    assert mujoco.mj_stateSize(base, head) == 17
    d0 = mujoco.MjData(base)
    state = np.zeros((n, nstate))
    mujoco.mj_getState(base, d0, state[0], spec_state)
    state[:] = state[0]
    state[:, 1:17] = xm
    datas = [mujoco.MjData(base) for _ in range(n_threads)]
    pv = {k: v for k, v in _np_vehicle(pp.vehicle).items()}
    K = np.asarray(veh.drag_B)
    k_s = pv["IP"] / spin_time_constant
    control = np.zeros((n, 1, base.nu + base.nv))
    t_ctrl = t_force = t_roll = 0.0
    with mj_rollout.Rollout(nthread=n_threads) as roller:
        for k in range(scenario.n_steps):
            t0 = time.perf_counter()
            cstate, u = ctrl(pps, cstate, jnp.asarray(state[:, 1:17]), nk, k)
            u = np.asarray(u)
            t1 = time.perf_counter()
            pv["K"] = K
            tau, thrust, dr = _force_law_np(pv, state[:, 12:15], state[:, 15], state[:, 16], u, plant.opts.drag, k_s)
            control[:, 0, 0] = u
            control[:, 0, 1] = tau
            control[:, 0, 2] = thrust
            control[:, 0, base.nu + 3:base.nu + 6] = dr
            t2 = time.perf_counter()
            out, _ = roller.rollout(models, datas, state, control, control_spec=spec_ctrl, nstep=scenario.substeps)
            state = out[:, -1, :]
            t3 = time.perf_counter()
            if k > 0:  # the first period includes the controller's compilation
                t_ctrl, t_force, t_roll = t_ctrl + t1 - t0, t_force + t2 - t1, t_roll + t3 - t2
    if timing is not None:
        timing.update({"controller_s": t_ctrl, "force_law_s": t_force, "rollout_s": t_roll,
                       "timed_periods": scenario.n_steps - 1})
    x14 = np.asarray(jax.vmap(state_from_mujoco)(jnp.asarray(state[:, 1:17])))
    ref = np.asarray(scenario.reference(scenario.n_steps * scenario.dt))
    dist = np.linalg.norm(x14[:, 0:3] - ref, axis=1)
    failed = ~(dist <= scenario.failure_distance) | ~np.all(np.isfinite(x14), axis=1)
    return x14, failed


# ------------------------------------------------------------------------------------------------------------
# the sweep hook (backend: mjx)
# ------------------------------------------------------------------------------------------------------------

def _plant_for(setup, mc, dtype):

    plant, ctrl, scen = build(mc, setup.control, setup.opts)
    nominal = setup.params(jnp.float64)
    return MjxPlant(plant, nominal, timestep=scen.dt / scen.substeps), ctrl, scen


def _cell_mjx(mplant, scen, pp, cp, keys, mc_dtype, record=False):

    cast = lambda t: jax.tree.map(  # noqa: E731
        lambda a: a.astype(mc_dtype) if jnp.issubdtype(a.dtype, jnp.floating) else a, t)
    pp, cp = cast(pp), cast(cp)
    res = mjx_closed_loop(mplant, LQGController(), scen, pp, cp, keys, record=record)
    return summarize(res, scen.n_steps), res


def montecarlo_simulator(setup, mc: MonteCarloConfig, dtype):
    """The per-cell simulator of :func:`mcdesign.monospinner.loop.montecarlo_stage` on MJX (same keys, cells,
    chunking and outputs as the native engine; the sweep names the stage ``montecarlo_mjx``)."""
    mplant, _, scen = _plant_for(setup, mc, dtype)

    def simulate(pp, cp, keys, mc_dtype, record=False):
        return _cell_mjx(mplant, scen, pp, cp, keys, mc_dtype, record=record)

    return simulate
