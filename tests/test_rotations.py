"""The Monospinner paper's Euler sequence (17) and its inverse, checked against scipy's rotations."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
from scipy.spatial.transform import Rotation

from mcdesign.rotations import euler_ypr_from_rotmat, euler_ypr_to_rotmat


def _angles(n: int) -> np.ndarray:
    """``(n, 3)`` random (phi, theta, psi) with the pitch inside (-pi/2, pi/2), plus the pitch near its limits."""
    rng = np.random.default_rng(0)
    a = rng.uniform([-np.pi, -np.pi / 2, -np.pi], [np.pi, np.pi / 2, np.pi], size=(n, 3))
    a[:2, 1] = [np.pi / 2 - 1e-6, -np.pi / 2 + 1e-6]
    return a


def test_eq17_is_the_transpose_of_scipys_active_zyx_rotation():
    """R_x(phi) R_y(theta) R_z(psi) of passive rotations is (R_z(psi) R_y(theta) R_x(phi))^T, active."""
    for phi, theta, psi in _angles(8):
        ref = Rotation.from_euler("ZYX", [psi, theta, phi]).as_matrix().T
        np.testing.assert_allclose(np.asarray(euler_ypr_to_rotmat(phi, theta, psi)), ref, atol=1e-14)


def test_euler_ypr_from_rotmat_recovers_the_angles_of_scipys_matrices():
    a = _angles(64)
    R = np.stack([Rotation.from_euler("ZYX", [psi, theta, phi]).as_matrix().T for phi, theta, psi in a])
    got = np.asarray(euler_ypr_from_rotmat(jnp.asarray(R)))  # batched (64, 3, 3) -> (64, 3)
    np.testing.assert_allclose(got[2:], a[2:], atol=1e-12)
    # near gimbal lock only the matrix is determined: it must be rebuilt from the recovered angles
    for (phi, theta, psi), R_i in zip(got[:2], R[:2]):
        np.testing.assert_allclose(np.asarray(euler_ypr_to_rotmat(phi, theta, psi)), R_i, atol=1e-9)
