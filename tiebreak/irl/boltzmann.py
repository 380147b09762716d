"""Boltzmann-rational IRL: the reward whose *hard* optimal values explain the demonstrations.

The demonstrator model of Bayesian IRL (Ramachandran & Amir 2007, the thesis's reference [28])
and of reward learning in HRI (Jeon, Milli & Dragan 2020): the user acts by

    pi_t(a|s) = exp Q_t(s, a) / sum_b exp Q_t(s, b),                                  (1)
    Q_t(s, a) = sum_s' P(s'|s,a) [r(s') + gamma V_{t+1}(s')],   V_H = 0,  V = 0 absorbing,
    V_t(s)    = tau log sum_a exp(Q_t(s, a) / tau)   (-> max_a Q_t(s, a) as tau -> 0),  (2)

with ``r = phi theta`` (the rationality ``beta`` is the scale of ``theta``). With ``tau = 1``
the policy is MaxEnt IRL's soft policy (the fits coincide only with deterministic dynamics,
where MaxEnt's dual is this likelihood): its soft value credits every live step with up to ``log A`` of entropy, an
absorbing state none, so to match episodes that end where the demonstrator ended them the fit
lowers the reward of live states, and a planner for that reward heads for the nearest terminal
state (the termination bias; docs/method.md). With ``tau`` small the backup is the hard
planner's, so ending and continuing are valued as the demonstrator values them and the
planner for the recovered reward is the model's own most likely action: nothing is credited
that the user policy does not collect. A Boltzmann-rational demonstrator of a reward the
features express is then exactly inside the model.

Fitting maximises the mean log-likelihood of the demonstrated actions under (1) minus
``l2/2 ||theta||^2`` (MAP with a Gaussian prior) by L-BFGS. The gradient is exact and costs one
more sweep (reverse mode through the backward induction): with
``G_t(s, a) = n_t(s) pi_t(a|s) - n_t(s, a)`` (demonstrated counts per demonstration) the adjoint
``Qbar_t(s, a) = G_t(s, a) + Vbar_t(s) mu_t(a|s)`` flows forward like a visitation,
``Vbar_{t+1}(s') = gamma sum_{s,a} Qbar_t(s, a) P(s'|s,a)`` (0 where absorbing), with
``mu_t = softmax(Q_t / tau)`` the backup's weights, and ``d loss / d theta = phi^T rbar``,
``rbar(s') = sum_t sum_{s,a} Qbar_t(s, a) P(s'|s,a)``. The objective is not concave in
``theta``; the penalty path from the strongest penalty down (warm starts) is the continuation.
The penalty is chosen by held-out demonstration likelihood, as for MaxEnt IRL.
"""

from __future__ import annotations

import copy
import dataclasses
import functools
import threading
from collections.abc import Sequence
from typing import Any

import numba
import numpy as np
from scipy.sparse import issparse

from tiebreak.irl.crossval import Abandoned, on_threads
from tiebreak.irl.kernels import reachable, successor_lists
from tiebreak.irl.linear import LinearIRLResult, demo_feature_expectations, hstack_features
from tiebreak.irl.optim import lbfgs_to_tolerance
from tiebreak.irl.vecmath import exp_nonpositive
from tiebreak.mdp import TabularMDP
from tiebreak.runners import serial_blas
from tiebreak.trajectories import Episodes

FLUSH = 1e-15
"""The adjoint sweep drops an adjoint below ``FLUSH`` times the adjoint mass injected so far
(relative to the gradient's own scale), ..."""
FLUSH_BUDGET = 1000.0
"""... until all it dropped reaches ``FLUSH_BUDGET x FLUSH`` times that mass: the gradient then
moves by at most ``H x 1e-12`` of the mass (in L1), a digit L-BFGS never reads."""


