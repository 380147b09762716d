"""Sequential verdicts: the intervals cover under optional stopping (by simulation), and a
fixed-n interval looked at repeatedly does not (so the simulation can tell them apart)."""

import math

import numpy as np
import pytest
from scipy.stats import norm

from tiebreak.evaluation import confidence_sequences as seq


@pytest.mark.parametrize("t", [1, 2, 7, 50, 500, 5000])
def test_each_end_of_the_sequence_is_one_crossing(t):
    """On either side of S/t the mixture crosses every level log(1/alpha), alpha <= 1/2, once:
    the accepted set is an interval and Brent's method finds its ends."""
    grid = np.linspace(1e-7, 1 - 1e-7, 40001)
    for s in sorted({0, 1, 2, t // 20, t // 3, t // 2, t - 2, t - 1, t} & set(range(t + 1))):
        lm = seq.log_mixture(grid, s, t)
        assert seq.log_mixture(min(max(s / t, 1e-12), 1 - 1e-12), s, t) <= 1e-6  # M(S/t) <= 1 (to rounding)
        for c in np.log(1 / np.array([0.5, 0.1, 0.0125, 1e-3, 1e-6])):
            above = lm >= c
            left, right = above[grid <= s / t], above[grid >= s / t]
            assert (np.diff(left.astype(int)) <= 0).all()  # above c, then below: one crossing
            assert (np.diff(right.astype(int)) >= 0).all()


def test_the_sequence_is_the_set_the_mixture_does_not_reject():
    c = math.log(1 / 0.05)
    for s, t in ((0, 40), (3, 40), (20, 40), (40, 40), (700, 1000)):
        lo, hi = seq.bernoulli_cs(s, t, 0.05)
        assert lo <= s / t <= hi
        for mu in np.linspace(0.001, 0.999, 999):
            inside = seq.log_mixture(mu, s, t) < c
            assert inside == (lo <= mu <= hi) or min(abs(mu - lo), abs(mu - hi)) < 1e-6


@pytest.mark.parametrize("mu", [0.02, 0.3, 0.75])
def test_the_bernoulli_sequence_covers_at_every_look(mu):
    """2,000 streams of 1,000 Bernoulli draws each, looked at after every draw: the share of
    streams whose sequence ever excludes the mean stays below alpha (Ville's inequality), while
    a 95 % Wald interval looked at after every draw fails far more often."""
    alpha, R, T = 0.05, 2000, 1000
    rng = np.random.default_rng(0)
    x = rng.random((R, T)) < mu
    s = np.cumsum(x, 1)
    t = np.arange(1, T + 1)
    ever_out = (seq.log_mixture(mu, s, t) >= math.log(1 / alpha)).any(1)
    rate = ever_out.mean()
    assert rate <= alpha + 3 * math.sqrt(alpha * (1 - alpha) / R)
    # the fixed-n interval under the same looks (from 30 draws on, where Wald is usual)
    m = s / t
    half = norm.ppf(0.975) * np.sqrt(np.maximum(m * (1 - m), 1e-12) / t)
    wald_out = (np.abs(m - mu) > half)[:, 29:].any(1).mean()
    assert wald_out > 2 * alpha


@pytest.mark.parametrize("values", ["continuous", "discrete"])
def test_the_percentile_interval_covers(values):
    rng = np.random.default_rng(1)
    alpha, R, m, p = 0.05, 2000, 200, 5.0
    if values == "continuous":
        draws, truth = rng.normal(10, 2, (R, m)), 10 + 2 * norm.ppf(p / 100)
    else:  # few distinct returns, as on tabular tasks: 4 % at 0, 3 % at 5, the rest at 9
        u = rng.random((R, m))
        draws, truth = np.where(u < 0.04, 0.0, np.where(u < 0.07, 5.0, 9.0)), 5.0
    covered = np.mean([lo <= truth <= hi for lo, hi in
                       (seq.percentile_interval(d, p, alpha) for d in draws)])
    assert covered >= 1 - alpha - 3 * math.sqrt(alpha * (1 - alpha) / R)


def test_the_whole_procedure_is_right_under_optional_stopping():
    """The within-bounds fraction of a user policy that is partial (0.72, near the 0.8
    threshold) from the optimal policy's fixed sample of 200 and the user's looks every 25
    rollouts up to 1,000, stopped when settled: the interval excludes the truth at some look
    in at most alpha of the runs, and no settled verdict is wrong more often."""
    rng = np.random.default_rng(2)
    alpha, R, m = 0.05, 300, 200
    L = 10 + 2 * norm.ppf(0.05)  # the optimal policy's returns: N(10, 2)
    ever_out = wrong = settled = 0
    for _ in range(R):
        opt = rng.normal(10, 2, m)
        upper = opt.max()
        # user: a crash (return -5) in 28 %, otherwise N(11, 2)
        w = 0.72 * (norm.cdf(upper, 11, 2) - norm.cdf(L, 11, 2))
        lower = seq.percentile_interval(opt, 5.0, alpha / 2)
        user = np.where(rng.random(1000) < 0.28, -5.0, rng.normal(11, 2, 1000))
        out = False
        for n in range(25, 1001, 25):
            lo, hi = seq.within_cs(user[:n], upper, lower, alpha, 1e-9)
            out |= not lo <= w <= hi
            if seq.settled((lo, hi), 0.8, 0.2):
                settled += 1
                wrong += not (0.2 < lo and hi < 0.8)  # the truth (about 0.7) is partial
                break
        ever_out += out
    slack = 3 * math.sqrt(alpha * (1 - alpha) / R)
    assert ever_out / R <= alpha + slack
    assert wrong / R <= alpha + slack
    assert settled > R / 2  # and the procedure does stop


def test_settled_intervals():
    assert seq.settled((0.81, 0.99), 0.8, 0.2) and seq.settled((0.0, 0.2), 0.8, 0.2)
    assert seq.settled((0.3, 0.7), 0.8, 0.2)
    assert not seq.settled((0.7, 0.85), 0.8, 0.2) and not seq.settled((0.1, 0.3), 0.8, 0.2)


def test_too_few_optimal_rollouts_leave_the_percentile_unbounded():
    lo, hi = seq.percentile_interval(np.arange(10.0), 5.0, 0.025)
    assert lo == -math.inf and math.isfinite(hi)
