"""Highway's re-learning methods besides ``filter``: ``ties`` and ``segments``.

Highway has no model to plan against the bounds with, so ``segments`` here judges a state by
the optimal planner's own lookahead: the share of its noise samples in which the best first
action, followed by the planner's continuation, does not crash within the lookahead. A crash
ends an episode with the collision cost and without the completion bonus, below the returns
the bounds hold, so that share stands for the best continuation's chance to end inside them.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
from omegaconf import DictConfig

from tiebreak.config import plain
from tiebreak.errors import ConfigError
from tiebreak.tasks.base import Recovered, segment_demos, segment_evidence
from tiebreak.tasks.highway_irl import reward_spec
from tiebreak.trajectories import Episodes

SEGMENT_SAMPLES = 8
"""Noise samples per candidate in judging a state's risk (``relearn.samples`` null)."""


def relearn_ties(task: Any, method: DictConfig, user: Mapping[str, np.ndarray],
                 kept: Episodes | None, setup: Mapping[str, np.ndarray],
                 removed: Episodes | None) -> tuple[Any, Recovered]:
    """``ties``: the planner for the persona's recovered reward (from all its
    demonstrations) choosing only among first actions whose true-reward lookahead score is
    within ``relearn.epsilon`` of the best (:class:`TieBreakPlanner`)."""
    eps = float(method.epsilon if method.epsilon is not None else task.relearn_epsilon)
    spec = {**task.planner_spec(reward_spec(user)), "ties": {"epsilon": eps}}
    return spec, Recovered({"loss": np.zeros(1), "grad_norm": np.zeros(1)}, {"epsilon": eps})


def no_crash_share(task: Any, demos: Episodes, samples: int) -> np.ndarray:
    """``[N, T]``: at each demonstrated decision, the largest share, over the candidate first
    actions, of ``samples`` lookahead noise samples of the true-reward planner in which the ego
    does not crash (NaN past the episode's end)."""
    from tiebreak.envs.lookahead_kernel import R_CRASHED
    from tiebreak.tasks.highway_episodes import (
        NotCompiled,
        ReplayError,
        candidate_features_parallel,
    )

    planner = {**task.planner_spec({"kind": "true"}), "samples": int(samples)}
    seeds = demos.extras.get("seeds")
    if seeds is None or len(seeds) != len(demos) or (np.asarray(seeds) < 0).any():
        raise ConfigError("relearn=segments replays each demonstration from its reset seed, "
                          f"and these on env={task.cfg.env.name} carry none: use "
                          "relearn=filter")
    try:
        cand = candidate_features_parallel(task.env_config, planner, np.asarray(seeds),
                                           demos.actions, demos.lengths, demos.features,
                                           plain(task.cfg.runner), steps=True)
    except NotCompiled as err:
        raise ConfigError(f"relearn=segments: {err}, which the compiled lookahead does not "
                          "model (use relearn=filter)") from err
    except ReplayError as err:
        raise ConfigError(f"relearn=segments: {err} (use relearn=filter)") from err
    crashed = (cand["raw"][..., R_CRASHED] == 1).any(-1)  # [N, T, A, S]
    candidate = np.isfinite(cand["phi"][..., 0])  # [N, T, A]: not a no-op, not past the end
    share = np.where(candidate, (~crashed).mean(-1), -np.inf).max(-1)
    return np.where(candidate.any(-1), share, np.nan)


def risky_prefix(task: Any, demos: Episodes, min_share: float, samples: int
                 ) -> tuple[np.ndarray, np.ndarray]:
    """``[N, T]`` bool: each demonstration's steps before its first step into a risky state,
    one whose :func:`no_crash_share` is below ``min_share`` (a step that crashes steps into
    one); and ``[N, T]`` that share after every step (NaN after the episode's end)."""
    share = no_crash_share(task, demos, samples)
    step = demos.step_mask()
    N, T = step.shape
    after = np.full((N, T), np.nan)
    n = min(T, share.shape[1])  # recorded episodes may be padded to less than the env horizon
    after[:, :n - 1] = share[:, 1:n]  # the state after step t is the one decision t + 1 judges
    last = demos.lengths - 1
    after[np.arange(N), last] = np.where(demos.terminated, 0.0, 1.0)  # a crash, or the end
    after[~step] = np.nan
    safe = np.where(step, after >= min_share, True)
    return np.logical_and.accumulate(safe, axis=1) & step, after


def relearn_segments(task: Any, method: DictConfig, user: Mapping[str, np.ndarray],
                     kept: Episodes | None, setup: Mapping[str, np.ndarray],
                     removed: Episodes | None) -> tuple[Any, Recovered] | None:
    """``segments`` (thesis §7.1): every demonstration, within the bounds or not, up to its
    first step into a risky state (:func:`risky_prefix`) is the evidence of the choice model
    (a likelihood over demonstrated decisions: a prefix is evidence as it stands), and the
    user planner for the reward it recovers is the re-learned policy."""
    given = segment_demos(task, method, kept, removed)
    if given is None:
        return None
    demos, share = given
    samples = method.get("samples")
    samples = SEGMENT_SAMPLES if samples is None else int(samples)
    keep, _ = risky_prefix(task, demos, share, samples)
    if not keep.any():
        return None
    evidence, counts = segment_evidence(demos, keep)
    rec = task.recover(evidence, setup)
    rec.summary.update(method="segments", min_in_bounds=share, samples=samples, **counts)
    return task.user_policy(rec.arrays), rec
