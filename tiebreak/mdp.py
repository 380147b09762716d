"""Tabular MDPs and exact planning: value iteration, policy evaluation, visitation.

Conventions used by every tabular stage:

* A reward sits on a *transition*: taking action ``a`` in ``s`` and landing in ``s'`` pays
  ``r(s, a, s')`` (``rewards`` of shape ``[S, A, S]``; gymnasium's toy-text tables, where
  CliffWalking pays -100 for the step into the cliff). An *arrival* reward ``rewards[s']``
  (shape ``[S]``, the grid's) is the special case that ignores ``s`` and ``a``; it is kept in
  that compact form and every function here accepts either. The start state's own reward is
  never paid.
* Episodes end on arrival in a terminal state. In the model a terminal state moves to an
  absorbing ``sink`` with probability 1 whatever the action, and the sink pays nothing, so
  finite-horizon sums over the model equal episode returns without any masking.
* Absorbing states (terminals and the sink) have value 0 in every planner: the episode is over.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property
from typing import Any

import numpy as np


@dataclass(frozen=True)
class SparseTransitions:
    """``P(s'|s,a)`` as successor lists: the form of large tabular tasks (a grid has at most
    three successors per ``(s, a)``, so memory and every pass grow with ``S x A x K``, not
    ``S^2 x A``). Duplicated successors are allowed (their probabilities add up)."""

    next_states: np.ndarray
    """``[S, A, K]`` int64 successor indices."""
    probs: np.ndarray
    """``[S, A, K]`` their probabilities (0 for padding); every ``[s, a]`` row sums to 1."""

    @property
    def shape(self) -> tuple[int, int, int]:
        S, A, _ = self.next_states.shape
        return S, A, S

    ndim = 3

    @cached_property
    def matrix(self) -> Any:
        """``[S * A, S]`` CSR matrix (scipy.sparse)."""
        from scipy.sparse import csr_array

        S, A, K = self.next_states.shape
        m = csr_array((self.probs.ravel().copy(), self.next_states.ravel().copy(),
                       np.arange(0, S * A * K + 1, K)), shape=(S * A, S))
        m.sum_duplicates()  # in place: hence the copies above
        return m

    def toarray(self) -> np.ndarray:
        """Dense ``[S, A, S]`` (small tasks and tests only)."""
        S, A, _ = self.shape
        return self.matrix.toarray().reshape(S, A, S)

    def __array__(self, dtype: Any = None, copy: Any = None) -> np.ndarray:
        out = self.toarray()
        return out if dtype is None else out.astype(dtype)

    def canonical(self) -> SparseTransitions:
        """Each row's successors sorted by index, duplicates merged and zero entries dropped,
        padded (probability 0) with the row's last successor: the order the dense form's
        sampler uses, so both give the same episodes for the same random numbers."""
        m = self.matrix.copy()
        m.sum_duplicates()
        m.eliminate_zeros()
        m.sort_indices()
        S, A, _ = self.shape
        n = np.diff(m.indptr)
        K = max(1, int(n.max()))
        j = np.minimum(np.arange(K)[None, :], n[:, None] - 1)  # pad with the last successor
        at = m.indptr[:-1, None] + j
        pad = np.arange(K)[None, :] >= n[:, None]
        return SparseTransitions(m.indices[at].reshape(S, A, K).astype(np.int64),
                                 np.where(pad, 0.0, m.data[at]).reshape(S, A, K))

    @classmethod
    def from_dense(cls, P: np.ndarray) -> SparseTransitions:
        support = P > 0
        K = max(1, int(support.sum(-1).max()))
        order = np.argsort(~support, axis=-1, kind="stable")[..., :K]
        probs = np.take_along_axis(P, order, axis=-1) * np.take_along_axis(support, order, -1)
        return cls(order.astype(np.int64), probs).canonical()  # padding repeats a real successor



@dataclass(frozen=True)
class TabularMDP:
    """A finite MDP with transition (or arrival) rewards, terminal states and a zero-reward
    absorbing sink."""

    transitions: np.ndarray | SparseTransitions
    """``[S, A, S]`` probabilities ``P(s' | s, a)`` (dense, or :class:`SparseTransitions` for
    large tasks); every ``[s, a]`` row sums to 1."""
    rewards: np.ndarray
    """True reward: ``[S, A, S]`` ``r(s, a, s')`` per transition, or ``[S]`` paid on arrival in
    ``s'`` whatever ``s`` and ``a`` (0 for the sink either way)."""
    terminal: np.ndarray
    """``[S]`` bool: arriving here ends the episode. The sink is terminal too."""
    start: np.ndarray
    """``[S]`` start-state distribution."""
    horizon: int
    """Maximum number of steps of an episode."""
    features: np.ndarray
    """``[S, F]`` state features for IRL; the sink's row is zero."""
    sink: int
    """Index of the absorbing zero-reward sink."""
    state_labels: tuple[str, ...] = field(default=())
    """Optional human-readable name of each state."""
    failure: np.ndarray | None = None
    """Optional ``[S, A, S]`` bool: transitions that count as a failure (risky-state measure).
    Default: arrival in a terminal state with a negative reward (the grid's bomb)."""

    @property
    def sparse(self) -> bool:
        """Transitions are held as successor lists (:class:`SparseTransitions`)."""
        return isinstance(self.transitions, SparseTransitions)

    @cached_property
    def matrix(self) -> Any:
        """``[S * A, S]`` transition operator: a dense view or a CSR matrix; ``matrix @ V`` is
        ``sum_s' P(s'|s,a) V(s')`` and ``matrix.T @ x`` pushes ``[S * A]`` mass forward."""
        if self.sparse:
            return self.transitions.matrix
        S, A = self.n_states, self.n_actions
        return self.transitions.reshape(S * A, S)

    def push(self, occupancy: np.ndarray) -> np.ndarray:
        """``[S * A]`` state-action mass to ``[S]`` successor mass: ``sum_{s,a} x P(s'|s,a)``."""
        return self.matrix.T @ occupancy

    def policy_matrix(self, pi: np.ndarray) -> Any:
        """``[S, S]`` ``T[s, s'] = sum_a pi(a|s) P(s'|s,a)`` (CSR when the model is sparse)."""
        if not self.sparse:
            return np.einsum("sa,sap->sp", pi, self.transitions)
        from scipy.sparse import csr_array

        nxt, p = self.transitions.next_states, self.transitions.probs
        S, A, K = nxt.shape
        w = (pi[:, :, None] * p).reshape(S, A * K)
        return csr_array((w.ravel(), nxt.reshape(S, A * K).ravel().copy(),
                          np.arange(0, S * A * K + 1, A * K)), shape=(S, S))

    @property
    def arrival(self) -> bool:
        """The reward depends on the arrival state alone (``rewards`` has shape ``[S]``)."""
        return self.rewards.ndim == 1

    def transition_rewards(self, rewards: np.ndarray | None = None) -> np.ndarray:
        """``[S, A, S]`` ``r(s, a, s')`` (a read-only broadcast view of an arrival reward)."""
        r = self.rewards if rewards is None else np.asarray(rewards, float)
        S, A = self.n_states, self.n_actions
        return np.broadcast_to(r, (S, A, S)) if r.ndim == 1 else r

    def expected_rewards(self, rewards: np.ndarray | None = None) -> np.ndarray:
        """``[S, A]`` ``sum_s' P(s'|s,a) r(s, a, s')``."""
        r = self.rewards if rewards is None else np.asarray(rewards, float)
        S, A = self.n_states, self.n_actions
        if r.ndim == 1:
            return (self.matrix @ r).reshape(S, A)
        if self.sparse:
            nxt, p = self.transitions.next_states, self.transitions.probs
            return (p * np.take_along_axis(r, nxt, axis=-1)).sum(-1)
        return np.einsum("sap,sap->sa", self.transitions, r)

    def failures(self) -> np.ndarray:
        """``[S, A, S]`` bool: failure transitions (see :attr:`failure`; dense models only)."""
        if self.failure is not None:
            return np.asarray(self.failure, bool)
        r = self.transition_rewards()
        return (r < 0) & self.terminal[None, None, :] & (np.asarray(self.transitions) > 0)

    def is_failure(self, s: np.ndarray, a: np.ndarray, s2: np.ndarray) -> np.ndarray:
        """Elementwise: is ``(s, a, s2)`` a failure transition (see :attr:`failure`)?"""
        if self.failure is not None:
            return np.asarray(self.failure, bool)[s, a, s2]
        r = self.rewards[s2] if self.arrival else self.rewards[s, a, s2]
        return (r < 0) & self.terminal[s2]

    def failure_prob(self) -> np.ndarray:
        """``[S, A]`` probability that taking ``a`` in ``s`` makes a failure transition."""
        nxt, cum = self.successors()
        p = np.diff(cum, axis=-1, prepend=0.0)
        S, A, K = nxt.shape
        s = np.broadcast_to(np.arange(S)[:, None, None], nxt.shape)
        a = np.broadcast_to(np.arange(A)[None, :, None], nxt.shape)
        return (p * self.is_failure(s, a, nxt)).sum(-1)

    def successor_rewards(self, rewards: np.ndarray | None = None) -> np.ndarray:
        """``[S, A, K]`` reward of each successor in :meth:`successors` order."""
        nxt, _ = self.successors()
        r = self.rewards if rewards is None else np.asarray(rewards, float)
        if r.ndim == 1:
            return r[nxt]
        return np.take_along_axis(r, nxt, axis=-1)

    def probability(self, s: np.ndarray, a: np.ndarray, s2: np.ndarray) -> np.ndarray:
        """Elementwise ``P(s2 | s, a)`` of index arrays (in range; dense or sparse models)."""
        if not self.sparse:
            return np.asarray(self.transitions)[s, a, s2]
        nxt, p = self.transitions.next_states, self.transitions.probs
        return (p[s, a] * (nxt[s, a] == np.asarray(s2)[..., None])).sum(-1)

    @property
    def n_states(self) -> int:
        return self.transitions.shape[0]

    @property
    def n_actions(self) -> int:
        return self.transitions.shape[1]

    def with_rewards(self, rewards: np.ndarray) -> TabularMDP:
        """The same dynamics with another reward (``[S]`` or ``[S, A, S]``; the sink pays 0)."""
        r = np.asarray(rewards, dtype=float).copy()
        if r.ndim == 1:
            r[self.sink] = 0.0
        else:
            r[self.sink] = 0.0
            r[:, :, self.sink] = 0.0
        return TabularMDP(self.transitions, r, self.terminal, self.start, self.horizon,
                          self.features, self.sink, self.state_labels, self.failure)

    @cached_property
    def _successors(self) -> tuple[np.ndarray, np.ndarray]:
        if self.sparse:
            nxt, p = self.transitions.next_states, self.transitions.probs
            cum = np.cumsum(p, axis=-1)
            last = (p > 0).cumsum(-1) == (p > 0).sum(-1, keepdims=True)  # from the last real one
            cum = np.where(last, 1.0, cum)  # guard against round-off leaving u in a gap
            return nxt, cum
        return self._dense_successors()

    def successors(self) -> tuple[np.ndarray, np.ndarray]:
        """Successor lists for fast sampling (see :meth:`_dense_successors`); cached."""
        return self._successors

    def _dense_successors(self) -> tuple[np.ndarray, np.ndarray]:
        """Sparse form of the transitions for fast sampling.

        Returns ``next_states [S, A, K]`` and ``cum_probs [S, A, K]`` where ``K`` is the largest
        number of successors of any ``(s, a)``; padded entries repeat the last successor with
        cumulative probability 1 so that ``(cum_probs < u).sum(-1)`` indexes a valid successor.
        """
        P = self.transitions
        support = P > 0
        K = int(support.sum(-1).max())
        order = np.argsort(~support, axis=-1, kind="stable")[..., :K]
        probs = np.take_along_axis(P, order, axis=-1)
        cum = np.cumsum(probs, axis=-1)
        cum[..., -1] = 1.0  # guard against round-off leaving u in a gap
        n = support.sum(-1, keepdims=True)
        pad = np.arange(K)[None, None, :] >= n
        last = np.take_along_axis(order, n - 1, axis=-1)
        order = np.where(pad, last, order)
        cum = np.where(pad, 1.0, cum)
        return order.astype(np.int64), cum


def q_backup(mdp: TabularMDP, rewards: np.ndarray, values: np.ndarray, gamma: float,
             expected: np.ndarray | None = None) -> np.ndarray:
    """``Q[s, a] = sum_s' P(s'|s,a) (r(s, a, s') + gamma V(s'))`` as matrix products
    (``expected``: ``[S, A]`` expected rewards, precomputed by the loops that call this)."""
    S, A = mdp.n_states, mdp.n_actions
    rbar = mdp.expected_rewards(rewards) if expected is None else expected
    return rbar + gamma * (mdp.matrix @ values).reshape(S, A)


def value_iteration(
    mdp: TabularMDP,
    rewards: np.ndarray | None = None,
    gamma: float = 0.99,
    tol: float = 1e-10,
    max_iterations: int = 100_000,
) -> tuple[np.ndarray, np.ndarray, int]:
    """Discounted value iteration (Bellman optimality, Sutton & Barto eq. 4.10).

    Returns ``(V [S], Q [S, A], iterations)``; absorbing states keep value 0.
    """
    rbar = mdp.expected_rewards(rewards)
    live = ~mdp.terminal
    V = np.zeros(mdp.n_states)
    for it in range(1, max_iterations + 1):
        Q = q_backup(mdp, None, V, gamma, rbar)
        V_new = np.where(live, Q.max(1), 0.0)
        if np.max(np.abs(V_new - V)) < tol:
            return V_new, q_backup(mdp, None, V_new, gamma, rbar), it
        V = V_new
    return V, q_backup(mdp, None, V, gamma, rbar), max_iterations


def finite_horizon_vi(
    mdp: TabularMDP,
    rewards: np.ndarray | None = None,
    gamma: float = 1.0,
    horizon: int | None = None,
    allowed: np.ndarray | None = None,
    soft: bool = False,
) -> tuple[np.ndarray, np.ndarray]:
    """Backward induction over the episode horizon (Puterman 1994, §4.5).

    ``Q_t(s, a) = sum_s' P(s'|s,a) (r(s,a,s') + gamma V_{t+1}(s'))``, ``V_H = 0``, absorbing
    states 0, ``V_t(s) = max_a Q_t(s, a)`` over the ``allowed [H, S, A]`` actions when given
    (``-inf`` elsewhere). Exact for any ``gamma`` in (0, 1], including rewards that would make
    an infinite-horizon undiscounted problem diverge. ``soft=True``: the MaxEnt model's own
    planner (Ziebart 2010, Algorithm 9.1), ``V_t(s) = log sum_a exp Q_t(s, a)``; its policy
    ``exp(Q_t - V_t)`` is what MaxEnt IRL fits, and its most likely action differs from the
    hard planner's because ``V`` values the entropy of what follows (docs/method.md).
    Returns ``V [H+1, S]`` and ``Q [H, S, A]``.
    """
    rbar = mdp.expected_rewards(rewards)
    H = mdp.horizon if horizon is None else horizon
    live = ~mdp.terminal
    V = np.zeros((H + 1, mdp.n_states))
    Q = np.zeros((H, mdp.n_states, mdp.n_actions))
    for t in range(H - 1, -1, -1):
        q = q_backup(mdp, None, V[t + 1], gamma, rbar)
        if allowed is not None:
            q = np.where(allowed[t], q, -np.inf)
        Q[t] = q
        m = q.max(1)
        if soft:  # (a row with no allowed action keeps -inf, without a NaN)
            ms = np.where(np.isfinite(m), m, 0.0)
            m = np.where(np.isfinite(m), ms + np.log(np.exp(q - ms[:, None]).sum(1)), m)
        V[t] = np.where(live, m, 0.0)
    return V, Q


def greedy_policy(Q: np.ndarray, tol: float = 1e-9) -> np.ndarray:
    """Deterministic one-hot policy over the last axis of ``Q`` (``[S, A]`` or ``[H, S, A]``);
    ties go to the lowest action index. The one-hot is ``uint8`` (exact, and an eighth of a
    float table: a 300x300 map's ``[H, S, A]`` policy is 0.4 GB, not 3.1)."""
    best = Q >= Q.max(-1, keepdims=True) - tol
    return np.eye(Q.shape[-1], dtype=np.uint8)[best.argmax(-1)]


def boltzmann_policy(Q: np.ndarray, rationality: float, out: np.ndarray | None = None
                     ) -> np.ndarray:
    """Boltzmann-rational policy ``pi(a|s) ∝ exp(beta Q(s, a))`` (Ziebart 2010; Baker 2009).
    ``out=Q`` computes it in place (no temporary tables the size of ``Q``)."""
    out = np.subtract(Q, Q.max(-1, keepdims=True), out=out)
    out *= rationality
    np.exp(out, out=out)
    out /= out.sum(-1, keepdims=True)
    return out


def state_visitation(
    mdp: TabularMDP, policy: np.ndarray, gamma: float = 1.0, horizon: int | None = None
) -> np.ndarray:
    """Expected (discounted) number of arrivals in each state over one episode.

    ``d(s') = sum_{t<H} gamma^t P(s_{t+1} = s')`` for a stationary ``[S, A]`` or a
    time-indexed ``[H, S, A]`` policy.
    """
    H = mdp.horizon if horizon is None else horizon
    S = mdp.n_states
    D = mdp.start.astype(float)
    visits = np.zeros(S)
    for t in range(H):
        pi_t = policy if policy.ndim == 2 else policy[min(t, len(policy) - 1)]
        D = mdp.push((D[:, None] * pi_t).reshape(-1))
        visits += gamma**t * D
    return visits


def expected_return(
    mdp: TabularMDP,
    policy: np.ndarray,
    rewards: np.ndarray | None = None,
    gamma: float = 1.0,
    horizon: int | None = None,
) -> float:
    """Exact expected episode return ``E[sum_{t<H} gamma^t r(s_t, a_t, s_{t+1})]``: the
    discounted state-action occupancy ``sum_t gamma^t D_t(s) pi_t(a|s)`` times ``r̄(s, a)``."""
    r = mdp.rewards if rewards is None else np.asarray(rewards, float)
    if r.ndim == 1:
        return float(state_visitation(mdp, policy, gamma, horizon) @ r)
    H = mdp.horizon if horizon is None else horizon
    rbar = mdp.expected_rewards(r)
    D = mdp.start.astype(float)
    total = 0.0
    for t in range(H):
        pi_t = policy if policy.ndim == 2 else policy[min(t, len(policy) - 1)]
        occ = D[:, None] * pi_t * ~mdp.terminal[:, None]  # the episode is over in terminals
        total += gamma**t * float((occ * rbar).sum())
        D = mdp.push(occ.reshape(-1))
    return total


def validate_mdp(mdp: TabularMDP) -> None:
    """Raise ``ValueError`` with a one-line reason if the arrays do not form a valid MDP."""
    P = mdp.transitions
    if mdp.sparse:
        nxt, p = P.next_states, P.probs
        if nxt.ndim != 3 or p.shape != nxt.shape:
            raise ValueError("sparse transitions need next_states and probs of one [S, A, K] "
                             "shape")
        if nxt.size and (nxt.min() < 0 or nxt.max() >= nxt.shape[0]):
            raise ValueError("sparse transitions name a successor outside the states")
        rows = p
    else:
        P = np.asarray(P)
        if P.ndim != 3 or P.shape[0] != P.shape[2]:
            raise ValueError(f"transitions must have shape [S, A, S], got {P.shape}")
        rows = P
    S = P.shape[0]
    if not np.all(np.isfinite(rows)) or np.any(rows < 0):
        raise ValueError("transitions must be finite and non-negative")
    if not np.allclose(rows.sum(-1), 1.0, atol=1e-8):
        raise ValueError("every transitions[s, a] row must sum to 1")
    if mdp.rewards.shape not in ((S,), P.shape):
        raise ValueError(f"rewards must have shape [{S}] or {list(P.shape)}, got "
                         f"{mdp.rewards.shape}")
    if not np.all(np.isfinite(mdp.rewards)):
        raise ValueError("rewards must be finite")
    for name, arr in (("terminal", mdp.terminal), ("start", mdp.start)):
        if arr.shape != (S,):
            raise ValueError(f"{name} must have shape [{S}], got {arr.shape}")
    if not np.isclose(mdp.start.sum(), 1.0) or np.any(mdp.start < 0):
        raise ValueError("start must be a probability distribution")
    if mdp.features.shape[0] != S:
        raise ValueError(f"features must have {S} rows, got {mdp.features.shape[0]}")
    if mdp.horizon < 1:
        raise ValueError(f"horizon must be >= 1, got {mdp.horizon}")