@numba.njit(cache=True, nogil=True)
def _backward(nxt, prob, r, absorbing, gamma, tau, reach, off, ds, da, dw, M, G, Vn, Vc):
    """Backward induction (2) over the marked ``reach [H, S]``; stores the backup's weights
    ``mu_t(a|s)`` in ``M [H, S, A]`` (0 below 1e-280: no subnormal floats downstream) and,
    at every demonstrated step ``j`` (sorted by time, ``off [H + 1]``),
    ``G [j, a] = dw_j (pi_t(a|s_j) - [a = a_j])``. Returns the weighted negative
    log-likelihood ``-sum_j dw_j log pi_t(a_j|s_j)``. Step ``t``'s exponentials are packed
    and taken at once (vectorised, as in MaxEnt IRL's passes)."""
    S, A, K = nxt.shape
    H = reach.shape[0]
    X = np.empty(S * A)  # (Q_t - max_a Q_t) / tau of the states computed at t, packed
    Mx = np.empty(S)  # their max_a Q_t
    idx = np.empty(S, np.int64)  # and their indices
    fb = np.empty(S * A)
    ib = fb.view(np.int64)
    W = np.empty(S)
    q = np.empty(A)
    inv_tau = 1.0 / tau
    nll = 0.0
    Vn[:] = 0.0  # V_{t+1}; 0 in absorbing states and beyond the horizon
    for t in range(H - 1, -1, -1):
        for s in range(S):
            W[s] = r[s] + gamma * Vn[s]
        n = 0
        for s in range(S):
            Vc[s] = 0.0
            if reach[t, s] == 0 or absorbing[s]:
                continue
            m = -np.inf
            base = n * A
            for a in range(A):
                acc = 0.0
                for k in range(K):
                    acc += prob[s, a, k] * W[nxt[s, a, k]]
                X[base + a] = acc
                m = max(m, acc)
            for a in range(A):
                X[base + a] = (X[base + a] - m) * inv_tau
            Mx[n] = m
            idx[n] = s
            n += 1
        exp_nonpositive(X, n * A, fb, ib)
        for j in range(n):
            s = idx[j]
            base = j * A
            z = 0.0
            for a in range(A):
                z += X[base + a]
            Vc[s] = Mx[j] + tau * np.log(z)
            inv = 1.0 / z
            for a in range(A):
                mu = X[base + a] * inv
                M[t, s, a] = mu if mu >= 1e-280 else 0.0
        for j in range(off[t], off[t + 1]):  # the demonstrated steps at t: pi of (1)
            s = ds[j]
            m = -np.inf
            for a in range(A):
                acc = 0.0
                for k in range(K):
                    acc += prob[s, a, k] * W[nxt[s, a, k]]
                q[a] = acc
                m = max(m, acc)
            z = 0.0
            for a in range(A):
                z += np.exp(q[a] - m)
            nll -= dw[j] * (q[da[j]] - m - np.log(z))
            for a in range(A):
                G[j, a] = dw[j] * (np.exp(q[a] - m) / z - (1.0 if a == da[j] else 0.0))
        for s in range(S):
            Vn[s] = Vc[s]
    return nll

@numba.njit(cache=True, nogil=True, inline="always")
def _spread(nxt, prob, absorbing, gamma, s, a, w, rbar, Vbn):
    """Adjoint weight ``w`` of ``Q_t(s, a)`` to its successors' rewards and values."""
    for k in range(nxt.shape[2]):
        p = prob[s, a, k]
        if p > 0.0:
            n = nxt[s, a, k]
            rbar[n] += w * p
            if not absorbing[n]:
                Vbn[n] += gamma * w * p

