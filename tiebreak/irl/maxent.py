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
``(s, a)``, :mod:`tiebreak.irl.kernels`, with the dense numpy reference the tests compare
against), driven by :class:`~tiebreak.irl.soft_planner.SoftPlanner`; the folds of
cross-validation run on :func:`~tiebreak.irl.crossval.on_threads`.
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.sparse import issparse

from tiebreak.irl.crossval import on_threads
from tiebreak.irl.kernels import adam_loop
from tiebreak.irl.linear import (
    LinearIRLResult,
    demo_feature_expectations,
    demo_log_likelihood,
    hstack_features,
)
from tiebreak.irl.optim import Adam, lbfgs_to_tolerance
from tiebreak.irl.soft_planner import SoftPlanner
from tiebreak.mdp import SparseTransitions, TabularMDP
from tiebreak.runners import serial_blas
from tiebreak.trajectories import Episodes

MaxEntResult = LinearIRLResult
"""MaxEnt IRL's result (the type every linear IRL returns)."""

__all__ = ["MaxEntResult", "SoftPlanner", "demo_feature_expectations", "demo_log_likelihood",
           "hstack_features", "live_model", "maxent_irl", "maxent_irl_absorbing",
           "maxent_irl_mdp", "select_l2"]


@dataclass(frozen=True)
class _Fit:
    theta: np.ndarray
    losses: np.ndarray
    norms: np.ndarray
    iterations: int
    hessian: np.ndarray | None = None
    """``[F, F]`` estimate of the Hessian of ``p0·V_0`` near ``theta`` (Newton only: measured,
    then BFGS-updated)."""
    expected: np.ndarray | None = None
    """``[F]`` model feature counts ``E[mu]`` at ``theta`` (Newton only)."""


NEWTON_MAX_FEATURES = 20
"""Newton's method needs the ``F x F`` Hessian; its exact sweep costs about three passes at
five features and its covariance grows with ``F^2``: above this many features L-BFGS is used
instead (the comparison: docs/results.md)."""


def _fit(plan: SoftPlanner, phi: np.ndarray, mu_D: np.ndarray, l2: float, theta: np.ndarray,
         iterations: int, lr: float, tol: float, optimizer: str,
         callback: Callable[[int], None] | None = None, centre: np.ndarray | None = None,
         scale: float = 1.0) -> _Fit:
    """Minimise the (regularised) dual ``scale p0·V_0 - theta·mu_D + l2/2 ||theta - centre||^2``
    from ``theta`` (``centre`` 0 unless a prior is given; ``scale`` < 1 with negative
    evidence); stop once ``||grad||_2 <= tol`` or after ``iterations`` steps. L-BFGS (convex
    for ``scale > 0``), Newton's method (few features) or, for the plain dual, Adam."""
    theta = np.asarray(theta, float).copy()
    if optimizer == "newton" and phi.shape[1] <= NEWTON_MAX_FEATURES:
        c = np.zeros_like(theta) if centre is None else np.asarray(centre, float)
        return _fit_newton(plan, phi, mu_D, l2, theta, iterations, tol, c, scale,
                           callback=callback)
    if optimizer in ("lbfgs", "newton") or centre is not None or scale != 1.0:
        c = np.zeros_like(theta) if centre is None else np.asarray(centre, float)
        return _fit_lbfgs(plan, phi, mu_D, l2, theta, iterations, tol, c, scale, callback)
    losses, norms = np.empty(iterations), np.empty(iterations)
    if plan.backend == "numba" and callback is None:
        dense = phi.toarray() if issparse(phi) else phi
        steps = adam_loop(plan.nxt, plan.prob, np.ascontiguousarray(dense), mu_D, plan.absorbing,
                           plan.p0, plan.H, plan.gamma, plan.reach, theta, int(iterations),
                           float(lr),
                           float(l2), losses, norms, float(tol))
        plan.passes += int(steps)  # (the compiled loop runs its passes itself)
        return _Fit(theta, losses[:steps], norms[:steps], steps)
    opt = Adam(theta, lr)
    steps = int(iterations)
    for it in range(iterations):
        v0, visits = plan(phi @ theta)
        g = phi.T @ visits - mu_D + l2 * theta
        losses[it] = v0 - theta @ mu_D + 0.5 * l2 * theta @ theta
        norms[it] = np.sqrt(g @ g)
        if norms[it] <= tol:
            steps = it + 1
            break
        opt.step(theta, g)
        if callback is not None:
            callback(it)
    return _Fit(theta, losses[:steps], norms[:steps], steps)


