"""The Monospinner plant behind the engine seam (Section 5.2.2): the nonlinear dynamics (1)-(8) + motor (42), the
measurement (47)-(48) and the actuator of the closed loop, the random perturbations of the vehicles, and their
struct-of-arrays step functions.

Every function that the closed loop evaluates per vehicle is written once, on scalars-or-lane-vectors (vectors
as lists, matrices as lists of rows, :mod:`mcdesign.monospinner.dynamics`): :class:`MonospinnerPlant` calls them
on one vmapped lane (the engine), :mod:`mcdesign.monospinner.fused` on a block of lanes (the Pallas kernel and
its ``lax.scan`` driver). They read a vehicle through :class:`PlantTerms` (:func:`plant_terms`), so a field of
:class:`PlantParams` that a perturbation changes reaches both drivers.

* measurement (47)-(48): the true inertial state mapped to the nominal C/L coordinates of (58) (the C frame of
  the *nominal* design; the L frame's yaw only moves psi, which is not measured, so the mapping needs no
  clock): the CoM position in C (``s^C = R^CE s^E``, the reference is subtracted by the controller), roll,
  pitch, body rates and thrust as deviations from the nominal equilibrium, and the sensor noise
  ``diag(sigma_meas) n`` as a separate term (the controller adds it after forming the deviations);
* actuator: ``f_com = clip(f_bar + u + sigma_act n, 0, max_thrust)``.
"""

from __future__ import annotations

import dataclasses
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
from jaxtyping import Array, Float

from ..rotations import inv3
from .dynamics import (
    DEFAULT_OPTIONS,
    BodyTerms,
    ModelOptions,
    body_terms,
    inertial_derivative,
    quat_rotation,
    tiny,
    unstack,
)
from .vehicle import VehicleParams

__all__ = ["PlantParams", "PlantTerms", "plant_terms", "plant_params_like", "Measurement", "measurement",
           "actuation", "NONPHYSICAL_RTOL", "inertia_nonphysical", "MonospinnerPerturbation", "MonospinnerPlant"]


class PlantParams(NamedTuple):
    """One vehicle of the closed loop: its physical parameters and the nominal design's frame, equilibrium and
    noise levels that its measurement and actuator use."""

    vehicle: VehicleParams
    R_CB: Float[Array, "3 3"]  # nominal C frame (13)-(14)
    x_bar: Float[Array, "12"]  # nominal equilibrium in state order (58) (s, v, phi, theta, p, q, r, f)
    meas_std: Float[Array, "9"]  # sigma_meas of (47)-(48): m, rad, rad/s, N
    act_std: Float[Array, ""]  # sigma_act [N]
    inertia_inv: Float[Array, "3 3"]  # I_B^-1 of ``vehicle`` (kept consistent by ``perturb``)


def plant_params_like(dtype) -> PlantParams:
    """The shapes of one vehicle's :class:`PlantParams` (``jax.ShapeDtypeStruct`` leaves), for tracing."""
    def s(*shape: int) -> Any:  # a spec standing in for an array leaf
        return jax.ShapeDtypeStruct(shape, dtype)

    v = VehicleParams(s(), s(3, 3), s(3), s(3), s(), s(), s(3), s(), s(), s(), s())
    return PlantParams(v, s(3, 3), s(12), s(9), s(), s(3, 3))


class PlantTerms(NamedTuple):
    """What the struct-of-arrays plant functions read of one vehicle (:func:`plant_terms`)."""

    body: BodyTerms  # (1)-(8) + (42)
    R_CB: Float[Array, "3 3"]  # nominal C frame
    equilibrium: Float[Array, "6"]  # nominal (phi, theta, p, q, r, f) of (58): x_bar[6:12]
    meas_std: Float[Array, "9"]
    act_std: Float[Array, ""]
    max_thrust: Float[Array, ""]  # N


def plant_terms(pp: PlantParams) -> PlantTerms:
    """:class:`PlantTerms` of one vehicle (arrays; vmap for batches)."""
    v = pp.vehicle
    return PlantTerms(body_terms(v, pp.inertia_inv), pp.R_CB, pp.x_bar[6:12], pp.meas_std, pp.act_std,
                      v.max_thrust)


class Measurement(NamedTuple):
    """The measurement (47)-(48) of one control step (struct of arrays): ``s_C`` (3) the CoM position in the
    nominal C frame [m], ``R_CE`` (3 x 3) to express the reference there, ``rest`` (6) the deviations of
    (phi, theta, p, q, r, f) from the nominal equilibrium, ``noise`` (9) the sensor noise of the 9 measured
    states (None without noise)."""

    s_C: list
    R_CE: list
    rest: list
    noise: list | None