@numba.njit(cache=True, nogil=True)
def _adjoint(nxt, prob, absorbing, gamma, reach, off, ds, M, G, rbar, Vb, Vbn, flush):
    """The reverse-mode sweep (module docstring): ``rbar [S]``, the loss's derivative with
    respect to every state's arrival reward; an adjoint below ``flush`` times the mass
    injected so far is dropped within a budget (:data:`FLUSH`, :data:`FLUSH_BUDGET`).
    Returns the adjoint mass dropped."""
    S, A, K = nxt.shape
    H = reach.shape[0]
    rbar[:] = 0.0
    Vb[:] = 0.0
    live = np.empty(S, np.int64)  # the states whose adjoint survived the flush, and count
    n = 0
    mass = 0.0  # sum of |G| injected so far: the scale of every adjoint that follows
    dropped = 0.0  # sum of the adjoints flushed so far
    for t in range(H):
        Vbn[:] = 0.0
        for i in range(n):
            s = live[i]
            v = Vb[s]
            if reach[t, s] == 0 or absorbing[s]:
                continue
            for a in range(A):
                w = v * M[t, s, a]
                if w != 0.0:
                    _spread(nxt, prob, absorbing, gamma, s, a, w, rbar, Vbn)
        for j in range(off[t], off[t + 1]):
            for a in range(A):
                mass += abs(G[j, a])
                _spread(nxt, prob, absorbing, gamma, ds[j], a, G[j, a], rbar, Vbn)
        # flush what cannot move the gradient: an adjoint below flush x the mass injected,
        # while all that was dropped stays within FLUSH_BUDGET x flush x the mass. A dropped
        # adjoint would have moved rbar (in L1) by at most its size per remaining step
        # (the weights mu and P are stochastic and gamma <= 1), so the gradient moves by at
        # most H x that budget; values below 1e-280 always go (no subnormal floats)
        floor = flush * mass
        budget = FLUSH_BUDGET * flush * mass
        n = 0
        for s in range(S):
            v = Vbn[s]
            Vb[s] = 0.0
            a = abs(v)
            if a < 1e-280:
                continue
            if a < floor and dropped + a <= budget:
                dropped += a
                continue
            Vb[s] = v
            live[n] = s
            n += 1
    return dropped


@dataclasses.dataclass(frozen=True)
class _Steps:
    """The demonstrated ``(t, s, a)`` sorted by time, each weighted ``1 / N``."""

    off: np.ndarray
    """``[H + 1]`` where each time step's entries start."""
    s: np.ndarray
    """``[J]`` states."""
    a: np.ndarray
    """``[J]`` actions."""
    w: np.ndarray
    """``[J]`` weights (``1 / N``: the loss is a mean over demonstrations)."""


def _steps(demos: Episodes, H: int) -> _Steps:
    step = demos.evidence_mask()[:, :H]  # (segment filtering may drop some steps)
    t = np.broadcast_to(np.arange(step.shape[1]), step.shape)[step]
    s, a = demos.states[:, : step.shape[1]][step], demos.actions[:, : step.shape[1]][step]
    order = np.argsort(t, kind="stable")
    off = np.searchsorted(t[order], np.arange(H + 1)).astype(np.int64)
    n = max(1, len(demos))
    return _Steps(off, s[order].astype(np.int64), a[order].astype(np.int64),
                  np.full(len(order), 1.0 / n))


