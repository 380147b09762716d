"""Maximum-Entropy IRL on tabular MDPs (Ziebart et al. 2008; discounted causal form, Ziebart
2010 ch. 6 and Bloem & Bambos 2014), with a linear reward ``r(s) = phi(s) · theta``.

One gradient evaluation is two exact passes over the finite horizon ``H``:

* backward soft value iteration (Ziebart 2010, Algorithm 9.1, with discount)::

      Q_t(s, a) = sum_s' P(s'|s,a) [ r(s') + gamma V_{t+1}(s') ],   V_H = 0
      V_t(s)    = log sum_a exp Q_t(s, a)      (0 in absorbing states: the episode is over)
      pi_t(a|s) = exp(Q_t(s, a) - V_t(s))

* forward state visitation with the *same* discount::

      D_0 = p0,   D_{t+1}(s') = sum_{s,a} D_t(s) pi_t(a|s) P(s'|s,a)   (mass that reached an
      absorbing state stops),   E[mu] = sum_{t<H} gamma^t D_{t+1} · phi

The objective minimised is the dual ``L(theta) = p0 · V_0 - theta · mu_D`` (the negative
log-likelihood of the demonstrations under the max-causal-entropy policy when ``gamma = 1``),
whose gradient is exactly ``E[mu] - mu_D`` (Ziebart 2008, eq. 6), where
``mu_D = mean_demos sum_t gamma^t phi(s_{t+1})``. Planning and visitation use the same
``gamma``, so the gradient stays exact for ``gamma < 1`` (unlike planners that drop it).

The passes run as numba kernels over the sparse successor lists (a handful of successors per
``(s, a)``); :func:`soft_passes_numpy` is the dense numpy reference the tests compare against.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from tiebreak.irl.optim import Adam
from tiebreak.mdp import TabularMDP
from tiebreak.trajectories import Episodes

try:
    import numba
except ImportError:  # pragma: no cover - numba is a dependency; this keeps the math importable
    numba = None


@dataclass(frozen=True)
class MaxEntResult:
    """What MaxEnt IRL recovered and how it got there."""

    theta: np.ndarray
    """``[F]`` reward weights."""
    rewards: np.ndarray
    """``[S]`` recovered arrival reward ``phi · theta`` (0 in the sink)."""
    loss: np.ndarray
    """``[iterations]`` dual objective ``p0·V_0 - theta·mu_D`` before each step."""
    grad_norm: np.ndarray
    """``[iterations]`` ``||E[mu] - mu_D||_2`` before each step."""
    feature_expectations: np.ndarray
    """``[F]`` demonstrations' discounted feature counts ``mu_D``."""


def soft_passes_numpy(P: np.ndarray, r: np.ndarray, absorbing: np.ndarray, p0: np.ndarray,
                      H: int, gamma: float) -> tuple[float, np.ndarray]:
    """Dense reference: returns ``(p0 · V_0, discounted state visitation [S])``."""
    S, A, _ = P.shape
    P2 = P.reshape(S * A, S)
    V = np.zeros(S)
    log_pi = np.empty((H, S, A))
    for t in range(H - 1, -1, -1):
        Q = (P2 @ (r + gamma * V)).reshape(S, A)
        m = Q.max(1)
        V = np.where(absorbing, 0.0, m + np.log(np.exp(Q - m[:, None]).sum(1)))
        log_pi[t] = Q - V[:, None]
    v0 = float(p0 @ V)
    D = p0.astype(float).copy()
    visits = np.zeros(S)
    for t in range(H):
        D = (D[:, None] * np.exp(log_pi[t])).reshape(-1) @ P2
        visits += gamma**t * D
        D[absorbing] = 0.0
    return v0, visits


