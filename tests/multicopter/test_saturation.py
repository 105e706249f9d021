"""The vector-input saturation probability (46)-(54): per rotor, and for "any rotor" the union (Boole) upper bound
and the max lower bound, both checked against a sampled estimate from the joint Gaussian of u_true (whose
covariance the closed form gives; the rotors' inputs are correlated through the one controller)."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
import pytest
from scipy.stats import norm

from mcdesign.multicopter.analyze import SATURATION
from mcdesign.multicopter.linear import StateLayout
from tests.multicopter.conftest import COSTS, design, hover


@pytest.fixture(scope="module")
def one_failure(failed_quadrotors):
    p = failed_quadrotors["one"]
    h = hover(p)
    d = design(p, h, keep_yaw=False)
    meas = jnp.asarray([2e-2] * 5 + [2e-1] * 4)
    s = SATURATION(StateLayout(4, False), h.f, p.max_thrust, p.active, d.lin.A_c, d.lin.B_c, 1e-3, dict(COSTS),
                   meas, 0.6, 0.0, "true")
    assert bool(s.ok)
    return p, h, s


def test_per_rotor_probabilities_are_the_gaussian_tails(one_failure):
    p, h, s = one_failure
    f, fmax, std = np.asarray(h.f), np.asarray(p.max_thrust), np.asarray(s.std_u)
    work = np.asarray(p.active) > 0
    np.testing.assert_allclose(np.asarray(s.std_u)[work], np.sqrt(np.diag(np.asarray(s.cov_u)))[work], rtol=1e-12)
    np.testing.assert_allclose(10 ** np.asarray(s.log10_p_sat)[work], norm.sf((fmax - f) / std)[work], rtol=1e-9)
    np.testing.assert_allclose(10 ** np.asarray(s.log10_p_below_zero)[work], norm.cdf(-f / std)[work], rtol=1e-9)
    assert np.all(np.isnan(np.asarray(s.log10_p_leave)[~work]))  # a failed rotor has no thrust to saturate


def test_any_rotor_bounds_bracket_a_sampled_estimate(one_failure):
    p, h, s = one_failure
    work = np.asarray(p.active) > 0
    cov = np.asarray(s.cov_u)[np.ix_(work, work)]
    f, fmax = np.asarray(h.f)[work], np.asarray(p.max_thrust)[work]
    rng = np.random.default_rng(0)
    n = 400_000
    u = rng.multivariate_normal(np.zeros(work.sum()), cov, size=n)
    out = np.any((f + u < 0) | (f + u > fmax), axis=1)
    p_hat = out.mean()
    se = np.sqrt(p_hat * (1 - p_hat) / n)
    upper, lower = 10 ** float(s.log10_p_any), 10 ** float(s.log10_p_any_lower)
    assert 1e-3 < p_hat < 0.3  # the noise makes the event common enough to sample
    assert lower - 4 * se <= p_hat <= upper + 4 * se
    assert upper > lower
