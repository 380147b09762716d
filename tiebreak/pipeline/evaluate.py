"""The evaluate loop (Tripathi 2023, §3.6), once for every task: bounds from the optimal
policy's returns -> verdict of each user policy -> demonstrations outside the bounds removed ->
the user policy re-learned from the rest -> judged again on the same seeds.

Every reported number has one definition here (docs/method.md, "One definition of every
reported number"):

* ``within_fraction``: share of a policy's rollouts whose true return lies in the bounds (the
  exact probability with ``risk.method=exact``);
* ``evd``: ``J(optimal) - J(user)`` under the true reward, ``J`` from :meth:`Task.value`
  (exact on tabular tasks, the paired rollouts' mean on simulators: ``value_method``);
* re-learned policies are rolled out on the rollout stage's seeds (paired with the user
  policy they replace); when every demonstration is kept the user policy stands unchanged;
* with ``risk.sequential`` user and re-learned policies are rolled out in batches until their
  verdict settles (:mod:`tiebreak.pipeline.sequential`); ``rollouts`` says how many each got;
* ``tail``: the expected shortfall below the lower bound of each policy and of the optimum; an
  acceptable verdict with a materially heavier tail is ``partial`` (``verdict_reason: tail``,
  :func:`tiebreak.evaluation.risk.tail_verdicts`), before and after the remedy;
* ``oracle``: where the task plans a persona's own reward exactly
  (:meth:`~tiebreak.tasks.base.Task.oracle_policy`), that policy's verdict from its exact
  return distribution against the same bounds.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from tiebreak.config import plain
from tiebreak.evaluation import features as featmod
from tiebreak.evaluation import risk as riskmod
from tiebreak.evaluation import stats
from tiebreak.pipeline.context import Context
from tiebreak.pipeline.sequential import roll_until_settled
from tiebreak.runners import serial_blas
from tiebreak.store import Outputs
from tiebreak.tasks.base import rollout_seeds
from tiebreak.trajectories import Episodes

_NONE_KEPT = "no demonstration lies within the bounds: nothing is acceptable"
_ALL_KEPT = "every demonstration lies within the bounds: the user policy stands"


class _Exact:
    """Exact return distributions against the bounds: the fractions and shortfalls
    :func:`~tiebreak.evaluation.risk.judge` takes in place of sampled ones."""

    def __init__(self, ctx: Context, bounds: riskmod.Bounds, optimal_shortfall: float):
        self.task, self.gamma = ctx.task, float(ctx.cfg.risk.gamma)
        self.bounds, self.optimal_shortfall = bounds, optimal_shortfall
        self.method = str(ctx.cfg.risk.method)

    def distribution(self, policy: Any) -> Any:
        return self.task.return_distribution(policy, self.gamma)

    def args(self, policy: Any, dist: Any = None) -> dict[str, Any]:
        """``judge``'s ``fraction`` and ``shortfall`` of ``policy`` (its exact within/below/
        above probabilities, ``E[max(L - R, 0)]``, and the optimal policy's shortfall as the
        bounds were drawn: exact, or from its rollouts) with ``risk.method=exact`` or a given
        ``dist``; else none (the judge samples)."""
        if dist is None and self.method != "exact":
            return {}
        d = self.distribution(policy) if dist is None else dist
        fraction, es = riskmod.exact_sides(d.values, d.probs, self.bounds)
        return {"fraction": fraction, "shortfall": (es, self.optimal_shortfall)}


def _bounds(ctx: Context, optimal: np.ndarray, opt_policy: Any
            ) -> tuple[riskmod.Bounds, dict[str, Any], _Exact, np.ndarray]:
    """The bounds, their JSON (with the lower bound's interval), the exact judge and the
    optimal returns the bounds were drawn from (the exact support, or the rollouts), as
    ``[2, K]`` values and weights."""
    rc = ctx.cfg.risk
    p = float(rc.percentile)
    slack = float(rc.get("tolerance") or 0.0)  # risk.tolerance: a stated slack below the bound
    two_sided = rc.upper == "max"  # risk.upper=none: only the lower tail is risk
    if rc.method == "exact":  # bounds and fractions from exact distributions, no sampling error
        d = ctx.task.return_distribution(opt_policy, float(rc.gamma))
        lower = d.quantile(p / 100.0) - slack
        bounds = riskmod.Bounds(lower, d.support_max() if two_sided else np.inf, p,
                                d.mean() - lower, d.mean(), slack)
        drawn = np.stack([d.values, d.probs])
    else:
        bounds = riskmod.sample_bounds(optimal, p, str(rc.upper), slack)
        drawn = np.stack([optimal, np.ones_like(optimal)])
    out: dict[str, Any] = {**bounds.to_dict(), "method": str(rc.method), "lower_ci": None,
                           "sequential": bool(rc.sequential)}
    if rc.sequential:  # the order-statistic interval the sequential verdicts rest on
        from tiebreak.evaluation.confidence_sequences import percentile_interval

        out["lower_ci"] = [v - slack if np.isfinite(v) else None for v in  # JSON: null
                           percentile_interval(optimal, p, (1.0 - float(rc.confidence)) / 2)]
    elif rc.method != "exact" and int(rc.bootstrap) > 0:
        ci, _ = stats.bootstrap(optimal, None, p, float(rc.confidence), int(rc.bootstrap),
                                int(rc.bootstrap_seed), slack=slack)
        out["lower_ci"] = ci.to_list()
    out["upper_rule"] = str(rc.upper)
    es_opt = float(stats.expected_shortfall(drawn[0], bounds.lower, drawn[1]))
    return bounds, out, _Exact(ctx, bounds, es_opt), drawn


def _zero_width_warning(ctx: Context, bounds: riskmod.Bounds, drawn: np.ndarray
                        ) -> str | None:
    """Zero-width bounds (a deterministic optimum: the lower bound is the optimal policy's best
    return) are warned about with what to do (docs/method.md, 'Zero-width bounds')."""
    values, weights = drawn
    best = float(values[weights > 0].max())
    if not riskmod.zero_width(bounds, best):
        return None
    tol = riskmod.bound_tolerance(bounds)
    under = float(weights[values < best - tol].sum() / weights.sum())  # below the best
    upper = "none" if not np.isfinite(bounds.upper) else f"{bounds.upper:g}"
    lower = (f", or lower risk.percentile below {100 * under:.2g} (the % of optimal returns "
             "under its best)" if under > 0 else "")
    return (f"the bounds [{bounds.lower:g}, {upper}] have zero width: the lower bound is the "
            f"optimal policy's best return on env={ctx.cfg.env.name} ({best:g}; "
            f"{100 * (1 - under):.3g} % of its returns), so only that return is within and "
            "any other, however close, is outside; set risk.tolerance=x to count returns down "
            f"to {bounds.lower:g} - x as within{lower}; see docs/method.md, 'Zero-width "
            "bounds'")


def _state_risk(groups: Any, states: np.ndarray, out: np.ndarray) -> tuple[np.ndarray,
                                                                           np.ndarray]:
    return riskmod.state_risk(states, out, groups.of_state, len(groups.labels))


def _preference_kept(task: Any, user: Any, relearned: Any, user_policy: Any,
                     opt_policy: Any) -> float | None:
    """``(U(relearned) - U(optimal)) / (U(user) - U(optimal))`` with ``U`` the value under the
    persona's recovered reward: 1 keeps the whole preference, 0 none of it (None where the task
    cannot value policies under that reward exactly, or the user policy gains nothing from it;
    simulator tasks then estimate it from rollouts, with an interval)."""
    u_opt = task.preference_value(user, opt_policy)
    if u_opt is None:
        return None
    gain = task.preference_value(user, user_policy) - u_opt
    if abs(gain) < 1e-9:
        return None
    return float((task.preference_value(user, relearned) - u_opt) / gain)


def _kept_own(task: Any, name: str, persona: dict[str, Any], relearned: Any, user_policy: Any,
              opt_policy: Any) -> float | None:
    """``preference_kept`` under the scripted persona's own reward instead of the recovered
    one: how much of the preference it *has* the re-learned policy keeps, where the recovered
    reward may credit what IRL attributed to it (None where the task cannot say, the reward is
    unknown, or the user policy gains nothing under it)."""
    u_opt = task.persona_value(name, persona, opt_policy)
    if u_opt is None:
        return None
    gain = task.persona_value(name, persona, user_policy) - u_opt
    if abs(gain) < 1e-9:
        return None
    return float((task.persona_value(name, persona, relearned) - u_opt) / gain)


def _oracle(ctx: Context, name: str, optimal: np.ndarray, bounds: riskmod.Bounds,
            exact: _Exact, n: int, seeds: np.random.SeedSequence) -> dict[str, Any] | None:
    """The oracle verdict of a persona whose reward the task knows (:meth:`Task.oracle_policy`:
    its own reward planned exactly): the same judge and thresholds, the tail rule included, on
    its exact return distribution against the run's bounds (with ``risk.method=monte_carlo``
    the bounds sampled from the optimal rollouts, as the user verdicts use); a task without
    exact distributions judges its rollouts. The measures come from ``rollout.n`` rollouts on
    the users' seeds. None where there is no oracle."""
    task = ctx.task
    policy = task.oracle_policy(name, ctx.persona(name))
    if policy is None:
        return None
    eps = task.rollout(policy, n, seeds, f"oracle: {name}")
    returns = eps.returns(float(ctx.cfg.risk.gamma))
    dist = exact.distribution(policy) if task.exact else None
    j = riskmod.judge(returns, optimal, bounds, ctx.cfg.risk,
                      **(exact.args(policy, dist) if dist is not None else {}))
    measures = task.measure(policy, eps)
    fm = task.failure_measure
    return {"verdict": j["verdict"], "verdict_reason": j["verdict_reason"],
            "within": j["within_fraction"], "within_ci": j["within_ci"],
            "below": j["below_fraction"], "above": j["above_fraction"],
            "mean_return": float(dist.mean() if dist is not None else returns.mean()),
            "expected_shortfall": j["tail"]["user"], **measures,
            "failure_rate": measures.get(fm) if fm else None,
            "method": "exact" if dist is not None else "monte_carlo"}


