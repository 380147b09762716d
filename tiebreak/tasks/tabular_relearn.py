"""The re-learning methods of tabular tasks, by ``relearn.name`` (:data:`TABULAR_RELEARNERS`;
``filter`` is every task's: :func:`tiebreak.tasks.base.relearn_filter`). Each takes the task,
the ``relearn`` config, the persona's recovered reward, the demonstrations kept within the
bounds and those removed, and returns the re-learned policy with what it recovered, or None
when it has nothing to learn from (docs/method.md, "Re-learning")."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from tiebreak.mdp import finite_horizon_vi
from tiebreak.tasks.base import Recovered, Relearner
from tiebreak.trajectories import STEP_KEEP, Episodes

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


def segments(task: Any, method: Any, user: Mapping[str, np.ndarray], kept: Episodes | None,
             setup: Mapping[str, np.ndarray], removed: Episodes | None) -> Result:
    """``segments`` (thesis §7.1): of every demonstration, within the bounds or not, the
    decisions the tie-break rule allows (``task.allowed_steps``) are the evidence of IRL; the
    others, the risky choices, are dropped (a likelihood over demonstrated steps: the segments
    between them are evidence as they stand, each from the state it starts in). The user
    policy is planned for the reward recovered from them, among the allowed actions."""
    parts = [e for e in (kept, removed) if e is not None]
    if not parts:
        return None
    demos = Episodes.concat(parts) if len(parts) > 1 else parts[0]
    eps = task.relearn_slack(method)
    V, Q = finite_horizon_vi(task.mdp, gamma=float(task.cfg.risk.gamma))  # [H + 1, S], [H, S, A]
    keep = task.allowed_steps(demos, eps, (V, Q))
    if not keep.any():
        return None
    has = keep.any(1)
    evidence = Episodes(demos.actions, demos.rewards, demos.lengths, demos.terminated,
                        demos.states, demos.features,
                        {**demos.extras, STEP_KEEP: keep}).subset(has)
    rec = task.recover(evidence, setup)
    policy = task.user_policy_for(rec.arrays["rewards"], Q >= V[:-1, :, None] - eps - 1e-9)
    steps = int(demos.step_mask().sum())
    rec.summary.update(method="segments", epsilon=eps, kept_steps=int(keep.sum()),
                       steps_share=float(keep.sum() / max(1, steps)),
                       cut_demos=int((keep.sum(1) < demos.lengths).sum()),
                       demos_used=int(has.sum()), loss_bound=task.mdp.horizon * eps)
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
    "segments": Relearner(segments, needs="stepwise", slack=True),
    "prior": Relearner(prior, needs="contrasts", fits_optimal=True),
    "failures": Relearner(failures, needs="contrasts")}
"""The re-learning methods a tabular task adds to every task's ``filter``."""

NEEDS = {
    "stepwise": "its likelihood is a product over the demonstrated steps, so a cut "
                "demonstration is evidence up to its cut, where MaxEnt IRL matches whole "
                "episodes' feature counts",
    "contrasts": "it puts a prior on the linear reward weights or contrasts them"}
"""Why a method needs what :attr:`Relearner.needs` names (the refusal's reason)."""
