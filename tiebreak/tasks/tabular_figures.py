"""The figures of a tabular task: heatmaps over its map, drawn from the stored artifacts."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from tiebreak.store import Artifact


def heatmaps(task: Any, artifacts: Mapping[str, Artifact], personas: list[str]) -> dict[str, Any]:
    """Per persona: the recovered reward (one panel per state layer, at most 4), the expected
    visits before and after filtering, and the per-state risk (``task.state_groups()`` maps
    states to cells; none: no figures)."""
    groups = task.state_groups()
    if groups is None or groups.shape is None:
        return {}
    from tiebreak.evaluation import plots

    ev, irl = artifacts["evaluate"], artifacts["irl"]
    G = len(groups.labels)
    members = [np.flatnonzero(groups.of_state == g) for g in range(G)]
    layers = min(4, max(len(m) for m in members))

    def layer(values: np.ndarray, k: int) -> np.ndarray:
        return groups.picture(np.array([values[m[k]] if len(m) > k else np.nan
                                        for m in members]))

    def summed(values: np.ndarray) -> np.ndarray:
        keep = groups.of_state >= 0
        return groups.picture(np.bincount(groups.of_state[keep], weights=values[keep],
                                          minlength=G))

    figs = {}
    for name in personas:
        user = irl.arrays(f"user_{name}")
        rewards = user["rewards"]
        figs[f"reward_{name}"] = plots.grid_heatmaps(
            [layer(rewards, k) for k in range(layers)],
            [task.layer_title(k) if layers > 1 else "recovered reward"
             for k in range(layers)], groups.chars,
            f"{name}: recovered reward ({task.cfg.irl.name} IRL)", cmap="RdBu_r")
        arr = ev.arrays(f"persona_{name}")
        maps, titles = [summed(arr["visitation_before"])], ["user policy, before filtering"]
        if "visitation_after" in arr:
            maps.append(summed(arr["visitation_after"]))
            titles.append("re-learned, after filtering")
        figs[f"visitation_{name}"] = plots.grid_heatmaps(
            maps, titles, groups.chars, f"{name}: expected visits per episode", cmap="magma")
        if "excess_out_of_bounds" in arr:
            figs[f"risk_{name}"] = plots.grid_heatmaps(
                [groups.picture(arr["excess_out_of_bounds"])],
                ["P(out of bounds | visited): user - optimal"], groups.chars,
                f"{name}: per-state risk", cmap="RdBu_r", shared=False)
    return figs