def _fit_lbfgs(plan: SoftPlanner, phi: np.ndarray, mu: np.ndarray, l2: float,
               theta: np.ndarray, iterations: int, tol: float, centre: np.ndarray,
               scale: float, callback: Callable[[int], None] | None = None) -> _Fit:
    """L-BFGS on ``scale p0·V_0 - theta·mu + l2/2 ||theta - centre||^2``; gradient
    ``scale E[mu] - mu + l2 (theta - centre)``."""
    def f(th: np.ndarray) -> tuple[float, np.ndarray]:
        v0, visits = plan(phi @ th)
        d = th - centre
        g = scale * (phi.T @ visits) - mu + l2 * d
        return float(scale * v0 - th @ mu + 0.5 * l2 * d @ d), g

    theta, losses, norms = lbfgs_to_tolerance(f, theta, iterations, tol, callback)
    return _Fit(theta, np.array(losses), np.array(norms), len(losses) - 1)


def _hessian(plan: SoftPlanner, phi: Any, theta: np.ndarray, expected: np.ndarray,
             step: float = 1e-6, at_theta: bool = False) -> np.ndarray:
    """``[F, F]`` Hessian of ``p0·V_0`` at ``theta``, the Jacobian of ``E[mu]``, symmetric
    positive semi-definite (a sum of covariances). With numba exact, from the soft policy at
    ``theta`` (:meth:`SoftPlanner.hessian`; a pass first unless ``at_theta`` says the last one
    was there); with the numpy reference by forward differences (``F`` passes): column ``f`` is
    ``(E[mu](theta + h e_f) - E[mu](theta)) / h`` (``E[mu]`` at ``theta`` given), symmetrised."""
    if plan.backend == "numba":
        if not at_theta:
            plan(phi @ theta)
        return plan.hessian(phi)
    F = len(theta)
    J = np.empty((F, F))
    for f in range(F):
        h = step * max(1.0, abs(float(theta[f])))
        th = theta.copy()
        th[f] += h
        J[:, f] = (np.asarray(phi.T @ plan(phi @ th)[1], float) - expected) / h
    return 0.5 * (J + J.T)


