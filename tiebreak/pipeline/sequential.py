"""Sequential rollouts (``risk.sequential``): policies are rolled out in batches until the
time-uniform interval of their within-bounds fraction lies clear of the verdict thresholds
(:mod:`tiebreak.evaluation.confidence_sequences`), or ``risk.max_rollouts`` is reached (then the verdict
is ``uncertain``). Written once against the task protocol: any task's ``rollout`` serves."""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from tiebreak.evaluation import confidence_sequences as seq
from tiebreak.evaluation import risk as riskmod
from tiebreak.pipeline.context import Context
from tiebreak.tasks.base import sequential_seeds
from tiebreak.trajectories import Episodes


def cap(ctx: Context) -> int:
    """Most rollouts a policy gets (``risk.max_rollouts``, default ``rollout.n``)."""
    rc = ctx.cfg.risk
    return int(rc.max_rollouts if rc.max_rollouts is not None else ctx.cfg.rollout.n)


def roll_until_settled(ctx: Context, policies: dict[str, Any], optimal: np.ndarray,
                       seconds: dict[str, float] | None = None) -> dict[str, Episodes]:
    """Episodes of every policy, each stopped at the first look whose interval settles its
    verdict against the bounds of the optimal returns ``optimal``. Every policy gets the same
    batch seeds, so a policy's episodes do not depend on which others are rolled out.
    ``seconds`` (if given) receives each policy's rollout time."""
    rc, task = ctx.cfg.risk, ctx.task
    g = float(rc.gamma)
    slack = float(rc.get("tolerance") or 0.0)
    bounds = riskmod.sample_bounds(optimal, float(rc.percentile), str(rc.upper), slack)
    alpha = 1.0 - float(rc.confidence)  # the percentile's interval: once, not at every look
    lower = tuple(v - slack for v in seq.percentile_interval(optimal, bounds.percentile,
                                                             alpha / 2))
    tol = riskmod.bound_tolerance(bounds)
    most, batch = cap(ctx), int(rc.batch)
    parts: dict[str, list[Episodes]] = {k: [] for k in policies}
    open_, done, j = list(policies), 0, 0
    while open_ and done < most:
        b = min(batch, most - done)
        seeds = sequential_seeds(ctx.cfg, j)
        for k in open_:
            t0 = time.perf_counter()
            parts[k].append(task.rollout(policies[k], b, seeds, f"{k} (batch {j + 1})"))
            if seconds is not None:
                seconds[k] = seconds.get(k, 0.0) + time.perf_counter() - t0
        done, j = done + b, j + 1
        open_ = [k for k in open_ if not seq.settled(
            seq.within_cs(Episodes.concat(parts[k]).returns(g), bounds.upper, lower, alpha,
                          tol), float(rc.acceptable), float(rc.unacceptable))]
    return {k: Episodes.concat(v) for k, v in parts.items()}
