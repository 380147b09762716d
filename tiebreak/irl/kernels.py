"""The soft passes of MaxEnt IRL as numba kernels over sparse successor lists, and the dense
numpy reference the tests compare them with (the recurrences: :mod:`tiebreak.irl.maxent`)."""

from __future__ import annotations

import numba
import numpy as np

from tiebreak.irl.vecmath import exp_nonpositive
from tiebreak.mdp import SparseTransitions


def soft_passes_numpy(P: np.ndarray, r: np.ndarray, absorbing: np.ndarray, p0: np.ndarray,
                      H: int, gamma: float, out_pi: np.ndarray | None = None
                      ) -> tuple[float, np.ndarray]:
    """Dense reference: returns ``(p0 · V_0, discounted state visitation [S])``; the soft
    policy ``pi_t(a|s)`` goes to ``out_pi`` (``[H, S, A]``) when given."""
    P = np.asarray(P)  # a SparseTransitions densifies: this is the reference
    S, A, _ = P.shape
    P2 = P.reshape(S * A, S)
    V = np.zeros(S)
    log_pi = np.empty((H, S, A))
    for t in range(H - 1, -1, -1):
        Q = (P2 @ (r + gamma * V)).reshape(S, A)
        m = Q.max(1)
        V = np.where(absorbing, 0.0, m + np.log(np.exp(Q - m[:, None]).sum(1)))
        log_pi[t] = Q - V[:, None]
        log_pi[t, absorbing] = -np.log(A)  # (uniform, as the numba passes: an absorbing
        # start state's mass moves at t = 0 by a policy that sums to 1)
    v0 = float(p0 @ V)
    if out_pi is not None:
        out_pi[:] = np.exp(log_pi)
    D = p0.astype(float).copy()
    visits = np.zeros(S)
    for t in range(H):
        D = (D[:, None] * np.exp(log_pi[t])).reshape(-1) @ P2
        visits += gamma**t * D
        D[absorbing] = 0.0
    return v0, visits



@numba.njit(cache=True)
def reachable(nxt, prob, absorbing, reach):
    """Completes ``reach [H, S]`` (1 where state ``s`` can be occupied at step ``t``; seeded
    with the start's support at ``t = 0`` and any demonstrated ``(t, s)``) forward: the
    positive-probability successors of a marked state are marked one step later (an
    absorbing state's mass stops after step 0, as in the forward pass). Only these
    ``(t, s)`` need ``V_t`` and ``pi_t``."""
    S, A, K = nxt.shape
    H = reach.shape[0]
    for t in range(H - 1):
        for s in range(S):
            if reach[t, s] == 0 or (absorbing[s] and t > 0):
                continue
            for a in range(A):
                for k in range(K):
                    if prob[s, a, k] > 0.0:
                        reach[t + 1, nxt[s, a, k]] = 1
    return reach

@numba.njit(cache=True, fastmath=False, nogil=True)
def soft_passes_sparse(nxt, prob, r, absorbing, p0, H, gamma, reach, pi, V, D, Dn, visits):
    S, A, K = nxt.shape
    X = np.empty(S * A)  # Q_t - max_a Q_t of the states computed at t, packed, then exp
    M = np.empty(S)  # their max_a Q_t
    idx = np.empty(S, np.int64)  # and their indices
    fb = np.empty(S * A)
    ib = fb.view(np.int64)
    for s in range(S):
        V[s] = 0.0
    for t in range(H - 1, -1, -1):
        # backward: V holds V_{t+1}; W = r + gamma V_{t+1} once per state, then V_t goes to
        # D (scratch) and is swapped in. Only states reachable at t are computed (exact: no
        # reachable state reads another's V_t); the rest hold 0, and their pi_t stays as
        # initialised. (Serial: a parallel loop here would synchronise H times per pass)
        for s in range(S):
            Dn[s] = r[s] + gamma * V[s]
        n = 0
        for s in range(S):
            if reach[t, s] == 0:
                D[s] = 0.0
                continue
            if absorbing[s]:
                D[s] = 0.0
                for a in range(A):
                    pi[t, s, a] = 1.0 / A
                continue
            m = -np.inf
            base = n * A
            for a in range(A):
                q = 0.0
                for k in range(K):
                    q += prob[s, a, k] * Dn[nxt[s, a, k]]
                X[base + a] = q
                if q > m:
                    m = q
            for a in range(A):
                X[base + a] -= m
            M[n] = m
            idx[n] = s
            n += 1
        exp_nonpositive(X, n * A, fb, ib)  # all of step t's at once: vectorised
        for j in range(n):
            s = idx[j]
            base = j * A
            z = 0.0
            for a in range(A):
                z += X[base + a]
            D[s] = M[j] + np.log(z)
            inv = 1.0 / z
            for a in range(A):
                pi[t, s, a] = X[base + a] * inv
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
            if Dn[s] < 1e-280:  # flush mass too small to matter before it goes subnormal
                Dn[s] = 0.0
            visits[s] += disc * Dn[s]
            D[s] = 0.0 if absorbing[s] else Dn[s]
        disc *= gamma
    return v0