def _fit_newton(plan: SoftPlanner, phi: Any, mu: np.ndarray, l2: float, theta: np.ndarray,
                iterations: int, tol: float, centre: np.ndarray, scale: float = 1.0,
                hessian: np.ndarray | None = None,
                callback: Callable[[int], None] | None = None) -> _Fit:
    """Newton's method on ``scale p0·V_0 - theta·mu + l2/2 ||theta - centre||^2`` (convex; the
    step solves ``B d = -g`` with ``B = scale J + l2 I`` and ``J`` the Hessian of ``p0·V_0``),
    with Armijo backtracking on the dual. An exact ``J`` costs about three passes' time at five
    features (``F`` passes with the numpy reference), so between recomputations ``B`` is
    carried forward by BFGS updates from the gradients already
    evaluated (Nocedal & Wright 2006, eq. 6.19), which keep the convergence superlinear; it is
    recomputed when a step from the updated ``B`` fails the Armijo test or the gradient norm
    falls less than 10 % in a step. A ``hessian`` given (a nearby problem's ``J``) is the first
    one used. Stops once ``||grad||_2 <= tol``; the last pass is at the returned ``theta``, so
    ``plan.pi`` is its soft policy. Returns the current ``J`` estimate and ``E[mu]`` with the
    fit, for warm starts."""
    F = len(theta)
    eye = np.eye(F)

    def evaluate(th: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
        v0, visits = plan(phi @ th)
        expected = np.asarray(phi.T @ visits, float)
        d = th - centre
        return (float(scale * v0 - th @ mu + 0.5 * l2 * d @ d), expected,
                scale * expected - mu + l2 * d)

    def estimate(B: np.ndarray | None) -> np.ndarray | None:
        return None if B is None else (B - l2 * eye) / scale

    loss, expected, g = evaluate(theta)
    losses, norms = [loss], [float(np.sqrt(g @ g))]
    B = None if hessian is None else scale * np.asarray(hessian, float) + l2 * eye
    fresh, at_theta = False, True  # (at_theta: the planner's last pass was at theta)
    while len(norms) <= int(iterations):  # (a retried step is not counted: at most one each)
        it = len(norms) - 1
        if norms[-1] <= tol:
            break
        if B is None:
            B = scale * _hessian(plan, phi, theta, expected, at_theta=at_theta) + l2 * eye
            fresh = at_theta = True
        d = -np.linalg.solve(B + 1e-12 * eye, g)
        slope, a = float(g @ d), 1.0
        if slope >= 0.0:  # not a descent direction (B indefinite by rounding)
            if not fresh:
                B = None
                continue
            d, slope = -g, -float(g @ g)  # an exact B that fails: steepest descent
        # a decrease below the loss's rounding cannot be seen: there the gradient must fall
        flat = -slope <= 1e-12 * (1.0 + abs(loss))
        while True:
            th = theta + a * d
            new_loss, new_expected, new_g = evaluate(th)
            at_theta = False
            new_norm = float(np.sqrt(new_g @ new_g))
            ok = (new_norm < norms[-1]) if flat else new_loss <= loss + 1e-4 * a * slope
            if ok or not fresh:
                break  # (an updated B's step that fails is retried from an exact one)
            a *= 0.5
            if a < 1e-10:  # no descent along an exact Newton direction: at rounding level
                plan(phi @ theta)  # (plan.pi back at theta)
                return _Fit(theta, np.array(losses), np.array(norms), it, estimate(B),
                            expected)
        if not ok:
            B = None
            continue
        s_, y_ = th - theta, new_g - g
        sy = float(s_ @ y_)
        if new_norm > 0.9 * norms[-1]:
            B = None  # slow progress: the next step recomputes the Hessian
        elif sy > 1e-12 * np.linalg.norm(s_) * np.linalg.norm(y_):  # (convex: sy > 0)
            Bs = B @ s_
            B = B - np.outer(Bs, Bs) / float(s_ @ Bs) + np.outer(y_, y_) / sy
        fresh = False
        theta, loss, expected, g = th, new_loss, new_expected, new_g
        at_theta = True
        losses.append(loss)
        norms.append(new_norm)
        if callback is not None:
            callback(it)
    return _Fit(theta, np.array(losses), np.array(norms), len(losses) - 1, estimate(B),
                expected)


def select_l2(plan: SoftPlanner, phi: np.ndarray, demos: Episodes, gamma: float,
              grid: Sequence[float], folds: int, iterations: int, lr: float, tol: float,
              optimizer: str, workers: int = 1
              ) -> tuple[float, dict[float, float], _Fit | None]:
    """The L2 penalty of ``grid`` whose fits give the held-out demonstrations the highest
    likelihood (``folds``-fold cross-validation, demonstration ``i`` in fold ``i % folds``).

    With ``optimizer="newton"`` (and at most :data:`NEWTON_MAX_FEATURES` features) every
    candidate is first fitted on all demonstrations, from the strongest penalty down, each
    warm-started from the last; the exact Hessian ``J`` at that fit is shared by its folds. A fold
    changes only the linear term of the dual (``mu_D``; ``E[mu]`` depends on ``theta`` alone),
    so it starts from one Newton step away from the full fit,
    ``theta_full - (J + l2 I)^-1 grad L_fold(theta_full)`` (the approximate cross-validation step of
    Beirami et al. 2017), and is then solved to the same tolerance by Newton's method: the
    folds' scores are those of exact fits, at a fraction of the passes. The full fit of the
    chosen penalty is returned, so nothing is fitted twice.

    With ``lbfgs`` or ``adam`` each fold is fitted along the grid from the strongest penalty
    down, warm-started from its previous solution, and ``None`` is returned for the fit.

    Either way the folds (or one penalty's folds) run on up to ``workers`` threads and their
    scores are summed in fold order, so the result does not depend on ``workers``. Returns the
    chosen penalty, the mean held-out log-likelihood per demonstration of every candidate (ties
    go to the stronger penalty), and the full fit. With fewer than two demonstrations nothing
    can be held out and the strongest penalty is returned."""
    grid = sorted({float(x) for x in grid}, reverse=True)
    k = min(int(folds), len(demos))
    if k < 2:
        return grid[0], {}, None
    fold = np.arange(len(demos)) % k
    held = [demos.subset(fold == j) for j in range(k)]
    mus = [demo_feature_expectations(phi, demos.subset(fold != j), gamma) for j in range(k)]

    def score(p: SoftPlanner, j: int) -> float:  # p.pi: the fold's fitted policy
        return demo_log_likelihood(p.pi, held[j]) * len(held[j]) / len(demos)

    F = phi.shape[1]
    zero = np.zeros(F)
    scores: dict[float, float] = {}
    full: dict[float, _Fit] = {}
    if optimizer == "newton" and F <= NEWTON_MAX_FEATURES:
        mu_all = demo_feature_expectations(phi, demos, gamma)
        theta, J = zero, None
        for lam in grid:
            fit = _fit_newton(plan, phi, mu_all, lam, theta, iterations, tol, zero, hessian=J)
            full[lam], theta = fit, fit.theta
            J = _hessian(plan, phi, theta, fit.expected, at_theta=True)  # (its last pass)
            g = fit.expected - mu_all + lam * theta  # ~0 at the full fit
            step = np.linalg.inv(J + lam * np.eye(F) + 1e-12 * np.eye(F))

            def solve(p: SoftPlanner, j: int, lam: float = lam, th: np.ndarray = theta,
                      J: np.ndarray = J, g: np.ndarray = g, step: np.ndarray = step) -> float:
                start = th - step @ (g + mu_all - mus[j])
                _fit_newton(p, phi, mus[j], lam, start, iterations, tol, zero, hessian=J)
                return score(p, j)

            row = on_threads(plan, [functools.partial(solve, j=j) for j in range(k)], workers)
            scores[lam] = float(sum(row))
    else:
        def path(p: SoftPlanner, j: int) -> list[float]:
            theta, out = zero, []
            for lam in grid:
                theta = _fit(p, phi, mus[j], lam, theta, iterations, lr, tol, optimizer).theta
                p(phi @ theta)
                out.append(score(p, j))
            return out

        per_fold = on_threads(plan, [functools.partial(path, j=j) for j in range(k)], workers)
        for i, lam in enumerate(grid):
            scores[lam] = float(sum(row[i] for row in per_fold))
    best = max(grid, key=lambda lam: (round(scores[lam], 9), lam))
    return best, scores, full.get(best)


@serial_blas()  # the same numbers on any number of fold threads (runners.serial_blas)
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
    l2: float | None = 0.0,
    theta0: np.ndarray | None = None,
    backend: str = "auto",
    callback: Callable[[int], None] | None = None,
    tol: float = 0.0,
    optimizer: str = "adam",
    l2_grid: Sequence[float] = (),
    folds: int = 5,
    prior: np.ndarray | None = None,
    prior_strength: float = 0.0,
    negative: Episodes | None = None,
    negative_weight: float = 0.0,
    workers: int = 1,
) -> LinearIRLResult:
    """MaxEnt IRL on any tabular MDP given as arrays: the dual minimised by Newton's method,
    L-BFGS or Adam (Kingma & Ba 2015); the dual is convex in ``theta``, and strictly so with
    ``l2 > 0``.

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
        iterations, lr: optimiser steps (at most) and Adam's step size.
        l2: L2 penalty on ``theta``; ``None``: chosen from ``l2_grid`` by held-out likelihood
            (:func:`select_l2` with ``folds`` folds).
        tol: stop once ``||grad||_2 <= tol`` (the regularised dual's gradient; with ``l2 > 0``
            its optimum is finite, so the test is reachable).
        optimizer: ``newton`` (few features; more than :data:`NEWTON_MAX_FEATURES`: L-BFGS),
            ``lbfgs`` or ``adam``.
        prior, prior_strength: MAP IRL (Ramachandran & Amir 2007, with a Gaussian prior): the
            log-posterior of ``N`` demonstrations per demonstration adds
            ``-(prior_strength / 2N) ||theta - prior||^2``, so the prior's pull falls as
            demonstrations are added; with no demonstration ``theta = prior``.
        negative, negative_weight: demonstrations to move away from (IRL from failure,
            Shiarlis et al. 2016, as a likelihood contrast): maximise
            ``mean log p(kept) - c mean log p(negative)`` with ``c = negative_weight < 1``, the
            dual ``(1 - c) p0·V_0 - theta·(mu_D - c mu_F)``, still convex.
        workers: threads fitting the cross-validation folds at once (the result is the same).
    """
    P = transitions if isinstance(transitions, SparseTransitions) else np.asarray(
        transitions, float)
    S = P.shape[0]
    demo_actions = np.asarray(demo_actions)
    if demo_lengths is None:
        demo_lengths = np.where((demo_actions < 0).any(1), (demo_actions < 0).argmax(1),
                                demo_actions.shape[1])
    demos = Episodes(demo_actions, np.zeros(demo_actions.shape), np.asarray(demo_lengths),
                     np.zeros(len(demo_actions), bool), np.asarray(demo_states))
    demos.validate(P.shape[1], S)
    absorbing = np.zeros(S, bool) if terminal is None else np.asarray(terminal, bool)
    # one-hot state features of a large map stay sparse (scipy.sparse): O(S) memory, not S^2
    phi = features if issparse(features) else np.asarray(features, float)
    mu_D = demo_feature_expectations(phi, demos, gamma)
    plan = SoftPlanner(P, absorbing, start, horizon, gamma, backend)
    plan.cover(demos)  # (a no-op for demonstrations the model can produce)
    scores: dict[float, float] = {}
    fit: _Fit | None = None
    if l2 is None and not l2_grid:
        raise ValueError("l2=None needs a non-empty l2_grid to choose from")
    if prior is not None or negative is not None:
        return _contrast(plan, phi, demos, mu_D, gamma, l2, l2_grid, folds, iterations, lr,
                         tol, optimizer, prior, prior_strength, negative, negative_weight,
                         workers)
    if l2 is None:
        l2, scores, fit = select_l2(plan, phi, demos, gamma, l2_grid, folds, iterations, lr,
                                    tol, optimizer, workers)
    if fit is None or theta0 is not None or callback is not None:
        theta = np.zeros(phi.shape[1]) if theta0 is None else np.asarray(theta0, float)
        fit = _fit(plan, phi, mu_D, float(l2), theta, int(iterations), float(lr), float(tol),
                   optimizer, callback)
    if not np.all(np.isfinite(fit.theta)):
        raise FloatingPointError("MaxEnt IRL diverged (non-finite weights); lower irl.lr")
    return LinearIRLResult(fit.theta, phi @ fit.theta, fit.losses, fit.norms, mu_D,
                        fit.iterations, bool(fit.norms[-1] <= tol), float(l2), scores,
                        plan.passes, plan.hessians)


