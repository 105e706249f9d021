"""Fritsch's thrust-direction tracker against independent facts: the rigid-body plant and the chain rule (for
(8), (10), (11)), the energy law (24), scipy root finding for (29), forward-mode linearization of the physical
closed loop for (45), (48), (49), and finite differences / closed forms for the references."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.optimize

import mcdesign  # noqa: F401  (float64)
from mcdesign.quadrotor import controller as td
from mcdesign.quadrotor.plant import QuadrotorAttitude, QuadrotorParams
from mcdesign.quadrotor.schema import Parameters
from mcdesign.rotations import skew as hat

CP = Parameters().gains()  # the packaged parameter set
PLANT = QuadrotorAttitude()
# a matched but non-diagonal inertia (distinct eigenvalues, no symmetry to hide errors)
J_FULL = np.array([[0.0075, 0.0004, -0.0002], [0.0004, 0.0082, 0.0003], [-0.0002, 0.0003, 0.013]])


def cp_with(J=None, **kw):
    p = CP if J is None else CP._replace(J_hat=jnp.asarray(J))
    return p._replace(**{k: jnp.asarray(float(v)) for k, v in kw.items()})


def align(v, top=True):
    """A smooth rotation taking e_z to v (Rodrigues about e_z x v; near -e_z through a flip), test-local."""
    if top:
        C = hat(jnp.array([-v[1], v[0], 0.0]))
        return jnp.eye(3) + C + C @ C / (1.0 + v[2])
    F = jnp.diag(jnp.array([1.0, -1.0, -1.0]))
    C = hat(jnp.array([v[1], -v[0], 0.0]))
    return (jnp.eye(3) + C + C @ C / (1.0 - v[2])) @ F


def physical_error_field(p, J, tau_dist, ref, t0, integral=True, k_fn=None, top=True):
    """d/dt of (z_dB, Omega, omega_tilde) from the plant (6)-(7) under the torque (10), by the chain rule only:
    z_dB = R z_dI, omega_tilde = omega - R (z_dI x z_dot_dI); the reference's time derivative by jax.jvp."""
    pp = QuadrotorParams(J=jnp.asarray(J), tau_dist=jnp.asarray(tau_dist))
    r = ref(t0)
    zxzd = lambda t: jnp.cross(ref(t)["z"], ref(t)["zd"])  # noqa: E731
    zxzd0, zxzd_dot = jax.jvp(zxzd, (jnp.asarray(t0),), (jnp.ones(()),))

    def f(zdB, Omega, wt):
        R = align(zdB, top) @ align(r["z"]).T
        w = wt + R @ zxzd0
        out = td.control_law(R, w, Omega, r, p, integral, k_fn)
        dx = PLANT.dynamics(pp, {"R": R, "w": w}, out["tau"])
        zdB_dot = dx["R"] @ r["z"] + R @ r["zd"]
        wt_dot = dx["w"] - (dx["R"] @ zxzd0 + R @ zxzd_dot)
        return zdB_dot, (wt[2] if integral else jnp.zeros(())), wt_dot, out

    return f


def random_states(key, n, phi_range=(0.0, math.pi), rate=4.0):
    k1, k2, k3, k4 = jax.random.split(key, 4)
    phi = jax.random.uniform(k1, (n,), minval=phi_range[0], maxval=phi_range[1])
    beta = jax.random.uniform(k2, (n,), maxval=2 * math.pi)
    zdB = jnp.stack([jnp.sin(phi) * jnp.cos(beta), jnp.sin(phi) * jnp.sin(beta), jnp.cos(phi)], 1)
    wt = rate * jax.random.normal(k3, (n, 3))
    Om = jax.random.uniform(k4, (n,), minval=-1.5, maxval=1.5)
    return zdB, Om, wt


# ------------------------------------------------------------------------------------------------ references


def test_cone_derivatives_match_closed_form():
    ref = td.Cone(half_angle_deg=25.0, rate=2.5, phase=0.3, axis=(0.2, -0.1, 1.0))
    a = np.array(ref.axis) / np.linalg.norm(ref.axis)
    al = math.radians(25.0)
    for t in (0.0, 0.4, 1.7):
        r = jax.tree.map(np.asarray, ref(t))
        assert abs(r["z"] @ a - math.cos(al)) < 1e-14
        assert abs(np.linalg.norm(r["zd"]) - math.sin(al) * 2.5) < 1e-13
        np.testing.assert_allclose(r["zdd"], -2.5**2 * (r["z"] - math.cos(al) * a), atol=1e-12)