class BoltzmannModel:
    """Loss and gradient of the penalised negative log-likelihood of (1) on fixed dynamics,
    reusing its buffers; :attr:`passes` counts backward + adjoint sweeps."""

    def __init__(self, mdp: TabularMDP, gamma: float, tau: float, *demos: Episodes):
        self.nxt, self.prob = successor_lists(mdp.transitions)
        self.absorbing = np.asarray(mdp.terminal, bool)
        self.gamma, self.tau, self.H = float(gamma), float(tau), int(mdp.horizon)
        S, A = mdp.n_states, mdp.n_actions
        self.reach = np.zeros((self.H, S), np.uint8)
        self.reach[0, np.asarray(mdp.start) > 0] = 1
        for eps in demos:  # a demonstrated (t, s) the model could not produce is planned too
            st = _steps(eps, self.H)
            t = np.repeat(np.arange(self.H), np.diff(st.off))
            self.reach[t, st.s] = 1
        reachable(self.nxt, self.prob, self.absorbing, self.reach)
        self.pi = np.empty((self.H, S, A))
        """``[H, S, A]`` the backup's weights ``mu_t(a|s)`` of the last call (scratch)."""
        self.Vn, self.Vc, self.rbar = np.empty(S), np.empty(S), np.empty(S)
        self.passes, self.hessians = 0, 0
        self.flush = FLUSH
        """The adjoint sweep's relative flush (0: only what would go subnormal)."""
        self.dropped = 0.0
        """The adjoint mass the last sweep flushed."""
        self.stop: threading.Event | None = None
        """Set by another thread to abandon this model's work (the next call raises)."""

    def clone(self) -> BoltzmannModel:
        """The same dynamics (shared, read-only) with buffers of its own, for another thread."""
        c = copy.copy(self)
        c.pi = np.empty_like(self.pi)
        c.Vn, c.Vc, c.rbar = (np.empty_like(self.Vn) for _ in range(3))
        c.passes, c.hessians, c.stop = 0, 0, None
        return c

    def nll(self, r: np.ndarray, st: _Steps, grad: bool = True
            ) -> tuple[float, np.ndarray | None]:
        """``(-mean log-likelihood, d/dr [S])`` of the demonstrated steps for arrival reward
        ``r`` (``grad=False``: the backward sweep alone, and ``None`` for the gradient)."""
        if self.stop is not None and self.stop.is_set():
            raise Abandoned
        self.passes += 1
        G = np.empty((len(st.s), self.nxt.shape[1]))
        r = np.ascontiguousarray(r, dtype=float)
        v = _backward(self.nxt, self.prob, r, self.absorbing, self.gamma, self.tau, self.reach,
                      st.off, st.s, st.a, st.w, self.pi, G, self.Vn, self.Vc)
        if not grad:
            return float(v), None
        self.dropped = _adjoint(self.nxt, self.prob, self.absorbing, self.gamma, self.reach,
                                st.off, st.s, self.pi, G, self.rbar, self.Vn, self.Vc,
                                self.flush)
        return float(v), self.rbar.copy()


def _fit(model: BoltzmannModel, phi: Any, st: _Steps, l2: np.ndarray, theta: np.ndarray,
         iterations: int, tol: float, precondition: np.ndarray | None = None
         ) -> tuple[np.ndarray, list[float], list[float]]:
    """L-BFGS on ``nll(phi theta) + 1/2 sum_i l2_i theta_i^2`` (``l2 [F]``: 0 for a weight
    outside the penalty) from ``theta`` until the gradient norm is at most ``tol`` (or
    ``iterations`` steps, or no further decrease)."""
    def f(th: np.ndarray) -> tuple[float, np.ndarray]:
        v, rbar = model.nll(phi @ th, st)
        assert rbar is not None
        return v + 0.5 * float(th @ (l2 * th)), np.asarray(phi.T @ rbar, float) + l2 * th

    return lbfgs_to_tolerance(f, theta, iterations, tol, precondition=precondition)


CV_TOLERANCE = 10.0
"""The cross-validation fits stop at ``CV_TOLERANCE x tol``: a held-out score needs a few
digits, not the final fit's."""


def _select_penalty(model: BoltzmannModel, phi: Any, demos: Episodes, free: np.ndarray,
                    grid: list[float], folds: int, iterations: int, tol: float, workers: int,
                    scores: dict[float, float]) -> tuple[float, np.ndarray]:
    """The penalty of ``grid`` (strongest first) whose fits give the held-out demonstrations
    (demonstration ``i`` in fold ``i % folds``) the highest likelihood, and a warm start for the
    final fit (the folds' mean weights at that penalty). The path is walked penalty by penalty,
    every fold warm-started from its fit at the previous penalty (the folds on up to
    ``workers`` threads), and stops at the first penalty that scores lower than the one before:
    the weaker penalties, whose fits cost the most, are only fitted while the score still
    rises. ``scores`` receives the mean held-out log-likelihood of every penalty fitted; ties
    go to the stronger penalty. With fewer than two demonstrations the strongest is used."""
    F = phi.shape[1]
    k = min(int(folds), len(demos))
    if k < 2:
        return grid[0], np.zeros(F)
    fold = np.arange(len(demos)) % k
    train = [_steps(demos.subset(fold != j), model.H) for j in range(k)]
    held = [dataclasses.replace(h, w=np.ones_like(h.w))  # summed over the fold
            for h in (_steps(demos.subset(fold == j), model.H) for j in range(k))]
    thetas = [np.zeros(F) for _ in range(k)]
    best, best_theta = grid[0], np.zeros(F)

    def fit(m: BoltzmannModel, j: int, lam: float) -> tuple[np.ndarray, float]:
        th = _fit(m, phi, train[j], np.where(free, 0.0, lam), thetas[j], iterations,
                  CV_TOLERANCE * tol)[0]
        return th, -m.nll(phi @ th, held[j], grad=False)[0]

    for lam in grid:
        rows = on_threads(model, [functools.partial(fit, j=j, lam=lam) for j in range(k)],
                           workers)
        thetas = [th for th, _ in rows]
        scores[lam] = float(sum(v for _, v in rows) / len(demos))  # fold order: thread-free
        if lam == grid[0] or round(scores[lam], 9) > round(scores[best], 9):
            best, best_theta = lam, np.mean(thetas, axis=0)
        else:
            break
    return best, best_theta


