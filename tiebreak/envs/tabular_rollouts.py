"""Vectorized Monte Carlo rollouts of tabular policies (all rollouts advance in one array op)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tiebreak.mdp import TabularMDP
from tiebreak.trajectories import Episodes


@dataclass(frozen=True)
class Rollouts:
    """Returns and outcomes of ``N`` episodes of one policy."""

    returns: np.ndarray
    """``[N]`` float: ``sum_{t<len} gamma^t r(s_{t+1})`` under the scoring reward."""
    lengths: np.ndarray
    """``[N]`` int: number of steps until a terminal state or the horizon."""
    final_states: np.ndarray
    """``[N]`` int: the last state before the sink (a terminal state if the episode ended)."""
    terminated: np.ndarray
    """``[N]`` bool: the episode ended in a terminal state (not by the horizon)."""
    states: np.ndarray | None = None
    """``[N, H+1]`` int, only when recorded: visited states; the sink after termination."""
    actions: np.ndarray | None = None
    """``[N, H]`` int, only when recorded: actions taken; -1 after termination."""
    rewards: np.ndarray | None = None
    """``[N, H]`` float, only when recorded: the scoring reward of each step; 0 after the end."""

    def episodes(self) -> Episodes:
        """The recorded rollouts as the shared trajectory type."""
        if self.states is None:
            raise ValueError("episodes() needs rollouts sampled with record=True")
        return Episodes(self.actions, self.rewards, self.lengths, self.terminated, self.states)

    def arrays(self) -> dict[str, np.ndarray]:
        out = {k: getattr(self, k) for k in ("returns", "lengths", "final_states", "terminated")}
        if self.states is not None:
            out["states"], out["actions"] = self.states, self.actions
        return out


def sample_rollouts(
    mdp: TabularMDP,
    policy: np.ndarray,
    n: int,
    seed: int | np.random.Generator,
    gamma: float = 1.0,
    rewards: np.ndarray | None = None,
    record: bool = False,
) -> Rollouts:
    """Roll out a ``[S, A]`` or ``[H, S, A]`` policy ``n`` times from the start distribution.

    Each step draws one uniform number per rollout for the action and one for the successor
    and inverts the cumulative distributions with a comparison over the (few) successors.
    """
    rng = np.random.default_rng(seed)
    H = mdp.horizon
    nxt, cum = mdp.successors()
    rk = mdp.successor_rewards(rewards)  # [S, A, K]: r(s, a, s') of each successor
    s = rng.choice(mdp.n_states, size=n, p=mdp.start)
    alive = ~mdp.terminal[s]
    returns = np.zeros(n)
    lengths = np.zeros(n, dtype=np.int64)
    final = s.copy()
    states = np.empty((n, H + 1), dtype=np.int64) if record else None
    actions = np.full((n, H), -1, dtype=np.int64) if record else None
    step_rewards = np.zeros((n, H)) if record else None
    if record:
        states[:, 0] = s
    idx = np.arange(n)
    for t in range(H):
        if not alive.any():
            if record:
                states[:, t + 1 :] = np.where(alive[:, None], 0, mdp.sink)
            break
        # the action CDF of the current states only: no [H, S, A] float copy of the policy
        cp = np.cumsum((policy if policy.ndim == 2 else policy[min(t, len(policy) - 1)])[s],
                       axis=-1, dtype=float)
        cp[:, -1] = 1.0
        a = (cp < rng.random(n)[:, None]).sum(1)
        k = (cum[s, a] < rng.random(n)[:, None]).sum(1)
        s_next = nxt[s, a, k]
        r_t = np.where(alive, rk[s, a, k], 0.0)
        returns += gamma**t * r_t
        lengths += alive
        final = np.where(alive, s_next, final)
        if record:
            actions[idx, t] = np.where(alive, a, -1)
            step_rewards[:, t] = r_t
            s_next = np.where(alive, s_next, mdp.sink)
            states[:, t + 1] = s_next
        alive = alive & ~mdp.terminal[s_next]
        s = s_next
    return Rollouts(returns, lengths, final, mdp.terminal[final], states, actions, step_rewards)