def measurement(t: PlantTerms, x: list, noise: list | None = None) -> Measurement:
    """(47)-(48) of the inertial state ``x`` (14, struct of arrays); ``noise``: 9 standard normals or None."""
    s, q, w, f = x[0:3], x[6:10], x[10:13], x[13]
    inv = jax.lax.rsqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    R = quat_rotation(*[a * inv for a in q])  # R^EB
    Rc = t.R_CB
    R_CE = [[Rc[i][0] * R[j][0] + Rc[i][1] * R[j][1] + Rc[i][2] * R[j][2] for j in range(3)] for i in range(3)]
    s_C = [R_CE[i][0] * s[0] + R_CE[i][1] * s[1] + R_CE[i][2] * s[2] for i in range(3)]
    theta = -jnp.arcsin(jnp.clip(R_CE[0][2], -1.0, 1.0))
    phi = jnp.arctan2(R_CE[1][2], R_CE[2][2])
    w_C = [Rc[i][0] * w[0] + Rc[i][1] * w[1] + Rc[i][2] * w[2] for i in range(3)]
    xb = t.equilibrium
    rest = [phi - xb[0], theta - xb[1]] + [w_C[i] - xb[2 + i] for i in range(3)] + [f - xb[5]]
    sensor = None if noise is None else [t.meas_std[i] * noise[i] for i in range(9)]
    return Measurement(s_C, R_CE, rest, sensor)


def actuation(t: PlantTerms, command, noise=None):
    """The thrust the motor is commanded over one period: ``clip(command + sigma_act n, 0, max_thrust)`` (N);
    ``noise``: one standard normal or None."""
    applied = command + t.act_std * noise if noise is not None else command
    return jnp.clip(applied, 0.0, t.max_thrust)


#: Relative tolerance of :func:`inertia_nonphysical` (times the trace of I_B): absorbs the rounding of a planar body
#: that sits on the triangle bound (float32 eigenvalues are good to a few 1e-7 of the trace).
NONPHYSICAL_RTOL = 1e-5


def inertia_nonphysical(inertia_B) -> jax.Array:
    """Whether an inertia matrix I_B (kg m^2, B frame, symmetrized) is not that of a rigid body: not positive
    definite (smallest eigenvalue <= 0) or its principal moments break the triangle inequality
    ``lam_3 <= lam_1 + lam_2`` (ascending; a planar body has equality) by more than :data:`NONPHYSICAL_RTOL`
    times the trace."""
    lam = jnp.linalg.eigvalsh(0.5 * (inertia_B + inertia_B.T))
    tol = NONPHYSICAL_RTOL * jnp.sum(jnp.abs(lam))
    return (lam[0] <= 0) | (lam[2] - lam[0] - lam[1] > tol)


