import itertools

import numpy as np

from tests.conftest import tiny_mdp
from tiebreak.envs.tabular_rollouts import sample_rollouts
from tiebreak.learners.qlearning import q_learning
from tiebreak.mdp import expected_return, finite_horizon_vi, greedy_policy


def test_finite_horizon_vi_matches_brute_force():
    m = tiny_mdp(1, S=4, A=2, H=3)
    _, Q = finite_horizon_vi(m, gamma=0.9)
    best = expected_return(m, greedy_policy(Q), gamma=0.9)
    # all deterministic time-indexed policies
    S, A, H = m.n_states, m.n_actions, m.horizon
    top = -np.inf
    for choice in itertools.product(range(A), repeat=S * H):
        pi = np.eye(A)[np.array(choice).reshape(H, S)]
        top = max(top, expected_return(m, pi, gamma=0.9))
    assert np.isclose(best, top)


def test_q_learning_reaches_value_iteration(grid_mdp):
    _, Qv = finite_horizon_vi(grid_mdp, gamma=1.0)
    j_vi = expected_return(grid_mdp, greedy_policy(Qv))
    Q, ep = q_learning(grid_mdp, episodes=4000, epsilon=0.25, alpha=0.1, gamma=1.0, seed=0)
    j_q = expected_return(grid_mdp, greedy_policy(Q))
    assert j_vi - j_q < 0.05
    assert ep[-500:].mean() > ep[:500].mean()


def test_monte_carlo_matches_exact_return(grid_mdp):
    _, Q = finite_horizon_vi(grid_mdp, gamma=1.0)
    pi = greedy_policy(Q)
    ro = sample_rollouts(grid_mdp, pi, 20000, 0)
    exact = expected_return(grid_mdp, pi)
    assert abs(ro.returns.mean() - exact) < 4 * ro.returns.std() / np.sqrt(20000)
    assert (ro.lengths >= 4).all() and ro.terminated.mean() > 0.99


def test_rollouts_are_seeded(grid_mdp):
    pi = np.full((grid_mdp.n_states, 4), 0.25)
    a = sample_rollouts(grid_mdp, pi, 100, 7, record=True)
    b = sample_rollouts(grid_mdp, pi, 100, 7, record=True)
    assert np.array_equal(a.states, b.states) and np.array_equal(a.returns, b.returns)
    # recorded trajectories are consistent with returns
    assert np.allclose(a.episodes().returns(), a.returns)