def _contrast(plan: SoftPlanner, phi: np.ndarray, demos: Episodes, mu_D: np.ndarray,
              gamma: float, l2: float | None, l2_grid: Sequence[float], folds: int,
              iterations: int, lr: float, tol: float, optimizer: str,
              prior: np.ndarray | None, strength: float, negative: Episodes | None,
              c: float, workers: int = 1) -> LinearIRLResult:
    """The MAP / negative-evidence objectives of :func:`maxent_irl`."""
    n = len(demos)
    if l2 is None:  # the penalty of the kept demonstrations alone, by held-out likelihood
        l2 = select_l2(plan, phi, demos, gamma, l2_grid, folds, iterations, lr, tol,
                       optimizer, workers)[0] if n >= 2 else max(l2_grid)
    centre = np.zeros(phi.shape[1]) if prior is None else np.asarray(prior, float)
    lam = float(l2) + (float(strength) / max(n, 1) if prior is not None else 0.0)
    mu, scale = mu_D, 1.0
    if negative is not None and len(negative) and c > 0:
        if not 0.0 <= c < 1.0:
            raise ValueError(f"negative_weight={c} must be in [0, 1)")
        mu, scale = mu_D - c * demo_feature_expectations(phi, negative, gamma), 1.0 - c
    if prior is not None:  # a weighted mean of the two centres: exact for a quadratic penalty
        centre = (float(strength) / max(n, 1) * centre) / lam if lam > 0 else centre
    fit = _fit_lbfgs(plan, phi, mu, lam, centre.copy(), iterations, tol, centre, scale)
    if not np.all(np.isfinite(fit.theta)):
        raise FloatingPointError("MaxEnt IRL diverged (non-finite weights)")
    return LinearIRLResult(fit.theta, phi @ fit.theta, fit.losses, fit.norms, mu_D, fit.iterations,
                        bool(fit.norms[-1] <= tol), lam, {}, plan.passes, plan.hessians)