def _compare(demos: float | None, n_demos: int, user: float | None,
             user_ci: Sequence[float] | None, n_user: int, confidence: float
             ) -> dict[str, Any] | None:
    """One rate of the demonstrations against the same rate of the user policy, each with its
    interval (Clopper-Pearson for both; the user's bootstrap interval where the judge drew
    one); ``gap`` is ``higher`` / ``lower`` where the user policy's interval lies wholly above /
    below the demonstrations', else None."""
    if demos is None or user is None or n_demos <= 0:
        return None
    d_ci = stats.clopper_pearson(int(round(demos * n_demos)), n_demos, confidence)
    u_ci = (list(user_ci) if user_ci is not None else
            list(stats.clopper_pearson(int(round(user * n_user)), n_user, confidence))
            if n_user > 0 else [user, user])
    gap = "higher" if u_ci[0] > d_ci[1] else "lower" if u_ci[1] < d_ci[0] else None
    return {"demos": demos, "demos_ci": list(d_ci), "user": user, "user_ci": u_ci, "gap": gap}




def _model_check(ctx: Context, user: Any, bounds: riskmod.Bounds, demos: dict[str, Any]
                 ) -> dict[str, Any] | None:
    """The fitted IRL model's own stochastic policy (the demonstrator it believes in, noise
    included: :meth:`~tiebreak.tasks.base.Task.model_policy`) rolled out and compared with
    the demonstrations like the user policy; None where the task has no such policy."""
    task, rc = ctx.task, ctx.cfg.risk
    model = task.model_policy(user)
    if model is None:
        return None
    seeds = np.random.SeedSequence([int(ctx.cfg.rollout.seed), 0x6D6F64656C])  # "model"
    n = min(int(task.model_rollouts), int(ctx.cfg.rollout.n))
    eps = task.rollout(model, n, seeds, "IRL model")
    returns = eps.returns(float(rc.gamma))
    measured = task.measure(None, eps)
    fm = task.failure_measure
    within = _compare(demos.get("within_fraction"), int(demos.get("n") or 0),
                      riskmod.sides(returns, bounds)["within_fraction"], None, len(returns),
                      float(rc.confidence))
    failure = None if fm is None else _compare(demos.get(fm), int(demos.get("n") or 0),
                                               measured.get(fm), None, len(returns),
                                               float(rc.confidence))
    apart = any(c is not None and c["gap"] is not None for c in (within, failure))
    return {"within_fraction": within, "failure": failure, "explains": not apart,
            "rollouts": len(returns)}


