"""The Monospinner vehicle: parameters as an immutable pytree, from explicit values or from components (5.1).

All SI units. ``B`` is the body frame of the paper: the motor arm along x, the propeller axis along z
(``n_P^B = (0, 0, 1)`` for the paper vehicle), origin at the centre of mass.
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

__all__ = ["VehicleParams", "Components", "vehicle_from_components", "vehicle_with_point", "mass_properties", "PAPER_KEYS",
           "vehicle_from_dict"]


class VehicleParams(NamedTuple):
    """Physical parameters of one vehicle (leaves may carry leading batch axes under vmap).

    Attributes:
        mass: total mass m [kg].
        inertia_B: inertia I_B^B of the body (without the propeller's spin inertia) about the CoM, in B [kg m^2].
        r_P_B: propeller position r_P^B from the CoM, in B [m].
        n_P_B: unit thrust direction n_P^B.
        thrust_coefficient: kappa_f in (5) [N s^2]; f_P = kappa_f (Omega - n_P . omega_BE)^2.
        torque_to_thrust: kappa in (6) [m]; tau_P = kappa f_P along n_P.
        drag_B: diagonal of K_d^B in (7) [N m s^2].
        propeller_inertia: I_P, the propeller's moment of inertia about its spin axis [kg m^2];
            I_P^B = I_P n_P n_P^T.
        motor_time_constant: tau_mot in (42) [s].
        max_thrust: largest thrust the motor can produce [N].
        gravity: |g| [m/s^2]; g^E = (0, 0, -gravity) with the E-frame z axis up.
    """

    mass: Float[Array, ""]
    inertia_B: Float[Array, "3 3"]
    r_P_B: Float[Array, "3"]
    n_P_B: Float[Array, "3"]
    thrust_coefficient: Float[Array, ""]
    torque_to_thrust: Float[Array, ""]
    drag_B: Float[Array, "3"]
    propeller_inertia: Float[Array, ""]
    motor_time_constant: Float[Array, ""]
    max_thrust: Float[Array, ""]
    gravity: Float[Array, ""]

    def astype(self, dtype) -> "VehicleParams":
        return jax.tree.map(lambda a: jnp.asarray(a, dtype), self)


# The keys of ``paper_vehicle`` in the data file, mapped to VehicleParams fields.
PAPER_KEYS = {
    "mass": "mass",
    "inertia_B": "inertia_B",
    "propeller_position_B": "r_P_B",
    "thrust_direction_B": "n_P_B",
    "thrust_coefficient": "thrust_coefficient",
    "torque_to_thrust": "torque_to_thrust",
    "drag_coefficients_B": "drag_B",
    "propeller_inertia": "propeller_inertia",
    "motor_time_constant": "motor_time_constant",
    "max_thrust": "max_thrust",
    "gravity": "gravity",
}


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Components:
    """The simplified mechanical model of Section 5.1, in a design frame D (axes parallel to B).

    Point masses sit at ``points`` (a point may have zero mass, e.g. a hub); thin rods of linear density
    ``rod_density`` join the point pairs ``rods`` (static index pairs). The propeller sits at point
    ``propeller`` (static index) and thrusts along ``thrust_direction``.
    """

    points: Float[Array, "P 3"]
    point_masses: Float[Array, " P"]
    rod_density: Float[Array, ""]
    thrust_direction: Float[Array, "3"]
    rods: tuple = dataclasses.field(metadata=dict(static=True), default=())
    propeller: int = dataclasses.field(metadata=dict(static=True), default=0)
    names: tuple = dataclasses.field(metadata=dict(static=True), default=())

    def with_point(self, name: str, position) -> "Components":
        """The same components with point ``name`` moved to ``position`` (rods follow)."""
        i = self.names.index(name)
        return dataclasses.replace(self, points=self.points.at[i].set(jnp.asarray(position, self.points.dtype)))


def mass_properties(c: Components):
    """Total mass, CoM (design frame) and inertia about the CoM of point masses and thin rods.

    A thin rod of mass m_r = rho L between a and b has inertia m_r L^2 / 12 (I - u u^T) about its midpoint
    (u the unit direction); every part is moved to the CoM with the parallel-axis theorem.
    """
    pts, pm = c.points, c.point_masses
    if c.rods:
        ia = np.array([r[0] for r in c.rods])
        ib = np.array([r[1] for r in c.rods])
        a, b = pts[ia], pts[ib]
        d = b - a
        length = jnp.linalg.norm(d, axis=-1)
        rm = c.rod_density * length
        mid = 0.5 * (a + b)
        u = d / jnp.where(length > 0, length, 1.0)[:, None]
    else:
        rm = jnp.zeros((0,), pts.dtype)
        mid = jnp.zeros((0, 3), pts.dtype)
        u = jnp.zeros((0, 3), pts.dtype)
        length = jnp.zeros((0,), pts.dtype)
    masses = jnp.concatenate([pm, rm])
    centers = jnp.concatenate([pts, mid])
    m = jnp.sum(masses)
    com = jnp.sum(masses[:, None] * centers, axis=0) / m
    r = centers - com
    eye = jnp.eye(3, dtype=pts.dtype)
    point_like = jnp.sum(masses[:, None, None] * (jnp.sum(r * r, -1)[:, None, None] * eye - r[:, :, None] * r[:, None, :]), 0)
    rod_own = jnp.sum((rm * length**2 / 12.0)[:, None, None] * (eye - u[:, :, None] * u[:, None, :]), 0)
    return m, com, point_like + rod_own


def vehicle_from_components(c: Components, aero: dict) -> VehicleParams:
    """VehicleParams of a components model: mass, CoM and inertia computed, r_P re-referenced to the CoM.

    ``aero`` holds the :data:`mcdesign.monospinner.schema.AERO_KEYS` (scalars or arrays, as in ``paper_vehicle``).
    """
    m, com, inertia = mass_properties(c)
    dt = c.points.dtype
    n = c.thrust_direction / jnp.linalg.norm(c.thrust_direction)
    return VehicleParams(
        mass=m,
        inertia_B=inertia,
        r_P_B=c.points[c.propeller] - com,
        n_P_B=n,
        thrust_coefficient=jnp.asarray(aero["thrust_coefficient"], dt),
        torque_to_thrust=jnp.asarray(aero["torque_to_thrust"], dt),
        drag_B=jnp.asarray(aero["drag_coefficients_B"], dt) * jnp.ones(3, dt),
        propeller_inertia=jnp.asarray(aero["propeller_inertia"], dt),
        motor_time_constant=jnp.asarray(aero["motor_time_constant"], dt),
        max_thrust=jnp.asarray(aero["max_thrust"], dt),
        gravity=jnp.asarray(aero["gravity"], dt),
    )


def vehicle_with_point(c: Components, aero: dict, point: str, position, dtype) -> VehicleParams:
    """VehicleParams of the components model with the named point moved to ``position`` (m, design frame)
    and cast to ``dtype``: one candidate of a design sweep (Section 5.2)."""
    return vehicle_from_components(c.with_point(point, position), aero).astype(dtype)


def vehicle_from_dict(d: dict, dtype=jnp.float64) -> VehicleParams:
    """VehicleParams from the explicit keys of ``paper_vehicle`` (already validated)."""
    kw = {field: jnp.asarray(np.asarray(d[key], dtype=float), dtype) for key, field in PAPER_KEYS.items()}
    kw["n_P_B"] = kw["n_P_B"] / jnp.linalg.norm(kw["n_P_B"])
    return VehicleParams(**kw)
