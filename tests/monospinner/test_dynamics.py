"""Nonlinear dynamics (1)-(8), (42) in the inertial frame and the C/L-frame equations (21), (23), (31), (2).

Checked against the hover solution (a relative equilibrium the nonlinear model must hold), against each other
(the two state descriptions of one motion), and against conservation laws.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mcdesign.monospinner.dynamics import (ModelOptions, cl_dynamics, cl_to_inertial, drag_torque, inertial_dynamics,
                               inertial_to_cl, propeller_speed, thrust_from_speed)
from mcdesign.integrate import rk4_step
from tests.conftest import make_vehicle


DT = 5e-4
N_LONG = 20000  # 10 s
N_CMP = 3000  # 1.5 s


def _simulate(f, x0, n):
    """n RK4 steps (mcdesign.engine.rk4_step, step DT) of x_dot = f(x, t); returns the states after each step."""
    def step(x, k):
        # time-dependent right-hand side through an augmented state (x, t)
        xt = rk4_step(lambda s: (f(s[0], s[1]), jnp.ones_like(s[1])), (x, k * DT), DT)
        return xt[0], xt[0]
    return jax.lax.scan(step, x0, jnp.arange(n))[1]


# One compilation per model for the whole module: 10 s of the inertial model, 1.5 s of the C/L model.
_run_inertial = jax.jit(lambda p, x0, f_com: _simulate(lambda x, t: inertial_dynamics(p, x, f_com), x0, N_LONG))
_run_cl = jax.jit(lambda p, x0, f_com, R_CB, w: _simulate(lambda x, t: cl_dynamics(p, x, f_com, R_CB, w), x0, N_CMP))
_to_cl = jax.jit(jax.vmap(inertial_to_cl, in_axes=(0, None, None, 0)))
_to_inertial = jax.jit(jax.vmap(cl_to_inertial, in_axes=(0, None, None, 0)))
_to_inertial1 = jax.jit(cl_to_inertial)
_cl_rhs = jax.jit(cl_dynamics)
_inertial_rhs = jax.jit(inertial_dynamics)


def np_rotmat(q):
    """R^EB of unit quaternions (scalar first), numpy, batched."""
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = np.moveaxis(q, -1, 0)
    return np.stack([np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
                     np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
                     np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1)], -2)


def _times(n):
    return DT * np.arange(1, n + 1)


# ----------------------------------------------------------------------------------------------------------
# 3. The nonlinear model holds the hover for 10 s
# ----------------------------------------------------------------------------------------------------------


def test_nonlinear_model_holds_hover_10s(paper_design, paper_params):
    h, eq = paper_design.hover, paper_design.eq
    x_cl = jnp.concatenate([eq.x, h.f[None]])
    x0 = _to_inertial1(x_cl, eq.R_CB, eq.omega, 0.0)
    x = np.asarray(_run_inertial(paper_params, x0, h.f))
    s, w_B, f = x[:, 0:3], x[:, 10:13], x[:, 13]
    w, sx = float(h.omega), float(eq.s_C[0])
    assert sx == pytest.approx(0.00418, abs=5e-6)
    # |omega_BE^B| constant
    assert np.max(np.abs(np.linalg.norm(w_B, axis=1) / w - 1)) < 1e-6
    # omega is vertical in E (the body spins about gravity, (15))
    w_E = np.einsum("kij,kj->ki", np_rotmat(x[:, 6:10]), w_B)
    np.testing.assert_allclose(w_E, np.broadcast_to([0, 0, w], w_E.shape), atol=1e-6 * w)
    # the CoM on a circle of radius s_x about the origin, at constant height
    radius = np.hypot(s[:, 0], s[:, 1])
    assert np.max(np.abs(radius / sx - 1)) < 1e-6
    assert np.max(np.abs(s[:, 2] - float(x0[2]))) < 1e-6 * sx
    # ... travelled at the rate omega_bar (the L frame's yaw rate), once every 2 pi / omega = 0.245 s
    phase = np.unwrap(np.arctan2(s[:, 1], s[:, 0])) - w * _times(len(radius))
    assert np.ptp(phase) < 1e-6
    # the motor stays at f_bar
    np.testing.assert_allclose(f, float(h.f), rtol=1e-14)


def test_equilibrium_is_a_fixed_point_of_cl_dynamics(paper_design, paper_params):
    h, eq = paper_design.hover, paper_design.eq
    x = jnp.concatenate([eq.x, h.f[None]])
    xdot = np.asarray(_cl_rhs(paper_params, x, h.f, eq.R_CB, eq.omega))
    assert np.max(np.abs(xdot)) < 1e-12 * float(eq.omega) ** 2


# ----------------------------------------------------------------------------------------------------------
# 4. C/L-frame equations == inertial equations from a perturbed start
# ----------------------------------------------------------------------------------------------------------

PERTURBATION = np.array([2e-3, -1e-3, 3e-3, 0.02, -0.01, 0.015, 0.03, -0.02, 0.05, 0.4, -0.3, 0.5, 0.05])


def test_cl_and_inertial_equations_agree(paper_design, paper_params):
    h, eq = paper_design.hover, paper_design.eq
    x_cl0 = jnp.concatenate([eq.x, h.f[None]]) + PERTURBATION
    f_com = h.f + 0.03  # a thrust step: the motor state and the spin-up torque move too
    t = jnp.asarray(_times(N_CMP))
    cl = np.asarray(_run_cl(paper_params, x_cl0, f_com, eq.R_CB, eq.omega))
    x_in0 = _to_inertial1(x_cl0, eq.R_CB, eq.omega, 0.0)
    x_in = _run_inertial(paper_params, x_in0, f_com)[:N_CMP]
    back = np.asarray(_to_cl(x_in, eq.R_CB, eq.omega, t))
    fwd = np.asarray(_to_inertial(jnp.asarray(cl), eq.R_CB, eq.omega, t))
    x_in = np.asarray(x_in)
    assert np.all(np.isfinite(cl)) and np.max(np.abs(cl[-1] - cl[0])) > 1e-2  # it really moved
    # inertial -> C/L coordinates at each time (the L frame yaws at omega_bar t) == the C/L integration
    d = back - cl
    d[:, 8] = (d[:, 8] + np.pi) % (2 * np.pi) - np.pi  # psi modulo 2 pi
    scale = np.maximum(np.abs(cl).max(0), 1e-3)
    assert np.max(np.abs(d) / scale) < 1e-8
    # and the other way round: positions, velocities, rates, thrust and attitude (as R, not q: sign freedom)
    np.testing.assert_allclose(fwd[:, 0:6], x_in[:, 0:6], atol=1e-8)
    np.testing.assert_allclose(fwd[:, 10:14], x_in[:, 10:14], atol=1e-8 * float(eq.omega))
    np.testing.assert_allclose(np_rotmat(fwd[:, 6:10]), np_rotmat(x_in[:, 6:10]), atol=1e-9)


def test_cl_inertial_maps_are_inverse(paper_design):
    eq = paper_design.eq
    rng = np.random.default_rng(3)
    x = jnp.asarray(np.concatenate([eq.x, [2.1]]) + rng.normal(size=(N_CMP, 13)) * 0.1)  # (shape as compiled)
    t = jnp.asarray(rng.uniform(0, 10, N_CMP))
    y = _to_cl(_to_inertial(x, eq.R_CB, eq.omega, t), eq.R_CB, eq.omega, t)
    np.testing.assert_allclose(np.asarray(y), np.asarray(x), atol=1e-12)


# ----------------------------------------------------------------------------------------------------------
# Conservation laws of (1)-(2)
# ----------------------------------------------------------------------------------------------------------


def _free_vehicle(**kw):
    base = dict(inertia=[[1.0e-3, 1.5e-4, 1.3e-4], [1.5e-4, 3.0e-3, 3.5e-5], [1.3e-4, 3.5e-5, 4.0e-3]],
                r_P=[0.0, 0.0, 0.05], drag=[0.0, 0.0, 0.0], kappa=0.0, I_P=8.8e-6)
    base.update(kw)
    return make_vehicle(**base)


@pytest.mark.parametrize("thrust", [0.0, 1.5], ids=["no_thrust", "thrust_through_CoM"])
def test_angular_momentum_and_energy_conserved(thrust):
    """No torque (r_P parallel to n_P, kappa = 0, no drag), 10 s: the total angular momentum in E, including the
    spinning propeller (I_B omega + I_P omega_PE), is constant, and so is 1/2 omega^T I_B omega (the gyroscopic
    term does no work). Without thrust the CoM falls freely (1)."""
    p = _free_vehicle()
    v_I = {k: np.asarray(a, float) for k, a in p._asdict().items()}
    w0 = np.array([3.0, -5.0, 20.0])
    x0 = jnp.asarray(np.concatenate([[0, 0, 0, 0.1, 0.0, 0.2], [1, 0, 0, 0], w0, [thrust]]), jnp.float64)
    x = np.asarray(_run_inertial(p, x0, jnp.asarray(thrust, jnp.float64)))  # not weak-typed: no retrace
    R, w, v = np_rotmat(x[:, 6:10]), x[:, 10:13], x[:, 3:6]
    spin = np.sqrt(x[:, 13] / v_I["thrust_coefficient"])
    h_B = w @ v_I["inertia_B"].T - v_I["propeller_inertia"] * spin[:, None] * v_I["n_P_B"]
    L = np.einsum("kij,kj->ki", R, h_B)
    E = 0.5 * np.einsum("ki,ij,kj->k", w, v_I["inertia_B"], w)
    np.testing.assert_allclose(L, np.broadcast_to(L[0], L.shape), atol=1e-10 * np.linalg.norm(L[0]))
    np.testing.assert_allclose(E, E[0], rtol=1e-9)  # RK4 truncation
    if thrust == 0.0:  # free fall: v(t) = v(0) + g t exactly (RK4 is exact on a linear-in-t velocity)
        np.testing.assert_allclose(v, np.array([0.1, 0.0, 0.2]) + np.outer(_times(N_LONG), [0, 0, -9.81]),
                                   atol=1e-11)
    else:  # the thrust direction really wobbles, so the conservation is not trivial
        n_E = R @ v_I["n_P_B"]
        assert np.ptp(n_E[:, 0]) > 0.05


def test_propeller_gyroscopic_term_sign():
    """With a spinning propeller (omega_PE . n_P < 0, left-handed, (3)) and the body spinning about x, the
    gyroscopic torque -omega x (I_P omega_PE) = omega x (I_P spin n_P) acts along x cross z = -y."""
    p = _free_vehicle(inertia=[2e-3, 2e-3, 3e-3])
    f = 2.0
    w = jnp.array([10.0, 0.0, 0.0])
    x = jnp.concatenate([jnp.zeros(6), jnp.array([1.0, 0, 0, 0]), w, jnp.array([f])])
    wdot = np.asarray(_inertial_rhs(p, x, jnp.asarray(f))[10:13])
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


@pytest.mark.parametrize("drag", ["norm", "axis"])
def test_euler_torque_is_one_equation_in_both_forms(paper_params, drag):
    """(2)'s right-hand side in struct-of-arrays form (3-lists: the dynamics) and in array form ((3,) arrays: the
    hovers) agree to rounding, and both vanish at the hover (12)."""
    from mcdesign.monospinner import dynamics as dyn
    from mcdesign.monospinner.hover import solve_hover

    opts, p, eps = ModelOptions(drag=drag), paper_params, dyn.tiny(jnp.float64)
    inertia = dyn.unstack(dyn.symmetric_entries(p.inertia_B))

    def both(w, rotors: dyn.RotorSums):
        listed = dyn.euler_torque(inertia, dyn.unstack(p.drag_B), dyn.unstack(w),
                                  dyn.RotorSums(*(dyn.unstack(v) for v in rotors)), opts, eps)
        return np.asarray(jnp.stack(listed)), np.asarray(dyn.euler_torque(p.inertia_B, p.drag_B, w, rotors, opts, eps))

    rng = np.random.default_rng(3)
    for _ in range(8):
        w = jnp.asarray(rng.normal(size=3) * 30.0)
        listed, arrays = both(w, dyn.RotorSums(*(jnp.asarray(rng.normal(size=3)) * s for s in (0.1, 1e-3, 1.0))))
        np.testing.assert_allclose(arrays, listed, rtol=1e-13, atol=1e-15)
    h = solve_hover(p, opts)
    rotors = dyn.rotor_terms(dyn.body_terms(p), h.f, dyn.spin_of_thrust(p.thrust_coefficient, h.f))
    for rhs in both(h.omega_BE_B, rotors._replace(spin_momentum_rate=jnp.zeros(3))):
        assert np.max(np.abs(rhs)) < 1e-13 * float(p.mass * p.gravity * jnp.linalg.norm(p.r_P_B))


def test_motor_first_order_and_thrust_direction(paper_params):
    x = jnp.concatenate([jnp.zeros(6), jnp.array([1.0, 0, 0, 0]), jnp.zeros(3), jnp.array([1.0])])
    xdot = np.asarray(_inertial_rhs(paper_params, x, jnp.asarray(2.5)))
    assert xdot[13] == pytest.approx((2.5 - 1.0) / 0.075, rel=1e-12)  # (42)
    np.testing.assert_allclose(xdot[3:6], [0, 0, 1.0 / 0.208 - 9.81], rtol=1e-12)  # (1), n_P^E = e_z
    np.testing.assert_allclose(xdot[0:3], 0, atol=0)
