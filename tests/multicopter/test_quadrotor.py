"""An X quadrotor healthy and with each failure set of the IJRR paper (one; two opposing; two adjacent; three):
relaxed hovers found, checked by the independent numpy equations of :mod:`tests.multicopter.equations` to 1e-9,
the healthy symmetric vehicle's ordinary hover (omega = 0, m g / 4 each), and controllability of the linear models
(yaw kept where the vehicle does not spin, removed where it spins), and the thrust-ratio member of the relaxed-hover
family."""

from __future__ import annotations

import jax
import numpy as np
import pytest

from mcdesign.monospinner.controllability import pbh_test
from mcdesign.multicopter.analyze import keep_yaw_for
from tests.multicopter.conftest import FAILURE_SETS, design, hover, quadrotor_numbers, symmetric_quadrotor
from tests.multicopter.equations import equilibrium_residuals


def _numbers(p) -> dict:
    return {k: np.asarray(v, float) for k, v in p._asdict().items()}


def _check(p, d, tol=1e-9):
    h, eq = d.hover, d.eq
    res = equilibrium_residuals(_numbers(p), h.omega_BE_B, h.f, eq.s_C, eq.v_C, eq.R_CB)
    assert res["force"] < tol and res["torque"] < tol and res["horizontal"] < tol, res
    assert res["translation"] < tol and res["c_z_is_vertical"] < tol, res
    assert np.all(np.asarray(h.f) >= 0) and np.all(np.asarray(h.f) <= np.asarray(p.max_thrust))
    assert np.all(np.asarray(h.f)[np.asarray(p.active) == 0] == 0)
    return res


@pytest.fixture(scope="module")
def designs(failed_quadrotors):
    out = {}
    for name, p in failed_quadrotors.items():
        h = hover(p)
        out[name] = (p, design(p, h, keep_yaw=keep_yaw_for("auto", h.omega)))
    return out


@pytest.fixture(scope="module")
def symmetric():
    p = symmetric_quadrotor()
    h = hover(p)
    return p, h, design(p, h, keep_yaw=True)


def test_healthy_symmetric_quadrotor_hovers_without_spinning(symmetric):
    _, h, _ = symmetric
    assert bool(h.ok)
    assert np.max(np.abs(np.asarray(h.omega_BE_B))) < 1e-12
    np.testing.assert_allclose(np.asarray(h.f), 0.5 * 9.81 / 4, rtol=1e-12)
    np.testing.assert_allclose(np.asarray(h.n_a_B), [0, 0, 1], atol=1e-12)


@pytest.mark.parametrize("name", list(FAILURE_SETS))
def test_relaxed_hover_of_each_failure_set(designs, name):
    p, d = designs[name]
    assert bool(d.hover.ok), int(d.hover.code)
    res = _check(p, d)
    spin = float(d.hover.omega)
    if name == "none":
        assert abs(spin) < 1e-9  # the ordinary hover: no spin (the perturbed inertia is nearly symmetric)
    else:
        assert abs(spin) > 5.0  # a failed rotor's reaction torque is not balanced: the vehicle spins
        np.testing.assert_allclose(np.asarray(d.hover.omega_BE_B) / spin, res["n_a"], atol=1e-12)


@pytest.mark.parametrize("name", list(FAILURE_SETS))
def test_linear_model_controllable_with_the_yaw_removed_where_it_spins(designs, name):
    """Mueller and D'Andrea (2014, 2016): the quadrotor stays controllable with one, two (opposing or adjacent) or
    three propellers lost when the yaw is given up (removed where it spins, kept by the healthy vehicle); the PBH
    test of the package against the host's :func:`mcdesign.monospinner.controllability.pbh_test` (numpy), and the
    LQR closed loop stable."""
    p, d = designs[name]
    assert d.lin.A_c.shape[0] == (16 if name == "none" else 15)
    assert bool(d.controllable) and bool(d.lqr_ok)
    assert pbh_test(np.asarray(d.lin.A_c), np.asarray(d.lin.B_c)).controllable
    closed = np.asarray(d.lin.A_c) - np.asarray(d.lin.B_c) @ np.asarray(d.K)
    assert np.max(np.linalg.eigvals(closed).real) < 0


