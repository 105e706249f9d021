"""The inertia perturbation models of :class:`mcdesign.monospinner.loop.MonospinnerPerturbation`: the entrywise
model against an independent numpy construction from the same uniform draws, its nonphysical count against a
numpy check, the rotated model's axis error (its principal frame turned by exactly its size, the nominal at
0) by an independent numpy eigen-decomposition, and the count in the sweep results."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pydantic
import pytest

import mcdesign
from mcdesign.config import ConfigError
from mcdesign.engine import vehicle_keys
from mcdesign.monospinner.loop import nonphysical_count
from mcdesign.monospinner.plant import MonospinnerPerturbation, MonospinnerPlant
from mcdesign.monospinner.schema import PerturbationConfig

ROOT = Path(__file__).resolve().parents[2]
N = 64


def _numpy_entries(I, mass, drag, a_i, a_m, a_d, kp):
    """The entrywise model built in numpy from the uniform draws of the implementation's key split (k1: the
    six entries Ixx, Iyy, Izz, Ixy, Ixz, Iyz; k2: mass; k3: drag)."""
    k1, k2, k3, _, _ = jax.random.split(kp, 5)
    f = 1.0 + a_i * np.asarray(jax.random.uniform(k1, (6,), jnp.float64, -1.0, 1.0))
    fm = 1.0 + a_m * float(jax.random.uniform(k2, (), jnp.float64, -1.0, 1.0))
    fd = 1.0 + a_d * np.asarray(jax.random.uniform(k3, (3,), jnp.float64, -1.0, 1.0))
    J = np.empty((3, 3))
    for (i, j), c in zip(((0, 0), (1, 1), (2, 2), (0, 1), (0, 2), (1, 2)), f):
        J[i, j] = J[j, i] = I[i, j] * c
    return J, mass * fm, drag * fd


def _numpy_nonphysical(J):
    lam = np.linalg.eigvalsh(J)
    return bool(lam[0] <= 0 or lam[2] - lam[0] - lam[1] > 1e-5 * np.abs(lam).sum())


@pytest.fixture(scope="module")
def entries(paper_loop):
    _, _, pp, _ = paper_loop
    pert = MonospinnerPerturbation(inertia=0.3, mass=0.05, drag=0.2, inertia_model="entries")
    plant = MonospinnerPlant(perturbation=pert)
    keys = vehicle_keys(3, jnp.arange(1), N)[0]
    kps = jax.vmap(lambda k: jax.random.split(k)[0])(keys)
    perturbed = jax.vmap(lambda k: plant.perturb(pp, k))(kps)
    return pp, pert, plant, keys, kps, perturbed


def test_entries_model_equals_a_numpy_construction_of_the_same_draws(entries):
    pp, pert, _, _, kps, perturbed = entries
    I, m, dr = np.asarray(pp.vehicle.inertia_B), float(pp.vehicle.mass), np.asarray(pp.vehicle.drag_B)
    for n in range(N):
        J, mn, dn = _numpy_entries(I, m, dr, pert.inertia, pert.mass, pert.drag, kps[n])
        np.testing.assert_allclose(np.asarray(perturbed.vehicle.inertia_B[n]), J, rtol=0, atol=1e-12 * np.abs(I).max())
        assert abs(float(perturbed.vehicle.mass[n]) - mn) <= 1e-12 * m
        np.testing.assert_allclose(np.asarray(perturbed.vehicle.drag_B[n]), dn, rtol=1e-12, atol=0)
        np.testing.assert_allclose(np.asarray(perturbed.inertia_inv[n]) @ J, np.eye(3), atol=1e-8)


def test_nonphysical_count_equals_a_numpy_check_of_the_same_draws(entries):
    pp, pert, plant, keys, kps, perturbed = entries
    I, m, dr = np.asarray(pp.vehicle.inertia_B), float(pp.vehicle.mass), np.asarray(pp.vehicle.drag_B)
    expected = sum(_numpy_nonphysical(_numpy_entries(I, m, dr, pert.inertia, pert.mass, pert.drag, k)[0]) for k in kps)
    got = int(jax.jit(lambda p, k: nonphysical_count(plant, p, k))(pp, keys))
    assert got == expected
    assert 0 < got < N  # at a = 0.3 the draws of this vehicle are mixed


def _frame_angle_deg(I0, I1):
    """The rotation angle [deg] between the principal frames of two inertia matrices with distinct moments, by
    an independent numpy eigen-decomposition: the smallest angle of ``Q1 D Q0^T`` over the sign flips D of the
    eigenvectors that give a proper rotation (the true turn, when it is below 90 deg)."""
    _, Q0 = np.linalg.eigh(I0)
    _, Q1 = np.linalg.eigh(I1)
    best = 180.0
    for signs in np.ndindex(2, 2, 2):
        R = Q1 @ np.diag(1.0 - 2.0 * np.array(signs)) @ Q0.T
        if np.linalg.det(R) > 0:
            best = min(best, np.degrees(np.arccos(np.clip((np.trace(R) - 1) / 2, -1, 1))))
    return best


def _draws(pp, kps, model, deg, inertia=0.0):
    """The perturbed inertias of one model, its sizes traced (as the sweep passes them)."""
    base = MonospinnerPerturbation(inertia_model=model)

    def one(d, a, k):
        return dataclasses.replace(base, inertia_axes_deg=d, inertia=a).apply(pp.vehicle, k).inertia_B

    return np.asarray(jax.jit(jax.vmap(one, (None, None, 0)))(jnp.float64(deg), jnp.float64(inertia), kps))


@pytest.fixture(scope="module")
def draw_keys():
    keys = vehicle_keys(5, jnp.arange(1), N)[0]
    return jax.vmap(lambda k: jax.random.split(k)[0])(keys)


def test_rotated_at_zero_degrees_is_the_nominal_inertia(paper_loop, draw_keys):
    _, _, pp, _ = paper_loop
    I0 = np.asarray(pp.vehicle.inertia_B)
    got = _draws(pp, draw_keys, "rotated", 0.0)
    assert np.array_equal(got, np.broadcast_to(I0, got.shape))  # bit for bit


@pytest.mark.parametrize("deg", [1.0, 5.0, 30.0, 60.0])
def test_rotated_turns_the_principal_frame_by_exactly_its_size(paper_loop, draw_keys, deg):
    _, _, pp, _ = paper_loop
    I0 = np.asarray(pp.vehicle.inertia_B)
    lam0 = np.linalg.eigvalsh(I0)
    got = _draws(pp, draw_keys, "rotated", deg)
    # the principal moments are the nominal ones; their gaps are >= 25 % of the largest, so the eigenvectors
    # are good to ~1e-15 rad and the angle to far below 1e-6 deg
    np.testing.assert_allclose(np.linalg.eigvalsh(got), np.broadcast_to(lam0, (N, 3)), rtol=1e-12)
    angles = np.array([_frame_angle_deg(I0, I) for I in got])
    np.testing.assert_allclose(angles, deg, atol=1e-6)
    # the axis is random: the drawn inertias differ
    assert np.ptp(got[:, 0, 2]) > 0 and np.ptp(got[:, 1, 2]) > 0


def test_principal_axes_turn_by_at_most_inertia_axes_deg(paper_loop, draw_keys):
    _, _, pp, _ = paper_loop
    I0 = np.asarray(pp.vehicle.inertia_B)
    angles = np.array([_frame_angle_deg(I0, I) for I in _draws(pp, draw_keys, "principal", 10.0)])
    assert angles.max() <= 10.0 + 1e-6 and angles.min() < 5.0 < angles.max()  # U(0, 10 deg)


def test_principal_and_rotated_draws_are_physical(paper_loop):
    _, _, pp, _ = paper_loop
    keys = vehicle_keys(5, jnp.arange(1), N)[0]
    for model, a, deg in (("principal", 0.3, 0.0), ("rotated", 0.0, 45.0)):
        pert = MonospinnerPerturbation(inertia=a, inertia_axes_deg=deg, inertia_model=model)
        assert int(nonphysical_count(MonospinnerPlant(perturbation=pert), pp, keys)) == 0


def test_each_inertia_model_takes_its_own_sizes():
    with pytest.raises((ConfigError, pydantic.ValidationError), match="inertia_axes_deg"):
        PerturbationConfig(inertia_model="entries", inertia_axes_deg=5.0)
    with pytest.raises((ConfigError, pydantic.ValidationError), match="inertia"):
        PerturbationConfig(inertia_model="rotated", inertia_axes_deg=5.0)  # the default inertia: 0.03
    assert PerturbationConfig(inertia_model="rotated", inertia=0.0, inertia_axes_deg=5.0).inertia_axes_deg == 5.0
    assert PerturbationConfig().as_dict()["inertia_model"] == "principal"


@pytest.mark.slow
def test_sweep_counts_the_nonphysical_draws_per_cell():
    over = ["montecarlo.perturbation.inertia_model=entries", "montecarlo.perturbation.inertia=0.3",
            "montecarlo.duration_s=0.2", "sweep.metrics=[montecarlo]", "design.x=[-0.32,-0.32]",
            "design.y=[-0.03,-0.03]"]
    ds = mcdesign.sweep(ROOT / "tests" / "configs" / "smoke_mc.yaml", overrides=over, progress=False)
    v = ds["inertia_draws_nonphysical"]
    assert v.attrs["units"] == "1" and "triangle" in v.attrs["long_name"]
    assert 0 < int(v.values.ravel()[0]) <= 6
