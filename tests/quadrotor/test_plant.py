"""The attitude plant (6)-(7) against conservation laws and closed forms; the SO(3) sampler and the rotation
helpers it uses (mcdesign.rotations) against the Haar measure (scipy KS test) and exact pole cases; the
perturbation sampler against its stated bounds."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import scipy.linalg
import scipy.stats

import mcdesign  # noqa: F401  (float64)
from mcdesign.integrate import rk4_step
from mcdesign.quadrotor.plant import QuadrotorAttitude, QuadrotorParams, nominal_params
from mcdesign.rotations import rotation_from_rotvec, rotation_to_direction, skew, uniform_rotation

PLANT = QuadrotorAttitude()
J = jnp.array([[0.0075, 0.0004, -0.0002], [0.0004, 0.0082, 0.0003], [-0.0002, 0.0003, 0.013]])


def _integrate(params, x0, tau, h, n):
    f = lambda x: PLANT.dynamics(params, x, tau)  # noqa: E731
    return jax.jit(lambda x: jax.lax.scan(lambda s, _: (rk4_step(f, s, h), s), x, None, length=n))(x0)


def test_torque_free_motion_conserves_energy_and_inertial_angular_momentum():
    params = QuadrotorParams(J=J, tau_dist=jnp.zeros(3))
    x0 = {"R": rotation_from_rotvec(jnp.array([0.3, -1.0, 0.5])), "w": jnp.array([4.0, -2.0, 7.0])}
    xf, xs = _integrate(params, x0, jnp.zeros(3), 1e-3, 2000)
    E = 0.5 * jnp.einsum("ti,ij,tj->t", xs["w"], J, xs["w"])
    L_I = jnp.einsum("tji,tj->ti", xs["R"], xs["w"] @ J.T)  # R_BI^T J w: constant without torque
    assert float(jnp.abs(E / E[0] - 1).max()) < 1e-10
    assert float(jnp.abs(L_I - L_I[0]).max()) < 1e-10 * float(jnp.linalg.norm(L_I[0]))
    RtR = jnp.einsum("tki,tkj->tij", xs["R"], xs["R"])
    assert float(jnp.abs(RtR - jnp.eye(3)).max()) < 1e-9


def test_constant_torque_about_a_principal_axis_matches_the_closed_form():
    Jd = jnp.diag(jnp.array([0.0075, 0.0075, 0.013]))
    params = QuadrotorParams(J=Jd, tau_dist=jnp.array([0.0, 0.0, 0.02]))  # disturbance adds to the input torque
    tau = jnp.array([0.0, 0.0, 0.01])
    R0 = rotation_from_rotvec(jnp.array([0.2, 0.1, -0.4]))
    t = 0.8
    xf, _ = _integrate(params, {"R": R0, "w": jnp.zeros(3)}, tau, 1e-3, 800)
    alpha = 0.03 / 0.013
    np.testing.assert_allclose(xf["w"], [0, 0, alpha * t], atol=1e-12)
    # R_dot = -<w> R with w = alpha t e_z: R(t) = exp(-theta <e_z>) R0, theta = alpha t^2 / 2
    R_exact = scipy.linalg.expm(-0.5 * alpha * t**2 * np.asarray(skew(jnp.array([0.0, 0.0, 1.0])))) @ np.asarray(R0)
    np.testing.assert_allclose(xf["R"], R_exact, atol=1e-10)


def test_uniform_rotation_is_haar_distributed():
    keys = jax.random.split(jax.random.PRNGKey(0), 4000)
    R = np.asarray(jax.jit(jax.vmap(uniform_rotation))(keys))
    np.testing.assert_allclose(np.einsum("nki,nkj->nij", R, R), np.broadcast_to(np.eye(3), R.shape), atol=1e-13)
    assert np.allclose(np.linalg.det(R), 1.0)
    # R e_z uniform on S^2: each coordinate uniform on [-1, 1] (Archimedes)
    for col in range(3):
        for row in range(3):
            assert scipy.stats.kstest(R[:, row, col], scipy.stats.uniform(-1, 2).cdf).pvalue > 1e-3
    # rotation angle density (1 - cos theta) / pi on [0, pi]
    theta = np.arccos(np.clip((np.trace(R, axis1=1, axis2=2) - 1) / 2, -1, 1))
    cdf = lambda th: (th - np.sin(th)) / np.pi  # noqa: E731
    assert scipy.stats.kstest(theta, cdf).pvalue > 1e-3


def test_rotation_to_direction_maps_e_z_exactly_near_both_poles():
    vs = [np.array([0.0, 0.0, 1.0]), np.array([0.0, 0.0, -1.0])]
    for eps in (1e-6, 1e-3, 0.5, math.pi - 1e-6):
        vs.append(np.array([math.sin(eps) * 0.6, math.sin(eps) * 0.8, math.cos(eps)]))
    for v in vs:
        R = np.asarray(rotation_to_direction(jnp.asarray(v)))
        # a unit vector and an orthogonal matrix to a few roundings of their O(1) entries (4 resp. 16 eps: any
        # instruction set's rounding and FMA contraction; a wrong formula is off by 1e-8 and more near the poles)
        np.testing.assert_allclose(R @ [0, 0, 1.0], v, atol=4 * np.finfo(float).eps)
        np.testing.assert_allclose(R.T @ R, np.eye(3), atol=16 * np.finfo(float).eps)
    assert np.array_equal(np.asarray(rotation_to_direction(jnp.array([0.0, 0.0, -1.0]))), np.diag([1.0, -1.0, -1.0]))


def test_perturbation_respects_its_bounds():
    plant = QuadrotorAttitude(inertia_rel=0.2, axis_tilt_deg=10.0, dist_z=0.04, dist_xy=0.01)
    nominal = nominal_params((0.0075, 0.0075, 0.013))
    keys = jax.random.split(jax.random.PRNGKey(5), 2000)
    pert = jax.jit(jax.vmap(lambda k: plant.perturb(nominal, k)))(keys)
    Jp = np.asarray(pert.J)
    np.testing.assert_allclose(Jp, np.swapaxes(Jp, 1, 2), atol=1e-18)
    ev = np.sort(np.linalg.eigvalsh(Jp), axis=1)
    nom = np.array([0.0075, 0.0075, 0.013])
    assert np.all(ev > 0)
    assert ev.min() >= 0.8 * nom.min() - 1e-15 and ev.max() <= 1.2 * nom.max() + 1e-15
    # principal axes tilted by at most 10 deg: the eigenvector of the largest moment stays within 10 deg of e_z
    # (it stays the largest: the roll/pitch moments stay below 1.2 * 0.0075 < 0.8 * 0.013)
    v3 = np.linalg.eigh(Jp)[1][:, :, 2]
    assert np.degrees(np.arccos(np.abs(v3[:, 2])).max()) <= 10.0 + 1e-9
    td = np.asarray(pert.tau_dist)
    assert np.abs(td[:, 2]).max() <= 0.04 and np.abs(td[:, 2]).max() > 0.039
    assert np.linalg.norm(td[:, :2], axis=1).max() <= 0.01 + 1e-15