if numba is not None:

    @numba.njit(cache=True, fastmath=False)
    def _soft_passes_sparse(nxt, prob, r, absorbing, p0, H, gamma, pi, V, D, Dn, visits):
        S, A, K = nxt.shape
        for s in range(S):
            V[s] = 0.0
        for t in range(H - 1, -1, -1):
            # backward: V holds V_{t+1}; write V_t into D (scratch) then swap
            for s in range(S):
                if absorbing[s]:
                    D[s] = 0.0
                    for a in range(A):
                        pi[t, s, a] = 1.0 / A
                    continue
                m = -np.inf
                for a in range(A):
                    q = 0.0
                    for k in range(K):
                        sp = nxt[s, a, k]
                        q += prob[s, a, k] * (r[sp] + gamma * V[sp])
                    pi[t, s, a] = q
                    if q > m:
                        m = q
                z = 0.0
                for a in range(A):
                    e = np.exp(pi[t, s, a] - m)
                    pi[t, s, a] = e
                    z += e
                D[s] = m + np.log(z)
                inv = 1.0 / z
                for a in range(A):
                    pi[t, s, a] *= inv
            for s in range(S):
                V[s] = D[s]
        v0 = 0.0
        for s in range(S):
            v0 += p0[s] * V[s]
            D[s] = p0[s]
            visits[s] = 0.0
        disc = 1.0
        for t in range(H):
            for s in range(S):
                Dn[s] = 0.0
            for s in range(S):
                d = D[s]
                if d == 0.0:
                    continue
                for a in range(A):
                    w = d * pi[t, s, a]
                    for k in range(K):
                        Dn[nxt[s, a, k]] += w * prob[s, a, k]
            for s in range(S):
                visits[s] += disc * Dn[s]
                D[s] = 0.0 if absorbing[s] else Dn[s]
            disc *= gamma
        return v0


if numba is not None:

    @numba.njit(cache=True)
    def _adam_loop(nxt, prob, phi, mu_D, absorbing, p0, H, gamma, theta, iterations, lr, l2,
                   losses, norms, tol):
        """The whole Adam optimisation in one compiled loop (same maths as the Python loop);
        stops once the gradient norm is at most ``tol``. Returns the steps taken."""
        S, A, _ = nxt.shape
        F = phi.shape[1]
        pi = np.empty((H, S, A))
        V, D, Dn, visits = np.empty(S), np.empty(S), np.empty(S), np.empty(S)
        m, v = np.zeros(F), np.zeros(F)
        r = np.empty(S)
        g = np.empty(F)
        b1, b2, eps = 0.9, 0.999, 1e-8
        for it in range(iterations):
            for s in range(S):
                acc = 0.0
                for f in range(F):
                    acc += phi[s, f] * theta[f]
                r[s] = acc
            v0 = _soft_passes_sparse(nxt, prob, r, absorbing, p0, H, gamma, pi, V, D, Dn,
                                     visits)
            loss, gn = v0, 0.0
            for f in range(F):
                acc = 0.0
                for s in range(S):
                    acc += visits[s] * phi[s, f]
                g[f] = acc - mu_D[f] + l2 * theta[f]
                loss += -theta[f] * mu_D[f] + 0.5 * l2 * theta[f] * theta[f]
                gn += g[f] * g[f]
            losses[it] = loss
            norms[it] = np.sqrt(gn)
            if norms[it] <= tol:
                return it + 1
            c1 = 1.0 - b1 ** (it + 1)
            c2 = 1.0 - b2 ** (it + 1)
            for f in range(F):
                m[f] = b1 * m[f] + (1 - b1) * g[f]
                v[f] = b2 * v[f] + (1 - b2) * g[f] * g[f]
                theta[f] -= lr * (m[f] / c1) / (np.sqrt(v[f] / c2) + eps)
        return iterations


