"""The Monospinner as one rotor: the multicopter's relaxed hover, A_c/B_c and LQR gain of the paper vehicle equal
those of the ``monospinner`` model to 1e-9 relative (two implementations of the same physics: the Monospinner's
hover solves the three rates of (12) with the thrust eliminated by (11); the multicopter's solves the KKT system in
(n_a, omega, f)). The saturation probability is compared through ``mcdesign analyze`` in test_analyze.py."""

from __future__ import annotations

import numpy as np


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
