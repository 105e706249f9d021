"""Nonlinear dynamics (1)-(8), (42) in the inertial frame and the C/L-frame equations (21), (23), (31), (2).

Checked against the hover solution (a relative equilibrium the nonlinear model must hold), against each other
(the two state descriptions of one motion), and against conservation laws.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mcdesign.dynamics import (ModelOptions, cl_dynamics, cl_to_inertial, drag_torque, inertial_dynamics,
                               inertial_to_cl, propeller_speed, thrust_from_speed)
from mcdesign.engine import rk4_step
from mcdesign.rotations import quat_to_rotmat
from tests.conftest import make_vehicle


def _simulate(f, x0, dt, n, out):
    """n RK4 steps of x_dot = f(x, t) (t = step * dt), recording out(x, t) after each step."""
    def step(carry, k):
        x = carry
        t0 = k * dt
        # time-dependent right-hand side through an augmented state (x, t)
        xt = rk4_step(lambda s: (f(s[0], s[1]), jnp.ones_like(s[1])), (x, t0), dt)
        return xt[0], out(xt[0], t0 + dt)
    return jax.lax.scan(step, x0, jnp.arange(n))


# ----------------------------------------------------------------------------------------------------------
# 3. The nonlinear model holds the hover for 10 s
# ----------------------------------------------------------------------------------------------------------

HOLD_DT, HOLD_T = 5e-4, 10.0


@jax.jit
def _hold(p, x0, f_bar):
    def out(x, t):
        R = quat_to_rotmat(x[6:10] / jnp.linalg.norm(x[6:10]))
        return x[0:3], jnp.linalg.norm(x[10:13]), R @ x[10:13], x[13]
    return _simulate(lambda x, t: inertial_dynamics(p, x, f_bar), x0, HOLD_DT, int(round(HOLD_T / HOLD_DT)), out)


def test_nonlinear_model_holds_hover_10s(paper_design, paper_params):
    h, eq = paper_design.hover, paper_design.eq
    x_cl = jnp.concatenate([eq.x, h.f[None]])
    x0 = cl_to_inertial(x_cl, eq.R_CB, eq.omega, 0.0)
    _, (s, wn, w_E, f) = _hold(paper_params, x0, h.f)
    s, wn, w_E, f = map(np.asarray, (s, wn, w_E, f))
    w, sx = float(h.omega), float(eq.s_C[0])
    assert sx == pytest.approx(0.00418, abs=5e-6)
    # |omega_BE^B| constant
    assert np.max(np.abs(wn / w - 1)) < 1e-6
    # omega is vertical in E (the body spins about gravity, (15))
    np.testing.assert_allclose(w_E, np.broadcast_to([0, 0, w], w_E.shape), atol=1e-6 * w)
    # the CoM on a circle of radius s_x about the origin, at constant height
    radius = np.hypot(s[:, 0], s[:, 1])
    assert np.max(np.abs(radius / sx - 1)) < 1e-6
    assert np.max(np.abs(s[:, 2] - float(x0[2]))) < 1e-6 * sx
    # ... travelled at the rate omega_bar (the L frame's yaw rate)
    t = HOLD_DT * np.arange(1, len(radius) + 1)
    phase = np.unwrap(np.arctan2(s[:, 1], s[:, 0])) - w * t
    assert np.ptp(phase) < 1e-6
    # the motor stays at f_bar
    np.testing.assert_allclose(f, float(h.f), rtol=1e-14)


def test_equilibrium_is_a_fixed_point_of_cl_dynamics(paper_design, paper_params):
    h, eq = paper_design.hover, paper_design.eq
    x = jnp.concatenate([eq.x, h.f[None]])
    xdot = np.asarray(cl_dynamics(paper_params, x, h.f, eq.R_CB, eq.omega))
    assert np.max(np.abs(xdot)) < 1e-12 * float(eq.omega) ** 2


# ----------------------------------------------------------------------------------------------------------
# 4. C/L-frame equations == inertial equations from a perturbed start
# ----------------------------------------------------------------------------------------------------------

CMP_DT, CMP_N = 5e-4, 3000  # 1.5 s
PERTURBATION = np.array([2e-3, -1e-3, 3e-3, 0.02, -0.01, 0.015, 0.03, -0.02, 0.05, 0.4, -0.3, 0.5, 0.05])


@jax.jit
def _both(p, x_cl0, f_com, R_CB, w):
    x_in0 = cl_to_inertial(x_cl0, R_CB, w, 0.0)
    _, cl = _simulate(lambda x, t: cl_dynamics(p, x, f_com, R_CB, w), x_cl0, CMP_DT, CMP_N, lambda x, t: x)
    _, back = _simulate(lambda x, t: inertial_dynamics(p, x, f_com), x_in0, CMP_DT, CMP_N,
                        lambda x, t: (inertial_to_cl(x, R_CB, w, t), x))
    fwd = jax.vmap(lambda x, t: cl_to_inertial(x, R_CB, w, t))(cl, CMP_DT * jnp.arange(1, CMP_N + 1))
    return cl, back[0], back[1], fwd


def test_cl_and_inertial_equations_agree(paper_design, paper_params):
    h, eq = paper_design.hover, paper_design.eq
    x_cl0 = jnp.concatenate([eq.x, h.f[None]]) + PERTURBATION
    f_com = h.f + 0.03  # a thrust step: the motor state and the spin-up torque move too
    cl, back, x_in, fwd = map(np.asarray, _both(paper_params, x_cl0, f_com, eq.R_CB, eq.omega))
    assert np.all(np.isfinite(cl)) and np.max(np.abs(cl[-1] - cl[0])) > 1e-2  # it really moved
    # inertial -> C/L coordinates at each time == the C/L integration (psi compared modulo 2 pi)
    d = back - cl
    d[:, 8] = (d[:, 8] + np.pi) % (2 * np.pi) - np.pi
    scale = np.maximum(np.abs(cl).max(0), 1e-3)
    assert np.max(np.abs(d) / scale) < 1e-8
    # and the other way round: positions, velocities, rates, thrust and attitude (as R, not q: sign freedom)
    np.testing.assert_allclose(fwd[:, 0:6], x_in[:, 0:6], atol=1e-8)
    np.testing.assert_allclose(fwd[:, 10:14], x_in[:, 10:14], atol=1e-8 * float(eq.omega))
    R_f = np.asarray(jax.vmap(quat_to_rotmat)(fwd[:, 6:10]))
    R_i = np.asarray(jax.vmap(quat_to_rotmat)(x_in[:, 6:10] / np.linalg.norm(x_in[:, 6:10], axis=1)[:, None]))
    np.testing.assert_allclose(R_f, R_i, atol=1e-9)


def test_cl_inertial_maps_are_inverse(paper_design):
    eq = paper_design.eq
    rng = np.random.default_rng(3)
    for t in (0.0, 0.37, 2.0):
        x = jnp.asarray(np.concatenate([eq.x, [2.1]]) + rng.normal(size=13) * 0.1)
        y = inertial_to_cl(cl_to_inertial(x, eq.R_CB, eq.omega, t), eq.R_CB, eq.omega, t)
        np.testing.assert_allclose(np.asarray(y), np.asarray(x), atol=1e-12)


# ----------------------------------------------------------------------------------------------------------
# Conservation laws of (1)-(2)
# ----------------------------------------------------------------------------------------------------------

CONS_DT, CONS_N = 1e-3, 2000


@jax.jit
def _free(p, x0, f_com):
    def out(x, t):
        R = quat_to_rotmat(x[6:10] / jnp.linalg.norm(x[6:10]))
        w = x[10:13]
        spin = jnp.sqrt(x[13] / p.thrust_coefficient)
        L_E = R @ (p.inertia_B @ w - p.propeller_inertia * spin * p.n_P_B)
        return L_E, 0.5 * w @ p.inertia_B @ w, x[3:6], R @ p.n_P_B
    return _simulate(lambda x, t: inertial_dynamics(p, x, f_com), x0, CONS_DT, CONS_N, out)


def _free_vehicle(**kw):
    base = dict(inertia=[[1.0e-3, 1.5e-4, 1.3e-4], [1.5e-4, 3.0e-3, 3.5e-5], [1.3e-4, 3.5e-5, 4.0e-3]],
                r_P=[0.0, 0.0, 0.05], drag=[0.0, 0.0, 0.0], kappa=0.0, I_P=8.8e-6)
    base.update(kw)
    return make_vehicle(**base)


@pytest.mark.parametrize("thrust", [0.0, 1.5], ids=["no_thrust", "thrust_through_CoM"])
def test_angular_momentum_and_energy_conserved(thrust):
    """No torque (r_P parallel to n_P, kappa = 0, no drag): the total angular momentum in E, including the
    spinning propeller (I_B omega + I_P omega_PE), is constant, and so is 1/2 omega^T I_B omega (the gyroscopic
    term does no work). The CoM accelerates with n_P f / m + g (1)."""
    p = _free_vehicle()
    w0 = np.array([3.0, -5.0, 20.0])
    x0 = jnp.asarray(np.concatenate([[0, 0, 0, 0.1, 0.0, 0.2], [1, 0, 0, 0], w0, [thrust]]), jnp.float64)
    L, E, v, n_E = map(np.asarray, _free(p, x0, jnp.asarray(thrust))[1])
    np.testing.assert_allclose(L, np.broadcast_to(L[0], L.shape), atol=1e-10 * np.linalg.norm(L[0]))
    np.testing.assert_allclose(E, E[0], rtol=1e-9)  # RK4 truncation ~1e-10 at |omega| dt = 0.02
    if thrust == 0.0:  # free fall: v(t) = v(0) + g t exactly (RK4 is exact on a linear-in-t velocity)
        t = CONS_DT * np.arange(1, CONS_N + 1)
        np.testing.assert_allclose(v, np.array([0.1, 0.0, 0.2]) + np.outer(t, [0, 0, -9.81]), atol=1e-12)
    else:  # the thrust direction really wobbles, so the check above is not trivial
        assert np.ptp(n_E[:, 0]) > 0.05


def test_propeller_gyroscopic_term_sign():
    """With a spinning propeller (omega_PE . n_P < 0, left-handed, (3)) and the body spinning about x, the
    gyroscopic torque -omega x (I_P omega_PE) = omega x (I_P spin n_P) acts along x cross z = -y."""
    p = _free_vehicle(inertia=[2e-3, 2e-3, 3e-3])
    f = 2.0
    w = jnp.array([10.0, 0.0, 0.0])
    x = jnp.concatenate([jnp.zeros(6), jnp.array([1.0, 0, 0, 0]), w, jnp.array([f])])
    wdot = np.asarray(inertial_dynamics(p, x, jnp.asarray(f))[10:13])
    spin = np.sqrt(f / 6e-6)
    expected = np.cross(np.asarray(w), 8.8e-6 * spin * np.array([0, 0, 1.0])) / 2e-3
    np.testing.assert_allclose(wdot, expected, rtol=1e-12)
    assert wdot[1] < 0


# ----------------------------------------------------------------------------------------------------------
# Small closed forms: thrust (5), torque (6), drag (7)/(41), motor (42)
# ----------------------------------------------------------------------------------------------------------


def test_thrust_and_speed_are_inverse(paper_params):
    w = jnp.array([6.62, -2.04, 24.69])
    for f in (0.5, 2.12, 2.8):
        Omega = propeller_speed(paper_params, f, w)
        assert float(Omega) == pytest.approx(24.69 + np.sqrt(f / 6e-6), rel=1e-12)
        assert float(thrust_from_speed(paper_params, Omega, w)) == pytest.approx(f, rel=1e-12)


def test_drag_forms(paper_params):
    w = jnp.array([3.0, -4.0, 12.0])
    K = np.asarray(paper_params.drag_B)
    np.testing.assert_allclose(np.asarray(drag_torque(paper_params, w)), -13.0 * K * np.asarray(w), rtol=1e-12)
    np.testing.assert_allclose(np.asarray(drag_torque(paper_params, w, ModelOptions(drag="axis"))),
                               -K * np.asarray(w) * np.abs(np.asarray(w)), rtol=1e-12)
    with pytest.raises(ValueError):
        ModelOptions(drag="cubic")


def test_motor_first_order_and_thrust_direction(paper_params):
    x = jnp.concatenate([jnp.zeros(6), jnp.array([1.0, 0, 0, 0]), jnp.zeros(3), jnp.array([1.0])])
    xdot = np.asarray(inertial_dynamics(paper_params, x, jnp.asarray(2.5)))
    assert xdot[13] == pytest.approx((2.5 - 1.0) / 0.075, rel=1e-12)  # (42)
    np.testing.assert_allclose(xdot[3:6], [0, 0, 1.0 / 0.208 - 9.81], rtol=1e-12)  # (1), n_P^E = e_z
    np.testing.assert_allclose(xdot[0:3], 0, atol=0)
