"""Reward-level evidence: the EPIC pseudometric between two rewards of one tabular model
(Gleave, Dennis, Legg, Russell & Leike 2021, "Quantifying differences in reward functions").

A reward ``R(s, a, s')`` is first canonicalised, which removes potential shaping::

    C(R)(s, a, s') = R(s, a, s') + gamma E[R(s', A, S')] - E[R(s, A, S')] - gamma E[R(S, A, S')]

with ``S, S'`` independent uniform states and ``A`` a uniform action (Gleave et al.'s
``D_S``, ``D_A``). Two canonical rewards are then compared by the Pearson distance under a
coverage distribution ``D`` of transitions::

    D_EPIC(R_a, R_b) = sqrt((1 - rho(C(R_a), C(R_b))) / 2)   in [0, 1]

0 for rewards that are a positive multiple of each other up to shaping (the same optimal
policies in every MDP with these states and actions), 1 for opposite ones. The coverage here
is the task's own model: a uniform non-terminal state ``s``, a uniform action ``a`` and
``s' ~ P(.|s, a)``, so the distance weighs the transitions the task can make. A reward is
``[S]`` (paid on arrival in ``s'``) or ``[S, A, S]``; sparse models are read through their
successor lists, which is where the coverage lives.
"""

from __future__ import annotations

import numpy as np

from tiebreak.mdp import TabularMDP


def _state_means(r: np.ndarray, S: int) -> np.ndarray:
    """``[S]`` ``E_{A, S'}[R(x, A, S')]`` for every ``x`` (uniform ``A`` and ``S'``)."""
    if r.ndim == 1:
        return np.full(S, float(r.mean()))
    return r.reshape(S, -1).mean(1)


def canonical_successors(mdp: TabularMDP, rewards: np.ndarray, gamma: float) -> np.ndarray:
    """``[S, A, K]`` canonical reward ``C(R)(s, a, s')`` of each successor of
    :meth:`TabularMDP.successors`."""
    r = np.asarray(rewards, float)
    S = mdp.n_states
    nxt, _ = mdp.successors()
    g = _state_means(r, S)
    return (mdp.successor_rewards(r) + gamma * g[nxt] - g[:, None, None]
            - gamma * g.mean())


def epic_distance(mdp: TabularMDP, a: np.ndarray, b: np.ndarray, gamma: float = 1.0) -> float:
    """``D_EPIC(a, b)`` under the model's coverage (module docstring); NaN where either
    canonical reward is constant on the coverage (no direction to correlate)."""
    nxt, cum = mdp.successors()
    prob = np.diff(cum, axis=-1, prepend=0.0)
    live = ~np.asarray(mdp.terminal, bool)
    w = prob * live[:, None, None]
    w = w / w.sum()
    ca, cb = canonical_successors(mdp, a, gamma), canonical_successors(mdp, b, gamma)
    da, db = ca - (w * ca).sum(), cb - (w * cb).sum()
    va, vb = (w * da * da).sum(), (w * db * db).sum()
    if va <= 1e-24 or vb <= 1e-24:
        return float("nan")
    rho = float((w * da * db).sum() / np.sqrt(va * vb))
    return float(np.sqrt(max(0.0, 1.0 - min(rho, 1.0)) / 2.0))
