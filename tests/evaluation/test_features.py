"""Feature-level thresholds (tiebreak/evaluation/features.py): intervals per bound, the
strictest verdict, and bounds that cannot hold refused in one line."""

import numpy as np
import pytest

from tiebreak.errors import ConfigError
from tiebreak.evaluation import features

MEASURES = {"failure_rate": "failures", "risky_visits": "risky visits"}


def test_each_bound_gets_its_interval_and_verdict():
    rng = np.random.default_rng(0)
    per = {"failure_rate": (rng.random(2000) < 0.02).astype(float),
           "risky_visits": rng.poisson(3.0, 2000).astype(float)}
    out = features.judge({"failure_rate": {"max": 0.05}, "risky_visits": {
        "max_over_optimal": 0.5, "min": float(per["risky_visits"].mean())}}, per,
        {"risky_visits": 2.0}, 0.95)
    by = {(b["measure"], b["bound"]): b for b in out}
    assert by[("failure_rate", "max")]["verdict"] == "acceptable"  # CP upper < 0.05
    assert by[("risky_visits", "max_over_optimal")]["threshold"] == 2.5
    assert by[("risky_visits", "max_over_optimal")]["verdict"] == "unacceptable"
    assert by[("risky_visits", "min")]["verdict"] == "uncertain"  # its interval holds the mean
    lo, hi = by[("failure_rate", "max")]["ci"]
    assert lo <= per["failure_rate"].mean() <= hi


def test_the_strictest_verdict_wins():
    met, open_, broken = ({"verdict": v} for v in ("acceptable", "uncertain", "unacceptable"))
    assert features.combine("acceptable", None, [met]) == ("acceptable", None)
    assert features.combine("acceptable", None, [met, open_]) == ("uncertain", "feature")
    assert features.combine("partial", "tail", [open_]) == ("partial", "tail")
    assert features.combine("partial", None, [met, broken]) == ("unacceptable", "feature")
    assert features.combine("unacceptable", None, [broken]) == ("unacceptable", None)


@pytest.mark.parametrize("bounds, says", [
    ({"lava": {"max": 0.1}}, "has no measure 'lava'"),
    ({"failure_rate": {"max": 0.1, "min": 0.2}}, "min=0.2 is above max=0.1"),
    ({"failure_rate": {"max": 0.1, "max_over_optimal": 0.0}}, "one bound a side"),
    ({"failure_rate": {"max_over_optimal": -0.01}}, "a margin must be >= 0"),
    ({"failure_rate": {"max": float("nan")}}, "must be a finite number"),
    ({"failure_rate": {"below": 1}}, "failure_rate.below is unknown"),
    ({"failure_rate": 3}, "must be a mapping of bounds"),
    ([1, 2], "must map measures to bounds"),
])
def test_bounds_that_cannot_hold_are_refused(bounds, says):
    with pytest.raises(ConfigError, match=says.replace("(", r"\(").replace(")", r"\)")):
        features.check(bounds, MEASURES, "grid")
    features.check({"failure_rate": {"max_over_optimal": 0.01}}, MEASURES, "grid")


def test_a_run_with_feature_bounds(tmp_path):
    """The grid's detour is within the return bounds in 20 % of its episodes; a bound on
    failures makes it unacceptable, the true-reward persona stays acceptable, and the bounds
    are in the result."""
    from tiebreak import pipeline
    from tiebreak.api import compose

    cfg = compose(["scale=smoke", "rollout.n=1000", "demos.n=10", "plots=false",
                   f"artifacts.root={tmp_path}", "~personas.bomb", "~personas.passage",
                   "risk.features={failure_rate: {max_over_optimal: 0.02}}"])
    res = pipeline.run(cfg).summary
    d, g = res["personas"]["detour"], res["personas"]["goal_only"]
    assert (d["verdict"], d["verdict_reason"]) == ("unacceptable", "feature")
    assert d["feature_bounds"][0]["measure"] == "failure_rate"
    assert g["verdict"] == "acceptable" and g["feature_bounds"][0]["verdict"] == "acceptable"
    assert "failure_rate" in res["optimal"]["feature_values"]
