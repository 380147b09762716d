import numpy as np
import pytest

from tiebreak.irl.sampled import sampled_maxent_irl


def test_recovers_a_known_linear_reward_exactly_enumerated():
    """Trajectories from a finite set with uniform base measure: demos ∝ exp(theta* · f)."""
    rng = np.random.default_rng(0)
    F, K = 4, 400
    f = rng.normal(size=(K, F))
    theta_star = np.array([2.0, -1.0, 0.5, 0.0])
    p = np.exp(f @ theta_star)
    p /= p.sum()
    demos = f[rng.choice(K, size=2000, p=p)]
    background = f[rng.integers(K, size=3000)]  # uniform proposal: log q constant
    res = sampled_maxent_irl(demos, background, iterations=600, lr=0.05)
    assert np.allclose(res.theta, theta_star, atol=0.25)
    assert res.loss[-1] < res.loss[0] and res.ess[-1] > 10


def test_importance_weights_correct_a_biased_proposal():
    rng = np.random.default_rng(1)
    K, F = 200, 3
    f = rng.normal(size=(K, F))
    theta_star = np.array([1.0, 0.0, -1.0])
    p = np.exp(f @ theta_star)
    p /= p.sum()
    demos = f[rng.choice(K, size=3000, p=p)]
    q = np.exp(0.8 * f[:, 0])
    q /= q.sum()
    idx = rng.choice(K, size=5000, p=q)
    res = sampled_maxent_irl(demos, f[idx], np.log(q[idx]), iterations=600, lr=0.05)
    naive = sampled_maxent_irl(demos, f[idx], None, iterations=600, lr=0.05)
    assert np.abs(res.theta - theta_star).max() < 0.3
    assert np.abs(naive.theta - theta_star).max() > np.abs(res.theta - theta_star).max()


def test_rejects_bad_input():
    with pytest.raises(ValueError, match="NaN"):
        sampled_maxent_irl(np.array([[np.nan, 1.0]]), np.ones((3, 2)))
    with pytest.raises(ValueError, match="N, M >= 1"):
        sampled_maxent_irl(np.zeros((0, 2)), np.ones((3, 2)))