def test_lissajous_derivatives_match_finite_differences():
    ref = td.Lissajous()
    z = lambda t: np.asarray(ref.direction(jnp.asarray(t)))  # noqa: E731
    h = 1e-4
    for t in (0.1, 0.9, 2.3):
        r = jax.tree.map(np.asarray, ref(t))
        np.testing.assert_allclose(r["zd"], (z(t + h) - z(t - h)) / (2 * h), atol=1e-7)
        np.testing.assert_allclose(r["zdd"], (z(t + h) - 2 * z(t) + z(t - h)) / h**2, atol=1e-5)
        assert abs(r["z"] @ r["zd"]) < 1e-14  # unit vector: z . z_dot = 0, z . z_ddot = -|z_dot|^2
        assert abs(r["z"] @ r["zdd"] + r["zd"] @ r["zd"]) < 1e-12


# --------------------------------------------------------------------------------- (8), (10), (11) for any k


def _check_11(k_fn, ks):
    ref, tz = td.Lissajous(), 0.03
    zdB, Om, wt = random_states(jax.random.PRNGKey(1), 16, phi_range=(0.0, 2.8))

    @jax.jit
    def run(p):
        f = physical_error_field(p, J_FULL, (0.0, 0.0, tz), ref, 0.8, k_fn=k_fn)
        zd_dot, Om_dot, wt_dot, out = jax.vmap(f)(zdB, Om, wt)
        mine = jax.vmap(lambda z, O, w, tt, kk: td.error_dynamics(z, O, w, tt, tz, J_FULL, kk))(
            zdB, Om, wt, out["tau_tilde"], out["k"])
        return zd_dot, Om_dot, wt_dot, out, mine

    for k in ks:
        zd_dot, Om_dot, wt_dot, out, mine = run(cp_with(J_FULL, k=k))
        kk = np.asarray(out["k"])
        rhs = (kk[:, None] - 1.0) * np.cross(wt, wt @ J_FULL.T) + np.asarray(out["tau_tilde"]) + np.array([0, 0, tz])
        np.testing.assert_allclose(np.asarray(wt_dot) @ J_FULL.T, rhs, atol=1e-11)  # (11)
        np.testing.assert_allclose(zd_dot, -np.cross(wt, zdB), atol=1e-12)  # (8)
        np.testing.assert_allclose(Om_dot, wt[:, 2], atol=0)  # (14)
        np.testing.assert_allclose(mine[2], wt_dot, atol=1e-9)


def test_input_transformation_10_gives_error_dynamics_11_for_constant_k():
    _check_11(None, (0.0, 1.0, 2.5))


def test_input_transformation_10_gives_error_dynamics_11_for_state_dependent_k():
    _check_11(lambda z, O, w: 1.0 + z[2] ** 2 + 0.1 * (w @ w), (0.0,))


def test_set_point_with_k0_applies_tau_tilde():
    p = cp_with(k=0.0)
    zdB, Om, wt = random_states(jax.random.PRNGKey(2), 8)
    R = jax.vmap(lambda z: jnp.where(z[2] > -0.5, align(z), align(z, False)))(zdB)
    ref = td.SetPoint()(0.0)
    out = jax.jit(jax.vmap(lambda R, w, O: td.control_law(R, w, O, ref, p)))(R, wt, Om)
    np.testing.assert_allclose(out["tau"], out["tau_tilde"], atol=1e-15)


# ------------------------------------------------------------------------------ energy law (24), bounds (12)


def test_energy_rate_equals_minus_damping_power_everywhere():
    """dV/dt along the physical closed loop (chain rule through V) equals -omega~' D omega~ <= 0, any k."""
    p = cp_with(J_FULL, k=0.3)
    tz = 0.03
    f = physical_error_field(p, J_FULL, (0.0, 0.0, tz), td.Cone(), 0.5)
    zdB, Om, wt = random_states(jax.random.PRNGKey(3), 400, phi_range=(1e-3, math.pi - 1e-3), rate=6.0)

    def vdot(z, O, w):
        dz, dO, dw, out = f(z, O, w)
        _, Vd = jax.jvp(lambda a, b, c: td.energy(a, b, c, J_FULL, tz, p), (z, O, w), (dz, dO, dw))
        return Vd, -(w @ out["D"] @ w), jnp.linalg.eigvalsh(0.5 * (out["D"] + out["D"].T)).min()

    Vd, Pd, dmin = (np.asarray(a) for a in jax.jit(jax.vmap(vdot))(zdB, Om, wt))
    scale = np.maximum(1.0, np.abs(Pd))
    assert np.max(np.abs(Vd - Pd) / scale) < 1e-9
    assert np.all(Pd <= 1e-15) and np.all(dmin >= -1e-12)  # D >= 0 (27)


