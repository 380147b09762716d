"""Feature-level thresholds beside the return bounds (thesis §7.1): the user states bounds on
the task's measures (``risk.features``), each measure of a policy gets its own interval and
verdict, and the persona's verdict is the strictest of them and the return verdict.

A bound is one of::

    max: x                 # the measure's mean per episode is at most x
    min: x                 # at least x
    max_over_optimal: d    # at most the optimal policy's value + d
    min_below_optimal: d   # at least the optimal policy's value - d

(one upper and one lower at most), on a measure of the task (``Task.measures``: a grid's
``risky_visits`` or ``failure_rate``, highway's ``collision_rate``, ``lane_changes``,
``mean_speed``, ``headway``). The measure's interval comes from its per-episode values at
``risk.confidence``: Clopper–Pearson for a rate (values 0 or 1), Student-t otherwise. A bound
is *met* (``acceptable``) where the whole interval satisfies it, *violated*
(``unacceptable``) where none of it does, ``uncertain`` in between.

The persona's verdict combines them: a violated bound makes it ``unacceptable``; an uncertain
one turns an ``acceptable`` return verdict into ``uncertain``; otherwise the return verdict
stands. The combined verdict's ``verdict_reason`` is ``feature`` where a bound changed it.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from tiebreak.errors import ConfigError
from tiebreak.evaluation import stats

UPPER = ("max", "max_over_optimal")
LOWER = ("min", "min_below_optimal")


def check(features: Mapping[str, Any] | None, measures: Mapping[str, str], env: str) -> None:
    """Refuse, in one line, bounds that name no measure of the task, an unknown kind, two
    bounds on one side, a non-finite number, a negative margin or a minimum above the
    maximum."""
    if features is not None and not isinstance(features, Mapping):
        raise ConfigError(f"risk.features={features} must map measures to bounds, e.g. "
                          "{failure_rate: {max: 0.05}}")
    for name, spec in (features or {}).items():
        key = f"risk.features.{name}"
        if name not in measures:
            raise ConfigError(f"{key}: env={env} has no measure {name!r}; its measures are "
                              f"{', '.join(measures) or 'none'}")
        if not isinstance(spec, Mapping) or not spec:
            raise ConfigError(f"{key} must be a mapping of bounds, e.g. {{max: 0.1}}")
        unknown = set(spec) - {*UPPER, *LOWER}
        if unknown:
            raise ConfigError(f"{key}.{sorted(unknown)[0]} is unknown: expected max, min, "
                              "max_over_optimal or min_below_optimal")
        for side in (UPPER, LOWER):
            if sum(k in spec for k in side) > 1:
                raise ConfigError(f"{key} sets both {side[0]} and {side[1]}: one bound a side")
        for k, v in spec.items():
            if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
                raise ConfigError(f"{key}.{k}={v} is out of range: must be a finite number")
            if k.endswith("_optimal") and v < 0:
                raise ConfigError(f"{key}.{k}={v} is out of range: a margin must be >= 0")
        if "max" in spec and "min" in spec and spec["min"] > spec["max"]:
            raise ConfigError(f"{key}: min={spec['min']} is above max={spec['max']}: no "
                              "policy can meet both")


def _interval(values: np.ndarray, confidence: float) -> tuple[float, float]:
    v = np.asarray(values, float)
    if v.size == 0:
        return (math.nan, math.nan)
    if np.isin(v, (0.0, 1.0)).all():
        return stats.clopper_pearson(int(v.sum()), v.size, confidence)
    lo, hi = stats.mean_interval(v, confidence)
    return (float(v.mean()), float(v.mean())) if not math.isfinite(lo) else (lo, hi)


def judge(features: Mapping[str, Any] | None, per_episode: Mapping[str, np.ndarray],
          optimal: Mapping[str, float], confidence: float) -> list[dict[str, Any]]:
    """One entry per bound: ``measure``, ``bound`` (its kind), ``threshold`` (absolute),
    ``value``, ``ci`` and ``verdict``. A measure the episodes do not carry (recorded without
    it) is ``uncertain`` with no value."""
    out = []
    for name, spec in (features or {}).items():
        values = per_episode.get(name)
        value = None if values is None or len(values) == 0 else float(np.mean(values))
        ci = None if value is None else _interval(values, confidence)
        for kind, x in spec.items():
            base = optimal.get(name)
            threshold = (float(x) if not kind.endswith("_optimal") else None if base is None
                         else float(base) + float(x) if kind == "max_over_optimal"
                         else float(base) - float(x))
            if value is None or threshold is None:
                verdict = "uncertain"
            elif kind in UPPER:
                verdict = ("acceptable" if ci[1] <= threshold else
                           "unacceptable" if ci[0] > threshold else "uncertain")
            else:
                verdict = ("acceptable" if ci[0] >= threshold else
                           "unacceptable" if ci[1] < threshold else "uncertain")
            out.append({"measure": name, "bound": kind, "threshold": threshold,
                        "value": value, "ci": None if ci is None else list(ci),
                        "verdict": verdict})
    return out


def combine(verdict: str, reason: str | None, bounds: list[dict[str, Any]]
            ) -> tuple[str, str | None]:
    """The persona's verdict from the return verdict and the feature bounds (module
    docstring)."""
    kinds = {b["verdict"] for b in bounds}
    if "unacceptable" in kinds and verdict != "unacceptable":
        return "unacceptable", "feature"
    if "uncertain" in kinds and verdict == "acceptable":
        return "uncertain", "feature"
    return verdict, reason