@numba.njit(cache=True, nogil=True)
def adam_loop(nxt, prob, phi, mu_D, absorbing, p0, H, gamma, reach, theta, iterations, lr,
               l2, losses, norms, tol):
    """The whole Adam optimisation in one compiled loop (same maths as the Python loop);
    stops once the gradient norm is at most ``tol``. Returns the steps taken."""
    S, A, _ = nxt.shape
    F = phi.shape[1]
    pi = np.full((H, S, A), 1.0 / A)  # (``reach``: the planner's, demonstrations included)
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
        v0 = soft_passes_sparse(nxt, prob, r, absorbing, p0, H, gamma, reach, pi, V, D,
                                 Dn, visits)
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



@numba.njit(cache=True, nogil=True)
def hessian_sparse(nxt, prob, phi, absorbing, p0, H, gamma, reach, pi, Dall, Psi, Psin,
                    Phi, out):
    """The exact Jacobian of ``E[mu]`` (the Hessian of ``p0·V_0``) under the soft policy
    ``pi`` of the last pass::

        J = sum_t gamma^t sum_s D_t(s) Cov_{a ~ pi_t(.|s)} [Phi_t(s, a)]

    with ``D_t`` the state distribution before step ``t`` (as the forward pass moves it)
    and ``Phi_t(s, a) = sum_s' P(s'|s,a) (phi(s') + gamma Psi_{t+1}(s'))`` the gradient of
    ``Q_t(s, a)``, ``Psi_t(s) = sum_a pi_t(a|s) Phi_t(s, a)`` that of ``V_t(s)`` (0 in
    absorbing states): since ``d pi = pi (dQ - dV)``, differentiating the forward pass
    gives the covariance of the actions' future feature counts. One forward sweep and one
    backward sweep, no exponential; fills the upper triangle of ``out`` and mirrors it."""
    S, A, K = nxt.shape
    F = phi.shape[1]
    for s in range(S):
        Dall[0, s] = p0[s]
    for t in range(H - 1):
        for s in range(S):
            Dall[t + 1, s] = 0.0
        for s in range(S):
            d = Dall[t, s]
            if d == 0.0:
                continue
            for a in range(A):
                w = d * pi[t, s, a]
                for k in range(K):
                    Dall[t + 1, nxt[s, a, k]] += w * prob[s, a, k]
        for s in range(S):
            if absorbing[s] or Dall[t + 1, s] < 1e-280:
                Dall[t + 1, s] = 0.0
    for i in range(F):
        for j in range(F):
            out[i, j] = 0.0
    for s in range(S):
        for f in range(F):
            Psi[s, f] = 0.0
    for t in range(H - 1, -1, -1):
        disc = gamma ** t
        for s in range(S):
            for f in range(F):
                Psin[s, f] = 0.0
            if reach[t, s] == 0 or absorbing[s]:
                continue
            for a in range(A):
                for f in range(F):
                    Phi[a, f] = 0.0
                for k in range(K):
                    p = prob[s, a, k]
                    if p == 0.0:
                        continue
                    j = nxt[s, a, k]
                    for f in range(F):
                        Phi[a, f] += p * (phi[j, f] + gamma * Psi[j, f])
                for f in range(F):
                    Psin[s, f] += pi[t, s, a] * Phi[a, f]
            d = Dall[t, s]
            if d == 0.0:
                continue
            for a in range(A):
                w = disc * d * pi[t, s, a]
                if w == 0.0:
                    continue
                for i in range(F):
                    wx = w * (Phi[a, i] - Psin[s, i])
                    for j in range(i, F):
                        out[i, j] += wx * (Phi[a, j] - Psin[s, j])
        Psi, Psin = Psin, Psi
    for i in range(F):
        for j in range(i):
            out[i, j] = out[j, i]
    return out


def successor_lists(P: np.ndarray | SparseTransitions) -> tuple[np.ndarray, np.ndarray]:
    """Successor lists ``[S, A, K]`` with their probabilities (padding has probability 0)."""
    if not isinstance(P, SparseTransitions):
        P = SparseTransitions.from_dense(P)
    return np.ascontiguousarray(P.next_states), np.ascontiguousarray(P.probs, dtype=float)