def _compare_means(demos: float | None, demos_ci: list[float] | None, user: float | None,
                   user_ci: list[float] | None) -> dict[str, Any]:
    """A mean measure of the demonstrations against the user policy's, with their t-intervals
    where known; ``gap`` where the intervals do not overlap (never against a zero-width
    interval: demonstrations that all share one value, say no lane change, carry no spread to
    compare with)."""
    gap = None
    if demos_ci and user_ci and demos_ci[1] > demos_ci[0] and user_ci[1] > user_ci[0]:
        gap = "higher" if user_ci[0] > demos_ci[1] else "lower" if user_ci[1] < demos_ci[0] \
            else None
    return {"demos": demos, "demos_ci": demos_ci, "user": user, "user_ci": user_ci, "gap": gap}


def _mean_cis(per_episode: dict[str, np.ndarray], confidence: float
              ) -> dict[str, list[float] | None]:
    return {k: _finite_or_none(stats.mean_interval(v, confidence))
            for k, v in per_episode.items()}


def fidelity(entry: dict[str, Any], failure_measure: str | None, confidence: float,
             extra: Sequence[str] = (), model: dict[str, Any] | None = None
             ) -> dict[str, Any]:
    """How the user policy compares with its own demonstrations (docs/method.md, "Fidelity"):
    the within-bounds fraction and the failure rate, each with both intervals at
    ``confidence``, the mean true return with its t-interval, and the task's other measures
    ``extra`` side by side. ``far`` is ``riskier`` where the user policy is within the bounds
    less often, or fails more often, than its demonstrations beyond both intervals, ``safer``
    the other way round. ``noise``: a safer user policy whose gap the fitted model's own
    stochastic policy (``model``, :func:`_model_check`) reproduces, i.e. explains as
    demonstrator noise (a planner is expected to be safer than a noisy demonstrator of the same
    reward; a deliberate excursion that the features cannot express looks the same)."""
    d = entry["demos"]
    n_demos, n_user = int(d.get("n") or 0), int(entry.get("rollouts") or 0)
    within = _compare(d.get("within_fraction"), n_demos, entry.get("within_fraction"),
                      entry.get("within_ci"), n_user, confidence)
    failure = None if failure_measure is None else _compare(
        d.get(failure_measure), n_demos, entry.get(failure_measure), None, n_user, confidence)
    safer = (within is not None and within["gap"] == "higher") or (
        failure is not None and failure["gap"] == "lower")
    riskier = (within is not None and within["gap"] == "lower") or (
        failure is not None and failure["gap"] == "higher")
    out: dict[str, Any] = {
        "within_fraction": within, "failure": failure,
        "mean_return": {"demos": d.get("mean_return"), "demos_ci": d.get("mean_return_ci"),
                        "user": entry.get("mean_return")},
        "measures": {k: _compare_means(d.get(k), (d.get("measures_ci") or {}).get(k),
                                       entry.get(k), (entry.get("measures_ci") or {}).get(k))
                     for k in extra if k != failure_measure and (
                         d.get(k) is not None or entry.get(k) is not None)},
        "model": model,
        "far": "riskier" if riskier else "safer" if safer else None,
        "noise": bool(safer and not riskier and model is not None and model["explains"])}
    return out