def _sparse(P: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Successor lists ``[S, A, K]`` with their probabilities (padding has probability 0)."""
    support = P > 0
    K = max(1, int(support.sum(-1).max()))
    order = np.argsort(~support, axis=-1, kind="stable")[..., :K]
    return order.astype(np.int64), np.take_along_axis(P, order, axis=-1) * np.take_along_axis(
        support, order, axis=-1)


class SoftPlanner:
    """Evaluates ``(p0 · V_0, visitation)`` for many rewards on fixed dynamics, reusing buffers."""

    def __init__(self, P: np.ndarray, absorbing: np.ndarray, p0: np.ndarray, H: int,
                 gamma: float, backend: str = "auto"):
        self.P, self.absorbing, self.p0 = P, np.asarray(absorbing, bool), np.asarray(p0, float)
        self.H, self.gamma = int(H), float(gamma)
        self.backend = ("numba" if numba is not None else "numpy") if backend == "auto" else backend
        if self.backend == "numba":
            S, A, _ = P.shape
            self.nxt, self.prob = _sparse(P)
            self.pi = np.empty((self.H, S, A))
            self.V, self.D, self.Dn, self.visits = (np.empty(S) for _ in range(4))

    def __call__(self, r: np.ndarray) -> tuple[float, np.ndarray]:
        if self.backend == "numpy":
            return soft_passes_numpy(self.P, r, self.absorbing, self.p0, self.H, self.gamma)
        v0 = _soft_passes_sparse(self.nxt, self.prob, np.ascontiguousarray(r, dtype=float),
                                 self.absorbing, self.p0, self.H, self.gamma, self.pi, self.V,
                                 self.D, self.Dn, self.visits)
        return float(v0), self.visits.copy()


def demo_feature_expectations(features: np.ndarray, demos: Episodes,
                              gamma: float) -> np.ndarray:
    """``mu_D = mean_i sum_{t < len_i} gamma^t phi(s^i_{t+1})``."""
    H = demos.actions.shape[1]
    w = (np.arange(H)[None, :] < demos.lengths[:, None]) * gamma ** np.arange(H)[None, :]
    return np.einsum("nt,ntf->f", w, features[demos.states[:, 1:]]) / len(demos)


def maxent_irl(
    transitions: np.ndarray,
    features: np.ndarray,
    start: np.ndarray,
    horizon: int,
    gamma: float,
    demo_states: np.ndarray,
    demo_actions: np.ndarray,
    demo_lengths: np.ndarray | None = None,
    terminal: np.ndarray | None = None,
    iterations: int = 300,
    lr: float = 0.1,
    l2: float = 0.0,
    theta0: np.ndarray | None = None,
    backend: str = "auto",
    callback: Callable[[int], None] | None = None,
    tol: float = 0.0,
) -> MaxEntResult:
    """MaxEnt IRL on any tabular MDP given as arrays; Adam (Kingma & Ba 2015) on the dual.

    Args:
        transitions: ``[S, A, S]`` ``P(s'|s,a)``.
        features: ``[S, F]`` state features; the learned reward is ``features @ theta``.
        start: ``[S]`` start distribution.
        horizon: steps per episode ``H``.
        gamma: discount in (0, 1], used by both passes and by ``mu_D``.
        demo_states: ``[N, H+1]`` state indices ``s_0..s_H`` (anything after the end is ignored).
        demo_actions: ``[N, H]`` action indices (-1 after the end).
        demo_lengths: ``[N]`` steps per demonstration; default: up to the first -1 action.
        terminal: ``[S]`` absorbing states (value 0, visitation stops there); default none.
        iterations, lr, l2: Adam steps (at most), step size and L2 penalty on ``theta``.
        tol: stop once ``||grad||_2 <= tol`` (the regularised dual's gradient; with ``l2 > 0``
            its optimum is finite, so the test is reachable).
    """
    P = np.asarray(transitions, float)
    S = P.shape[0]
    demo_actions = np.asarray(demo_actions)
    if demo_lengths is None:
        demo_lengths = np.where((demo_actions < 0).any(1), (demo_actions < 0).argmax(1),
                                demo_actions.shape[1])
    demos = Episodes(demo_actions, np.zeros(demo_actions.shape), np.asarray(demo_lengths),
                     np.zeros(len(demo_actions), bool), np.asarray(demo_states))
    demos.validate(P.shape[1], S)
    absorbing = np.zeros(S, bool) if terminal is None else np.asarray(terminal, bool)
    phi = np.asarray(features, float)
    mu_D = demo_feature_expectations(phi, demos, gamma)
    plan = SoftPlanner(P, absorbing, start, horizon, gamma, backend)
    theta = np.zeros(phi.shape[1]) if theta0 is None else np.asarray(theta0, float).copy()
    losses, norms = np.empty(iterations), np.empty(iterations)
    steps = int(iterations)
    if plan.backend == "numba" and callback is None:
        steps = _adam_loop(plan.nxt, plan.prob, np.ascontiguousarray(phi), mu_D, plan.absorbing,
                           plan.p0, plan.H, plan.gamma, theta, int(iterations), float(lr),
                           float(l2), losses, norms, float(tol))
        iterations = 0  # done
    opt = Adam(theta, lr)
    for it in range(iterations):
        v0, visits = plan(phi @ theta)
        g = visits @ phi - mu_D + l2 * theta
        losses[it] = v0 - theta @ mu_D + 0.5 * l2 * theta @ theta
        norms[it] = np.sqrt(g @ g)
        if norms[it] <= tol:
            steps = it + 1
            break
        opt.step(theta, g)
        if callback is not None:
            callback(it)
    losses, norms = losses[:steps], norms[:steps]
    if not np.all(np.isfinite(theta)):
        raise FloatingPointError("MaxEnt IRL diverged (non-finite weights); lower irl.lr")
    return MaxEntResult(theta, phi @ theta, losses, norms, mu_D)


def maxent_irl_mdp(mdp: TabularMDP, demos: Episodes, gamma: float, **kwargs
                   ) -> MaxEntResult:
    """:func:`maxent_irl` on a :class:`TabularMDP` (its terminals and sink are absorbing)."""
    res = maxent_irl(mdp.transitions, mdp.features, mdp.start, mdp.horizon, gamma,
                     demos.states, demos.actions, demos.lengths, mdp.terminal, **kwargs)
    rewards = res.rewards.copy()
    rewards[mdp.sink] = 0.0
    return MaxEntResult(res.theta, rewards, res.loss, res.grad_norm, res.feature_expectations)


def live_model(mdp: TabularMDP) -> TabularMDP:
    """The model with nothing absorbing: terminal states move to the sink and the sink loops,
    every episode lasts the full horizon, and the sink pays its own (learned) reward."""
    import dataclasses

    return dataclasses.replace(mdp, terminal=np.zeros(mdp.n_states, bool))


def maxent_irl_absorbing(mdp: TabularMDP, demos: Episodes, gamma: float, **kwargs
                         ) -> MaxEntResult:
    """MaxEnt IRL with a learned reward for the absorbing state (the finite-horizon form of
    Kostrikov et al. 2019, "Discriminator-Actor-Critic", §4.2).

    With terminals absorbing at value 0, an episode's length depends on the policy, so adding a
    constant ``c`` to every reward changes which policy is best (ending early saves ``c`` per
    remaining step): the dual's optimum is not shift invariant, and with few demonstrations it
    lands on rewards negative almost everywhere, whose planner heads for the nearest terminal
    state. Here every episode lasts the full horizon ``H``: a terminal state moves to the sink
    and the sink loops, paying a reward of its own (an extra indicator feature) on every
    remaining step, and the demonstrations' feature counts include those steps. Rewards are then
    identified up to a constant like in any fixed-length MDP, and the planner for them compares
    ending (sink reward for the rest of the horizon) with continuing on equal terms.
    """
    H = mdp.horizon
    live = live_model(mdp)
    sink = np.zeros((mdp.n_states, 1))
    sink[mdp.sink] = 1.0
    phi = np.hstack([mdp.features, sink])
    actions = np.where(demos.actions >= 0, demos.actions, 0)  # any action: P is the same there
    res = maxent_irl(live.transitions, phi, live.start, H, gamma, demos.states, actions,
                     np.full(len(demos), H), None, **kwargs)
    return res