IC_MAX_FEATURES = 256
"""``selection="auto"`` scores the penalties by an information criterion (:func:`_select_ic`)
up to this many weights, by cross-validation above: the criterion's Hessian costs one pass per
weight and penalty, the folds four more fits per penalty, each of a hundred passes or more."""


def by_criterion(weights: int, selection: str) -> bool:
    """Whether ``l2=None`` scores the penalties by the information criterion (else by the
    folds): ``selection`` ``ic``, or ``auto`` with at most :data:`IC_MAX_FEATURES` weights."""
    return selection == "ic" or selection == "auto" and weights <= IC_MAX_FEATURES


def _hessian(model: BoltzmannModel, phi: Any, st: _Steps, theta: np.ndarray,
             g0: np.ndarray) -> np.ndarray:
    """``[F, F]`` Hessian of the mean negative log-likelihood at ``theta`` by forward
    differences of its exact gradient ``g0`` there (one pass per weight), symmetrised."""
    F = len(theta)
    H = np.empty((F, F))
    for j in range(F):
        h = 1e-5 * max(1.0, abs(theta[j]))
        th = theta.copy()
        th[j] += h
        rbar = model.nll(phi @ th, st)[1]
        assert rbar is not None
        H[:, j] = (np.asarray(phi.T @ rbar, float) - g0) / h
    return 0.5 * (H + H.T)


def _clipped(H: np.ndarray) -> np.ndarray:
    """``H`` with its negative eigenvalues set to 0 (positive semi-definite)."""
    w, V = np.linalg.eigh(H)
    return (V * np.maximum(w, 0.0)) @ V.T


def _curvature(Hp: np.ndarray, l2: np.ndarray) -> np.ndarray:
    """The penalised loss's Hessian estimate for a preconditioner: the clipped Hessian of the
    nll at a nearby fit plus the penalty, with a ridge that keeps it positive definite."""
    B = Hp + np.diag(l2)
    return B + np.eye(len(B)) * (1e-8 * max(1.0, float(np.trace(B)) / len(B)))


