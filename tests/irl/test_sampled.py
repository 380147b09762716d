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


def test_highway_recovers_a_scripted_soft_optimal_drivers_reward():
    """Demos of a Boltzmann-rational planner for a known linear reward theta* · phi; the
    sample-based IRL recovers the sign and the ranking of the main weight (speed)."""
    from tiebreak.envs.highway import FEATURE_NAMES
    from tiebreak.tasks.highway_episodes import run_episodes
    from tiebreak.trajectories import Episodes

    cfg = {"highway": {"vehicles_count": 10, "duration": 10}}
    theta_star = np.zeros(len(FEATURE_NAMES))
    speed = FEATURE_NAMES.index("speed")
    theta_star[speed] = 3.0
    expert = {"kind": "planner", "reward": {"kind": "linear", "theta": theta_star.tolist()},
              "depth": 1, "samples": 1, "resample_top": 0, "prune": [-60.0, 100.0],
              "gamma": 1.0, "rationality": 3.0}
    demos = run_episodes(cfg, expert, range(100, 108))
    slow = {"target_speed": 20.0, "headway": 2.0, "min_gap": 12.0, "overtake_eagerness": 0.2}
    background = Episodes.concat([
        run_episodes(cfg, {"kind": "random"}, range(200, 215)),
        run_episodes(cfg, {"kind": "scripted", "params": slow, "epsilon": 0.5},
                     range(300, 315)),
    ])
    # the L2 penalty (the highway default) keeps theta finite: with few background samples
    # the demonstrations are separable and the unpenalised weights grow without bound
    res = sampled_maxent_irl(demos.feature_sums(), background.feature_sums(),
                             background.extras["logq"],
                             iterations=300, lr=0.05, l2=0.5)
    assert res.theta[speed] > 0
    assert np.argmax(np.abs(res.theta)) == speed


def test_sampled_deep_irl_ranks_trajectories_like_the_true_reward():
    pytest.importorskip("torch")
    from tiebreak.irl.sampled import mlp_reward, sampled_deep_maxent_irl

    rng = np.random.default_rng(2)
    K, F = 300, 3
    f = rng.uniform(size=(K, F))
    theta_star = np.array([3.0, -2.0, 0.0])
    p = np.exp(f @ theta_star)
    p /= p.sum()
    seq = lambda idx: np.stack([np.zeros((len(idx), F)), f[idx]], 1)  # noqa: E731  T = 1
    demos = rng.choice(K, size=1500, p=p)
    bg = rng.integers(K, size=2000)
    res = sampled_deep_maxent_irl(seq(demos), np.ones(len(demos), int), seq(bg),
                                  np.ones(len(bg), int), None, hidden=(16,), iterations=400,
                                  lr=0.02, weight_decay=0.0)
    learned = mlp_reward(res.weights, f)
    rank = lambda x: np.argsort(np.argsort(x))  # noqa: E731
    assert np.corrcoef(rank(learned), rank(f @ theta_star))[0, 1] > 0.9
    assert res.loss[-1] < res.loss[0]
