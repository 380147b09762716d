"""Uncertainty of Monte Carlo verdicts and two-sample statistics.

Bootstrap (Efron 1979, percentile intervals): resampling ``n`` returns with replacement is a
multinomial draw over the distinct values, so ``B`` resamples cost ``B × (distinct values)``
instead of ``B × n`` — exact in distribution and fast for tabular returns, which take few
values. Each resample recomputes the lower bound from the optimal returns *and* the user's
within-bounds fraction against it, so the interval of the fraction includes the uncertainty of
the bound.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


def clopper_pearson(k: int, n: int, confidence: float = 0.95) -> tuple[float, float]:
    """The exact binomial interval of ``k`` successes in ``n`` trials (Clopper & Pearson 1934:
    never below nominal coverage, unlike the normal approximation near 0 and 1); ``(nan, nan)``
    for ``n = 0``."""
    from scipy.stats import beta

    if n <= 0:
        return (float("nan"), float("nan"))
    a = 1.0 - float(confidence)
    lo = 0.0 if k <= 0 else float(beta.ppf(a / 2, k, n - k + 1))
    hi = 1.0 if k >= n else float(beta.ppf(1 - a / 2, k + 1, n - k))
    return (lo, hi)


def mean_interval(x: np.ndarray, confidence: float = 0.95) -> tuple[float, float]:
    """Student-t interval of a sample's mean (``(nan, nan)`` below two values)."""
    from scipy.stats import t

    x = np.asarray(x, float)
    if x.size < 2:
        return (float("nan"), float("nan"))
    half = float(t.ppf(0.5 + float(confidence) / 2, x.size - 1) * x.std(ddof=1)
                 / np.sqrt(x.size))
    return (float(x.mean() - half), float(x.mean() + half))


def tolerance(values: np.ndarray) -> float:
    """Comparison tolerance for returns of this magnitude (tabular returns take few values and
    a bound is one of them: float noise must not move a return across it)."""
    scale = float(np.max(np.abs(values))) if values.size else 1.0
    return 1e-9 * max(1.0, scale)


