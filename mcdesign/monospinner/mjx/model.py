"""The MuJoCo model of one Monospinner (MJCF written by :func:`vehicle_xml`; the layout is described in
:mod:`mcdesign.monospinner.mjx`), its compiled mass properties, and the model fields that depend on the vehicle
(:func:`model_fields`: what MJX batches per perturbed vehicle, since it cannot recompute derived fields itself,
mujoco#1607)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from ...rotations import rotation_to_direction, rotmat_to_quat
from ..schema import check_inertia
from ..vehicle import Components, VehicleParams
from .install import mujoco_module

__all__ = ["AIRFRAME", "PROPELLER", "MOTOR", "SPIN", "THRUST", "GEOM_RADIUS", "vehicle_xml", "model_from_vehicle",
           "model_from_components", "compiled_mass_properties", "airframe_com", "FIELDS", "model_fields",
           "nominal_fields"]

GEOM_RADIUS = 1e-6  # m: thin rods as cylinder geoms (inertia error ~ m r^2, below 1e-10 relative)
AIRFRAME, PROPELLER = 1, 2  # body ids
MOTOR, SPIN, THRUST = 0, 1, 2  # actuator ids


def _f(x) -> str:
    return " ".join(repr(float(v)) for v in np.ravel(np.asarray(x, float)))


def _principal(inertia):
    """Principal moments (ascending) and a proper rotation Q with ``inertia = Q diag(lam) Q^T`` of the symmetrized
    ``inertia`` (kg m^2), which must be a physical body's (:func:`mcdesign.monospinner.schema.check_inertia`, else
    ValueError). A planar body (I3 = I1 + I2, e.g. every components vehicle with all points in one plane) is put
    exactly on the bound that MuJoCo's compiler checks (its eigendecomposition would otherwise miss it by
    rounding)."""
    sym = 0.5 * (inertia + inertia.T)
    why = check_inertia(sym)
    if why is not None:
        raise ValueError(f"inertia {why}")
    lam, Q = np.linalg.eigh(sym)
    if np.linalg.det(Q) < 0:
        Q[:, 2] = -Q[:, 2]
    if lam[2] > lam[0] + lam[1]:  # by at most check_inertia's relative tolerance
        lam[2] = lam[0] + lam[1]
    return lam, Q


def vehicle_xml(p: VehicleParams, *, components: Components | None = None, timestep: float = 1e-3,
                integrator: str = "RK4") -> str:
    """MJCF of one vehicle (see the module docstring). With ``components``, the airframe is built from geoms
    in the design frame and ``p`` (e.g. :func:`mcdesign.monospinner.vehicle.vehicle_from_components`) only supplies the
    propeller, motor and aerodynamic numbers."""
    v = jax.tree.map(np.asarray, p)
    n = v.n_P_B / np.linalg.norm(v.n_P_B)
    prop_quat = np.asarray(rotmat_to_quat(rotation_to_direction(jnp.asarray(n))))  # the rotation e_z -> n
    I_P = float(v.propeller_inertia)
    lines = []
    if components is None:
        lam, Q = _principal(v.inertia_B)
        lines.append(f'<inertial pos="0 0 0" mass="{_f(v.mass)}" diaginertia="{_f(lam)}" '
                     f'quat="{_f(np.asarray(rotmat_to_quat(jnp.asarray(Q))))}"/>')
        prop_pos = v.r_P_B
    else:
        c = jax.tree.map(np.asarray, components)
        r = GEOM_RADIUS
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
      <body name="propeller" pos="{_f(prop_pos)}" quat="{_f(prop_quat)}">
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
    m = mujoco_module().MjModel.from_xml_string(vehicle_xml(p, timestep=timestep, integrator=integrator))
    return _idealize_propeller(m, float(p.propeller_inertia))


def model_from_components(c: Components, aero_params: VehicleParams, *, timestep: float = 1e-3,
                          integrator: str = "RK4"):
    """Compiled ``mujoco.MjModel`` whose airframe mass properties MuJoCo computes from component geoms."""
    xml = vehicle_xml(aero_params, components=c, timestep=timestep, integrator=integrator)
    m = mujoco_module().MjModel.from_xml_string(xml)
    return _idealize_propeller(m, float(aero_params.propeller_inertia))


def compiled_mass_properties(m):
    """Total mass, CoM (airframe frame) and inertia about the CoM without the rotor's spin inertia
    ``I_P n n^T``, from MuJoCo's compiled bodies (a composite over all bodies at ``qpos0``)."""
    mujoco = mujoco_module()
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
    """The nominal arrays of :data:`FIELDS` of the compiled model ``m``."""
    return {k: np.array(getattr(m, k)) for k in FIELDS}
