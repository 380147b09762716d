"""Intervals that stay valid under repeated looks: sequential verdicts (``risk.sequential``).

The verdict of a policy compares its within-bounds fraction
``w = P(L <= R <= U)`` with the thresholds, where ``L`` is the ``p``-th percentile of the
optimal policy's returns and ``U`` the reported upper bound. Sequential rollouts look at the
user's returns after every batch and stop once the interval of ``w`` lies clear of both
thresholds, so the interval must cover ``w`` at *every* look at once, not only at a fixed ``n``.
Three pieces, their miscoverage adding up to ``alpha = 1 - risk.confidence``:

1. **The lower bound's percentile** from the optimal policy's fixed sample of ``m`` rollouts:
   the distribution-free order-statistic interval (Thompson 1936; e.g. Hahn & Meeker,
   *Statistical Intervals*, §5.2): ``L`` lies in ``[X_(k), X_(j)]`` with probability at least
   ``1 - alpha/2``, ``k`` and ``j`` from Binomial(m, p) tails of ``alpha/4`` each. It holds,
   conservatively, for discrete return distributions too (the counts below ``L`` are
   stochastically bounded by Binomial(m, p)). The sample is fixed in advance, so no time-uniformity is needed here.
2. **The user's fraction** ``w`` at those two fixed thresholds: a confidence sequence for a
   Bernoulli mean, valid uniformly over time (Howard, Ramdas, McAuliffe & Sekhon 2021,
   "Time-uniform, nonparametric, nonasymptotic confidence sequences", §3, the conjugate
   beta-binomial mixture; Robbins 1970). For a tested mean ``mu`` the mixture

       M_t(mu) = B(a + S_t, b + t - S_t) / (B(a, b) mu^S_t (1 - mu)^(t - S_t)),
       a = r mu,  b = r (1 - mu),

   is a nonnegative martingale with ``M_0 = 1`` when the successes ``S_t`` are Bernoulli(mu),
   so by Ville's inequality ``P(exists t: M_t(mu) >= 1/alpha') <= alpha'``; the sequence is
   ``{mu: M_t(mu) < 1/alpha'}``. ``r`` (:data:`PRIOR_COUNT` pseudo-observations) sets where it
   is tightest; at 500 rollouts and ``alpha' = 0.0125`` it is about 1.8 times as wide as a
   fixed-``n`` 95 % interval (the price of holding at every look).
   ``S_t`` counts returns in ``[L_hi, U]`` for the lower end and in ``[L_lo, U]`` for the
   upper end (``w`` is monotone in ``L``), ``alpha/4`` each.
3. **Independence.** The user's rollouts use seed batches disjoint from the optimal sample's
   seeds (:func:`tiebreak.tasks.base.sequential_seeds`), so the thresholds of (2) are fixed
   with respect to them.

So with probability at least ``1 - alpha``, every interval reported at every look covers ``w``,
and a verdict stopped on an interval clear of the thresholds is wrong with at most that
probability. The percentile ``L`` itself could be sequential too (Howard & Ramdas 2022,
"Sequential estimation of quantiles"); it is not needed when the optimal sample is fixed.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.optimize import brentq
from scipy.special import betaln
from scipy.stats import binom

PRIOR_COUNT = 10.0
"""``r``: pseudo-observations of the beta mixing distribution centred on the tested mean."""

_EPS = 1e-12  # tested means stay inside (0, 1); an end reached here is reported as 0 or 1


def percentile_interval(x: np.ndarray, percentile: float, alpha: float
                        ) -> tuple[float, float]:
    """``[lo, hi]`` holding the ``percentile``-th percentile (``inf{v: F(v) >= p}``) of the
    distribution ``x`` is drawn from with probability at least ``1 - alpha`` (``-inf`` or
    ``inf`` where the sample is too small to bound that side)."""
    xs = np.sort(np.asarray(x, float))
    m, p = len(xs), percentile / 100.0
    i = np.arange(1, m + 1)
    # L < X_(k) iff #{X <= L} <= k - 1, and #{X <= L} dominates Binomial(m, p)
    low_ok = binom.cdf(i - 1, m, p) <= alpha / 2
    lo = float(xs[i[low_ok][-1] - 1]) if low_ok.any() else -math.inf
    # L > X_(j) iff #{X < L} >= j, and #{X < L} is dominated by Binomial(m, p)
    high_ok = binom.sf(i - 1, m, p) <= alpha / 2
    hi = float(xs[i[high_ok][0] - 1]) if high_ok.any() else math.inf
    return lo, hi


def log_mixture(mu: float | np.ndarray, successes: float, t: float,
                prior: float = PRIOR_COUNT) -> np.ndarray:
    """``log M_t(mu)`` of the beta-binomial mixture (module docstring, piece 2)."""
    mu = np.asarray(mu, float)
    s = np.asarray(successes, float)
    f = np.asarray(t, float) - s
    a, b = prior * mu, prior * (1.0 - mu)
    return betaln(a + s, b + f) - betaln(a, b) - s * np.log(mu) - f * np.log1p(-mu)


def bernoulli_cs(successes: int, t: int, alpha: float, prior: float = PRIOR_COUNT
                 ) -> tuple[float, float]:
    """The time-uniform ``1 - alpha`` confidence sequence of a Bernoulli mean after ``t``
    trials with ``successes``, at this look: ``{mu: log M_t(mu) < log(1/alpha)}``.

    ``M_t(S/t) <= 1`` (the mixture of likelihood ratios against the maximum-likelihood mean),
    so ``S/t`` is inside; on either side of ``S/t``, ``log M_t`` crosses a level ``>= log 2``
    once (checked by ``tests/evaluation/test_confidence_sequences.py`` on a dense grid), so each end is
    the one root between ``S/t`` and 0 or 1, found by Brent's method and rounded outwards."""
    if t == 0:
        return 0.0, 1.0
    c = math.log(1.0 / alpha)
    centre = min(max(successes / t, _EPS), 1.0 - _EPS)

    def excess(mu: float) -> float:
        return float(log_mixture(mu, successes, t, prior)) - c

    ends = []
    for edge in (_EPS, 1.0 - _EPS):
        if excess(edge) < 0:  # accepted up to the end
            ends.append(0.0 if edge < 0.5 else 1.0)
            continue
        root = brentq(excess, min(edge, centre), max(edge, centre), xtol=1e-10)
        ends.append(max(0.0, root - 1e-9) if edge < 0.5 else min(1.0, root + 1e-9))
    return ends[0], ends[1]


def within_cs(user: np.ndarray, upper: float, lower_interval: tuple[float, float],
              alpha: float, tol: float) -> tuple[float, float]:
    """The interval of the within-bounds fraction at this look: the lower end counts returns in
    ``[L_hi, U]``, the upper end those in ``[L_lo, U]``, each a sequence at ``alpha/4``
    (``alpha``: the whole procedure's miscoverage, the percentile interval taking half)."""
    r = np.asarray(user, float)
    lo_l, hi_l = lower_interval
    in_narrow = int(((r >= hi_l - tol) & (r <= upper + tol)).sum())
    in_wide = int(((r >= lo_l - tol) & (r <= upper + tol)).sum())
    return (bernoulli_cs(in_narrow, len(r), alpha / 4)[0],
            bernoulli_cs(in_wide, len(r), alpha / 4)[1])


def settled(interval: tuple[float, float], acceptable: float, unacceptable: float) -> bool:
    """Whether the interval lies clear of both thresholds (its verdict is decided)."""
    lo, hi = interval
    return lo >= acceptable or hi <= unacceptable or (unacceptable < lo and hi < acceptable)
