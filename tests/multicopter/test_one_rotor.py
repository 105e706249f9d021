"""The Monospinner as one rotor. Euler's equation (2) and the torque balance (12) are one function of both models
(:func:`mcdesign.monospinner.dynamics.euler_torque`), so for one left-handed rotor the multicopter's angular
acceleration and torque balance are the Monospinner's bit for bit. The multicopter's relaxed hover, A_c/B_c and LQR
gain of the paper vehicle equal those of the ``monospinner`` model to 1e-9 relative (two solvers of the same
equations: the Monospinner's hover solves the three rates of (12) with the thrust eliminated by (11); the
multicopter's solves the KKT system in (n_a, omega, f)). The saturation probability is compared through
``mcdesign analyze`` in test_analyze.py."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mcdesign.monospinner import dynamics as mono
from mcdesign.monospinner.hover import hover_residual
from mcdesign.multicopter import dynamics as multi
from mcdesign.multicopter.hover import torque_balance
from mcdesign.multicopter.vehicle import from_monospinner

OPTIONS = [mono.ModelOptions(), mono.ModelOptions(drag="axis"), mono.ModelOptions(spinup_torque=False)]


def rel(a, b):
    a, b = np.asarray(a, float), np.asarray(b, float)
    return float(np.max(np.abs(a - b)) / max(np.max(np.abs(b)), 1e-300))


def test_hover_equals_the_monospinner_s(one_rotor, published):
    ms, _, h, _ = one_rotor
    assert bool(h.ok) and bool(ms.hover.ok)
    assert rel(h.omega_BE_B, ms.hover.omega_BE_B) < 1e-9
    assert rel(h.f, [ms.hover.f]) < 1e-9
    assert rel(h.Omega, [ms.hover.Omega]) < 1e-9
    assert rel(h.n_a_B, ms.hover.n_a_B) < 1e-9
    np.testing.assert_allclose(np.asarray(h.omega_BE_B), published["hover_body_rates_eq60"], atol=0.006)  # (60)
    np.testing.assert_allclose(float(h.f[0]), published["hover_thrust_eq61"], atol=0.006)  # (61)


def test_linear_model_and_lqr_equal_the_monospinner_s(one_rotor, published):
    ms, _, _, d = one_rotor
    assert rel(d.eq.R_CB, ms.eq.R_CB) < 1e-9
    assert rel(d.eq.x, ms.eq.x) < 1e-9
    assert rel(d.lin.A, ms.lin.A) < 1e-9
    assert rel(d.lin.B[:, 0], ms.lin.B) < 1e-9
    assert rel(d.lin.A_c, ms.lin.A_c) < 1e-9
    assert rel(d.lin.B_c[:, 0], ms.lin.B_c) < 1e-9
    assert rel(d.K[0], ms.K) < 1e-9
    assert bool(d.controllable) == bool(ms.controllable) is True
    assert bool(d.lqr_ok)
    np.testing.assert_allclose(np.asarray(d.lin.A_c), published["A_c_eq56"], atol=0.006)  # (56) to its digits


def _lanes(dtype, n=32):
    rng = np.random.default_rng(7)
    w = rng.normal(size=(n, 3)) * 30.0
    w[:, 2] = np.abs(w[:, 2]) + 1.0  # n_P . omega > 0: the thrust (11) is positive
    return (jnp.asarray(w, dtype), jnp.asarray(rng.uniform(0.1, 5.0, n), dtype),
            jnp.asarray(rng.normal(size=n) * 10.0, dtype))


@pytest.mark.parametrize("dtype", [jnp.float64, jnp.float32])
@pytest.mark.parametrize("opts", OPTIONS, ids=["norm", "axis", "no_spinup"])
def test_euler_equation_and_torque_balance_are_the_monospinner_s(paper_params, dtype, opts):
    """(2) and (12) of one left-handed rotor, evaluated op by op (no compiled program, whose fusions may contract a
    multiply and an add differently in two programs): the multicopter's numbers are the Monospinner's exactly."""
    p = paper_params.astype(dtype)
    q = from_monospinner(p)
    w, f, f_dot = _lanes(dtype)
    with jax.disable_jit():
        a = jax.vmap(lambda w, f, fd: mono.angular_acceleration_B(p, w, f, fd, opts))(w, f, f_dot)
        b = jax.vmap(lambda w, f, fd: multi.angular_acceleration_B(q, w, f[None], fd[None], opts))(w, f, f_dot)
        res = jax.vmap(lambda w: hover_residual(w, p, opts))(w)
        f_11 = p.mass * p.gravity * jnp.linalg.norm(w, axis=1) / (w @ p.n_P_B)  # (11)
        bal = jax.vmap(lambda w, f: torque_balance(q, w, f[None], opts))(w, f_11)
    assert np.all(np.isfinite(np.asarray(a))) and float(jnp.max(jnp.abs(res))) > 1e-3  # not trivially equal
    np.testing.assert_array_equal(np.asarray(b), np.asarray(a))
    np.testing.assert_array_equal(np.asarray(bal), np.asarray(res))
