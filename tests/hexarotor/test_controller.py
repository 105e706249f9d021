"""Zero-moment analysis and controller against independent computations (numpy/scipy, finite differences)."""

from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.linalg
from jax.flatten_util import ravel_pytree

import mcdesign  # noqa: F401
from mcdesign.hexarotor.controller import (
    AssumptionError,
    DelayedSampledFeedback,
    ZeroMomentController,
    ZeroMomentGains,
    analyze,
    controller_params,
    ideal_closed_loop_rhs,
)
from mcdesign.hexarotor.plant import allocation_matrices, nominal_params, star_geometry
from mcdesign.integrate import rk4_step
from mcdesign.rotations import quat_from_rpy

SIGMA6 = np.array([1, -1, 1, -1, 1, -1.0])
ALPHA = np.radians([30, -30, 30, -30, 30, -30])
BETA = np.radians(10.0)
M_, G_ = 1.5, 9.81
J_ = [0.075, 0.075, 0.15]
GAINS = ZeroMomentGains(k_pp=12, k_pd=8, k_ap=5, k_ad=2.5, k_Delta=1.3)
D_TILT = np.array([0.0, np.sin(np.pi / 18), np.cos(np.pi / 18)])


def hexarotor():
    pos, axes = star_geometry(0.5, ALPHA, BETA)
    F, M = allocation_matrices(pos, axes, 1e-5, 1e-7, SIGMA6)
    return pos, axes, np.asarray(F), np.asarray(M)


def quadrotor(sigma, c_tau=1e-7):
    """Standard '+' quadrotor: rotors on the body axes, all spin axes along z_B."""
    pos = 0.25 * np.array([[1, 0, 0], [0, 1, 0], [-1, 0, 0], [0, -1, 0.0]])
    axes = np.tile([0, 0, 1.0], (4, 1))
    F, M = allocation_matrices(pos, axes, 1e-5, c_tau, sigma)
    return np.asarray(F), np.asarray(M)


@pytest.mark.parametrize("d", [None, D_TILT])
def test_hexarotor_analysis_matches_numpy(d):
    _, _, F, M = hexarotor()
    an = analyze(F, M, d, mass=M_, gravity=G_)
    # independent: scipy null space, numpy ranks
    Fb = scipy.linalg.null_space(F)
    assert np.linalg.matrix_rank(M @ Fb, tol=1e-12) == 3 == len(an.sv_MFbar)
    np.testing.assert_allclose(np.linalg.svd(M @ Fb, compute_uv=False), an.sv_MFbar, rtol=1e-9)
    # u_bar: the 6x6 system [F; M] u = [d*; 0] (full rank for this vehicle) has a unique solution
    dd = np.array([0, 0, 1.0]) if d is None else d
    u_ref = np.linalg.solve(np.vstack([F, M]), np.r_[dd, 0, 0, 0])
    np.testing.assert_allclose(an.d_star, dd, atol=1e-12)
    np.testing.assert_allclose(an.u_bar, u_ref, rtol=1e-9)
    np.testing.assert_allclose(M @ an.u_bar, 0, atol=1e-12)
    assert abs(np.linalg.norm(F @ an.u_bar) - 1) < 1e-12
    # hover: sqrt(u m g) in rad/s -> Hz
    np.testing.assert_allclose(an.hover_rates_hz, np.sqrt(u_ref * M_ * G_) / (2 * np.pi), rtol=1e-9)
    # Lemma 1 with K = F_bar F_bar^T (basis-independent: the projector onto ker F)
    K = Fb @ Fb.T
    np.testing.assert_allclose(an.K, K, atol=1e-12)
    MK = K @ M.T @ np.linalg.inv(M @ K @ M.T)
    np.testing.assert_allclose(an.M_K_dagger, MK, rtol=1e-8)
    np.testing.assert_allclose(F @ an.M_K_dagger, 0, atol=1e-9)
    np.testing.assert_allclose(M @ an.M_K_dagger, np.eye(3), atol=1e-9)


def test_tilted_hover_rates_leave_the_claimed_range():
    """Section 7 claims all steady rates in [60, 110] Hz; with d* rolled by +pi/18, rotors 1 and 4 slow down."""
    _, _, F, M = hexarotor()
    level = np.sqrt(np.linalg.solve(np.vstack([F, M]), np.r_[0, 0, M_ * G_, 0, 0, 0])) / (2 * np.pi)
    tilt = np.sqrt(np.linalg.solve(np.vstack([F, M]), np.r_[M_ * G_ * D_TILT, 0, 0, 0])) / (2 * np.pi)
    an = analyze(F, M, D_TILT, mass=M_, gravity=G_)
    np.testing.assert_allclose(an.hover_rates_hz, tilt, rtol=1e-9)
    assert np.all(tilt[[0, 3]] < level[[0, 3]]) and np.all(tilt[[1, 2, 4, 5]] > level[[1, 2, 4, 5]])
    assert tilt.min() < 60.0  # the claim does not hold


