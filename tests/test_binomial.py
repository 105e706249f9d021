"""Failure-count statistics (mcdesign.binomial) against closed forms and scipy.stats (test-only)."""

import itertools

import numpy as np
import pytest
from scipy import stats

from mcdesign.binomial import clopper_pearson, fisher_exact


def test_clopper_pearson_exact_cases():
    n, a = 20, 0.05
    lo, hi = clopper_pearson(np.array([0, n, 7, -1]), n)
    # k = 0: [0, 1 - (a/2)^(1/n)]; k = n: [(a/2)^(1/n), 1] (the binomial tail equations solve in closed form)
    assert lo[0] == 0.0 and hi[0] == pytest.approx(1 - (a / 2) ** (1 / n), rel=1e-12)
    assert hi[1] == 1.0 and lo[1] == pytest.approx((a / 2) ** (1 / n), rel=1e-12)
    # 0 < k < n: the ends are where the binomial tails equal a/2
    assert stats.binom.sf(6, n, lo[2]) == pytest.approx(a / 2, rel=1e-9)
    assert stats.binom.cdf(7, n, hi[2]) == pytest.approx(a / 2, rel=1e-9)
    assert np.isnan(lo[3]) and np.isnan(hi[3])


def test_fisher_exact_equals_scipy_on_every_small_table():
    """Every 2 x 2 table with rows of 0..7 trials, and tables of 200-vehicle comparisons: the same odds ratio
    and two-sided p-value as ``scipy.stats.fisher_exact``."""
    tables = [[[a, n1 - a], [c, n2 - c]] for n1, n2 in itertools.product(range(8), repeat=2)
              for a in range(n1 + 1) for c in range(n2 + 1)]
    tables += [[[k1, 200 - k1], [k2, 200 - k2]] for k1, k2 in ((0, 0), (43, 37), (43, 12), (200, 199), (5, 60))]
    for t in tables:
        odds, p = fisher_exact(t)
        ref = stats.fisher_exact(t, alternative="two-sided")
        assert p == pytest.approx(ref.pvalue, rel=1e-10, abs=1e-300), t
        np.testing.assert_allclose(odds, ref.statistic, rtol=1e-12, err_msg=str(t))  # inf and NaN compare equal
    with pytest.raises(ValueError, match="negative"):
        fisher_exact([[1, -1], [0, 2]])
