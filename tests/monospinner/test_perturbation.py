"""The inertia perturbation models of :class:`mcdesign.monospinner.loop.MonospinnerPerturbation`: the entrywise
model against an independent numpy construction from the same uniform draws, its nonphysical count against a
numpy check, the rotated model's physical draws, and the count in the sweep results."""

from __future__ import annotations

from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pydantic
import pytest

import mcdesign
from mcdesign.config import ConfigError
from mcdesign.engine import vehicle_keys
from mcdesign.monospinner.loop import MonospinnerPerturbation, MonospinnerPlant, nonphysical_count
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


def test_principal_and_rotated_draws_are_physical_with_the_principal_moments_of_the_principal_model(paper_loop):
    _, _, pp, _ = paper_loop
    keys = vehicle_keys(5, jnp.arange(1), N)[0]
    kps = jax.vmap(lambda k: jax.random.split(k)[0])(keys)
    out = {}
    for model in ("principal", "rotated"):
        plant = MonospinnerPlant(perturbation=MonospinnerPerturbation(inertia=0.3, inertia_model=model))
        assert int(nonphysical_count(plant, pp, keys)) == 0
        out[model] = np.asarray(jax.vmap(lambda k: plant.perturb(pp, k).vehicle.inertia_B)(kps))
    np.testing.assert_allclose(np.linalg.eigvalsh(out["rotated"]), np.linalg.eigvalsh(out["principal"]), rtol=1e-10)
    # rotated axes: the products of inertia are of the size of the moments, not of the nominal's
    assert np.abs(out["rotated"][:, 0, 2]).mean() > 3 * np.abs(out["principal"][:, 0, 2]).mean()


def test_axes_angle_is_only_for_the_principal_model():
    with pytest.raises((ConfigError, pydantic.ValidationError), match="inertia_axes_deg"):
        PerturbationConfig(inertia_model="entries", inertia_axes_deg=5.0)
    assert PerturbationConfig().as_dict()["inertia_model"] == "principal"


def test_sweep_counts_the_nonphysical_draws_per_cell():
    over = ["montecarlo.perturbation.inertia_model=entries", "montecarlo.perturbation.inertia=0.3",
            "montecarlo.duration_s=0.2", "sweep.metrics=[montecarlo]", "design.x=[-0.32,-0.32]",
            "design.y=[-0.03,-0.03]"]
    ds = mcdesign.sweep(ROOT / "tests" / "configs" / "smoke_mc.yaml", overrides=over, progress=False)
    v = ds["inertia_draws_nonphysical"]
    assert v.attrs["units"] == "1" and "triangle" in v.attrs["long_name"]
    assert 0 < int(v.values.ravel()[0]) <= 6
