import itertools

import numpy as np

from tests.conftest import tiny_mdp
from tiebreak.envs.tabular_rollouts import sample_rollouts
from tiebreak.evaluation.exact import return_distribution, wasserstein1
from tiebreak.mdp import TabularMDP, expected_return, finite_horizon_vi, greedy_policy


def _lattice_mdp(seed=0):
    m = tiny_mdp(seed, S=5, A=2, H=4)
    r = np.round(np.random.default_rng(seed).normal(size=5), 1)
    r[m.sink] = 0.0
    return TabularMDP(m.transitions, r, m.terminal, m.start, m.horizon, m.features, m.sink)


def _brute_force(m, pi):
    """Enumerate every state path of the horizon: {return: probability}."""
    out: dict[float, float] = {}
    for path in itertools.product(range(m.n_states), repeat=m.horizon):
        p, ret, s, done = 1.0, 0.0, int(np.argmax(m.start)), False
        for t, s2 in enumerate(path):
            if done:
                p *= float(s2 == m.sink)  # after termination the path is fixed
                continue
            p *= float(pi[t, s] @ np.asarray(m.transitions)[s, :, s2])
            ret += m.rewards[s2]
            done = bool(m.terminal[s2])
            s = s2
        if p > 0:
            key = round(ret, 9)
            out[key] = out.get(key, 0.0) + p
    return out


def test_exact_distribution_matches_enumeration():
    m = _lattice_mdp(3)
    pi = np.random.default_rng(0).dirichlet(np.ones(2), size=(m.horizon, m.n_states))
    d = return_distribution(m, pi)
    brute = _brute_force(m, pi)
    assert d.exact
    got = {round(v, 9): p for v, p in zip(d.values, d.probs, strict=True)}
    assert set(got) == set(brute)
    assert all(abs(got[k] - brute[k]) < 1e-12 for k in brute)
    assert np.isclose(d.mean(), expected_return(m, pi))


def test_grid_exact_bounds_and_monte_carlo_convergence(grid_mdp):
    _, Q = finite_horizon_vi(grid_mdp)
    pi = greedy_policy(Q)
    d = return_distribution(grid_mdp, pi)
    assert d.exact and np.isclose(d.probs.sum(), 1.0)
    assert d.quantile(0.05) == 18.0 and np.isclose(d.support_max(), 19.8)
    w = [np.mean([wasserstein1(sample_rollouts(grid_mdp, pi, n, s).returns, d) for s in range(3)])
         for n in (100, 1000, 10000)]
    assert w[0] > w[1] > w[2] and w[2] < 0.02


def test_discounted_distribution_keeps_the_mean(grid_mdp):
    _, Q = finite_horizon_vi(grid_mdp)
    pi = greedy_policy(Q)
    d = return_distribution(grid_mdp, pi, gamma=0.9)
    assert not d.exact
    assert abs(d.mean() - expected_return(grid_mdp, pi, gamma=0.9)) < 1e-3


def _chain(r1, r2, p_direct=0.0):
    """0 -> 1 (reward r1, not terminal) -> 2 (reward r2, terminal); or 0 -> 2 directly."""
    S = 4  # 3 is the sink
    P = np.zeros((S, 1, S))
    P[0, 0, 1], P[0, 0, 2] = 1 - p_direct, p_direct
    P[1, 0, 2] = 1.0
    P[2, 0, 3] = P[3, 0, 3] = 1.0
    r = np.array([0.0, r1, r2, 0.0])
    term = np.array([False, False, True, True])
    return TabularMDP(P, r, term, np.eye(S)[0], 5, np.eye(S)[:, :3], 3)


def test_running_totals_outside_the_final_range_are_kept():
    m = _chain(2.0, -1.0)  # every return is 1.0, the running total peaks at 2.0
    d = return_distribution(m, np.ones((4, 1)))
    assert d.values.tolist() == [1.0] and d.exact
    m2 = _chain(-0.3, 1.0, p_direct=0.5)  # a cost before a forced reward, discounted
    pi = np.ones((4, 1))
    d2 = return_distribution(m2, pi, gamma=0.9)
    assert abs(d2.mean() - expected_return(m2, pi, gamma=0.9)) < 1e-9
    assert d2.values.min() < 0.61 and d2.values.max() > 0.99


def test_rewards_off_every_decimal_lattice_match_enumeration():
    """Undiscounted rewards like a step cost of 3/70 are rounded to a fine lattice: the support
    and probabilities of path enumeration, the values within 1e-8."""
    m = tiny_mdp(4, S=5, A=2, H=5)
    rng = np.random.default_rng(4)
    r = rng.normal(size=5)
    r[m.sink] = 0.0
    m = TabularMDP(m.transitions, r, m.terminal, m.start, m.horizon, m.features, m.sink)
    pi = rng.dirichlet(np.ones(2), size=(m.horizon, m.n_states))
    d = return_distribution(m, pi)
    brute = _brute_force(m, pi)
    keys = np.array(sorted(brute))
    assert not d.exact and len(d.values) == len(keys)
    assert np.abs(d.values - keys).max() < 1e-8
    assert np.abs(d.probs - np.array([brute[k] for k in keys])).max() < 1e-12


def test_a_decimal_step_cost_is_an_exact_lattice():
    from tiebreak.evaluation.exact import _lattice

    assert _lattice(np.array([-0.0375, -1.0375, 20.0, -3.0])) == 0.0125  # a 40x40 map's
    assert _lattice(np.array([-0.3, -1.0, 20.0])) == 0.1
    assert _lattice(np.array([3 / 70])) is None


def test_the_compiled_step_equals_the_numpy_reference():
    import functools

    from tiebreak.evaluation import exact

    m = tiny_mdp(5, S=6, A=3, H=6)
    rng = np.random.default_rng(5)
    r = np.round(rng.normal(size=(6, 3, 6)), 1)  # transition rewards
    r[m.sink] = 0.0
    m = TabularMDP(m.transitions, r, m.terminal, m.start, m.horizon, m.features, m.sink)
    pi = rng.dirichlet(np.ones(3), size=(m.horizon, m.n_states))
    for gamma in (1.0, 0.9):  # (0.9: the interpolating lattice, both neighbours)
        d = return_distribution(m, pi, gamma=gamma)
        step = exact._step
        try:
            exact._step = functools.partial(step, compiled=False)
            ref = return_distribution(m, pi, gamma=gamma)
        finally:
            exact._step = step
        assert np.allclose(d.values, ref.values) and np.abs(d.probs - ref.probs).max() < 1e-14
        assert np.isclose(d.mean(), expected_return(m, pi, gamma=gamma))