def test_saturation_gain_29_is_the_root_scipy_finds_and_bound_12_holds():
    p = cp_with()
    zdB, Om, wt = random_states(jax.random.PRNGKey(4), 300, rate=30.0)
    out = jax.tree.map(np.asarray, jax.jit(jax.vmap(lambda z, O, w: td.tilde_torque(z, O, w, p)))(zdB, Om, wt))
    tb = float(p.tau_xy)
    n_sat = 0
    for i in range(len(Om)):
        T, D = out["T"][i, :2], out["D"][i, :2, :2] / out["kappa_xy"][i]
        a = D @ np.asarray(wt[i, :2])
        g = lambda kap: np.linalg.norm(T - kap * a) - tb  # noqa: E731
        if g(1.0) > 0:
            n_sat += 1
            assert abs(scipy.optimize.brentq(g, 0.0, 1.0, xtol=1e-15) - out["kappa_xy"][i]) < 1e-10
        else:
            assert out["kappa_xy"][i] == 1.0
    assert n_sat > 50  # the draw really exercises the saturation
    assert np.all(np.linalg.norm(out["tau_tilde"][:, :2], axis=1) <= tb * (1 + 1e-12))
    assert np.all(np.abs(out["tau_tilde"][:, 2]) <= float(p.tau_z) * (1 + 1e-12))


# ------------------------------------------------------------------------- damping strategy (32)-(37), (1)-(3)


def _state(phi, phidot, w_perp=0.0, wz=0.0, beta=0.7):
    zdB = jnp.array([math.sin(phi) * math.cos(beta), math.sin(phi) * math.sin(beta), math.cos(phi)])
    e_phi = jnp.array([-math.sin(beta), math.cos(beta), 0.0])
    e_perp = jnp.array([math.cos(beta), math.sin(beta), 0.0])
    return zdB, -phidot * e_phi + w_perp * e_perp + wz * jnp.array([0.0, 0.0, 1.0]), e_phi


def test_bang_bang_regions_use_the_full_torque_bound():
    p = cp_with()
    tb, c, pl = float(p.tau_xy), float(p.c_phi), float(p.phi_l)
    law = jax.jit(lambda z, w: td.tilde_torque(z, 0.0, w, p)["tau_tilde"])
    for phi in (0.6, 1.5, 2.5):  # inside [phi_l + dphi, phi_u - dphi]
        s = float(td.switching_curve(phi, p))
        # phi growing: accelerate back with the full bound (ramped below v_phi); below s: brake with the full
        # bound; between r*s and 0: no damping, the spring alone (the set E_2 of (53))
        T, vp = c * math.sin(pl), float(p.v_phi)
        cases = [(1.3, tb), (0.5 * vp, T + (tb - T) * 0.5), (1.2 * s, -tb), (0.5 * float(p.r_phi) * s, T)]
        for phidot, expect in cases:
            zdB, wt, e_phi = _state(phi, phidot)
            tau = np.asarray(law(zdB, wt))
            np.testing.assert_allclose(tau, expect * np.asarray(e_phi), atol=1e-12)


def test_switching_curve_is_the_max_deceleration_trajectory():
    p = cp_with()
    assert float(td.switching_curve(p.phi_l, p)) == pytest.approx(-float(p.v_max), rel=1e-14)
    # phase-plane trajectory of J1 phi_ddot = tau_xy: d(phidot^2 / 2)/dphi = tau_xy / J1
    g = jax.jit(jax.vmap(jax.grad(lambda f: 0.5 * td.switching_curve(f, p) ** 2)))(jnp.linspace(0.3, 3.1, 7))
    np.testing.assert_allclose(g, float(p.tau_xy / p.J1_hat), rtol=1e-12)


def test_spring_torque_is_the_gradient_of_E_phi():
    p = cp_with()
    phis = jnp.linspace(0.01, math.pi - 0.01, 97)
    z = lambda f: jnp.array([jnp.sin(f) * 0.6, jnp.sin(f) * 0.8, jnp.cos(f)])  # noqa: E731
    dE = jax.jit(jax.vmap(jax.grad(lambda f: td.E_phi(z(f), p))))(phis)
    lam = td.Lambda(phis, p.phi_l, p.phi_u)
    np.testing.assert_allclose(dE, float(p.c_phi) * np.asarray(lam), atol=1e-12)
    T = jax.jit(jax.vmap(lambda f: jnp.linalg.norm(td.tilde_torque(z(f), 0.0, jnp.zeros(3), p)["T"][:2])))(phis)
    np.testing.assert_allclose(T, float(p.c_phi) * np.asarray(lam), atol=1e-12)


