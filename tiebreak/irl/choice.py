"""Boltzmann choice-model IRL over a planner's candidate actions (conditional logit; McFadden
1974, the choice model of Boltzmann-rational IRL, Ramachandran & Amir 2007, with the
planner's lookahead in place of the optimal Q-function).

At each demonstrated decision ``m`` the planner scores every candidate first action ``a`` by a
lookahead return; for a reward linear in named terms the score is ``theta · Phi_m(a)``, with
``Phi_m(a)`` the lookahead returns of the terms themselves
(:func:`tiebreak.tasks.highway_episodes.candidate_features`). The demonstrator is modelled as
choosing ``P(a | m) ∝ exp(theta · Phi_m(a))`` (the rationality is the scale of ``theta``), and
``theta`` minimises the penalised negative log-likelihood per demonstration::

    L(theta) = (1/N) sum_m [log sum_{a in A_m} exp(theta · Phi_m(a)) - theta · Phi_m(a_m)]
               + (1/2) sum_k l2_k theta_k^2
    grad L   = (1/N) sum_m (E_{P(.|m)}[Phi_m] - Phi_m(a_m)) + l2 * theta
    hess L   = (1/N) sum_m Cov_{P(.|m)}[Phi_m] + diag(l2)

(``N`` demonstrations, ``A_m`` the candidates the planner simulates). ``L`` is convex, its
gradient and Hessian are exact, and no importance weight enters: the fitted reward is judged
on the planner's own candidate scores, which the user planner maximises. Columns are standardised by the
spread of their within-decision deviations before the penalty applies, so one penalty suits
terms of any unit; the penalty is chosen by the information criterion of
:mod:`tiebreak.irl.boltzmann` (AIC with the effective number of parameters
``tr[(H + diag l2)^-1 H]``), walking the grid from the strongest penalty.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import minimize

from tiebreak.runners import serial_blas


@dataclass(frozen=True)
class ChoiceResult:
    theta: np.ndarray
    """``[K]`` weights of the columns of ``Phi`` (in their own units)."""
    l2: float
    """The penalty chosen (on the standardised columns)."""
    scores: dict[float, float]
    """Information criterion of every penalty tried (higher is better)."""
    loss: np.ndarray
    """``[iterations]`` penalised negative log-likelihood per demonstration, every L-BFGS
    iteration of every penalty tried, in order."""
    grad_norm: np.ndarray
    """``[iterations]`` the gradient's norm alongside ``loss``."""
    nll: float
    """Unpenalised negative log-likelihood per demonstration at ``theta``."""
    accuracy: float
    """Fraction of the demonstrated decisions that ``theta``'s argmax reproduces."""
    decisions: int
    """Decisions the fit used."""
    iterations: int
    """L-BFGS iterations of the chosen penalty's fit."""
    final_grad_max: float
    """Largest entry of the chosen fit's penalised gradient (standardised units): converged
    where it is at most the tolerance."""


