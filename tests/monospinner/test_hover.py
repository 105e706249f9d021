"""Hover solution (11)-(12) and equilibrium (13)-(14), (25)-(27).

Checks against an independent numpy statement of (11)-(12) (written here from the paper and the data file's
sign convention), scipy's root finder, finite differences, and a Python loop over the same jitted function.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.optimize

from mcdesign.monospinner.hover import HOVER_REASONS, equilibrium, hover_residual, solve_hover

pytestmark = pytest.mark.numerics

# ----------------------------------------------------------------------------------------------------------
# An independent statement of (11)-(12) in numpy
# ----------------------------------------------------------------------------------------------------------


def np_vehicle(p):
    return {k: np.asarray(v, float) for k, v in p._asdict().items()}


def np_hover_residual(w, v):
    """(12) with (11): omega x (I_B omega + I_P omega_PE) - (r_P x n_P f + n_P kappa f - |omega| K_d omega), where
    f = m g |omega| / (n_P . omega) and n_P . omega_PE = -sqrt(f / kappa_f) (f = kappa_f (Omega - n_P.omega)^2)."""
    n = v["n_P_B"]
    with np.errstate(invalid="ignore", divide="ignore"):  # random solver starts may have n_P . omega <= 0
        f = v["mass"] * v["gravity"] * np.linalg.norm(w) / (n @ w)
        h = v["inertia_B"] @ w - v["propeller_inertia"] * np.sqrt(f / v["thrust_coefficient"]) * n
    torque = np.cross(v["r_P_B"], n) * f + n * v["torque_to_thrust"] * f - np.linalg.norm(w) * v["drag_B"] * w
    return np.cross(w, h) - torque


def np_check_solution(w, Omega, f, v, tol=1e-9):
    """The returned (omega, Omega, f) solve (3)-(7), (11), (12) (residual relative to the torque scale)."""
    n = v["n_P_B"]
    scale = v["mass"] * v["gravity"] * (np.linalg.norm(v["r_P_B"]) + v["torque_to_thrust"])
    assert np.linalg.norm(np_hover_residual(w, v)) < tol * scale
    assert f * (n @ w) / np.linalg.norm(w) == pytest.approx(v["mass"] * v["gravity"], rel=1e-10)  # (10)
    assert v["thrust_coefficient"] * (Omega - n @ w) ** 2 == pytest.approx(f, rel=1e-10)  # (5), our reading
    assert Omega - n @ w > 0  # the propeller turns the thrust-producing way


def _hover_and_equilibrium(p):
    h = solve_hover(p)
    return h, equilibrium(p, h)


# One jitted single-vehicle function for the module (the loop of the vmap test, the flags, the differences).
single = jax.jit(_hover_and_equilibrium)


# ----------------------------------------------------------------------------------------------------------
# The paper vehicle
# ----------------------------------------------------------------------------------------------------------


def test_paper_vehicle_config_equals_data_file(paper_params, paper_vehicle_from_data):
    for a, b in zip(jax.tree.leaves(paper_params), jax.tree.leaves(paper_vehicle_from_data)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
        assert np.asarray(a).dtype == np.float64


def test_paper_hover_solves_eqs_11_12(paper_design, paper_params, published):
    h = paper_design.hover
    assert bool(h.ok) and int(h.code) == 0 and HOVER_REASONS[0] == ""
    v = np_vehicle(paper_params)
    np_check_solution(np.asarray(h.omega_BE_B), float(h.Omega), float(h.f), v)
    np.testing.assert_allclose(np.asarray(h.omega_BE_B), published["hover_body_rates_eq60"], atol=0.01)
    assert abs(float(h.f) - published["hover_thrust_eq61"]) < 0.005
    # scipy from the published rounded rates lands on the same root
    w = scipy.optimize.fsolve(np_hover_residual, published["hover_body_rates_eq60"], args=(v,), xtol=1e-13)
    np.testing.assert_allclose(np.asarray(h.omega_BE_B), w, rtol=1e-9)


def test_paper_equilibrium(paper_design, paper_params):
    """(13)-(14), (25)-(27) from the hover solution, checked by the defining properties."""
    h, eq = paper_design.hover, paper_design.eq
    R = np.asarray(eq.R_CB)
    n_a, n_P = np.asarray(h.n_a_B), np.asarray(paper_params.n_P_B)
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-13)
    assert np.linalg.det(R) == pytest.approx(1.0, abs=1e-13)
    np.testing.assert_allclose(R @ n_a, [0, 0, 1], atol=1e-13)  # (13)
    n_C = R @ n_P
    assert abs(n_C[1]) < 1e-13 and n_C[0] < 0  # (14), n_P,x^C < 0
    w, f, m = float(h.omega), float(h.f), float(paper_params.mass)
    np.testing.assert_allclose(np.asarray(eq.x), [-f * n_C[0] / (w**2 * m), 0, 0, 0, -f * n_C[0] / (w * m), 0,
                                                  0, 0, 0, 0, 0, w], rtol=1e-12, atol=1e-15)  # (27)
    # (24): the equilibrium velocity balances the thrust and gravity in the rotating C frame
    v = np.asarray(eq.v_C)
    acc = n_C * f / m + np.array([0, 0, -9.81]) - np.cross([0, 0, w], v)
    np.testing.assert_allclose(acc, 0, atol=1e-12)
    assert float(eq.s_C[0]) == pytest.approx(0.00418, abs=5e-6)


def test_second_hover_branch_near_15_5_N_is_not_returned(paper_params):
    """The paper vehicle has a second, unstable hover solution at about 15.5 N. Newton (scipy's hybrid method on
    the independent residual) started near it finds it; the package's residual vanishes there too; and
    solve_hover still returns the 2.12 N one, even when handed the high root as an extra start and allowed the
    thrust (max_thrust raised above 15.5 N)."""
    v = np_vehicle(paper_params)
    w_hi, info, ier, msg = scipy.optimize.fsolve(np_hover_residual, [-12.0, -190.0, 27.0], args=(v,), xtol=1e-13,
                                                  full_output=True)
    assert ier == 1, msg
    f_hi = v["mass"] * v["gravity"] * np.linalg.norm(w_hi) / w_hi[2]
    assert round(f_hi, 1) == 15.5
    assert np.linalg.norm(np.asarray(hover_residual(jnp.asarray(w_hi), paper_params))) < 1e-10
    p_big = paper_params._replace(max_thrust=jnp.asarray(20.0))
    h = jax.jit(lambda p, g: solve_hover(p, omega_guess=g))(p_big, jnp.asarray(w_hi))
    assert bool(h.ok)
    assert float(h.f) == pytest.approx(2.1193, abs=1e-3)
    h2 = single(p_big)[0]
    assert float(h2.f) == pytest.approx(float(h.f), rel=1e-12)


def test_no_hover_flags(paper_params, paper_design):
    solve = lambda p: single(p)[0]  # noqa: E731
    h = solve(paper_params._replace(max_thrust=jnp.asarray(1.0)))
    assert not bool(h.ok) and int(h.code) == 3 and "max_thrust" in HOVER_REASONS[int(h.code)]
    # the candidate is still the physical root (the thrust is just too large)
    assert float(h.f) == pytest.approx(float(paper_design.hover.f), rel=1e-10)
    h = solve(paper_params._replace(mass=jnp.asarray(2.0)))
    assert not bool(h.ok) and int(h.code) == 3
    h = solve(paper_params._replace(drag_B=jnp.asarray([np.nan, 7e-5, 7e-5])))
    assert not bool(h.ok) and int(h.code) == 4
    # no airframe drag: nothing balances the propeller torque kappa f about the spin axis, so (12) has no
    # solution (scipy from 40 random starts finds none either) and Newton must say so, not return a root
    p0 = paper_params._replace(drag_B=jnp.zeros(3))
    h = solve(p0)
    assert not bool(h.ok) and int(h.code) == 1 and "converge" in HOVER_REASONS[1]
    v, rng = np_vehicle(p0), np.random.default_rng(0)
    for _ in range(40):
        w0 = rng.normal(size=3) * rng.choice([5, 20, 60, 150])
        w0[2] = abs(w0[2]) + 0.1
        w, _, ier, _ = scipy.optimize.fsolve(np_hover_residual, w0, args=(v,), full_output=True, xtol=1e-13)
        assert not (ier == 1 and w[2] > 0 and np.linalg.norm(np_hover_residual(w, v)) < 1e-10), w


# ----------------------------------------------------------------------------------------------------------
# Batches: vmap over 1000 perturbed vehicles == a loop of the same jitted single-vehicle function
# ----------------------------------------------------------------------------------------------------------

N_BATCH, N_LOOP = 1000, 50


def perturbed_batch(p, n, seed=0):
    """n vehicles around p: mass, inertia (symmetric, stays positive definite), r_P, drag, kappa +-10 % (numpy)."""
    rng = np.random.default_rng(seed)
    u = lambda *shape: rng.uniform(-1, 1, size=(n,) + shape)  # noqa: E731
    I0 = np.asarray(p.inertia_B)
    dI = u(3, 3) * 0.05 * np.sqrt(np.outer(np.diag(I0), np.diag(I0)))
    inertia = I0 + 0.5 * (dI + np.swapaxes(dI, 1, 2))
    rep = lambda a: np.broadcast_to(np.asarray(a), (n,) + np.shape(a)).copy()  # noqa: E731
    batch = p._replace(
        mass=rep(p.mass) * (1 + 0.1 * u()),
        inertia_B=inertia,
        r_P_B=rep(p.r_P_B) * (1 + 0.1 * u(3)),
        drag_B=rep(p.drag_B) * (1 + 0.1 * u(3)),
        torque_to_thrust=rep(p.torque_to_thrust) * (1 + 0.1 * u()),
        n_P_B=rep(p.n_P_B), thrust_coefficient=rep(p.thrust_coefficient),
        propeller_inertia=rep(p.propeller_inertia), motor_time_constant=rep(p.motor_time_constant),
        max_thrust=rep(p.max_thrust), gravity=rep(p.gravity))
    assert np.all(np.linalg.eigvalsh(batch.inertia_B)[:, 0] > 0)
    return jax.tree.map(lambda a: jnp.asarray(a, jnp.float64), batch)


@pytest.fixture(scope="module")
def batch_and_solutions(paper_params):
    batch = perturbed_batch(paper_params, N_BATCH)
    hb, eqb = jax.jit(jax.vmap(_hover_and_equilibrium))(batch)
    return batch, hb, eqb


def test_vmap_equals_loop(batch_and_solutions):
    batch, hb, eqb = batch_and_solutions
    assert hb.f.shape == (N_BATCH,) and hb.f.dtype == jnp.float64 and hb.omega_BE_B.dtype == jnp.float64
    idx = np.random.default_rng(1).choice(N_BATCH, N_LOOP, replace=False)
    for i in idx:
        h, eq = single(jax.tree.map(lambda a: a[i], batch))
        assert bool(h.ok) == bool(hb.ok[i]) and int(h.code) == int(hb.code[i])
        np.testing.assert_allclose(np.asarray(h.omega_BE_B), np.asarray(hb.omega_BE_B[i]), rtol=1e-11, atol=1e-11)
        np.testing.assert_allclose(float(h.f), float(hb.f[i]), rtol=1e-11)
        np.testing.assert_allclose(float(h.Omega), float(hb.Omega[i]), rtol=1e-11)
        np.testing.assert_allclose(np.asarray(eq.R_CB), np.asarray(eqb.R_CB[i]), atol=1e-11)


def test_batch_solutions_are_solutions(batch_and_solutions):
    """Every lane flagged ok solves the independent (11)-(12), has a proper C frame, and the flags are honest."""
    batch, hb, eqb = batch_and_solutions
    ok = np.asarray(hb.ok)
    assert ok.mean() > 0.9  # +-10 % perturbations around a 75 %-of-max design: most hover
    for i in np.flatnonzero(ok)[::7]:
        v = np_vehicle(jax.tree.map(lambda a: a[i], batch))
        np_check_solution(np.asarray(hb.omega_BE_B[i]), float(hb.Omega[i]), float(hb.f[i]), v)
    # thrust limit flags: ok <=> f <= max_thrust among the converged lanes
    f, fmax = np.asarray(hb.f), np.asarray(batch.max_thrust)
    conv = np.asarray(hb.code) != 1
    np.testing.assert_array_equal(ok[conv], (f <= fmax)[conv])
    R = np.asarray(eqb.R_CB)[ok]
    np.testing.assert_allclose(R @ np.swapaxes(R, 1, 2), np.broadcast_to(np.eye(3), R.shape), atol=1e-12)
    n_C = np.einsum("bij,bj->bi", R, np.asarray(batch.n_P_B)[ok])
    assert np.all(np.abs(n_C[:, 1]) < 1e-12) and np.all(n_C[:, 0] < 0)
    n_a_C = np.einsum("bij,bj->bi", R, np.asarray(hb.n_a_B)[ok])
    np.testing.assert_allclose(n_a_C, np.broadcast_to([0, 0, 1.0], n_a_C.shape), atol=1e-12)


# ----------------------------------------------------------------------------------------------------------
# Implicit differentiation: jax.grad of the hover thrust == central finite differences
# ----------------------------------------------------------------------------------------------------------


def _direction(p, field, index=None, sym=None):
    d = jax.tree.map(jnp.zeros_like, p)
    leaf = getattr(d, field)
    leaf = leaf.at[index].set(1.0) if index is not None else jnp.ones_like(leaf)
    if sym is not None:
        leaf = leaf.at[sym].set(1.0)
    return d._replace(**{field: leaf})


def _thrust_along_impl(p, t, d):
    """Hover thrust of the vehicle p + t d (d: a direction in parameter space)."""
    return solve_hover(jax.tree.map(lambda a, b: a + t * b, p, d)).f


_thrust_grad = jax.jit(jax.grad(_thrust_along_impl, argnums=1))


@pytest.mark.parametrize("field,index,sym,scale", [
    ("mass", None, None, 0.208),
    ("inertia_B", (2, 2), None, 4e-3),
    ("inertia_B", (0, 1), (1, 0), 1.5e-4),
    ("r_P_B", 0, None, 0.18),
    ("r_P_B", 1, None, 0.034),
    ("drag_B", 2, None, 7e-5),
    ("torque_to_thrust", None, None, 0.0165),
    ("propeller_inertia", None, None, 8.8e-6),
], ids=["mass", "I_zz", "I_xy", "r_Px", "r_Py", "K_zz", "kappa", "I_P"])
def test_grad_of_hover_thrust_matches_central_differences(paper_params, field, index, sym, scale):
    d = _direction(paper_params, field, index, sym)
    g = float(_thrust_grad(paper_params, 0.0, d))
    h = 1e-5 * scale
    at = lambda t: float(single(jax.tree.map(lambda a, b: a + t * b, paper_params, d))[0].f)  # noqa: E731
    fd = (at(h) - at(-h)) / (2 * h)
    assert np.isfinite(g)
    assert g == pytest.approx(fd, rel=1e-5, abs=1e-9 * 2.12 / scale)