def _select_ic(model: BoltzmannModel, phi: Any, demos: Episodes, st: _Steps, free: np.ndarray,
               grid: list[float], iterations: int, tol: float, scores: dict[float, float]
               ) -> tuple[float, tuple[np.ndarray, list[float], list[float]]]:
    """The penalty of ``grid`` (strongest first) with the highest information criterion
    ``-nll(theta_l) - df_l / N`` (the expected held-out log-likelihood per demonstration, in
    the units of :func:`_select_penalty`'s scores): the AIC with the penalised fit's effective
    number of parameters ``df_l = tr[(H + diag l)^-1 H]`` (``H``: the Hessian of the mean
    negative log-likelihood at ``theta_l``, the loss ``l`` penalises, its negative eigenvalues
    clipped; the same trace as the summed one's against ``N l``; Moody 1992,
    Konishi & Kitagawa 1996), asymptotically the leave-one-out score (Stone 1977) at one fit
    and ``F`` passes per penalty instead of ``folds`` fits. Every penalty is fitted to ``tol``
    on all the demonstrations, warm-started from the previous one and preconditioned by the
    Hessian its score computed (:func:`_curvature`); the walk stops at the first penalty that
    scores lower than the one before, ties to the stronger.

    The likelihood is not concave (a Q-value is a soft maximum of the reward) and has small
    pockets where a preconditioned (near-Newton) step can land and stay, while plain L-BFGS's
    shorter first steps pass them by. So the chosen penalty is fitted a second time by plain
    L-BFGS from the previous penalty's fit (to :data:`CV_TOLERANCE` x ``tol`` first, and on
    to ``tol`` only if it is already lower), and the clearly lower of the two penalised
    losses is the fit (:func:`_better`); the criterion chose the penalty, and its score
    stays the walk's.
    Returns the chosen penalty and its fit (:func:`_fit`'s result: it is the final fit)."""
    n = max(1, len(demos))
    fit = (np.zeros(phi.shape[1]), [], [])
    best, best_fit, best_start = grid[0], fit, None
    Hp = None  # the clipped Hessian at the previous penalty's fit: the next fit's preconditioner

    def score(lam: float, l2: np.ndarray, theta: np.ndarray) -> np.ndarray:
        v, rbar = model.nll(phi @ theta, st)
        assert rbar is not None
        H = _clipped(_hessian(model, phi, st, theta, np.asarray(phi.T @ rbar, float)))
        df = float(np.trace(np.linalg.lstsq(H + np.diag(l2), H, rcond=None)[0]))
        scores[lam] = -float(v) - df / n
        return H

    for lam in grid:
        l2 = np.where(free, 0.0, lam)
        start = fit[0]
        fit = _fit(model, phi, st, l2, start, iterations, tol,
                   None if Hp is None else _curvature(Hp, l2))
        preconditioned = Hp is not None
        Hp = score(lam, l2, fit[0])
        if lam == grid[0] or round(scores[lam], 9) > round(scores[best], 9):
            best, best_fit, best_start = lam, fit, start if preconditioned else None
        else:
            break
    if best_start is not None:  # (the first penalty's fit is plain already)
        l2 = np.where(free, 0.0, best)
        # to the folds' looser tolerance first: only a fit already below the walk's loss there
        # (another basin) is worth the last digits
        other = _fit(model, phi, st, l2, best_start, iterations, CV_TOLERANCE * tol)
        if _better(other, best_fit, CV_TOLERANCE * tol):
            other = _fit(model, phi, st, l2, other[0], iterations, tol)
            if _better(other, best_fit, tol):
                best_fit = other
    return best, best_fit


def _better(a: tuple[np.ndarray, list[float], list[float]],
            b: tuple[np.ndarray, list[float], list[float]], tol: float) -> bool:
    """Whether fit ``a`` reached a clearly lower penalised loss than fit ``b`` (by more than
    1e-6 of it: two converged fits of one basin differ by far less), without giving up
    convergence (``a`` is converged, or ``b`` was not either)."""
    lower = a[1][-1] < b[1][-1] - 1e-6 * max(1.0, abs(b[1][-1]))
    return lower and (a[2][-1] <= tol or b[2][-1] > tol)


def _sparse_if_mostly_zero(phi: Any) -> Any:
    """``phi`` as a CSR array where at most a tenth of a dense ``[S, F]`` is non-zero (one-hot
    features of a toy-text model): every pass multiplies by it twice, and a dense product of a
    one-hot matrix is mostly multiplications by 0 (and runs on BLAS threads that fight the
    fold threads)."""
    if issparse(phi) or phi.size < 4096:
        return phi
    phi = np.asarray(phi, float)
    if np.count_nonzero(phi) > 0.1 * phi.size:
        return phi
    from scipy.sparse import csr_array

    return csr_array(phi)


