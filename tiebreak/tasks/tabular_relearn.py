"""The re-learning methods of tabular tasks, by ``relearn.name`` (:data:`TABULAR_RELEARNERS`;
``filter`` is every task's: :func:`tiebreak.tasks.base.relearn_filter`). Each takes the task,
the ``relearn`` config, the persona's recovered reward, the demonstrations kept within the
bounds and those removed, and returns the re-learned policy with what it recovered, or None
when it has nothing to learn from (docs/method.md, "Re-learning")."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from tiebreak.evaluation.risk import exact_sides
from tiebreak.learners.bounded import bounded_policy, in_bounds_at, outside
from tiebreak.mdp import finite_horizon_vi
from tiebreak.tasks.base import Recovered, Relearner, segment_demos, segment_evidence
from tiebreak.trajectories import Episodes

Result = tuple[np.ndarray, Recovered] | None


def ties_rule(task: Any, method: Any, user: Mapping[str, np.ndarray], kept: Episodes | None,
                  setup: Mapping[str, np.ndarray], removed: Episodes | None) -> Result:
    """``ties``: the persona's recovered reward (from all its demonstrations) only chooses
    among the actions whose true-reward value ``Q*_t(s, a)`` is within ``relearn.epsilon x
    epsilon_unit`` of ``V*_t(s)``; backward induction for the recovered reward over those
    actions (docs/method.md: the expected true return falls by at most
    ``sum_t epsilon <= H epsilon``)."""
    eps = task.relearn_slack(method)
    mdp = task.mdp
    V_true, Q_true = finite_horizon_vi(mdp, gamma=float(task.cfg.risk.gamma))
    allowed = Q_true >= V_true[:-1, :, None] - eps - 1e-9  # [H, S, A]
    policy = task.user_policy_for(user["rewards"], allowed)
    rec = Recovered({"policy": policy, "allowed": allowed.astype(np.uint8),
                     "loss": np.zeros(1), "grad_norm": np.zeros(1)},
                    {"epsilon": eps, "loss_bound": mdp.horizon * eps})
    return policy, rec


def _risk(task: Any, bounds: Any) -> Any:
    """``policy ->`` its exact ``(within, shortfall)``: the probability of ending inside
    ``bounds`` and ``E[max(L - R, 0)]``, by the evaluate loop's own rule
    (:func:`tiebreak.evaluation.risk.exact_sides`)."""

    def risk(policy: np.ndarray) -> tuple[float, float]:
        d = task.return_distribution(policy, 1.0)
        fraction, short = exact_sides(d.values, d.probs, bounds)
        return fraction["within_fraction"], short

    return risk


def _bounded(task: Any, rewards: np.ndarray, bounds: Any, user_policy: np.ndarray,
             user_verdict: str | None) -> tuple[np.ndarray, dict[str, Any]]:
    """The policy maximising ``rewards`` that ends outside the bounds no more often, and
    falls short of the lower bound by no more in expectation, than the reference
    (:func:`tiebreak.learners.bounded.bounded_policy`; the cost per episode is
    ``1[R outside] + max(L - R, 0) / w``, ``w`` the bounds' width: the upper bound, or
    without one the optimum's best exact return, less ``L``); the
    optimum itself where no multiplier meets both. The reference is the exact optimum, or
    where the user policy's verdict is acceptable (the risk the verdict already accepted) and
    its exact risk is laxer, the user policy's own. Returns it and what the search found."""
    aug = task.augmented.window(bounds.lower, bounds.upper)
    risk = _risk(task, bounds)
    optimum = task.optimum[0]
    d_opt = task.return_distribution(optimum, 1.0)
    fraction, ref_short = exact_sides(d_opt.values, d_opt.probs, bounds)
    ref_in = fraction["within_fraction"]
    best = bounds.upper if np.isfinite(bounds.upper) else float(d_opt.values.max())
    width = best - bounds.lower
    if width <= 1e-9 * max(1.0, abs(bounds.lower), abs(best)):  # (tail_threshold's rule)
        width = abs(bounds.lower) if abs(bounds.lower) > 0 else 1.0
    reference = "optimal"
    if user_verdict == "acceptable":
        user_in, user_short = risk(user_policy)
        if user_in < ref_in or user_short > ref_short:
            ref_in, ref_short = min(ref_in, user_in), max(ref_short, user_short)
            reference = "user"
    cost = outside(aug, bounds.lower, bounds.upper) + np.maximum(
        bounds.lower - aug.values, 0.0) / width

    def feasible(policy: np.ndarray) -> bool:
        w, es = risk(policy)
        return w >= ref_in - 1e-9 and es <= ref_short + 1e-9 * max(1.0, ref_short)

    plan = bounded_policy(aug, task.mdp.expected_rewards(rewards), cost, feasible,
                          tail_slope=aug.unit / width)
    info: dict[str, Any] = {"reference": reference, "within_reference": ref_in,
                            "shortfall_reference": ref_short, "lattice_points": aug.size}
    if plan is None:
        return optimum, {**info, "mu": None,
                         "note": "no multiplier met the reference's risk: the optimum"}
    w, es = risk(plan.policy)
    return plan.policy, {**info, "within_planned": w, "shortfall_planned": es, "mu": plan.mu,
                         "planner_passes": plan.evaluations}


def bounded_rule(task: Any, method: Any, user: Mapping[str, np.ndarray], kept: Episodes | None,
                 setup: Mapping[str, np.ndarray], removed: Episodes | None, bounds: Any,
                 user_verdict: str | None = None) -> Result:
    """``bounded``: the persona's recovered reward (from all its demonstrations), planned with
    the return so far in the state so that the policy ends outside the bounds no more often
    than the reference of :func:`_bounded` (docs/method.md, "Bounded planning")."""
    policy, info = _bounded(task, user["rewards"], bounds, user["policy"], user_verdict)
    rec = Recovered({"policy": policy, "loss": np.zeros(1), "grad_norm": np.zeros(1)},
                    {"method": "bounded", **info})
    return policy, rec


def risky_prefix(task: Any, demos: Episodes, bounds: Any, min_in_bounds: float
                 ) -> tuple[np.ndarray, np.ndarray]:
    """``[N, T]`` bool: each demonstration's steps before its first step into a risky state,
    one from which even the best continuation, given the return so far, ends inside the bounds
    with probability below ``min_in_bounds`` (:func:`tiebreak.learners.bounded.in_bounds_at`);
    and ``[N, T]`` that probability after every step (NaN after the episode's end)."""
    aug = task.augmented.window(bounds.lower, bounds.upper)
    end = outside(aug, bounds.lower, bounds.upper)
    step = demos.step_mask()
    N, T = step.shape
    T = min(T, aug.horizon)
    step = step[:, :T]
    g = aug.index(np.cumsum(np.where(step, demos.rewards[:, :T], 0.0), axis=1))
    t = np.broadcast_to(np.arange(1, T + 1), (N, T))
    s = np.where(step, demos.states[:, 1:T + 1], 0)
    best = np.full((N, demos.horizon), np.nan)
    best[:, :T][step] = in_bounds_at(aug, end, t[step], s[step], g[step])
    safe = np.where(step, best[:, :T] >= min_in_bounds, True)
    keep = np.zeros((N, demos.horizon), bool)
    keep[:, :T] = np.logical_and.accumulate(safe, axis=1) & step
    return keep, best


def segments(task: Any, method: Any, user: Mapping[str, np.ndarray], kept: Episodes | None,
             setup: Mapping[str, np.ndarray], removed: Episodes | None, bounds: Any,
             user_verdict: str | None = None) -> Result:
    """``segments`` (thesis §7.1): every demonstration, within the bounds or not, up to its
    first step into a risky state (:func:`risky_prefix`) is the evidence of IRL (a likelihood
    over demonstrated steps: a prefix is evidence as it stands); the policy maximises the
    reward recovered from it while ending outside the bounds no more often than the reference
    (:func:`_bounded`)."""
    given = segment_demos(task, method, kept, removed)
    if given is None:
        return None
    demos, rho = given
    keep, _ = risky_prefix(task, demos, bounds, rho)
    if not keep.any():
        return None
    evidence, counts = segment_evidence(demos, keep)
    rec = task.recover(evidence, setup)
    policy, info = _bounded(task, rec.arrays["rewards"], bounds, user["policy"], user_verdict)
    rec.summary.update(method="segments", min_in_bounds=rho, **counts, **info)
    return policy, Recovered({**rec.arrays, "policy": policy}, rec.summary)


def _refit(task: Any, res: Any, summary: dict[str, Any]) -> Result:
    policy = task.user_policy_for(res.rewards)
    return policy, Recovered({"theta": res.theta, "rewards": res.rewards, "policy": policy,
                              "loss": res.loss, "grad_norm": res.grad_norm}, summary)


def prior(task: Any, method: Any, user: Mapping[str, np.ndarray], kept: Episodes | None,
          setup: Mapping[str, np.ndarray], removed: Episodes | None) -> Result:
    """``prior``: MAP IRL on the kept demonstrations with a Gaussian prior centred on
    ``task.optimal_fit`` (the reward recovered from the optimum's own rollouts), of strength
    ``relearn.strength / kept``; no demonstration kept: the prior's reward."""
    summary: dict[str, Any] = {"method": "prior"}
    if kept is None:
        res = task.optimal_fit
        summary.update(iterations=0, kept=0)
    else:
        res = task.irl_fit()(task.mdp, kept, float(task.cfg.irl.gamma),
                             prior=task.optimal_fit.theta,
                             prior_strength=float(method.strength), **task.irl_kwargs())
        summary.update(iterations=res.iterations, converged=res.converged, penalty=res.l2,
                       kept=len(kept))
    return _refit(task, res, summary)


def failures(task: Any, method: Any, user: Mapping[str, np.ndarray], kept: Episodes | None,
             setup: Mapping[str, np.ndarray], removed: Episodes | None) -> Result:
    """``failures``: IRL on the kept demonstrations with the removed ones as negative evidence
    of weight ``relearn.weight``; none kept: nothing to learn from."""
    if kept is None:
        return None
    res = task.irl_fit()(task.mdp, kept, float(task.cfg.irl.gamma), negative=removed,
                         negative_weight=float(method.weight), **task.irl_kwargs())
    return _refit(task, res, {"method": "failures", "iterations": res.iterations,
                              "converged": res.converged, "kept": len(kept),
                              "removed": 0 if removed is None else len(removed)})


TABULAR_RELEARNERS: dict[str, Relearner] = {
    "ties": Relearner(ties_rule, slack=True),
    "bounded": Relearner(bounded_rule, bounded=True),
    "segments": Relearner(segments, needs="stepwise", bounded=True),
    "prior": Relearner(prior, needs="contrasts", fits_optimal=True),
    "failures": Relearner(failures, needs="contrasts")}
"""The re-learning methods a tabular task adds to every task's ``filter``."""

NEEDS = {
    "stepwise": "its likelihood is a product over the demonstrated steps, so a cut "
                "demonstration is evidence up to its cut, where MaxEnt IRL matches whole "
                "episodes' feature counts (MaxEnt's soft policy over steps is irl=boltzmann "
                "irl.tau=1)",
    "contrasts": "it puts a prior on the linear reward weights or contrasts them"}
"""Why a method needs what :attr:`Relearner.needs` names (the refusal's reason)."""