@dataclasses.dataclass(frozen=True)
class MonospinnerPerturbation:
    """Relative half-ranges of the uniform perturbations of Section 5.2.2 (a documented choice, not the paper's),
    and the model of the inertia perturbation (``inertia_model``; ``a = inertia``, ``U`` uniform draws):

    * ``principal``: each principal moment of I_B times ``1 + U(-a, a)``, the largest capped at the sum of the
      other two (a planar body sits on that bound), so the perturbed inertia stays symmetric positive definite
      and physical; ``inertia_axes_deg``: the principal axes turned by a random rotation (axis uniform on the
      sphere, angle ``U(0, inertia_axes_deg)``);
    * ``entries``: each independent entry of I_B (Ixx, Iyy, Izz, Ixy, Ixz, Iyz, in the B frame; in that order
      from one ``(6,)`` uniform draw) times ``1 + a U(-1, 1)``; zero entries stay zero. The draw is simulated
      *as drawn*, as studies that perturb entries do: a draw that breaks the triangle inequality (about half of
      them for this nearly planar body, whose Izz is Ixx + Iyy) still flies with positive moments, a draw that
      is not positive definite has a body axis with negative or zero inertia and typically diverges, which
      counts as a failure. :func:`inertia_nonphysical` flags both; the Monte Carlo stage counts them per cell
      (``inertia_draws_nonphysical``);
    * ``rotated``: an axis error of exactly ``inertia_axes_deg`` degrees: ``I_B' = R I_B R^T`` with ``R`` the
      rotation by the angle ``inertia_axes_deg`` about an axis drawn uniformly on the sphere (Rodrigues), so the
      principal moments stay the nominal ones and the principal frame is turned by exactly that angle; 0 gives
      the nominal I_B bit for bit. ``inertia`` is not used (the config requires 0).

    ``mass``, ``drag``: ``1 + U(-a, a)`` factors (drag per axis). Keys: ``split(key, 5)`` gives the inertia
    draw (k1), mass (k2), drag (k3), the rotation angle of ``principal`` (k4), the rotation axis (k5).
    """

    inertia: float = 0.03
    inertia_axes_deg: float = 0.0
    mass: float = 0.05
    drag: float = 0.2
    inertia_model: str = "principal"

    def apply(self, v: VehicleParams, key) -> VehicleParams:
        dt = v.inertia_B.dtype
        k1, k2, k3, k4, k5 = jax.random.split(key, 5)
        u = lambda k, shape, a: 1.0 + jnp.asarray(a, dt) * jax.random.uniform(k, shape, dt, -1.0, 1.0)  # noqa: E731
        mass, drag = v.mass * u(k2, (), self.mass), v.drag_B * u(k3, (3,), self.drag)
        if self.inertia_model == "entries":
            f = u(k1, (6,), self.inertia)
            I = v.inertia_B
            d = jnp.diag(I) * f[0:3]
            xy, xz, yz = I[0, 1] * f[3], I[0, 2] * f[4], I[1, 2] * f[5]
            inertia = jnp.stack([jnp.stack([d[0], xy, xz]), jnp.stack([xy, d[1], yz]), jnp.stack([xz, yz, d[2]])])
            return v._replace(inertia_B=inertia, mass=mass, drag_B=drag)
        if self.inertia_model not in ("principal", "rotated"):
            raise ValueError(f"inertia_model must be principal, entries or rotated, got {self.inertia_model!r}")
        axis = jax.random.normal(k5, (3,), dt)
        axis = axis / jnp.linalg.norm(axis)
        K = jnp.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
        ang = jnp.deg2rad(jnp.asarray(self.inertia_axes_deg, dt))
        if self.inertia_model == "principal":  # a turn by U(0, inertia_axes_deg)
            ang = ang * jax.random.uniform(k4, (), dt)
        # exactly the identity at angle 0 (sin 0 = 1 - cos 0 = 0)
        Rr = jnp.eye(3, dtype=dt) + jnp.sin(ang) * K + (1 - jnp.cos(ang)) * K @ K
        if self.inertia_model == "rotated":
            inertia = Rr @ v.inertia_B @ Rr.T
            return v._replace(inertia_B=0.5 * (inertia + inertia.T), mass=mass, drag_B=drag)
        lam, Q = jnp.linalg.eigh(v.inertia_B)
        lam = lam * u(k1, (3,), self.inertia)
        lam = jnp.sort(lam)
        lam = lam.at[2].set(jnp.minimum(lam[2], lam[0] + lam[1]))
        Q = Rr @ Q
        inertia = (Q * lam) @ Q.T
        inertia = 0.5 * (inertia + inertia.T)
        return v._replace(inertia_B=inertia, mass=mass, drag_B=drag)


@dataclasses.dataclass(frozen=True)
class MonospinnerPlant:
    """Nonlinear plant (1)-(8) + motor (42); state: inertial 14-vector of :mod:`mcdesign.monospinner.dynamics`.
    The engine's :class:`mcdesign.engine.Plant` on one lane: each method evaluates the struct-of-arrays
    function of this module on the lane's arrays and draws its noise with ``jax.random``."""

    opts: ModelOptions = DEFAULT_OPTIONS
    perturbation: MonospinnerPerturbation = MonospinnerPerturbation()
    noise: bool = True

    def dynamics(self, params: PlantParams, x, u):
        b = jax.tree.map(unstack, plant_terms(params).body)
        return jnp.stack(inertial_derivative(b, unstack(x), u, self.opts, tiny(x.dtype)))

    def actuate(self, params: PlantParams, command, key):
        n = jax.random.normal(key, (), command.dtype) if self.noise else None
        return actuation(plant_terms(params), command, n)

    def measure(self, params: PlantParams, x, key) -> Measurement:
        n = unstack(jax.random.normal(key, (9,), x.dtype)) if self.noise else None
        return measurement(jax.tree.map(unstack, plant_terms(params)), unstack(x), n)

    def perturb(self, params: PlantParams, key):
        v = self.perturbation.apply(params.vehicle, key)
        return params._replace(vehicle=v, inertia_inv=inv3(v.inertia_B))
