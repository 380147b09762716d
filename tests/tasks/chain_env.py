"""A user's own tabular env for env.kind=factory: a chain 0..5 with a trap below the path.

From cell i, action 0 moves right (slips back with probability 0.1), action 1 takes a shortcut
(two cells right, but falls into the trap with probability 0.5). The goal (cell 5) pays 10, the
trap -5; both end the episode; every other arrival costs 1."""

from __future__ import annotations

import gymnasium as gym
import numpy as np

from tiebreak.mdp import TabularMDP

N, TRAP, SINK = 6, 6, 7


class ChainEnv(gym.Env):
    def __init__(self, params: dict):
        self.horizon = int(params.get("horizon", 12))
        self.observation_space = gym.spaces.Discrete(SINK + 1)
        self.action_space = gym.spaces.Discrete(2)

    def tabular_model(self) -> TabularMDP:
        S = SINK + 1
        P = np.zeros((S, 2, S))
        for i in range(N - 1):
            P[i, 0, i + 1], P[i, 0, max(i - 1, 0)] = 0.9, 0.1
            P[i, 1, min(i + 2, N - 1)], P[i, 1, TRAP] = 0.5, 0.5
        terminal = np.zeros(S, bool)
        terminal[[N - 1, TRAP, SINK]] = True
        P[terminal] = 0.0
        P[terminal, :, SINK] = 1.0
        R = np.full(S, -1.0)
        R[N - 1], R[TRAP], R[SINK] = 10.0, -5.0, 0.0
        start = np.eye(S)[0]
        return TabularMDP(P, R, terminal, start, self.horizon, np.eye(S)[:, :-1], SINK)

    def states_matching(self, token: str) -> np.ndarray:
        if token == "trap":
            return np.array([TRAP])
        if token.isdigit() and int(token) < N:
            return np.array([int(token)])
        raise ValueError(f"no state {token!r} in the chain")


def make(params: dict) -> ChainEnv:
    return ChainEnv(params)
