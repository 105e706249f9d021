"""VehicleParams and the components model of Section 5.1 (point masses + thin rods), against an independent
numpy computation: rods integrated numerically as many small point masses, everything moved to the CoM
by the parallel-axis theorem.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mcdesign.config import validate_config
from mcdesign.monospinner.schema import VehicleConfig
from mcdesign.monospinner import vehicle as V
from mcdesign.monospinner.vehicle import PAPER_KEYS, Components, VehicleParams

# jitted once per components structure (eager op-by-op dispatch is slower than one compilation here)
mass_properties = jax.jit(V.mass_properties)
vehicle_from_components = jax.jit(V.vehicle_from_components)

AERO = {"thrust_coefficient": 6e-6, "torque_to_thrust": 0.016471, "drag_coefficients_B": 7.0e-5,
        "propeller_inertia": 8.8208e-06, "motor_time_constant": 0.075, "max_thrust": 2.8267, "gravity": 9.81}


def np_mass_properties(points, masses, rods, density, n_seg=4000):
    """Mass, CoM and inertia about the CoM; each rod is n_seg point masses at its segment midpoints (the
    midpoint rule: inertia error O(1/n_seg^2), independent of the m L^2 / 12 closed form)."""
    pts = [np.asarray(p, float) for p in points]
    ms = list(map(float, masses))
    for a, b in rods:
        pa, pb = pts[a], pts[b]
        length = np.linalg.norm(pb - pa)
        s = (np.arange(n_seg) + 0.5) / n_seg
        pts += list(pa + s[:, None] * (pb - pa))
        ms += [density * length / n_seg] * n_seg
    P, mvec = np.array(pts), np.array(ms)
    m = mvec.sum()
    com = (mvec[:, None] * P).sum(0) / m
    r = P - com
    inertia = np.einsum("k,kij->ij", mvec, np.einsum("ki,ki->k", r, r)[:, None, None] * np.eye(3)
                        - r[:, :, None] * r[:, None, :])
    return m, com, inertia


def _components(points, masses, rods, density, propeller=0, n=(0.0, 0.0, 1.0), names=None):
    return Components(points=jnp.asarray(points, jnp.float64), point_masses=jnp.asarray(masses, jnp.float64),
                      rod_density=jnp.asarray(density, jnp.float64), thrust_direction=jnp.asarray(n, jnp.float64),
                      rods=tuple(rods), propeller=propeller, names=tuple(names or ()))


def test_paper_vehicle_keys_are_the_data_file_keys(data):
    keys = set(data["paper_vehicle"]) - {"sign_convention", "inertia_B_as_printed_eq55"}
    assert set(PAPER_KEYS) == keys
    assert set(PAPER_KEYS.values()) == set(VehicleParams._fields)


def test_vehicle_params_is_an_immutable_float64_pytree(paper_params):
    leaves, tree = jax.tree.flatten(paper_params)
    assert len(leaves) == len(VehicleParams._fields)
    assert all(leaf.dtype == jnp.float64 for leaf in leaves)
    with pytest.raises(AttributeError):
        paper_params.mass = 1.0
    batch = jax.tree.map(lambda a: jnp.stack([a, a]), paper_params)
    assert jax.vmap(lambda p: p.mass * p.gravity)(batch).shape == (2,)
    assert paper_params.astype(jnp.float32).mass.dtype == jnp.float32


def test_single_rod_closed_form():
    """A rod of length L between two equal point masses: I_perp = 2 M (L/2)^2 + rho L^3 / 12, I_axial = 0."""
    L, M, rho = 0.3, 0.05, 0.06
    m, com, inertia = mass_properties(_components([[0, 0, 0], [L, 0, 0]], [M, M], [(0, 1)], rho))
    assert float(m) == pytest.approx(2 * M + rho * L)
    np.testing.assert_allclose(np.asarray(com), [L / 2, 0, 0], atol=1e-15)
    I_perp = 2 * M * (L / 2) ** 2 + rho * L**3 / 12
    np.testing.assert_allclose(np.asarray(inertia), np.diag([0, I_perp, I_perp]), atol=1e-15)


def test_3d_components_vs_numpy():
    """A non-planar frame with rods in general directions (tests the rod term (I - u u^T) and the parallel axis
    shift of every part)."""
    pts = [[0.0, 0.0, 0.0], [-0.15, 0.02, 0.01], [-0.2, 0.13, -0.03], [-0.3, -0.05, 0.04], [0.05, -0.1, 0.06]]
    ms = [0.04, 0.0, 0.06, 0.045, 0.01]
    rods = [(1, 0), (1, 2), (1, 3), (0, 4), (2, 3)]
    c = _components(pts, ms, rods, 0.06, propeller=0, n=[0.0, 0.6, 0.8])
    m, com, inertia = map(np.asarray, mass_properties(c))
    m_ref, com_ref, I_ref = np_mass_properties(pts, ms, rods, 0.06)
    assert m == pytest.approx(m_ref, rel=1e-12)
    np.testing.assert_allclose(com, com_ref, atol=1e-14)
    np.testing.assert_allclose(inertia, I_ref, rtol=1e-6, atol=1e-6 * np.abs(I_ref).max())
    p = vehicle_from_components(c, AERO)
    np.testing.assert_allclose(np.asarray(p.r_P_B), np.asarray(pts[0]) - com_ref, atol=1e-14)  # r_P from the CoM
    np.testing.assert_allclose(np.asarray(p.n_P_B), [0, 0.6, 0.8], atol=1e-15)
    assert float(p.drag_B[1]) == 7.0e-5 and p.drag_B.shape == (3,)
    assert float(p.max_thrust) == 2.8267 and float(p.gravity) == 9.81


@pytest.fixture(scope="module")
def design_frame(data):
    ds = data["design_study"]
    fr, cm = ds["frame_inferred"], ds["components"]
    names = ("motor", "hub", "battery", "electronics")
    pts = [fr["motor"], fr["hub"], fr["battery"], ds["chosen_electronics"]]
    ms = [cm["motor"], 0.0, cm["battery"], cm["electronics"]]
    rods = [(1, 0), (1, 2), (1, 3)]
    return pts, ms, rods, ds["rod_density"], _components(pts, ms, rods, ds["rod_density"], propeller=0, names=names)


def test_design_study_frame_gives_published_mass_and_r_P(design_frame):
    pts, ms, rods, rho, c = design_frame
    p = vehicle_from_components(c, AERO)
    assert round(float(p.mass), 3) == 0.173
    np.testing.assert_allclose(np.asarray(p.r_P_B)[:2], [0.189, -0.040], atol=5e-4)
    assert float(p.r_P_B[2]) == 0.0
    m_ref, com_ref, I_ref = np_mass_properties(pts, ms, rods, rho)
    assert float(p.mass) == pytest.approx(m_ref, rel=1e-12)
    np.testing.assert_allclose(np.asarray(p.inertia_B), I_ref, rtol=1e-6, atol=1e-6 * np.abs(I_ref).max())
    # planar body in z = 0: perpendicular-axis theorem (Section 3.2.3, case 1) and no xz / yz products
    inertia = np.asarray(p.inertia_B)
    assert inertia[2, 2] == pytest.approx(inertia[0, 0] + inertia[1, 1], rel=1e-12)
    np.testing.assert_allclose(inertia[:2, 2], 0, atol=1e-16)


def test_with_point_moves_the_electronics(design_frame):
    pts, ms, rods, rho, c = design_frame
    moved = c.with_point("electronics", [-0.25, 0.05, 0.0])
    m, com, inertia = map(np.asarray, mass_properties(moved))
    pts2 = list(pts)
    pts2[3] = [-0.25, 0.05, 0.0]
    m_ref, com_ref, I_ref = np_mass_properties(pts2, ms, rods, rho)
    assert m == pytest.approx(m_ref, rel=1e-12)  # the rod to the electronics follows (new length)
    np.testing.assert_allclose(com, com_ref, atol=1e-14)
    np.testing.assert_allclose(inertia, I_ref, rtol=1e-6, atol=1e-6 * np.abs(I_ref).max())


def test_components_are_differentiable(design_frame):
    """d m / d (electronics x) = rho * d|rod|/dx, the derivative a gradient-based design study needs."""
    pts, ms, rods, rho, c = design_frame

    def mass_of(x):
        return vehicle_from_components(dataclasses.replace(c, points=c.points.at[3, 0].set(x)), AERO).mass

    x0 = pts[3][0]
    d = np.array(pts[3]) - np.array(pts[1])
    assert float(jax.grad(mass_of)(x0)) == pytest.approx(rho * d[0] / np.linalg.norm(d), rel=1e-12)


def test_config_components_form(design_frame):
    """The config's components form builds the same vehicle as the Python API."""
    pts, ms, rods, rho, c = design_frame
    block = {"components": {
        "points": {"motor": {"position": pts[0], "mass": ms[0]}, "hub": {"position": pts[1]},
                   "battery": {"position": pts[2], "mass": ms[2]},
                   "electronics": {"position": pts[3], "mass": ms[3]}},
        "rods": [["hub", "motor"], ["hub", "battery"], ["hub", "electronics"]],
        "rod_density": rho, "propeller_at": "motor", "thrust_direction": [0.0, 0.0, 1.0]}, **AERO}
    v = validate_config(VehicleConfig, block, "vehicle")
    assert v.kind == "components"
    comp, aero = v.components.components(), v.aero()
    a, b = vehicle_from_components(comp, aero), vehicle_from_components(c, AERO)
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)):
        np.testing.assert_allclose(np.asarray(x), np.asarray(y), rtol=1e-14, atol=1e-16)
