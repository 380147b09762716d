"""The tail rule, expected shortfalls and zero-width bounds (docs/method.md, "The tail rule")."""

import numpy as np
from omegaconf import OmegaConf

from tiebreak.evaluation import stats
from tiebreak.evaluation.risk import (
    ACCEPTABLE,
    PARTIAL,
    UNACCEPTABLE,
    UNCERTAIN,
    judge,
    risk_bounds,
    tail_threshold,
    tail_verdicts,
    zero_width,
)

RC = OmegaConf.create({"acceptable": 0.8, "unacceptable": 0.2, "bootstrap": 300,
                       "confidence": 0.95, "bootstrap_seed": 0})


def test_expected_shortfall_is_the_mean_amount_below_the_bound():
    x = np.array([10.0, 8.0, 5.0, 12.0])
    assert stats.expected_shortfall(x, 9.0) == (0 + 1 + 4 + 0) / 4
    # one bound per resample, weights as counts: the same as the repeated sample
    values, counts = np.array([5.0, 8.0, 10.0]), np.array([[1, 1, 2], [0, 2, 2]])
    es = stats.expected_shortfall(values, np.array([9.0, 8.0]), counts)
    assert np.allclose(es, [stats.expected_shortfall(np.array([5.0, 8, 10, 10]), 9.0),
                            stats.expected_shortfall(np.array([8.0, 8, 10, 10]), 8.0)])


def test_the_tail_rule_flips_a_catastrophic_acceptable_policy():
    """89 % of episodes like the optimum's, 11 % at -2000 (Taxi's case): within is acceptable,
    but the shortfall below the bound is hundreds of times the bounds' width."""
    rng = np.random.default_rng(0)
    optimal = rng.normal(10.0, 1.0, 2000)
    b = risk_bounds(optimal, 5)
    ok = rng.normal(10.0, 1.0, 1000)
    catastrophic = np.where(rng.random(1000) < 0.11, -2000.0, ok)
    out = judge(catastrophic, optimal, b, RC)
    assert out["within_fraction"] > 0.8 and out["within_ci"][0] > 0.8  # acceptable by within
    assert out["verdict"] == PARTIAL and out["verdict_reason"] == "tail"
    t = out["tail"]
    assert t["heavy"] and t["excess_ci"][0] >= t["threshold"] > 0
    assert t["user_ci"][0] > t["optimal_ci"][1]
    assert np.isclose(t["threshold"], 0.2 * (b.upper - b.lower))
    # as many episodes out, each only a little below the bound: acceptable stands
    mild = np.where(rng.random(1000) < 0.11, b.lower - 0.5, ok)
    calm = judge(mild, optimal, b, RC)
    assert calm["verdict"] == ACCEPTABLE and calm["verdict_reason"] is None
    assert not calm["tail"]["heavy"]
    # the optimum against its own bounds is never flipped
    assert judge(ok, optimal, b, RC)["verdict_reason"] is None
    # exact fractions and shortfalls (risk.method=exact, the oracle): the point excess decides
    exact = judge(catastrophic, optimal, b, RC,
                  fraction={"within_fraction": 0.89, "below_fraction": 0.11,
                            "above_fraction": 0.0},
                  shortfall=(0.11 * (b.lower + 2000.0), 0.02))
    assert exact["verdict"] == PARTIAL and exact["tail"]["excess_ci"] is None


def test_tail_verdicts_are_elementwise_and_settle_an_uncertain_acceptable():
    v = np.array([ACCEPTABLE, ACCEPTABLE, UNACCEPTABLE, UNCERTAIN, UNCERTAIN, PARTIAL])
    heavy = np.array([True, False, True, True, True, True])
    low = np.array([0.85, 0.85, 0.0, 0.75, 0.15, 0.5])  # lower ends of within's interval
    out, flipped = tail_verdicts(v, heavy, low, 0.2)
    # uncertain across 0.8 only: partial on either side once the tail is heavy; across 0.2
    # it could still be unacceptable, so it stays uncertain
    assert out.tolist() == [PARTIAL, ACCEPTABLE, UNACCEPTABLE, PARTIAL, UNCERTAIN, PARTIAL]
    assert flipped.tolist() == [True, False, False, True, False, False]
    assert tail_verdicts(ACCEPTABLE, True, np.nan, 0.2)[0] == PARTIAL


def test_threshold_scale_and_zero_width_bounds():
    assert np.isclose(tail_threshold(18.0, 19.8, 0.8), 0.2 * 1.8)
    assert np.isclose(tail_threshold(-13.0, -13.0, 0.8), 0.2 * 13)  # zero width: |lower|
    assert np.isclose(tail_threshold(0.0, 0.0, 0.8), 0.2)
    flat = np.full(500, -13.0)  # a deterministic optimum
    b = risk_bounds(flat, 5)
    assert b.lower == b.upper == -13.0 and zero_width(b, -13.0)
    slack = risk_bounds(flat, 5, slack=2.0)  # risk.tolerance=2
    assert slack.lower == -15.0 and slack.tolerance == 2.0 and not zero_width(slack, -13.0)
    assert slack.to_dict()["tolerance"] == 2.0 and slack.delta == 2.0
    assert not zero_width(risk_bounds(np.arange(100.0), 5), 99.0)
    # the tolerance widens the bootstrap's resampled bounds too
    lo, _ = stats.bootstrap(flat, None, 5.0, slack=2.0)
    assert lo.low == lo.high == -15.0