def test_assumption1_for_quadrotors():
    # standard quadrotor, alternating spins and drag: Assumption 1 holds (yaw from drag, roll/pitch from arms)
    F, M = quadrotor([1, -1, 1, -1])
    assert np.linalg.matrix_rank(M @ scipy.linalg.null_space(F)) == 3
    an = analyze(F, M, mass=M_, gravity=G_)
    np.testing.assert_allclose(an.d_star, [0, 0, 1], atol=1e-12)
    np.testing.assert_allclose(an.hover_u, np.full(4, M_ * G_ / 4e-5), rtol=1e-9)
    # co-rotating propellers or no drag torque: no yaw authority, rank(M F_bar) = 2
    for F, M in (quadrotor([1, 1, 1, 1]), quadrotor([1, -1, 1, -1], c_tau=0.0)):
        assert np.linalg.matrix_rank(M @ scipy.linalg.null_space(F)) == 2
        with pytest.raises(AssumptionError, match=r"rank\(M F_bar\) = 2 < 3"):
            analyze(F, M)
    # Corollary 1: never with 3 rotors, however tilted
    pos, axes = star_geometry(0.3, np.radians([20, -20, 20]), np.radians(15), n=3)
    F, M = map(np.asarray, allocation_matrices(pos, axes, 1e-5, 1e-7, [1, -1, 1]))
    with pytest.raises(AssumptionError, match="Assumption 1 fails"):
        analyze(F, M)


def test_tilted_direction_needs_tilted_rotors():
    # parallel axes: Im(F M_bar) = span(e3) so a tilted hover direction is not a zero-moment direction
    pos, axes = star_geometry(0.5, 0.0, 0.0)
    F, M = map(np.asarray, allocation_matrices(pos, axes, 1e-5, 1e-7, SIGMA6))
    assert analyze(F, M).zero_moment_dim == 1
    with pytest.raises(AssumptionError, match="not a zero-moment direction"):
        analyze(F, M, D_TILT)


def _setup(k_q=0.0, d=D_TILT, omega_dd="exact"):
    pos, axes, F, M = hexarotor()
    an = analyze(F, M, d, mass=M_, gravity=G_)
    cp = controller_params(an, mass=M_, inertia=J_, gains=GAINS)
    pp = nominal_params(positions=pos, axes=axes, c_f=1e-5, c_tau_plus=1e-7, sigma=SIGMA6, mass=M_, inertia=J_)
    ref = {"p": jnp.array([1.0, 1.0, 1.0]), "d": jnp.asarray(d), "q_r": quat_from_rpy(np.pi / 18, 0, np.pi / 4),
           "k_q": jnp.asarray(k_q)}
    return ZeroMomentController(omega_dd=omega_dd), cp, pp, ref


def _state(rng, q_equal=False):
    q = quat_from_rpy(*rng.uniform(-0.4, 0.4, 3))
    q_d = q if q_equal else quat_from_rpy(*rng.uniform(-0.4, 0.4, 3))
    x = {"p": jnp.asarray(rng.uniform(-0.5, 0.5, 3)), "q": q,
         "v": jnp.asarray(rng.uniform(-0.5, 0.5, 3)), "w": jnp.asarray(rng.uniform(-0.5, 0.5, 3)),
         "rotor": jnp.zeros(6)}
    return x, q_d, jnp.asarray(M_ * G_ * rng.uniform(0.7, 1.3))