@serial_blas()  # the same numbers on any number of fold threads (runners.serial_blas)
def boltzmann_irl_mdp(mdp: TabularMDP, demos: Episodes, gamma: float, *,
                      tau: float = 0.01, anchor: np.ndarray | None = None,
                      l2: float | None = None,
                      l2_grid: Sequence[float] = (1.0, 0.1, 0.01, 0.001, 1e-4, 1e-5, 1e-6),
                      folds: int = 5,
                      iterations: int = 1000, tol: float = 1e-4, workers: int = 1,
                      selection: str = "auto", stop: threading.Event | None = None
                      ) -> LinearIRLResult:
    """Boltzmann-rational IRL (module docstring) on a :class:`TabularMDP`; its terminals and
    sink absorb at value 0. ``l2=None`` chooses the penalty of ``l2_grid`` whose fits give the
    held-out demonstrations the highest expected likelihood, estimated by ``selection``:
    ``cv`` by ``folds``-fold cross-validation (:func:`_select_penalty`: the folds walk the
    grid from the strongest penalty down with warm starts and stop at the first decline; the
    final fit starts from the folds' mean weights there), ``ic`` by an information criterion
    on fits to all the demonstrations (:func:`_select_ic`, the same walk), ``auto`` by ``ic``
    up to :data:`IC_MAX_FEATURES` weights and ``cv`` above. The result has MaxEnt IRL's
    fields (``loss`` is the penalised negative
    log-likelihood, ``passes`` the backward + adjoint sweeps).
    ``stop``: set by another thread to abandon the fit at its next pass (``Abandoned``), with
    a given penalty or the information criterion (the folds' threads carry their own).

    ``anchor``: an ``[S]`` arrival reward the user's is expected to deviate from (the task's
    true reward: a preference is a deviation from it), appended as the last feature and left
    out of the penalty. The penalty then pulls the recovered reward towards a multiple of the
    anchor (the multiple is the demonstrator's rationality) instead of towards 0, so the
    cells no demonstration visits keep the task's reward rather than a 0 that lures the
    planner off the demonstrated route."""
    if not tau >= 1e-6:
        raise ValueError(f"irl.tau={tau:g}: the backup temperature must be at least 1e-6")
    if l2 is None and not l2_grid:
        raise ValueError("l2=None chooses the penalty from l2_grid, which is empty")
    phi = _sparse_if_mostly_zero(mdp.features)
    if anchor is not None:
        a = np.asarray(anchor, float).reshape(-1, 1).copy()
        a[mdp.sink] = 0.0
        phi = hstack_features([phi, a])
    F = phi.shape[1]
    free = np.zeros(F, bool)
    free[F - 1] = anchor is not None
    model = BoltzmannModel(mdp, gamma, tau, demos)
    model.stop = stop
    grid = sorted({float(x) for x in l2_grid}, reverse=True)
    scores: dict[float, float] = {}
    theta = np.zeros(F)
    st = _steps(demos, model.H)
    if selection not in ("auto", "cv", "ic"):
        raise ValueError(f"selection={selection!r}: expected auto, cv or ic")
    fitted = None
    if l2 is None and by_criterion(F, selection):
        l2, fitted = _select_ic(model, phi, demos, st, free, grid, iterations, tol, scores)
    elif l2 is None:
        l2, theta = _select_penalty(model, phi, demos, free, grid, int(folds), iterations,
                                    tol, workers, scores)
    else:  # a given penalty: reached along the continuation path from the strongest
        for lam in [x for x in grid if x > l2]:
            theta = _fit(model, phi, st, np.where(free, 0.0, lam), theta, iterations,
                         CV_TOLERANCE * tol)[0]
    theta, losses, norms = fitted or _fit(model, phi, st, np.where(free, 0.0, float(l2)),
                                          theta, iterations, tol)
    if not np.all(np.isfinite(theta)):
        raise FloatingPointError("Boltzmann-rational IRL diverged (non-finite weights)")
    rewards = np.asarray(phi @ theta, float)
    rewards[mdp.sink] = 0.0
    return LinearIRLResult(theta, rewards, np.array(losses), np.array(norms),
                        demo_feature_expectations(phi, demos, gamma), len(losses) - 1,
                        bool(norms[-1] <= tol), float(l2), scores, model.passes)