def test_a_spinning_monospinner_s_full_twelve_state_system_is_not_stabilizable(one_rotor):
    """Section 3.2.1 with one input: the yaw (and s_z) columns of A are zero, rank [-A B] <= 11 (so the yaw goes)."""
    d = one_rotor[3]
    A, B = np.asarray(d.lin.A), np.asarray(d.lin.B)
    assert not pbh_test(A, B).stabilizable


def test_healthy_quadrotor_keeps_its_yaw(symmetric):
    """Without spin the yaw is a controllable state: the full 12-state + 4-motor pair passes PBH."""
    _, _, d = symmetric
    assert bool(d.controllable) and bool(d.lqr_ok)
    assert d.lin.A_c.shape == (16, 16)
    assert pbh_test(np.asarray(d.lin.A_c), np.asarray(d.lin.B_c)).controllable


def test_centre_of_mass_offset_least_squares_member_beats_the_ordinary_hover():
    """The CoM moved by (3, 2) cm: the ordinary hover (omega = 0) is the 4 x 4 linear system of force and torque
    balance (numpy); the least-squares relaxed hover, checked by the independent equations, needs no larger a sum
    of squared thrusts (here it spins slowly: the drag torque of the spin takes some of the yaw balance)."""
    from tests.multicopter.conftest import params_of

    v = quadrotor_numbers(com_offset=(0.03, 0.02, 0.0))
    p = params_of(v)
    h = hover(p)
    assert bool(h.ok)
    d = design(p, h, keep_yaw=keep_yaw_for("auto", h.omega))
    _check(p, d)
    n, r = v["n_P_B"], v["r_P_B"]
    M = np.vstack([np.ones(4), (np.cross(r, n) + (v["handedness"] * v["torque_to_thrust"])[:, None] * n).T])
    static = np.linalg.solve(M, [v["mass"] * v["gravity"], 0, 0, 0])
    assert np.all(static > 0)
    assert np.sum(np.asarray(h.f) ** 2) <= np.sum(static ** 2) * (1 + 1e-12)
    assert abs(float(h.omega)) < 2.0


def test_hover_differentiates_by_the_implicit_function_theorem(quadrotor):
    """d f_bar / d mass of the one-failure hover: the IFT derivative (forward mode through the jitted solver)
    equals a central difference of the solver itself."""
    from mcdesign.multicopter.vehicle import with_failed

    p = with_failed(quadrotor, [0])
    f_of = lambda m: hover(p._replace(mass=m)).f  # noqa: E731
    _, grad = jax.jvp(f_of, (p.mass,), (jax.numpy.ones_like(p.mass),))
    eps = 1e-5
    fd = (f_of(p.mass + eps) - f_of(p.mass - eps)) / (2 * eps)
    np.testing.assert_allclose(np.asarray(grad), np.asarray(fd), rtol=1e-5, atol=1e-8)


def test_thrust_ratio_member_of_the_one_failure_hover(failed_quadrotors):
    """``hover.member: thrust_ratios`` with rotor 0 failed and the ratios (ignored, 1, 0.6, 0.9): the working
    thrusts are in those ratios (f_i = rho_i t), the failed rotor's is 0, the entry of the failed rotor changes
    nothing, and the hover satisfies (10) and (12) by the independent numpy equations to 1e-9."""
    from mcdesign.multicopter.analyze import HOVER
    from mcdesign.multicopter.dynamics import DEFAULT_OPTIONS

    p = failed_quadrotors["one"]
    rho = np.array([7.0, 1.0, 0.6, 0.9])
    h = HOVER(p, DEFAULT_OPTIONS, thrust_ratios=jax.numpy.asarray(rho))
    assert bool(h.ok), int(h.code)
    f = np.asarray(h.f)
    assert f[0] == 0.0
    np.testing.assert_allclose(f[1:] / f[1], rho[1:] / rho[1], rtol=1e-9)
    res = equilibrium_residuals(_numbers(p), h.omega_BE_B, f)
    assert res["force"] < 1e-9 and res["torque"] < 1e-9, res
    assert abs(float(h.omega)) > 5.0  # the unbalanced reaction torque of the missing rotor: it spins
    other = HOVER(p, DEFAULT_OPTIONS, thrust_ratios=jax.numpy.asarray(np.array([0.1, 1.0, 0.6, 0.9])))
    np.testing.assert_allclose(np.asarray(other.f), f, rtol=0, atol=1e-12)
