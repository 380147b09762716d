"""Tabular learners for the true reward: ε-greedy Q-learning and exact value iteration."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from tiebreak.mdp import TabularMDP


def q_learning(
    mdp: TabularMDP,
    episodes: int,
    epsilon: float = 0.25,
    alpha: float = 0.1,
    gamma: float = 1.0,
    seed: int | np.random.Generator = 0,
    callback: Callable[[int], None] | None = None,
    Q0: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Watkins Q-learning (Sutton & Barto eq. 6.8) with ε-greedy exploration.

    The agent only samples transitions (the simulator's successor lists, the same sampler the
    gymnasium env uses); it never reads the transition probabilities. Episodes end in terminal
    states (target ``r``) or at the horizon (truncation: the target still bootstraps).
    Returns ``Q [S, A]`` and the return of every training episode. ``Q0`` and a shared
    ``Generator`` continue an earlier call (training in chunks checked between them).
    """
    rng = np.random.default_rng(seed)
    nxt, cum = mdp.successors()
    R = mdp.successor_rewards().tolist()  # r(s, a, s') of each sampled successor
    nxt, cum = nxt.tolist(), cum.tolist()
    term = mdp.terminal.tolist()
    S, A, H = mdp.n_states, mdp.n_actions, mdp.horizon
    Q = [[0.0] * A for _ in range(S)] if Q0 is None else np.asarray(Q0, float).tolist()
    starts = rng.choice(S, size=episodes, p=mdp.start).tolist()
    ep_returns = np.zeros(episodes)
    for ep in range(episodes):
        s = starts[ep]
        u = rng.random((H, 3)).tolist()
        explore = rng.integers(A, size=H).tolist()
        total = 0.0
        for t in range(H):
            q = Q[s]
            if u[t][0] < epsilon:
                a = explore[t]
            else:
                best = max(q)
                a = q.index(best)
            c = cum[s][a]
            k = 0
            while c[k] < u[t][1]:
                k += 1
            s2 = nxt[s][a][k]
            r = R[s][a][k]
            total += r
            target = r if term[s2] else r + gamma * max(Q[s2])
            q[a] += alpha * (target - q[a])
            s = s2
            if term[s2]:
                break
        ep_returns[ep] = total
        if callback is not None:
            callback(ep)
    return np.array(Q), ep_returns
