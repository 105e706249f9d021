"""The Monospinner as one rotor: the multicopter's relaxed hover, A_c/B_c, LQR gain and saturation probability of
the paper vehicle equal those of the ``monospinner`` model to 1e-9 relative (two implementations of the same
physics: the Monospinner's hover solves the three rates of (12) with the thrust eliminated by (11); the
multicopter's solves the KKT system in (n_a, omega, f))."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
import pytest

from mcdesign.monospinner.saturation import saturation as monospinner_saturation
from mcdesign.multicopter.analyze import DESIGN, HOVER, SATURATION
from mcdesign.multicopter.linear import StateLayout
from mcdesign.multicopter.vehicle import from_monospinner
from tests.conftest import PAPER_COSTS, PAPER_LQR

STRESS = {"measurement": [5e-3] * 5 + [5e-2] * 4, "actuator": 0.2}  # noise_stress of mcdesign/data/monospinner.yaml


def rel(a, b):
    a, b = np.asarray(a, float), np.asarray(b, float)
    return float(np.max(np.abs(a - b)) / max(np.max(np.abs(b)), 1e-300))


@pytest.fixture(scope="module")
def both(paper_design):
    p = from_monospinner(paper_design.params)
    h = HOVER(p)
    return paper_design, p, h, DESIGN(p, h, dict(PAPER_COSTS))


def test_hover_equals_the_monospinner_s(both, published):
    ms, _, h, _ = both
    assert bool(h.ok) and bool(ms.hover.ok)
    assert rel(h.omega_BE_B, ms.hover.omega_BE_B) < 1e-9
    assert rel(h.f, [ms.hover.f]) < 1e-9
    assert rel(h.Omega, [ms.hover.Omega]) < 1e-9
    assert rel(h.n_a_B, ms.hover.n_a_B) < 1e-9
    np.testing.assert_allclose(np.asarray(h.omega_BE_B), published["hover_body_rates_eq60"], atol=0.006)  # (60)
    np.testing.assert_allclose(float(h.f[0]), published["hover_thrust_eq61"], atol=0.006)  # (61)


def test_linear_model_and_lqr_equal_the_monospinner_s(both, published):
    ms, _, _, d = both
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


def test_saturation_equals_the_monospinner_s(both):
    ms, p, _, d = both
    meas, act = jnp.asarray(STRESS["measurement"]), STRESS["actuator"]
    ref = monospinner_saturation(ms.hover.f, ms.params.max_thrust, ms.lin.A_c, ms.lin.B_c, 1e-3, PAPER_LQR, meas, act)
    got = SATURATION(StateLayout(1, False), d.hover.f, p.max_thrust, p.active, d.lin.A_c, d.lin.B_c, 1e-3,
                     dict(PAPER_COSTS), meas, act, 0.0, "true")
    assert bool(ref.ok) and bool(got.ok)
    assert rel(got.std_u, [ref.std_u]) < 1e-9
    assert rel(got.log10_p_sat, [ref.log10_p_sat]) < 1e-9
    assert rel(got.log10_p_below_zero, [ref.log10_p_below_zero]) < 1e-9
    assert rel(got.spectral_radius, ref.spectral_radius) < 1e-9
    # one rotor: "any rotor" is that rotor, both bounds are its probability of leaving [0, f_max]
    leave = np.logaddexp(float(ref.log10_p_sat) * np.log(10), float(ref.log10_p_below_zero) * np.log(10)) / np.log(10)
    assert abs(float(got.log10_p_any) - leave) < 1e-9 * abs(leave)
    assert float(got.log10_p_any_lower) == pytest.approx(float(got.log10_p_any), rel=1e-12)