def test_torque_is_continuous_across_every_region_boundary():
    """The interpolations (2), (3), (35) make tau_tilde continuous: no jump at any switching surface."""
    p = cp_with(Omega_bar=1.0)
    pl, pu, dp = (float(getattr(p, k)) for k in ("phi_l", "phi_u", "dphi"))
    f = jax.jit(lambda z, w: td.tilde_torque(z, 0.2, w, p)["tau_tilde"])
    eps = 1e-9
    checks = []
    for phi_b in (pl, pl + dp, pu - dp, pu):
        for phidot in (2.0, 0.1, -0.05, -3.0, -8.0):
            a = f(*_state(phi_b - eps, phidot, 0.4, 0.3)[:2])
            b = f(*_state(phi_b + eps, phidot, 0.4, 0.3)[:2])
            checks.append(float(jnp.abs(a - b).max()))
    phi = 1.4
    s = float(td.switching_curve(phi, p))
    for pd_b in (s, float(p.r_phi) * s, 0.0, float(p.v_phi)):
        a = f(*_state(phi, pd_b - eps, 0.4, 0.3)[:2])
        b = f(*_state(phi, pd_b + eps, 0.4, 0.3)[:2])
        checks.append(float(jnp.abs(a - b).max()))
    assert max(checks) < 1e-6  # a jump of the size of the damping terms would be ~0.1-1 N m


# ---------------------------------------------------------------------------------- linearizations (45)-(49)


def _jac(p, J, tau_dist, ref, t0, integral, top):
    f = physical_error_field(p, J, tau_dist, ref, t0, integral, top=top)
    sgn = 1.0 if top else -1.0

    def local(x):  # (z_dBy, -z_dBx) near w_d; (-z_dBy, z_dBx) near w_u
        x1, x2 = x[0], x[1]
        zdB = jnp.array([-sgn * x2, sgn * x1, sgn * jnp.sqrt(1 - x1**2 - x2**2)])
        Om, wt = (x[2], x[3:]) if integral else (jnp.zeros(()), x[2:])
        dz, dO, dw, _ = f(zdB, Om, wt)
        head = jnp.array([sgn * dz[1], -sgn * dz[0]])
        return jnp.concatenate([head, dO[None], dw]) if integral else jnp.concatenate([head, dw])

    tz = tau_dist[2]
    x0 = jnp.array([0.0, 0.0, tz / float(p.c_Omega), 0.0, 0.0, 0.0]) if integral else jnp.zeros(5)
    return np.asarray(jax.jit(jax.jacfwd(local))(x0))


def _same_eigs(A, B):
    a, b = np.sort_complex(np.linalg.eigvals(A)), np.sort_complex(np.linalg.eigvals(B))
    assert np.max(np.abs(a - b)) < 1e-8 * max(1.0, np.abs(a).max())


@pytest.mark.parametrize("integral", [True, False])
def test_linearizations_45_49_match_jacfwd_of_the_tracking_closed_loop(integral):
    p = cp_with(J_FULL, k=0.7)
    tau = (0.0, 0.0, 0.025) if integral else (0.0, 0.0, 0.0)  # no integral: undisturbed, as the paper assumes
    ref = td.Cone(half_angle_deg=35.0, rate=2.0)
    Ad_num = _jac(p, J_FULL, tau, ref, 0.6, integral, True)
    Au_num = _jac(p, J_FULL, tau, ref, 0.6, integral, False)
    Ad = td.linearization_desired(p, J_FULL, tau[2], integral)
    Au = td.linearization_undesired(p, J_FULL, tau[2], integral)
    np.testing.assert_allclose(Ad_num, Ad, atol=1e-9 * np.abs(Ad).max())
    np.testing.assert_allclose(Au_num, Au, atol=1e-9 * np.abs(Au).max())
    _same_eigs(Ad_num, Ad)
    _same_eigs(Au_num, Au)
    ed, eu = np.linalg.eigvals(Ad_num), np.linalg.eigvals(Au_num)
    assert ed.real.max() < 0  # w_d locally exponentially stable
    # w_u hyperbolic; unstable count = number of negative eigenvalues of C_u (inertia of the quadratic
    # eigenproblem with B > 0, the argument of (51)): the two -c_phi sin(phi_l)/sin(phi_u) entries
    assert np.abs(eu.real).min() > 1e-3 * np.abs(eu).max()
    assert int(np.sum(eu.real > 0)) == 2
    assert int(np.sum(eu.real < 0)) == (4 if integral else 3)


def test_A0_48_has_the_eigenvalues_of_the_reduced_matrix_plus_zero():
    p = cp_with(J_FULL)
    A0 = td.linearization_A0(p, J_FULL)
    Abar = _jac(p, J_FULL, (0.0, 0.0, 0.0), td.Lissajous(), 1.1, False, True)
    e0 = np.sort_complex(np.linalg.eigvals(A0))
    ebar = np.sort_complex(np.concatenate([np.linalg.eigvals(Abar), [0.0]]))
    assert np.max(np.abs(e0 - ebar)) < 1e-8 * np.abs(e0).max()
    assert np.sum(np.abs(e0) < 1e-9) == 1  # exactly one zero eigenvalue