def maxent_irl_mdp(mdp: TabularMDP, demos: Episodes, gamma: float, **kwargs
                   ) -> LinearIRLResult:
    """:func:`maxent_irl` on a :class:`TabularMDP` (its terminals and sink are absorbing)."""
    res = maxent_irl(mdp.transitions, mdp.features, mdp.start, mdp.horizon, gamma,
                     demos.states, demos.actions, demos.lengths, mdp.terminal, **kwargs)
    rewards = res.rewards.copy()
    rewards[mdp.sink] = 0.0
    return dataclasses.replace(res, rewards=rewards)


def live_model(mdp: TabularMDP) -> TabularMDP:
    """The model with nothing absorbing: terminal states move to the sink and the sink loops,
    every episode lasts the full horizon, and the sink pays its own (learned) reward."""
    return dataclasses.replace(mdp, terminal=np.zeros(mdp.n_states, bool))


def maxent_irl_absorbing(mdp: TabularMDP, demos: Episodes, gamma: float, **kwargs
                         ) -> LinearIRLResult:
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
    phi = hstack_features([mdp.features, sink])
    def full(eps: Episodes) -> Episodes:  # any action after the end: P is the same there
        return Episodes(np.where(eps.actions >= 0, eps.actions, 0), eps.rewards,
                        np.full(len(eps), H), eps.terminated, eps.states)

    if kwargs.get("negative") is not None:
        kwargs["negative"] = full(kwargs["negative"])
    d = full(demos)
    return maxent_irl(live.transitions, phi, live.start, H, gamma, d.states, d.actions,
                      d.lengths, None, **kwargs)
