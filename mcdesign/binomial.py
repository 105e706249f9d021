"""Statistics of failure counts: the Clopper-Pearson interval of a binomial proportion and Fisher's exact test of
two of them, and the per-cell failure variables every study writes (``docs/results.md``). Both statistics use
:mod:`scipy.special` only (the regularized incomplete beta function's inverse and log-gamma), which imports in a
fraction of the time of :mod:`scipy.stats`: every command starts faster.
"""

from __future__ import annotations

import numpy as np
from scipy import special

__all__ = ["clopper_pearson", "fisher_exact", "failure_variables"]


def clopper_pearson(k, n, confidence: float = 0.95) -> tuple[np.ndarray, np.ndarray]:
    """The exact (Clopper-Pearson) two-sided interval of a binomial proportion with ``k`` successes in ``n``
    trials: ``lower = B(a/2; k, n - k + 1)``, ``upper = B(1 - a/2; k + 1, n - k)`` with ``B`` the beta quantile
    and ``a = 1 - confidence``; ``lower = 0`` at ``k = 0``, ``upper = 1`` at ``k = n``, NaN where ``k < 0`` or
    ``n <= 0`` (no trials)."""
    k = np.asarray(k, dtype=float)
    n = np.broadcast_to(np.asarray(n, dtype=float), k.shape)
    a = 1.0 - confidence
    valid = (k >= 0) & (n > 0) & (k <= n)
    ks, ns = np.where(valid, k, 0.0), np.where(valid, n, 1.0)
    with np.errstate(invalid="ignore", divide="ignore"):
        lower = np.where(ks > 0, special.betaincinv(np.maximum(ks, 1e-300), ns - ks + 1, a / 2), 0.0)
        upper = np.where(ks < ns, special.betaincinv(ks + 1, np.maximum(ns - ks, 1e-300), 1 - a / 2), 1.0)
    return np.where(valid, lower, np.nan), np.where(valid, upper, np.nan)


def fisher_exact(table) -> tuple[float, float]:
    """Fisher's exact test of the 2 x 2 table ``[[a, b], [c, d]]`` (two-sided): ``(odds_ratio, p_value)`` as
    ``scipy.stats.fisher_exact`` defines them. ``odds_ratio = a d / (b c)`` (inf where ``b c = 0 < a d``, NaN
    where both are 0); ``p_value`` sums the hypergeometric probabilities of every table with the observed
    margins that is no more probable than the observed one (relative tolerance 1e-7), capped at 1."""
    (a, b), (c, d) = np.asarray(table, dtype=np.int64)
    if min(a, b, c, d) < 0:
        raise ValueError(f"fisher_exact: negative count in {[[a, b], [c, d]]}")
    with np.errstate(divide="ignore", invalid="ignore"):
        odds = np.float64(a * d) / np.float64(b * c) if b * c else (np.inf if a * d else np.nan)
    n1, n2, k = a + b, c + d, a + c  # row totals and the first column's total
    if n1 == 0 or n2 == 0 or k == 0 or k == n1 + n2:
        return float(odds), 1.0
    x = np.arange(max(0, k - n2), min(n1, k) + 1)
    lnc = lambda n, r: special.gammaln(n + 1) - special.gammaln(r + 1) - special.gammaln(n - r + 1)  # noqa: E731
    logp = lnc(n1, x) + lnc(n2, k - x) - lnc(n1 + n2, k)
    observed = logp[a - x[0]]
    p = np.exp(logp[logp <= observed + np.log1p(1e-7)]).sum()
    return float(odds), float(min(p, 1.0))


FAILURE_ATTRS = {
    "failures": {"units": "1", "long_name": "number of failed vehicles of the cell (NaN: no Monte Carlo ran)"},
    "failure_fraction": {"units": "1", "long_name": "fraction of the cell's vehicles that failed"},
    "failure_fraction_lower": {"units": "1",
                               "long_name": "lower end of the 95 % Clopper-Pearson interval of the failure fraction"},
    "failure_fraction_upper": {"units": "1",
                               "long_name": "upper end of the 95 % Clopper-Pearson interval of the failure fraction"},
}


def failure_variables(dims: tuple[str, ...], failures, vehicles: int) -> dict[str, tuple]:
    """The failure variables of ``docs/results.md`` as ``xarray.Dataset`` entries over ``dims``: ``failures``
    (failed vehicles per cell, as given: NaN where no Monte Carlo ran), ``failure_fraction = failures /
    vehicles`` and its 95 % Clopper-Pearson interval ``failure_fraction_lower``, ``failure_fraction_upper``
    (NaN with ``failures``)."""
    k = np.asarray(failures, dtype=float)
    lower, upper = clopper_pearson(np.where(np.isfinite(k), k, -1.0), vehicles, 0.95)
    values = {"failures": np.asarray(failures), "failure_fraction": k / vehicles,
              "failure_fraction_lower": lower, "failure_fraction_upper": upper}
    return {name: (dims, v, dict(FAILURE_ATTRS[name])) for name, v in values.items()}