@pytest.mark.parametrize("remark3", ["qd", "q"])
def test_exact_omega_dd_equals_finite_difference_along_closed_loop(remark3):
    ctrl, cp, pp, ref = _setup(k_q=1.0)
    ctrl = ZeroMomentController(remark3=remark3)
    rhs = ideal_closed_loop_rhs(ctrl, cp, pp, ref)
    h, n = 1e-3, 800
    z0 = _state(np.random.default_rng(0))

    def step(z, _):
        x, q_d, f = z
        w_d = ctrl.omega_d(cp, x["p"], x["v"], x["q"], q_d, f, ref)
        w_dd = ctrl.omega_dd_exact(cp, x["p"], x["v"], x["q"], x["w"], q_d, f, ref)
        w_b1 = ctrl.omega_dd_box1(cp, x["p"], x["v"], x["q"], q_d, f, ref)
        return rk4_step(rhs, z, h), (w_d, w_dd, w_b1)

    _, (wd, wdd, wb1) = jax.jit(lambda z: jax.lax.scan(step, z, None, length=n))(z0)
    wd, wdd, wb1 = map(np.asarray, (wd, wdd, wb1))
    fd = (wd[2:] - wd[:-2]) / (2 * h)
    scale = np.abs(wdd).max()
    assert scale > 0.05  # a real transient
    assert np.abs(fd - wdd[1:-1]).max() < 1e-4 * scale
    if remark3 == "qd":
        # Box 1 is not the derivative off q = q_d (and lacks the Remark 3 term): the test can tell them apart
        assert np.abs(fd - wb1[1:-1]).max() > 1e-2 * scale


def test_box1_equals_exact_only_on_q_equal_qd():
    ctrl, cp, _, ref = _setup(k_q=0.0)
    rng = np.random.default_rng(1)
    both = jax.jit(lambda x, q_d, f: (ctrl.omega_dd_exact(cp, x["p"], x["v"], x["q"], x["w"], q_d, f, ref),
                                      ctrl.omega_dd_box1(cp, x["p"], x["v"], x["q"], q_d, f, ref)))
    for q_equal in (True, False, True, False):
        ex, b1 = map(np.asarray, both(*_state(rng, q_equal)))
        if q_equal:
            np.testing.assert_allclose(b1, ex, rtol=1e-9, atol=1e-12)
        else:
            assert np.linalg.norm(b1 - ex) > 1e-3 * np.linalg.norm(ex)


def _linearization(omega_dd):
    ctrl, cp, pp, ref = _setup(omega_dd=omega_dd)
    q = quat_from_rpy(np.pi / 18, 0.0, 0.0)
    x = {"p": ref["p"], "q": q, "v": jnp.zeros(3), "w": jnp.zeros(3), "rotor": jnp.zeros(6)}
    z0 = (x, q, jnp.asarray(M_ * G_))
    rhs = ideal_closed_loop_rhs(ctrl, cp, pp, ref)
    xd, qd_dot, f_dot = rhs(z0)  # the tilted hover is an equilibrium
    for k in ("p", "q", "v", "w"):
        np.testing.assert_allclose(xd[k], 0, atol=1e-9)
    np.testing.assert_allclose(qd_dot, 0, atol=1e-12)
    assert abs(float(f_dot)) < 1e-9
    flat, unravel = ravel_pytree(z0)
    A = np.asarray(jax.jit(jax.jacfwd(lambda zf: ravel_pytree(rhs(unravel(zf)))[0]))(flat))
    return np.linalg.eigvals(A)


def test_linearized_closed_loop_exact_is_stable_box1_is_not():
    ev_exact = _linearization("exact")
    ev_box1 = _linearization("box1")
    assert ev_exact.real.max() < 1e-7  # zeros: quaternion norms, rotation about d*, idle rotor states
    assert np.sum(ev_box1.real > 1e-3) == 2  # two unstable eigenvalues with Box 1 (30)-(35), errors fixed


@dataclass(frozen=True)
class Echo:
    """Inner controller whose command is the measurement it was handed."""

    def init(self, params, y0, ref0):
        return jnp.zeros(())

    def step(self, params, state, y, ref, t):
        return state, y


def test_delay_and_sample_and_hold():
    D, S = 6, 5
    wrap = DelayedSampledFeedback(Echo(), delay_steps=D, sample_every=S)
    ys = [{"p": jnp.full(3, float(k)), "v": jnp.full(3, 10.0 + k), "q": jnp.full(4, 20.0 + k),
           "w": jnp.full(3, 30.0 + k)} for k in range(40)]
    st = wrap.init(None, ys[0], None)
    for k in range(40):
        st, cmd = wrap.step(None, st, ys[k], None, 0.0)
        delayed = max(k - D, 0)
        sampled = max((k // S) * S - D, 0)  # last sampling instant k' <= k, its measurement D steps old
        assert float(cmd["w"][0]) == 30.0 + delayed
        assert float(cmd["p"][0]) == sampled and float(cmd["v"][0]) == 10.0 + sampled
        assert float(cmd["q"][0]) == 20.0 + sampled