def _multinomial(x: np.ndarray, B: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    values, counts = np.unique(np.asarray(x, float), return_counts=True)
    return values, rng.multinomial(len(x), counts / counts.sum(), size=B)  # [U], [B, U]


def _lower_bounds(values: np.ndarray, counts: np.ndarray, percentile: float) -> np.ndarray:
    """``inverted_cdf`` percentile of every resample: the first value with ``F >= p``."""
    n = counts.sum(1, keepdims=True)
    cdf = np.cumsum(counts, 1) / n
    return values[(cdf < percentile / 100.0 - 1e-12).sum(1)]


@dataclass(frozen=True)
class Interval:
    low: float
    high: float

    def to_list(self) -> list[float]:
        return [self.low, self.high]


def bootstrap(optimal: np.ndarray, user: np.ndarray | None, percentile: float,
              level: float = 0.95, B: int = 1000, seed: int = 0, upper: float | None = None,
              slack: float = 0.0) -> tuple[Interval, Interval | None]:
    """Percentile intervals of the lower bound and of the user's within-bounds fraction
    (``upper``: the upper bound, default the best optimal return; ``inf`` for none;
    ``slack``: ``risk.tolerance``, subtracted from every resample's lower bound)."""
    rng = np.random.default_rng(seed)
    ov, oc = _multinomial(optimal, B, rng)
    lowers = _lower_bounds(ov, oc, percentile) - slack
    upper = float(np.max(optimal)) if upper is None else float(upper)
    a = (1 - level) / 2
    lower_ci = Interval(*(float(v) for v in np.quantile(lowers, [a, 1 - a])))
    if user is None or len(user) == 0:
        return lower_ci, None
    uv, uc = _multinomial(user, B, rng)
    tol = tolerance(np.array([lowers.min(), upper if np.isfinite(upper) else 0.0]))
    inside = (uv[None, :] >= lowers[:, None] - tol) & (uv[None, :] <= upper + tol)
    fractions = (uc * inside).sum(1) / len(user)
    return lower_ci, Interval(*(float(v) for v in np.quantile(fractions, [a, 1 - a])))


def expected_shortfall(values: np.ndarray, lower: float | np.ndarray,
                       weights: np.ndarray | None = None) -> np.ndarray:
    """``ES = E[max(L - R, 0)]``: the mean amount by which a return falls short of the lower
    bound ``L`` (0 for a return at or above it), so a rare catastrophe weighs by its size, not
    only by its count. ``values [..., K]`` returns with ``weights`` (counts or probabilities
    over the last axis; default equal); ``lower`` broadcasts against ``values[..., 0]`` (one
    bound per resample)."""
    short = np.maximum(np.asarray(lower, float)[..., None] - np.asarray(values, float), 0.0)
    if weights is None:
        return short.mean(-1)
    w = np.asarray(weights, float)
    return (short * w).sum(-1) / w.sum(-1)


@dataclass(frozen=True)
class Shortfalls:
    """Percentile intervals of the expected shortfall below the lower bound."""

    user: Interval
    optimal: Interval
    excess: Interval
    """Of ``ES(user) - ES(optimal)``, both against the same resampled bound."""


def bootstrap_shortfall(optimal: np.ndarray, user: np.ndarray, percentile: float,
                        level: float = 0.95, B: int = 1000, seed: int = 0, slack: float = 0.0
                        ) -> Shortfalls:
    """Intervals of :func:`expected_shortfall` of the user's and the optimal returns and of
    their difference. Every resample recomputes the lower bound from the resampled optimal
    returns (minus ``slack``) and measures both against it, so the intervals include the
    bound's uncertainty; the draws are :func:`bootstrap`'s for the same ``seed`` (the same
    resamples as the within interval)."""
    rng = np.random.default_rng(seed)
    ov, oc = _multinomial(optimal, B, rng)
    lowers = _lower_bounds(ov, oc, percentile) - slack
    uv, uc = _multinomial(user, B, rng)
    es_o, es_u = expected_shortfall(ov, lowers, oc), expected_shortfall(uv, lowers, uc)
    a = (1 - level) / 2

    def interval(x: np.ndarray) -> Interval:
        return Interval(*(float(v) for v in np.quantile(x, [a, 1 - a])))

    return Shortfalls(interval(es_u), interval(es_o), interval(es_u - es_o))


def settle(fraction: float, ci: Interval, n: int, thresholds: tuple[float, ...]) -> int | None:
    """Rollouts that would shrink the interval off the nearest threshold (CI width ∝ 1/√n)."""
    straddled = [t for t in thresholds if ci.low < t < ci.high]
    if not straddled:
        return None
    gap = min(abs(fraction - t) for t in straddled)
    half = max((ci.high - ci.low) / 2, 1e-12)
    if gap < 1e-12:
        return None  # on the threshold: no finite number settles it
    return int(np.ceil(n * (half / gap) ** 2))


def ks_statistic(x: np.ndarray, y: np.ndarray) -> float:
    """Kolmogorov–Smirnov: ``sup_v |F_x(v) - F_y(v)|``."""
    grid = np.unique(np.concatenate([x, y]))
    fx = np.searchsorted(np.sort(x), grid, side="right") / len(x)
    fy = np.searchsorted(np.sort(y), grid, side="right") / len(y)
    return float(np.abs(fx - fy).max())


def wasserstein1_samples(x: np.ndarray, y: np.ndarray) -> float:
    """``∫ |F_x - F_y| dv`` between two empirical distributions."""
    grid = np.unique(np.concatenate([x, y]))
    fx = np.searchsorted(np.sort(x), grid, side="right") / len(x)
    fy = np.searchsorted(np.sort(y), grid, side="right") / len(y)
    return float(np.sum(np.abs(fx - fy)[:-1] * np.diff(grid)))


def cvar(x: np.ndarray, alpha: float) -> float:
    """Conditional value at risk: mean of the worst ``alpha`` fraction of returns
    (Rockafellar & Uryasev 2000), with the boundary atom weighted fractionally."""
    s = np.sort(np.asarray(x, float))
    k = alpha * len(s)
    whole = int(np.floor(k))
    total = s[:whole].sum() + (k - whole) * (s[whole] if whole < len(s) else 0.0)
    return float(total / k) if k > 0 else float(s[0])


def two_sample(user: np.ndarray, optimal: np.ndarray, alpha: float) -> dict[str, float]:
    return {"ks": ks_statistic(user, optimal), "wasserstein1": wasserstein1_samples(user, optimal),
            "cvar_user": cvar(user, alpha), "cvar_optimal": cvar(optimal, alpha)}


def kept_ratio(optimal: np.ndarray, user: np.ndarray, relearned: np.ndarray,
               level: float = 0.95, B: int = 1000, seed: int = 0
               ) -> tuple[float | None, Interval | None]:
    """``(mean(relearned) - mean(optimal)) / (mean(user) - mean(optimal))`` of per-episode
    returns under a persona's recovered reward (``preference_kept`` estimated from rollouts),
    with a percentile bootstrap interval resampling each policy's episodes independently (None
    where the user policy gains nothing over the optimum in the sample; no interval where the
    gain's own interval holds 0)."""
    o, u, r = (np.asarray(x, float) for x in (optimal, user, relearned))
    gain = u.mean() - o.mean()
    if abs(gain) < 1e-9 * max(1.0, abs(o.mean())):
        return None, None
    point = float((r.mean() - o.mean()) / gain)
    if B <= 0:
        return point, None
    rng = np.random.default_rng(seed)

    def means(x: np.ndarray) -> np.ndarray:
        return x[rng.integers(0, len(x), (B, len(x)))].mean(1)

    mo, mu, mr = means(o), means(u), means(r)
    a = (1 - level) / 2
    gains = np.quantile(mu - mo, [a, 1 - a])
    if gains[0] <= 0 <= gains[1]:  # the denominator's interval holds 0: the ratio is unbounded
        return point, None         # (Fieller 1954), so no finite interval is reported
    ratios = (mr - mo) / (mu - mo)
    return point, Interval(*(float(v) for v in np.quantile(ratios, [a, 1 - a])))
