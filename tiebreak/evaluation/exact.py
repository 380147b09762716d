"""Exact return distributions of tabular policies (no sampling).

Probability mass is propagated over (state, accumulated return) pairs through the horizon.
Rewards are paid on arrival, so a step moves the mass of every source state through the
policy's state-to-state matrix ``T_t[s, s'] = sum_a pi_t(a|s) P(s'|s,a)`` and then shifts each
destination row by that destination's reward::

    M_{t+1}[s', k + shift_t(s')] += (T_t^T M_t)[s', k]

With rewards on transitions ``r(s, a, s')`` the step is split by reward value instead: for each
distinct value ``v`` the mass moves through ``T_{t,v}[s, s'] = sum_a pi_t(a|s) P(s'|s,a)
1[r(s,a,s') = v]`` and is shifted by ``gamma^t v`` (toy-text tables have two or three values).

Mass that reached a terminal state stops (it is moved to a "done" row, as the episode ended).
The return axis is a lattice with step ``resolution``: when every discounted reward
``gamma^t r(s)`` is an integer multiple of it the result is exact (``exact=True``; the default
grid task with ``gamma = 1`` has rewards in multiples of 0.1); otherwise each shift is split
linearly between the two neighbouring lattice points (mean-preserving), with ``bins`` points.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tiebreak.mdp import TabularMDP


@dataclass(frozen=True)
class ReturnDistribution:
    values: np.ndarray
    """``[K]`` support points (ascending)."""
    probs: np.ndarray
    """``[K]`` probabilities (sum to 1)."""
    exact: bool
    """True when no lattice rounding was needed."""

    def mean(self) -> float:
        return float(self.values @ self.probs)

    def cdf(self, x: np.ndarray) -> np.ndarray:
        return np.cumsum(self.probs)[np.searchsorted(self.values, x, side="right") - 1] * (
            np.asarray(x) >= self.values[0])

    def quantile(self, q: float) -> float:
        """Smallest support value ``v`` with ``F(v) >= q`` (the ``inverted_cdf`` rule)."""
        c = np.cumsum(self.probs)
        return float(self.values[min(np.searchsorted(c, q - 1e-12), len(c) - 1)])

    def prob_within(self, lower: float, upper: float, tol: float = 1e-9) -> float:
        m = (self.values >= lower - tol) & (self.values <= upper + tol)
        return float(self.probs[m].sum())

    def support_max(self, eps: float = 1e-12) -> float:
        return float(self.values[self.probs > eps].max())


def _lattice(values: np.ndarray, tol: float = 1e-9) -> float | None:
    """Largest step (among 1, 0.5, 0.1, 0.05, ...) of which every value is a multiple."""
    v = np.abs(values[np.abs(values) > tol])
    if v.size == 0:
        return 1.0
    for step in (1.0, 0.5, 0.25, 0.1, 0.05, 0.02, 0.01, 0.005, 0.001):
        if np.all(np.abs(v / step - np.round(v / step)) < 1e-6):
            return step
    return None


def return_distribution(mdp: TabularMDP, policy: np.ndarray, rewards: np.ndarray | None = None,
                        gamma: float = 1.0, bins: int = 4001) -> ReturnDistribution:
    """Distribution of ``sum_{t<H} gamma^t r(s_{t+1})`` under a ``[S, A]``/``[H, S, A]`` policy."""
    r = mdp.rewards if rewards is None else np.asarray(rewards, float)
    H, S = mdp.horizon, mdp.n_states
    disc = gamma ** np.arange(H)
    groups = None if r.ndim == 1 else _reward_groups(mdp, r)
    paid = r if groups is None else groups[0]
    masked = [] if groups is None else [np.asarray(mdp.transitions) * m for m in groups[1]]
    step = _lattice(np.concatenate([paid * d for d in disc])) if gamma == 1.0 or np.all(
        np.abs(paid) < 1e-12) else None
    lo, hi = _return_range(mdp, r, disc)
    exact = step is not None
    if not exact:
        step = (hi - lo) / (int(bins) - 3) if hi > lo else 1.0
    origin = int(np.ceil(-lo / step - 1e-9)) + 1  # index of return 0, one cell of margin
    K = origin + int(np.ceil(hi / step - 1e-9)) + 2
    M = np.zeros((S, K))
    M[:, origin] = mdp.start
    done = np.zeros(K)
    absorbing = mdp.terminal
    done += M[absorbing].sum(0)  # episodes that start in a terminal state
    M[absorbing] = 0.0
    rows = np.arange(S)[:, None] * K
    cols = np.arange(K)[None, :]
    for t in range(H):
        pi_t = policy if policy.ndim == 2 else policy[min(t, len(policy) - 1)]
        if groups is None:
            Y = mdp.policy_matrix(pi_t).T @ M  # [S', K] mass arriving in s' before its reward
            M = _shifted(Y, r * disc[t] / step, rows, cols, K)
        else:
            M = sum(_shifted(np.einsum("sa,sap->sp", pi_t, Tv).T @ M,
                             np.full(S, v * disc[t] / step), rows, cols, K)
                    for v, Tv in zip(groups[0], masked, strict=True))
        done += M[absorbing].sum(0)
        M[absorbing] = 0.0
    probs = done + M.sum(0)
    keep = probs > 1e-15
    values = (np.arange(K) - origin) * step
    return ReturnDistribution(values[keep], probs[keep] / probs.sum(), exact)


def _shifted(Y: np.ndarray, shift: np.ndarray, rows: np.ndarray, cols: np.ndarray, K: int
             ) -> np.ndarray:
    """Row ``s`` of ``Y`` moved by ``shift[s]`` lattice steps (split between the two
    neighbouring points when the shift is fractional)."""
    S = len(Y)
    k0 = np.floor(shift + 1e-9).astype(int)
    frac = shift - k0
    frac[np.abs(frac) < 1e-9] = 0.0
    M = np.zeros(S * K)
    for offset, w in ((k0, 1.0 - frac), (k0 + 1, frac)):
        if not np.any(w):
            continue
        idx = rows + np.clip(cols + offset[:, None], 0, K - 1)
        M += np.bincount(idx.ravel(), weights=(Y * w[:, None]).ravel(), minlength=S * K)
    return M.reshape(S, K)


def _reward_groups(mdp: TabularMDP, r: np.ndarray, most: int = 64
                   ) -> tuple[np.ndarray, list[np.ndarray]]:
    """Distinct transition-reward values (of possible transitions) and their ``[S, A, S]``
    indicator masks."""
    possible = np.asarray(mdp.transitions) > 0
    values = np.unique(np.round(r[possible], 12))
    if len(values) > most:
        raise ValueError(f"exact return distributions need at most {most} distinct transition "
                         f"rewards, the model has {len(values)}: use risk.method=monte_carlo")
    return values, [np.isclose(r, v, rtol=0, atol=1e-12) & possible for v in values]


def _return_range(mdp: TabularMDP, r: np.ndarray, disc: np.ndarray) -> tuple[float, float]:
    """Smallest and largest *running* total any path can reach (forward max-plus / min-plus
    over reachable transitions): the lattice must hold every partial sum, not only the final
    returns, or mass would be clipped mid-episode."""
    nxt, _ = mdp.successors()
    rk = mdp.successor_rewards(r)
    hi = np.where(mdp.start > 0, 0.0, -np.inf)
    lo = np.where(mdp.start > 0, 0.0, np.inf)
    top, bottom = 0.0, 0.0
    for t in range(mdp.horizon):
        hi, lo = _step_range(mdp, hi, lo, float(disc[t]), nxt, rk)
        if np.isfinite(hi).any():
            top = max(top, float(hi[np.isfinite(hi)].max()))
            bottom = min(bottom, float(lo[np.isfinite(lo)].min()))
    return bottom, top


def _step_range(mdp: TabularMDP, hi: np.ndarray, lo: np.ndarray, scale: float,
                nxt: np.ndarray, rk: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """One step of max-plus / min-plus over the sparse successors of live states."""
    live = ~mdp.terminal
    src = np.broadcast_to(live[:, None, None], nxt.shape) & np.isfinite(hi)[:, None, None]
    to = nxt[src]
    hi_n = np.full(mdp.n_states, -np.inf)
    lo_n = np.full(mdp.n_states, np.inf)
    np.maximum.at(hi_n, to, (hi[:, None, None] + scale * rk)[src])
    np.minimum.at(lo_n, to, (lo[:, None, None] + scale * rk)[src])
    return hi_n, lo_n


def final_return_range(mdp: TabularMDP, gamma: float = 1.0) -> tuple[float, float]:
    """Smallest and largest *final* return over every path of the model (horizon included),
    over the sparse successor lists (cost ``H x S x A x successors``)."""
    nxt, _ = mdp.successors()
    rk = mdp.successor_rewards()
    hi = np.where(mdp.start > 0, 0.0, -np.inf)
    lo = np.where(mdp.start > 0, 0.0, np.inf)
    top, bottom = -np.inf, np.inf
    for t in range(mdp.horizon):
        hi, lo = _step_range(mdp, hi, lo, gamma**t, nxt, rk)
        ended = mdp.terminal & np.isfinite(hi)  # arrived in a terminal state: the episode ends
        if ended.any():
            top, bottom = max(top, float(hi[ended].max())), min(bottom, float(lo[ended].min()))
        hi, lo = np.where(mdp.terminal, -np.inf, hi), np.where(mdp.terminal, np.inf, lo)
    alive = np.isfinite(hi)  # episodes cut by the horizon
    if alive.any():
        top, bottom = max(top, float(hi[alive].max())), min(bottom, float(lo[alive].min()))
    return bottom, top


def wasserstein1(samples: np.ndarray, dist: ReturnDistribution) -> float:
    """W1 between the empirical distribution of ``samples`` and ``dist``: ∫ |F_n - F| dx."""
    x = np.sort(np.concatenate([samples, dist.values]))
    grid = np.unique(x)
    f_n = np.searchsorted(np.sort(samples), grid, side="right") / len(samples)
    f = np.cumsum(dist.probs)[np.clip(np.searchsorted(dist.values, grid, side="right") - 1,
                                      0, None)] * (grid >= dist.values[0])
    return float(np.sum(np.abs(f_n - f)[:-1] * np.diff(grid)))
