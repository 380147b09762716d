"""The planner on the augmented model (return so far in the state) against a recursive
reference that enumerates every successor, on small random models."""

from __future__ import annotations

from functools import cache

import numpy as np
import pytest

from tests.conftest import tiny_mdp
from tiebreak.learners.bounded import (
    augment,
    backward,
    bounded_policy,
    in_bounds_at,
    markov,
    outside,
)
from tiebreak.mdp import TabularMDP, expected_return

L, U = -0.5, 1.0


def _mdp(seed: int) -> TabularMDP:
    m = tiny_mdp(seed, S=5, A=2, H=4)
    r = np.round(np.random.default_rng(seed + 7).normal(size=5) * 2) / 2  # on a 0.5 lattice
    r[m.sink] = 0.0
    return TabularMDP(m.transitions, r, m.terminal, m.start, m.horizon, m.features, m.sink)


def _reference(m: TabularMDP, ru: np.ndarray, mu: float):
    """``best(t, s, g)``: max over actions of the recovered reward minus ``mu`` x 1[final
    return outside [L, U]], by recursion over exact successors (no lattice, no arrays)."""
    P = np.asarray(m.transitions)

    @cache
    def best(t: int, s: int, g: float) -> float:
        if t == m.horizon or m.terminal[s]:
            return -mu * float(not L - 1e-9 <= g <= U + 1e-9)
        return max(sum(P[s, a, s2] * (ru[s2] + best(t + 1, s2, round(g + m.rewards[s2], 9)))
                       for s2 in range(m.n_states) if P[s, a, s2] > 0)
                   for a in range(m.n_actions))

    return best


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_in_bounds_probability_matches_the_recursion(seed):
    m = _mdp(seed)
    aug = augment(m, 0.5)
    end = outside(aug, L, U)
    best = _reference(m, np.zeros(m.n_states), 1.0)
    P = np.asarray(m.transitions)
    reach, frontier = set(), {(0, int(np.argmax(m.start)), 0.0)}
    while frontier:  # every (t, s, g) some action sequence reaches (the lattice's domain)
        reach |= frontier
        frontier = {(t + 1, int(s2), round(g + m.rewards[s2], 9)) for t, s, g in frontier
                    if t < m.horizon and not m.terminal[s]
                    for s2 in np.nonzero(P[s].sum(0))[0]} - reach
    t, s, g = map(np.array, zip(*sorted(reach), strict=True))
    got = in_bounds_at(aug, end, t, s, aug.index(g))
    want = np.array([1.0 + best(int(a), int(b), float(c)) for a, b, c in zip(t, s, g, strict=True)])
    assert np.abs(got - want).max() < 1e-12


@pytest.mark.parametrize("mu", [0.0, 0.7, 5.0])
def test_lagrangian_value_and_its_markov_policy(mu):
    """``W_0`` at the start equals the recursion's; the Markov marginal of the augmented
    policy earns the same expected recovered reward, and ``markov``'s final distribution is
    the augmented policy's (checked against the recursion's in-bounds probability)."""
    m = _mdp(3)
    ru = np.random.default_rng(11).normal(size=m.n_states)
    ru[m.sink] = 0.0
    aug = augment(m, 0.5)
    end = outside(aug, L, U)
    seen = {}
    pol = backward(aug, m.expected_rewards(ru), end, mu, lambda t, W: seen.setdefault(t, W.copy()))
    s0 = int(np.argmax(m.start))
    assert seen[0][s0, aug.origin] == pytest.approx(_reference(m, ru, mu)(0, s0, 0.0), abs=1e-12)
    policy, final = markov(aug, pol)
    assert np.allclose(policy.sum(-1), 1.0)
    P = np.asarray(m.transitions)

    @cache
    def follow(t: int, s: int, g: float) -> tuple[float, float]:  # (E r_u, P(in)) of pol
        if t == m.horizon or m.terminal[s]:
            return 0.0, float(L - 1e-9 <= g <= U + 1e-9)
        a = int(pol[t, s, aug.index(np.array([g]))[0]])
        out = np.zeros(2)
        for s2 in np.nonzero(P[s, a])[0]:
            r, p_in = follow(t + 1, int(s2), round(g + m.rewards[s2], 9))
            out += P[s, a, s2] * np.array([ru[s2] + r, p_in])
        return float(out[0]), float(out[1])

    value, p_in = follow(0, s0, 0.0)
    assert expected_return(m, policy, rewards=ru) == pytest.approx(value, abs=1e-10)
    assert float(final @ (1.0 - end)) == pytest.approx(p_in, abs=1e-12)
    assert final.sum() == pytest.approx(1.0)


