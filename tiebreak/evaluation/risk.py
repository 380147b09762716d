"""Risk bounds from the optimal policy's return distribution and verdicts (Tripathi 2023, §3.6).

upper = the best optimal return; lower = the ``p``-th percentile of optimal returns, taken as
an attained value (``inverted_cdf``: the smallest return ``v`` with ``F(v) >= p/100``), so at
most ``p`` % of optimal rollouts fall strictly below it. Returns take few distinct values on
tabular tasks and the bound is one of them, hence the comparison tolerance.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

from tiebreak.evaluation import sequential, stats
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

    def to_dict(self) -> dict[str, float | None]:
        """JSON-able: an absent upper bound (``risk.upper=none``, ``inf``) is null."""
        d = asdict(self)
        d["upper"] = d["upper"] if math.isfinite(d["upper"]) else None
        return d


def risk_bounds(optimal_returns: np.ndarray, percentile: float) -> Bounds:
    """Bounds from a sample (or support) of optimal returns."""
    x = np.asarray(optimal_returns, dtype=float)
    if x.size == 0:
        raise ValueError("no optimal returns to set bounds from")
    lower = float(np.percentile(x, percentile, method="inverted_cdf"))
    mean = math.fsum(x) / x.size  # correctly rounded: a constant sample has mean == value
    delta = mean - lower
    if abs(delta) <= tolerance(x):
        delta = 0.0
    return Bounds(lower, float(x.max()), float(percentile), delta, mean)


def sample_bounds(optimal_returns: np.ndarray, percentile: float, upper: str = "max") -> Bounds:
    """:func:`risk_bounds` under ``risk.upper`` (``none``: no upper bound, only the lower tail
    is risk)."""
    b = risk_bounds(optimal_returns, percentile)
    return b if upper == "max" else Bounds(b.lower, np.inf, b.percentile, b.delta,
                                           b.optimal_mean)


def bound_tolerance(bounds: Bounds) -> float:
    """The comparison tolerance of returns against these bounds."""
    return _tol(bounds)


def _tol(bounds: Bounds) -> float:
    return tolerance(np.array([v for v in (bounds.lower, bounds.upper) if math.isfinite(v)]))


def within_mask(returns: np.ndarray, bounds: Bounds) -> np.ndarray:
    tol = _tol(bounds)
    r = np.asarray(returns, dtype=float)
    return (r >= bounds.lower - tol) & (r <= bounds.upper + tol)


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
          fraction: dict[str, float] | None = None) -> dict[str, object]:
    """Verdict of a user policy with its bootstrap interval and two-sample statistics.

    ``fraction`` overrides the Monte Carlo within/below/above fractions (exact ones, from
    :func:`sides`' keys); a Monte Carlo verdict whose interval straddles a threshold is
    ``uncertain`` and says how many rollouts would settle it. With ``risk.sequential`` the
    interval is the time-uniform one of :mod:`tiebreak.evaluation.sequential` (valid at the
    look the sequential rollouts stopped at) and an unsettled verdict is ``uncertain``.
    """
    exact = fraction is not None
    side = sides(user, bounds) if fraction is None else dict(fraction)
    frac = side["within_fraction"]
    out: dict[str, object] = {**side,
                              "verdict": verdict(frac, rc.acceptable, rc.unacceptable),
                              "within_ci": None, "settle_rollouts": None,
                              "rollouts": len(user),
                              "statistics": stats.two_sample(user, optimal,
                                                             bounds.percentile / 100.0)}
    if not exact and rc.get("sequential"):
        ci = sequential_interval(user, optimal, bounds, rc)
        out["within_ci"] = list(ci)
        if not sequential.settled(ci, float(rc.acceptable), float(rc.unacceptable)):
            out["verdict"] = UNCERTAIN
        return out
    if not exact and int(rc.bootstrap) > 0:
        _, ci = stats.bootstrap(optimal, user, bounds.percentile, float(rc.confidence),
                                int(rc.bootstrap), int(rc.bootstrap_seed), bounds.upper)
        out["within_ci"] = ci.to_list()
        n = stats.settle(frac, ci, len(user), (float(rc.acceptable), float(rc.unacceptable)))
        if any(ci.low < t < ci.high for t in (rc.acceptable, rc.unacceptable)):
            out["verdict"] = UNCERTAIN
            out["settle_rollouts"] = n
    return out


UNCERTAIN = "uncertain"


def sequential_interval(user: np.ndarray, optimal: np.ndarray, bounds: Bounds,
                        rc: object) -> tuple[float, float]:
    """The time-uniform interval of a user policy's within-bounds fraction
    (:func:`tiebreak.evaluation.sequential.within_cs`) at level ``risk.confidence``."""
    alpha = 1.0 - float(rc.confidence)
    lower = sequential.percentile_interval(optimal, bounds.percentile, alpha / 2)
    return sequential.within_cs(user, bounds.upper, lower, alpha, _tol(bounds))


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