def fidelity_warning(name: str, fid: dict[str, Any]) -> str | None:
    """The line that says a persona's user policy acts unlike its demonstrations
    (:func:`fidelity`'s ``far``), in either direction; none for a safer user policy whose gap
    the fitted model explains as demonstrator noise (``noise``: recorded, not warned about)."""
    if fid["far"] is None or fid.get("noise"):
        return None
    parts = []
    for key, label in (("within_fraction", "within the bounds"), ("failure", "failing")):
        c = fid[key]
        if c is not None and c["gap"] is not None:
            parts.append(f"{label} in {c['user']:.0%} of its episodes against "
                         f"{c['demos']:.0%} [{c['demos_ci'][0]:.2f}, {c['demos_ci'][1]:.2f}] "
                         "of its demonstrations")
    model = fid.get("model")
    why = ("the fitted model's own policy reproduces the demonstrations' rates, so the "
           "planner takes every time a risk they take only sometimes" if fid["far"] == "riskier"
           and model is not None and model["explains"] else
           "the recovered reward does not explain them" if fid["far"] == "riskier" else
           "and the fitted model does not reproduce them as noise either: the recovered reward "
           "misses part of the preference" if model is not None else
           "a noisy demonstrator, or a preference the recovered reward misses")
    return (f"{name}: its user policy is {fid['far']} than its demonstrations, "
            f"{'; '.join(parts)}: {why}, so the verdict judges a policy that does not act as "
            "the persona did (docs/method.md, 'Fidelity')")


def _finite_or_none(ci: tuple[float, float]) -> list[float] | None:
    return list(ci) if np.all(np.isfinite(ci)) else None