def test_bounded_policy_meets_the_reference_or_says_none():
    m = _mdp(0)
    ru = np.random.default_rng(5).normal(size=m.n_states) * 3
    ru[m.sink] = 0.0
    aug = augment(m, 0.5)
    end = outside(aug, L, U)
    cost = end.copy()
    safe, _ = markov(aug, backward(aug, m.expected_rewards(ru), end, 1e6))
    free, _ = markov(aug, backward(aug, m.expected_rewards(ru), end, 0.0))

    def p_in(pol):
        from tiebreak.evaluation.exact import return_distribution

        d = return_distribution(m, pol)
        return float(d.probs[(d.values >= L - 1e-9) & (d.values <= U + 1e-9)].sum())

    assert p_in(safe) > p_in(free) + 0.05  # (a constraint that binds)
    target = 0.5 * (p_in(free) + p_in(safe))
    plan = bounded_policy(aug, m.expected_rewards(ru), cost, lambda pol: p_in(pol) >= target)
    assert plan is not None and p_in(plan.policy) >= target - 1e-12
    assert expected_return(m, plan.policy, rewards=ru) <= expected_return(m, free, rewards=ru) + 1e-9
    assert bounded_policy(aug, m.expected_rewards(ru), cost, lambda pol: False) is None


def test_augment_refuses_off_lattice_rewards_and_huge_lattices():
    m = _mdp(0)
    with pytest.raises(ValueError, match="not on a lattice of step 0.3"):
        augment(m, 0.3)
    with pytest.raises(ValueError, match="return lattice has"):
        augment(m, 0.5, max_bytes=10)


@pytest.mark.parametrize("seed", [0, 5])
def test_the_window_changes_nothing_where_the_outcome_is_open(seed):
    """Cutting the lattice to the returns so far whose outcome is still open (with the
    cost's linear tail below it) leaves the values and in-bounds probabilities as on the
    whole lattice, on a model whose lattice it shortens."""
    m = tiny_mdp(seed, S=6, A=2, H=8)
    r = np.round(np.random.default_rng(seed + 1).normal(size=6) * 4) / 2
    r[m.sink] = 0.0
    m = TabularMDP(m.transitions, r, m.terminal, m.start, m.horizon, m.features, m.sink)
    ru = np.random.default_rng(seed + 2).normal(size=6)
    ru[m.sink] = 0.0
    full = augment(m, 0.5)
    cut = full.window(L, U)
    assert cut.size < full.size
    width = U - L
    s0 = int(np.argmax(m.start))
    for lower, upper, mu in ((L, U, 0.5), (L, U, 5.0), (L, np.inf, 5.0),
                             (full.values[0] - 50.0, np.inf, 5.0)):  # (every episode inside)
        got = []
        for aug in (full, full.window(lower, upper)):
            cost = outside(aug, lower, upper) + np.maximum(lower - aug.values, 0.0) / width
            seen = {}
            pol = backward(aug, m.expected_rewards(ru), cost, mu,
                           lambda t, W, seen=seen: seen.setdefault(t, W.copy()),
                           tail_slope=aug.unit / width)
            policy, final = markov(aug, pol)
            got.append((seen[0][s0, aug.origin], expected_return(m, policy, rewards=ru),
                        float(final @ (1.0 - outside(aug, lower, upper)))))
        assert np.allclose(*got, atol=1e-10), got
    t = np.repeat(np.arange(m.horizon + 1), m.n_states)
    s = np.tile(np.arange(m.n_states), m.horizon + 1)
    for g in (-3.0, -1.0, 0.0, 0.5, 2.0):  # (t, s, g) inside the whole lattice's reach
        gg = np.full(len(t), g)
        a = in_bounds_at(full, outside(full, L, U), t, s, full.index(gg))
        b = in_bounds_at(cut, outside(cut, L, U), t, s, cut.index(gg))
        ok = (gg >= full.values[0]) & (gg <= full.values[-1])
        assert np.allclose(a[ok], b[ok], atol=1e-12)
