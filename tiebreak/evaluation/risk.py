"""Risk bounds from the optimal policy's return distribution and verdicts (Tripathi 2023, §3.6).

upper = the best optimal return; lower = the ``p``-th percentile of optimal returns, taken as
an attained value (``inverted_cdf``: the smallest return ``v`` with ``F(v) >= p/100``), so at
most ``p`` % of optimal rollouts fall strictly below it, minus ``risk.tolerance`` (0 by
default: a stated slack for zero-width bounds). Returns take few distinct values on tabular
tasks and the bound is one of them, hence the comparison tolerance.

The tail rule (:func:`tail_verdicts`, docs/method.md "The tail rule"): the within fraction
counts episodes below the lower bound, not how far below they fall, so a policy that is within
in 89 % of its episodes and loses 2,000 in the rest would read as acceptable. The expected
shortfall below the bound, ``ES = E[max(L - R, 0)]``, of the user policy is compared with the
optimal policy's; an acceptable verdict whose excess is material beyond its interval becomes
``partial`` with the reason ``tail``.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

from tiebreak.evaluation import confidence_sequences, stats
from tiebreak.evaluation.stats import tolerance

ACCEPTABLE, PARTIAL, UNACCEPTABLE = "acceptable", "partial", "unacceptable"


@dataclass(frozen=True)
class Bounds:
    lower: float
    """Return below which only ``percentile`` % of optimal rollouts fall."""
    upper: float
    """Best return among the optimal rollouts."""
    percentile: float
    """``p`` in percent."""
    delta: float
    """Distance from the optimal mean return to ``lower`` (the thesis's δ)."""
    optimal_mean: float
    tolerance: float = 0.0
    """``risk.tolerance``: the slack already subtracted from the percentile in ``lower``."""

    def to_dict(self) -> dict[str, float | None]:
        """JSON-able: an absent upper bound (``risk.upper=none``, ``inf``) is null."""
        d = asdict(self)
        d["upper"] = d["upper"] if math.isfinite(d["upper"]) else None
        return d


def risk_bounds(optimal_returns: np.ndarray, percentile: float, slack: float = 0.0) -> Bounds:
    """Bounds from a sample (or support) of optimal returns; ``slack`` (``risk.tolerance``) is
    subtracted from the percentile."""
    x = np.asarray(optimal_returns, dtype=float)
    if x.size == 0:
        raise ValueError("no optimal returns to set bounds from")
    lower = float(np.percentile(x, percentile, method="inverted_cdf")) - float(slack)
    mean = math.fsum(x) / x.size  # correctly rounded: a constant sample has mean == value
    delta = mean - lower
    if abs(delta) <= tolerance(x):
        delta = 0.0
    return Bounds(lower, float(x.max()), float(percentile), delta, mean, float(slack))


def sample_bounds(optimal_returns: np.ndarray, percentile: float, upper: str = "max",
                  slack: float = 0.0) -> Bounds:
    """:func:`risk_bounds` under ``risk.upper`` (``none``: no upper bound, only the lower tail
    is risk)."""
    b = risk_bounds(optimal_returns, percentile, slack)
    return b if upper == "max" else Bounds(b.lower, np.inf, b.percentile, b.delta,
                                           b.optimal_mean, b.tolerance)


def zero_width(bounds: Bounds, best: float) -> bool:
    """The bounds admit one return only: without a ``risk.tolerance``, the lower bound is the
    optimal policy's ``best`` return (at most ``p`` % of its returns fall below its best, e.g.
    a deterministic optimum), so any other return, however close, is outside."""
    return bounds.tolerance == 0.0 and bounds.lower >= best - tolerance(np.array([best]))


def bound_tolerance(bounds: Bounds) -> float:
    """The comparison tolerance of returns against these bounds."""
    return _tol(bounds)


def _tol(bounds: Bounds) -> float:
    return tolerance(np.array([v for v in (bounds.lower, bounds.upper) if math.isfinite(v)]))


def within_mask(returns: np.ndarray, bounds: Bounds) -> np.ndarray:
    tol = _tol(bounds)
    r = np.asarray(returns, dtype=float)
    return (r >= bounds.lower - tol) & (r <= bounds.upper + tol)


def exact_sides(values: np.ndarray, probs: np.ndarray, bounds: Bounds
                ) -> tuple[dict[str, float], float]:
    """The within/below/above probabilities of an exact return distribution (``values`` with
    ``probs``), as :func:`sides`' keys, and its expected shortfall ``E[max(L - R, 0)]``."""
    v, p = np.asarray(values, float), np.asarray(probs, float)
    tol = 1e-9 * max(1.0, abs(bounds.lower))
    below = float(p[v < bounds.lower - tol].sum())
    above = float(p[v > bounds.upper + tol].sum())
    es = float(stats.expected_shortfall(v, bounds.lower, p))
    return {"within_fraction": 1.0 - below - above, "below_fraction": below,
            "above_fraction": above}, es


def sides(returns: np.ndarray, bounds: Bounds) -> dict[str, float | None]:
    """``within``, ``below`` and ``above`` fractions of a sample (they sum to 1)."""
    r = np.asarray(returns, dtype=float)
    if not r.size:
        return {"within_fraction": None, "below_fraction": None, "above_fraction": None}
    tol = _tol(bounds)
    below = float((r < bounds.lower - tol).mean())
    above = float((r > bounds.upper + tol).mean())
    return {"within_fraction": 1.0 - below - above, "below_fraction": below,
            "above_fraction": above}


def within_fraction(returns: np.ndarray, bounds: Bounds) -> float:
    r = np.asarray(returns)
    return float(within_mask(r, bounds).mean()) if r.size else float("nan")


def verdict(fraction: float, acceptable: float, unacceptable: float) -> str:
    """``acceptable`` if ``fraction >= acceptable``, ``unacceptable`` if ``<= unacceptable``."""
    if fraction >= acceptable:
        return ACCEPTABLE
    if fraction <= unacceptable:
        return UNACCEPTABLE
    return PARTIAL


def judge(user: np.ndarray, optimal: np.ndarray, bounds: Bounds, rc: object,
          fraction: dict[str, float] | None = None,
          shortfall: tuple[float, float] | None = None) -> dict[str, object]:
    """Verdict of a user policy with its bootstrap interval, two-sample statistics and the
    tail rule (:func:`tail`, :func:`tail_verdicts`).

    ``fraction`` overrides the Monte Carlo within/below/above fractions (exact ones, from
    :func:`sides`' keys) and ``shortfall`` the expected shortfalls ``(user, optimal)``; a Monte
    Carlo verdict whose interval straddles a threshold is ``uncertain`` and says how many
    rollouts would settle it. With ``risk.sequential`` the interval is the time-uniform one of
    :mod:`tiebreak.evaluation.confidence_sequences` (valid at the look the sequential rollouts stopped
    at) and an unsettled verdict is ``uncertain``. ``verdict_reason`` is ``tail`` where the
    tail rule made the verdict ``partial``, else None.
    """
    exact = fraction is not None
    side = sides(user, bounds) if fraction is None else dict(fraction)
    frac = side["within_fraction"]
    out: dict[str, object] = {**side,
                              "verdict": verdict(frac, rc.acceptable, rc.unacceptable),
                              "verdict_reason": None,
                              "within_ci": None, "settle_rollouts": None,
                              "rollouts": len(user),
                              "statistics": stats.two_sample(user, optimal,
                                                             bounds.percentile / 100.0)}
    if not exact and rc.get("sequential"):
        ci = sequential_interval(user, optimal, bounds, rc)
        out["within_ci"] = list(ci)
        if not confidence_sequences.settled(ci, float(rc.acceptable), float(rc.unacceptable)):
            out["verdict"] = UNCERTAIN
    elif not exact and int(rc.bootstrap) > 0:
        _, ci = stats.bootstrap(optimal, user, bounds.percentile, float(rc.confidence),
                                int(rc.bootstrap), int(rc.bootstrap_seed), bounds.upper,
                                bounds.tolerance)
        out["within_ci"] = ci.to_list()
        n = stats.settle(frac, ci, len(user), (float(rc.acceptable), float(rc.unacceptable)))
        if any(ci.low < t < ci.high for t in (rc.acceptable, rc.unacceptable)):
            out["verdict"] = UNCERTAIN
            out["settle_rollouts"] = n
    out["tail"] = tail(user, optimal, bounds, rc, shortfall)
    low = out["within_ci"][0] if out["within_ci"] else np.nan
    v, flipped = tail_verdicts(out["verdict"], out["tail"]["heavy"], low,
                               float(rc.unacceptable))
    if flipped:
        out.update(verdict=str(v), verdict_reason="tail", settle_rollouts=None)
    return out


def tail_threshold(lower: float | np.ndarray, best: float | np.ndarray, acceptable: float
                   ) -> np.ndarray:
    """The tail rule's materiality ``m = (1 - risk.acceptable) x s``: what the share of
    episodes an acceptable verdict leaves outside would lose if each fell ``s`` below the
    bound. ``s = best - lower`` (the bounds' width, with ``best`` the optimal policy's best
    return whether or not ``risk.upper`` counts it); for zero-width bounds ``|lower|`` (1
    where the lower bound is 0)."""
    lower, best = np.asarray(lower, float), np.asarray(best, float)
    width = best - lower
    size = np.where(np.abs(lower) > 0, np.abs(lower), 1.0)
    flat = width <= 1e-9 * np.maximum(1.0, np.maximum(np.abs(lower), np.abs(best)))
    return (1.0 - float(acceptable)) * np.where(flat, size, width)


def tail_verdicts(verdicts: str | np.ndarray, heavy: bool | np.ndarray,
                  within_low: float | np.ndarray, unacceptable: float
                  ) -> tuple[np.ndarray, np.ndarray]:
    """The tail rule, elementwise over policies: a verdict whose tail is ``heavy`` (the lower
    end of the interval of ``ES(user) - ES(optimal)`` at or above :func:`tail_threshold`; the
    point difference where there is no interval) is ``partial`` where it would be
    ``acceptable``: plainly acceptable, or ``uncertain`` with a within interval (lower end
    ``within_low``) that straddles only the acceptable threshold, whose two sides both end
    ``partial``. Returns ``(verdicts, flipped)``."""
    v = np.asarray(verdicts)
    low = np.asarray(within_low, float)
    either = (v == UNCERTAIN) & (low > float(unacceptable))  # (NaN: no interval, not flipped)
    flipped = np.asarray(heavy, bool) & ((v == ACCEPTABLE) | either)
    return np.where(flipped, PARTIAL, v), flipped


def tail(user: np.ndarray, optimal: np.ndarray, bounds: Bounds, rc: object,
         shortfall: tuple[float, float] | None = None) -> dict[str, object]:
    """The tail numbers of a policy: :func:`~tiebreak.evaluation.stats.expected_shortfall`
    below the lower bound of its returns (``user``) and of the optimal returns, their
    difference (``excess``), with bootstrap intervals at ``risk.confidence`` on the within
    interval's resamples (none where ``shortfall`` gives exact values or
    ``risk.bootstrap=0``); the materiality ``threshold`` and whether the tail is ``heavy``."""
    if shortfall is None:
        es_u = float(stats.expected_shortfall(user, bounds.lower))
        es_o = float(stats.expected_shortfall(optimal, bounds.lower))
    else:
        es_u, es_o = (float(x) for x in shortfall)
    best = bounds.upper if math.isfinite(bounds.upper) else float(np.max(optimal))
    out: dict[str, object] = {
        "user": es_u, "optimal": es_o, "excess": es_u - es_o, "user_ci": None,
        "optimal_ci": None, "excess_ci": None,
        "threshold": float(tail_threshold(bounds.lower, best, float(rc.acceptable)))}
    if shortfall is None and int(rc.bootstrap) > 0 and len(user):
        iv = stats.bootstrap_shortfall(optimal, user, bounds.percentile, float(rc.confidence),
                                       int(rc.bootstrap), int(rc.bootstrap_seed),
                                       bounds.tolerance)
        out.update(user_ci=iv.user.to_list(), optimal_ci=iv.optimal.to_list(),
                   excess_ci=iv.excess.to_list())
    low = out["excess_ci"][0] if out["excess_ci"] else out["excess"]
    out["heavy"] = bool(low >= out["threshold"])
    return out


UNCERTAIN = "uncertain"


def sequential_interval(user: np.ndarray, optimal: np.ndarray, bounds: Bounds,
                        rc: object) -> tuple[float, float]:
    """The time-uniform interval of a user policy's within-bounds fraction
    (:func:`tiebreak.evaluation.confidence_sequences.within_cs`) at level ``risk.confidence``."""
    alpha = 1.0 - float(rc.confidence)
    lower = [v - bounds.tolerance for v in
             confidence_sequences.percentile_interval(optimal, bounds.percentile, alpha / 2)]
    return confidence_sequences.within_cs(user, bounds.upper, tuple(lower), alpha, _tol(bounds))


def state_risk(states: np.ndarray, out_of_bounds: np.ndarray, groups: np.ndarray,
               n_groups: int) -> tuple[np.ndarray, np.ndarray]:
    """``P(return out of bounds | group g visited)`` per group (e.g. a grid cell) and the
    visit probability, from recorded rollouts ``states [N, H+1]``; ``groups [S]`` maps states to
    groups (-1: ignored, e.g. the sink). NaN where a group is never visited."""
    g = groups[states]  # [N, H+1]
    n = len(states)
    visited = np.zeros((n, n_groups + 1), bool)
    visited[np.repeat(np.arange(n), g.shape[1]), np.where(g >= 0, g, n_groups).ravel()] = True
    visited = visited[:, :n_groups]
    count = visited.sum(0)
    bad = (visited & out_of_bounds[:, None]).sum(0)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(count > 0, bad / np.maximum(count, 1), np.nan), count / n
