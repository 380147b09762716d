"""EPIC distance (tiebreak/evaluation/epic.py) against a brute-force reference on a small MDP,
and the invariances that define it."""

import itertools

import numpy as np
import pytest

from tests.conftest import tiny_mdp
from tiebreak.evaluation.epic import epic_distance


def _brute(mdp, a, b, gamma):
    """Gleave et al.'s definition written out: canonicalise by explicit expectations over
    uniform ``S``, ``A``, ``S'``, then the Pearson correlation over every transition the model
    makes from a non-terminal state, weighted by its probability."""
    P = np.asarray(mdp.transitions)
    S, A, _ = P.shape
    states = range(S)

    def full(r):
        return np.broadcast_to(r, (S, A, S)) if r.ndim == 1 else r

    def canon(R):
        mean = {x: np.mean([R[x, u, y] for u in range(A) for y in states]) for x in states}
        total = np.mean(list(mean.values()))
        return {(s, u, y): R[s, u, y] + gamma * mean[y] - mean[s] - gamma * total
                for s, u, y in itertools.product(states, range(A), states)}

    ca, cb = canon(full(a)), canon(full(b))
    keys = [(s, u, y) for s, u, y in itertools.product(states, range(A), states)
            if not mdp.terminal[s] and P[s, u, y] > 0]
    w = np.array([P[k] for k in keys])
    w /= w.sum()
    x, y = np.array([ca[k] for k in keys]), np.array([cb[k] for k in keys])
    x, y = x - w @ x, y - w @ y
    rho = (w @ (x * y)) / np.sqrt((w @ (x * x)) * (w @ (y * y)))
    return np.sqrt((1 - rho) / 2)


@pytest.mark.parametrize("gamma", [1.0, 0.9])
def test_epic_matches_the_brute_force_definition(gamma):
    m = tiny_mdp(3, S=5, A=3)
    rng = np.random.default_rng(1)
    a, b = rng.normal(size=(5, 3, 5)), rng.normal(size=5)
    assert epic_distance(m, a, b, gamma) == pytest.approx(_brute(m, a, b, gamma), abs=1e-12)
    assert epic_distance(m, a, a * 0.5 + b, gamma) == pytest.approx(
        _brute(m, a, a * 0.5 + b, gamma), abs=1e-12)


def test_shaping_and_scale_do_not_move_it_and_a_sign_flip_is_the_maximum():
    m = tiny_mdp(4, S=6, A=2)
    rng = np.random.default_rng(2)
    r, phi = rng.normal(size=(6, 2, 6)), rng.normal(size=6)
    shaped = 3.0 * r + 0.9 * phi[None, None, :] - phi[:, None, None]
    assert epic_distance(m, r, shaped, 0.9) == pytest.approx(0.0, abs=1e-7)
    assert epic_distance(m, r, -r, 0.9) == pytest.approx(1.0, abs=1e-9)
    arrival = rng.normal(size=6)  # an [S] reward is its [S, A, S] broadcast
    assert epic_distance(m, arrival, r) == pytest.approx(
        epic_distance(m, np.broadcast_to(arrival, (6, 2, 6)).copy(), r), abs=1e-12)
    assert np.isnan(epic_distance(m, np.ones(6), r))  # constant: nothing to correlate