def evaluate_outputs(ctx: Context) -> Outputs:
    task, cfg, rc = ctx.task, ctx.cfg, ctx.cfg.risk
    g = float(rc.gamma)
    train = ctx.require("train")
    demos_art, irl_art, ro_art = ctx.require("demos"), ctx.require("irl"), ctx.require("rollout")
    opt_eps = ctx.load_episodes(ro_art, "optimal")
    opt_policy = task.optimal_policy(train)
    optimal = opt_eps.returns(g)
    bounds, bounds_out, exact, drawn = _bounds(ctx, optimal, opt_policy)
    j_opt = task.optimal_value(opt_policy, opt_eps)
    opt_sides = exact.args(opt_policy).get("fraction") or riskmod.sides(optimal, bounds)
    opt_within = opt_sides["within_fraction"]
    warnings = [w for w in (train.summary.get("warning"),) if w]  # e.g. an allowed value gap
    for name in ctx.personas:
        w = irl_art.summary.get(name, {}).get("warning")
        if w:
            warnings.append(f"{name}: {w}")
    tail = len(optimal) * float(rc.percentile) / 100.0
    if rc.method != "exact" and tail < 10:
        warnings.append(
            f"the lower bound rests on {len(optimal)} optimal rollouts, about {tail:.1f} of "
            f"them below it: raise rollout.n (>= {int(np.ceil(1000 / float(rc.percentile)))} "
            f"for 10 in the tail at p = {float(rc.percentile):g}) or use risk.method=exact")
    if rc.sequential and None in bounds_out["lower_ci"]:
        lo_none, hi_none = (v is None for v in bounds_out["lower_ci"])
        lost = ("no" if lo_none and hi_none else "partial and unacceptable" if lo_none
                else "acceptable and partial")
        warnings.append(
            f"{len(optimal)} optimal rollouts cannot bound the {float(rc.percentile):g}th "
            f"percentile at confidence {float(rc.confidence):g} from both sides: {lost} "
            "verdicts cannot settle; raise rollout.n")
    reach = task.return_range(g)
    if reach is not None and riskmod.within_mask(np.array(reach), bounds).all():
        warnings.append(
            f"the bounds [{bounds.lower:g}, {bounds.upper:g}] contain every return a policy can "
            f"reach on env={cfg.env.name} ([{reach[0]:g}, {reach[1]:g}]): every policy is "
            "within them and the verdicts cannot separate policies; see docs/method.md, "
            "'Too few distinct returns'")
    flat = _zero_width_warning(ctx, bounds, drawn)
    if flat:
        warnings.append(flat)
    result: dict[str, Any] = {
        "warnings": warnings,
        "bounds": bounds_out,
        "optimal": {"mean_return": float(optimal.mean()), **opt_sides,
                    "expected_shortfall": exact.optimal_shortfall,
                    "value": j_opt, "value_gap": train.summary.get("value_gap"),
                    **task.measure(opt_policy, opt_eps)},
        "measures": dict(task.measures), "failure_measure": task.failure_measure,
        "value_method": task.value_method, "personas": {}}
    groups = task.state_groups() if opt_eps.states is not None else None
    if groups is not None:  # per-state risk (thesis §7.1) needs the optimal baseline per cell
        opt_risk, _ = _state_risk(groups, opt_eps.states, ~riskmod.within_mask(optimal, bounds))
        base = np.where(np.isnan(opt_risk), 1.0 - opt_within, opt_risk)
    arrays: dict[str, dict[str, np.ndarray]] = {"optimal": {"returns": optimal}}
    n, seeds = int(cfg.rollout.n), rollout_seeds(cfg)
    wanted = plain(rc.get("features")) or {}
    opt_base = {k: float(np.mean(v)) for k, v in task.per_episode(opt_eps).items() if len(v)}
    if wanted:
        result["optimal"]["feature_values"] = opt_base

    def with_features(target: dict[str, Any], eps: Episodes) -> None:
        """The feature bounds of ``risk.features`` on ``eps`` and the verdict they leave."""
        if not wanted:
            return
        fb = featmod.judge(wanted, task.per_episode(eps), opt_base, float(rc.confidence))
        target["feature_bounds"] = fb
        target["verdict"], target["verdict_reason"] = featmod.combine(
            target["verdict"], target.get("verdict_reason"), fb)

    def judge_persona(name: str) -> tuple[dict[str, Any], dict[str, np.ndarray],
                                          dict[str, Any], str | None]:
        """One persona's verdict, fidelity and remedy: its entry, saved arrays, the
        re-learned policy's arrays and its fidelity warning (personas share nothing)."""
        extra: dict[str, Any] = {}
        demos = ctx.load_demos(demos_art, name)
        setup = irl_art.arrays(f"setup_{name}") if f"setup_{name}.npz" in irl_art.manifest.get(
            "files", {}) else {}
        user_arrays = irl_art.arrays(f"user_{name}")  # read once: the user policy and relearn
        user_policy = task.user_policy(user_arrays)
        user_eps = ctx.load_episodes(ro_art, f"user_{name}", name)
        before = user_eps.returns(g)
        judged = riskmod.judge(before, optimal, bounds, rc, **exact.args(user_policy))
        demo_returns = demos.returns(g)
        keep = riskmod.within_mask(demo_returns, bounds)
        measures = task.measure(user_policy, user_eps)
        entry: dict[str, Any] = {
            **judged, "mean_return": float(before.mean()),
            "evd": j_opt - task.value(user_policy, user_eps), **measures,
            "demos": {"n": len(demos), "mean_return": float(demo_returns.mean()),
                      "mean_return_ci": _finite_or_none(stats.mean_interval(
                          demo_returns, float(rc.confidence))),
                      **riskmod.sides(demo_returns, bounds), **task.measure(None, demos),
                      "measures_ci": _mean_cis(task.per_episode(demos), float(rc.confidence))},
            "measures_ci": _mean_cis(task.per_episode(user_eps), float(rc.confidence)),
            "oracle": _oracle(ctx, name, optimal, bounds, exact, n, seeds)}
        with_features(entry, user_eps)
        evidence = task.reward_evidence(user_arrays, name, ctx.persona(name))
        entry["reward_evidence"] = None if evidence is None else {
            **evidence, "inverse_learning_error": entry["evd"]}
        fid = fidelity(entry, task.failure_measure, float(rc.confidence), task.measures,
                       _model_check(ctx, user_arrays, bounds, entry["demos"]))
        entry["fidelity"] = fid
        saved: dict[str, np.ndarray] = {
            "true_returns": demo_returns, "kept": keep, "returns_before": before,
            **{f"{k}_before": v for k, v in task.policy_arrays(user_policy).items()}}
        method = cfg.relearn
        after: dict[str, Any] = {"kept_demos": int(keep.sum()), "total_demos": len(demos),
                                 "method": str(method.name)}
        # nothing removed from a method that learns from the kept ones alone: the same policy
        unchanged = task.relearners[str(method.name)].same_when_all_kept and keep.all()
        relearned = None if unchanged else task.relearn(
            method, user_arrays, demos.subset(keep) if keep.any() else None, setup,
            demos.subset(~keep) if (~keep).any() else None, bounds=bounds,
            user_verdict=str(entry["verdict"]))
        if unchanged:
            after.update(**judged, mean_return=entry["mean_return"], evd=entry["evd"],
                         **measures, note=_ALL_KEPT, preference_kept=1.0,
                         preference_kept_ci=None, preference_kept_own=None if task.persona_value(
                             name, ctx.persona(name), user_policy) is None else 1.0)
            with_features(after, user_eps)
        elif relearned is not None:
            policy, rec = relearned
            eps: Episodes = (roll_until_settled(ctx, {f"re-learned: {name}": policy}, optimal)[
                f"re-learned: {name}"] if rc.sequential
                else task.rollout(policy, n, seeds, f"re-learned: {name}"))
            returns = eps.returns(g)
            kept_value = _preference_kept(task, user_arrays, policy, user_policy, opt_policy)
            kept_ci = None
            if kept_value is None and task.preference_value(user_arrays, opt_policy) is None:
                samples = [task.preference_returns(user_arrays, e)
                           for e in (opt_eps, user_eps, eps)]
                if all(x is not None for x in samples):
                    kept_value, ci = stats.kept_ratio(*samples, float(rc.confidence),
                                                      int(rc.bootstrap), int(rc.bootstrap_seed))
                    kept_ci = None if ci is None else ci.to_list()
            after.update(**riskmod.judge(returns, optimal, bounds, rc, **exact.args(policy)),
                         mean_return=float(returns.mean()),
                         evd=j_opt - task.value(policy, eps), **task.measure(policy, eps),
                         recovered=rec.summary, preference_kept=kept_value,
                         preference_kept_ci=kept_ci,
                         preference_kept_own=_kept_own(task, name, ctx.persona(name), policy,
                                                       user_policy, opt_policy))
            with_features(after, eps)
            extra[f"after_{name}"] = eps.arrays()
            extra[f"relearned_{name}"] = rec.arrays
            saved["returns_after"] = returns
            saved.update({f"{k}_after": v for k, v in task.policy_arrays(policy).items()})
        else:
            after.update(verdict=riskmod.UNACCEPTABLE, verdict_reason=None,
                         within_fraction=None, below_fraction=None, tail=None,
                         above_fraction=None, mean_return=None, evd=None, within_ci=None,
                         settle_rollouts=None, rollouts=0, note=_NONE_KEPT, preference_kept=None,
                         preference_kept_ci=None, preference_kept_own=None,
                         **dict.fromkeys(task.measures))
        entry["relearned"] = after
        if groups is not None:  # excess P(out of bounds | cell visited) over the optimal's
            risk, visit = _state_risk(groups, user_eps.states,
                                      ~riskmod.within_mask(before, bounds))
            excess = risk - base
            order = np.argsort(-np.nan_to_num(excess * (visit > 0.01), nan=-np.inf))
            entry["state_risk"] = [
                {"cell": groups.labels[c], "excess": float(excess[c]),
                 "visit_probability": float(visit[c])} for c in order[:3]
                if np.isfinite(excess[c]) and visit[c] > 0.01 and excess[c] > 0]
            saved["excess_out_of_bounds"] = excess
        return entry, saved, extra, fidelity_warning(name, fid)

    # the personas on threads where the task's evaluation is array work that releases the GIL
    # (tabular: exact distributions, vectorised rollouts); results in persona order
    names = list(ctx.personas)
    workers = min(task.evaluate_workers(), len(names))
    if workers > 1:
        from concurrent.futures import ThreadPoolExecutor

        pool = ThreadPoolExecutor(workers)
        with serial_blas():
            try:
                futures = [pool.submit(judge_persona, name) for name in names]
                judged_all = [f.result() for f in futures]
            except BaseException:  # a failure or Ctrl-C: the queued personas do not start
                pool.shutdown(wait=False, cancel_futures=True)
                raise
            pool.shutdown()
    else:
        judged_all = [judge_persona(name) for name in names]
    for name, (entry, saved, extra, warning) in zip(names, judged_all, strict=True):
        if warning:
            warnings.append(warning)
        result["personas"][name] = entry
        arrays.update(extra)
        arrays[f"persona_{name}"] = saved
    return Outputs(arrays=arrays, json={"result": result}, summary=result)


