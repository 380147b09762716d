import numpy as np
import pytest

from tiebreak.evaluation.risk import risk_bounds, verdict, within_fraction


def test_bounds_follow_the_definition():
    x = np.repeat([10.0, 18.0, 19.5, 19.8], [3, 7, 40, 50])
    b = risk_bounds(x, 5)
    assert b.upper == 19.8
    assert b.lower == 18.0  # 3 % strictly below 18.0, 10 % at or below it
    assert (x < b.lower).mean() <= 0.05
    assert np.isclose(b.delta, x.mean() - 18.0)


def test_percentile_landing_exactly_on_a_value():
    x = np.arange(1, 101, dtype=float)  # p=5 -> exactly the 5th value
    b = risk_bounds(x, 5)
    assert b.lower == 5.0
    assert within_fraction(x, b) == 0.96


def test_constant_distribution_has_zero_width():
    x = np.full(1000, 19.8)
    b = risk_bounds(x, 5)
    assert b.lower == b.upper == 19.8 and b.delta == 0.0
    assert within_fraction(x, b) == 1.0
    assert within_fraction(x + 1e-13, b) == 1.0  # float noise is within tolerance
    assert within_fraction(x - 0.3, b) == 0.0


@pytest.mark.parametrize("f, expected", [(0.95, "acceptable"), (0.8, "acceptable"),
                                         (0.5, "partial"), (0.2, "unacceptable"),
                                         (0.0, "unacceptable")])
def test_verdicts(f, expected):
    assert verdict(f, 0.8, 0.2) == expected