def _flatten(phi: np.ndarray, chosen: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``[M, A, K]`` candidate features, ``[M, A]`` availability and ``[M]`` choices of the
    decisions made (``chosen >= 0``)."""
    K = phi.shape[-1]
    made = chosen.reshape(-1) >= 0
    X = phi.reshape(-1, phi.shape[-2], K)[made]
    c = chosen.reshape(-1)[made]
    avail = np.isfinite(X).all(-1)
    if not avail[np.arange(len(c)), c].all():
        raise ValueError("a demonstrated action is not among the planner's candidates")
    return np.where(avail[..., None], X, 0.0), avail, c


def _objective(theta: np.ndarray, X: np.ndarray, avail: np.ndarray, c: np.ndarray, n: int,
               l2: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
    """(penalised loss, its gradient, choice probabilities ``[M, A]``)."""
    u = np.where(avail, X @ theta, -np.inf)
    umax = u.max(1, keepdims=True)
    e = np.exp(u - umax)
    z = e.sum(1, keepdims=True)
    p = e / z
    m = np.arange(len(c))
    nll = float((np.log(z[:, 0]) + umax[:, 0] - u[m, c]).sum()) / n
    grad = (np.einsum("ma,mak->k", p, X) - X[m, c].sum(0)) / n
    return nll + 0.5 * float(l2 @ theta ** 2), grad + l2 * theta, p


def _hessian(X: np.ndarray, p: np.ndarray, n: int) -> np.ndarray:
    """``(1/N) sum_m Cov_p[Phi_m]``: the unpenalised loss's Hessian."""
    mean = np.einsum("ma,mak->mk", p, X)
    second = np.einsum("ma,mak,maj->kj", p, X, X)
    return (second - mean.T @ mean) / n


@serial_blas()  # the same numbers on any number of threads (runners.serial_blas)
def choice_irl(phi: np.ndarray, chosen: np.ndarray, episodes: int, free: np.ndarray,
               l2_grid: list[float], l2: float | None = None, iterations: int = 500,
               tolerance: float = 1e-6) -> ChoiceResult:
    """Fit the choice model.

    Args:
        phi: ``[..., A, K]`` candidate features of each decision (NaN: not a candidate).
        chosen: ``[...]`` the action taken (-1: no decision, e.g. past an episode's end).
        episodes: ``N``, the demonstrations the decisions come from (the loss's unit).
        free: ``[K]`` columns outside the penalty (an anchor such as the true reward).
        l2_grid: penalties to choose from (any order; walked strongest first).
        l2: a given penalty (no selection).
    """
    X, avail, c = _flatten(np.asarray(phi, float), np.asarray(chosen))
    if len(c) == 0:
        raise ValueError("no demonstrated decisions to fit")
    n = max(1, int(episodes))
    K = X.shape[-1]
    # spread of each column across a decision's candidates: the penalty's unit
    dev = np.where(avail[..., None], X - (X * avail[..., None]).sum(1, keepdims=True)
                   / avail.sum(1)[:, None, None], 0.0)
    scale = np.sqrt((dev ** 2).sum((0, 1)) / max(1, avail.sum()))
    scale = np.where(scale > 1e-12, scale, 1.0)
    Xs = X / scale
    free = np.asarray(free, bool)
    losses: list[float] = []
    norms: list[float] = []

    def fit(lam: float, theta0: np.ndarray) -> tuple[np.ndarray, int, float]:
        pen = np.where(free, 0.0, lam)

        def f(t: np.ndarray) -> tuple[float, np.ndarray]:
            v, g, _ = _objective(t, Xs, avail, c, n, pen)
            return v, g

        def record(t: np.ndarray) -> None:
            v, g = f(t)
            losses.append(v)
            norms.append(float(np.sqrt(g @ g)))

        res = minimize(f, theta0, jac=True, method="L-BFGS-B", callback=record,
                       options={"maxiter": int(iterations), "gtol": float(tolerance)})
        x = np.asarray(res.x, float)
        return x, int(res.nit), float(np.abs(f(x)[1]).max())

    scores: dict[float, float] = {}
    grid = [float(l2)] if l2 is not None else sorted((float(x) for x in l2_grid), reverse=True)
    theta = np.zeros(K)
    best, best_theta, best_fit = grid[0], theta, (0, 0.0)
    for lam in grid:
        theta, nit, gmax = fit(lam, theta)
        pen = np.where(free, 0.0, lam)
        v, _g, p = _objective(theta, Xs, avail, c, n, np.zeros(K))
        H = _hessian(Xs, p, n)
        df = float(np.trace(np.linalg.lstsq(H + np.diag(pen), H, rcond=None)[0]))
        scores[lam] = -v - df / n
        if lam == grid[0] or round(scores[lam], 9) > round(scores[best], 9):
            best, best_theta, best_fit = lam, theta, (nit, gmax)
        else:
            break
    if not losses:  # converged at the start: the curve holds the starting point
        v0, g0, _ = _objective(best_theta, Xs, avail, c, n, np.where(free, 0.0, best))
        losses.append(v0)
        norms.append(float(np.sqrt(g0 @ g0)))
    v, _g, p = _objective(best_theta, Xs, avail, c, n, np.zeros(K))
    u = np.where(avail, Xs @ best_theta, -np.inf)
    accuracy = float((u.argmax(1) == c).mean())
    return ChoiceResult(best_theta / scale, best, scores, np.asarray(losses),
                        np.asarray(norms), v, accuracy, len(c), *best_fit)