def plot_outputs(ctx: Context) -> Outputs:
    """Every figure of an evaluation from saved arrays: return distributions per persona, IRL
    curves, and the task's own figures."""
    import matplotlib.pyplot as plt

    from tiebreak.evaluation import plots

    arts = {s: ctx.require(s) for s in ("train", "demos", "irl", "rollout", "evaluate")}
    ev = arts["evaluate"]
    res = ev.summary
    b = res["bounds"]
    bounds = riskmod.Bounds(b["lower"], np.inf if b["upper"] is None else b["upper"],
                            b["percentile"], b["delta"], b["optimal_mean"])
    optimal = ev.arrays("optimal")["returns"]
    figures: dict[str, Any] = {}
    curves = {}
    users: dict[str, tuple[np.ndarray, str]] = {}
    for name, p in res["personas"].items():
        saved = ev.arrays(f"persona_{name}")
        figures[f"returns_{name}"] = plots.return_distributions(
            name, optimal, saved["returns_before"], saved.get("returns_after"), bounds,
            (p["within_fraction"], p["relearned"]["within_fraction"] or 0.0))
        user = arts["irl"].arrays(f"user_{name}")
        curves[name] = (user["loss"], user["grad_norm"])
        users[name] = (saved["returns_before"], f"{p['verdict']} {p['within_fraction']:.2f}")
    figures["user_returns"] = plots.user_returns(optimal, users, bounds)
    figures["irl_curves"] = plots.irl_curves(curves, *ctx.task.irl_curve())
    figures.update(ctx.task.figures(arts, list(res["personas"])))
    plt.close("all")
    return Outputs(figures=figures, summary={"figures": sorted(figures),
                                             "evaluate": ev.id})
