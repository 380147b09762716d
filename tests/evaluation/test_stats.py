import numpy as np
from omegaconf import OmegaConf

from tiebreak.evaluation import stats
from tiebreak.evaluation.risk import judge, risk_bounds


def test_bootstrap_interval_covers_the_true_percentile():
    rng = np.random.default_rng(0)
    true_p5 = -1.6448536269514729  # 5th percentile of N(0, 1)
    covered = 0
    repeats = 200
    for i in range(repeats):
        x = rng.normal(size=500)
        ci, _ = stats.bootstrap(x, None, 5.0, level=0.95, B=400, seed=i)
        covered += ci.low <= true_p5 <= ci.high
    assert 0.90 <= covered / repeats <= 0.99


def test_uncertain_verdict_and_rollouts_to_settle():
    rc = OmegaConf.create({"acceptable": 0.8, "unacceptable": 0.2, "bootstrap": 500,
                           "confidence": 0.95, "bootstrap_seed": 0})
    rng = np.random.default_rng(1)
    optimal = rng.normal(10, 1, size=2000)
    b = risk_bounds(optimal, 5)
    user = np.where(rng.random(300) < 0.81, 10.0, 0.0)  # ~81 % within: near the threshold
    out = judge(user, optimal, b, rc)
    assert out["verdict"] == "uncertain"
    lo, hi = out["within_ci"]
    assert lo < 0.8 < hi and out["settle_rollouts"] > 300
    far = judge(np.full(300, 10.0), optimal, b, rc)
    assert far["verdict"] == "acceptable" and far["settle_rollouts"] is None


def test_two_sample_statistics():
    x = np.array([0.0, 1.0, 2.0, 3.0])
    assert stats.ks_statistic(x, x) == 0.0
    assert stats.ks_statistic(x, x + 10) == 1.0
    assert np.isclose(stats.wasserstein1_samples(x, x + 0.5), 0.5)
    assert np.isclose(stats.cvar(np.arange(100.0), 0.05), 2.0)
    assert np.isclose(stats.cvar(np.arange(10.0), 0.25), (0 + 1 + 0.5 * 2) / 2.5)
