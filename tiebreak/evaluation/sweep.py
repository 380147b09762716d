"""The tie-break sweep (Tripathi 2023, §3.2): at what extra cost δ of the preferred route does
a preference stop being a tie-breaker?

For each δ in ``sweep.costs`` the whole pipeline runs with ``env.cost = δ`` (every stage is
cached, so repeated sweeps are cheap) and the tracked persona's within-bounds fraction and
verdict are collected. The critical costs are where the fraction crosses the acceptable and
unacceptable thresholds, linearly interpolated between the two costs that bracket the crossing.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from omegaconf import DictConfig, OmegaConf


def crossing(costs: np.ndarray, fractions: np.ndarray, threshold: float) -> float | None:
    """First δ where the fraction falls below ``threshold`` (interpolated), None if never."""
    below = np.flatnonzero(fractions < threshold)
    if below.size == 0:
        return None
    i = int(below[0])
    if i == 0:
        return float(costs[0])
    c0, c1, f0, f1 = costs[i - 1], costs[i], fractions[i - 1], fractions[i]
    return float(c0 + (f0 - threshold) / (f0 - f1) * (c1 - c0))


def tiebreak_sweep(cfg: DictConfig) -> dict[str, Any]:
    from tiebreak import stages

    costs = [float(c) for c in cfg.sweep.costs]
    if not costs:
        from tiebreak.errors import ConfigError

        raise ConfigError("sweep.costs is empty: give the costs to evaluate, e.g. "
                          "sweep.costs=[0,0.5,1]")
    persona = cfg.sweep.persona or next(iter(cfg.personas))
    if persona not in cfg.personas:
        from tiebreak.errors import ConfigError

        raise ConfigError(f"sweep.persona={persona} is not a configured persona "
                          f"({', '.join(cfg.personas)})")
    rows = []
    with stages.progress("tie-break sweep", len(costs)) as advance:
        for i, c in enumerate(costs):
            job = OmegaConf.create(OmegaConf.to_container(cfg, resolve=False))
            job.env.cost = c
            job.plots = False
            res = stages.run(job).summary
            p = res["personas"][persona]
            rows.append({"cost": c, "verdict": p["verdict"], "within_fraction":
                         p["within_fraction"], "within_ci": p.get("within_ci"),
                         "after_filter_verdict": p["after_filter"]["verdict"],
                         "lower": res["bounds"]["lower"]})
            advance(i)
    order = np.argsort(costs)
    cs = np.array(costs)[order]
    fr = np.array([rows[i]["within_fraction"] for i in order])
    acc, unacc = float(cfg.risk.acceptable), float(cfg.risk.unacceptable)
    return {"persona": persona, "rows": [rows[i] for i in order],
            "critical_cost_acceptable": crossing(cs, fr, acc),
            "critical_cost_unacceptable": crossing(cs, fr, unacc + 1e-12),
            "thresholds": {"acceptable": acc, "unacceptable": unacc}}


def plot(result: dict[str, Any]):
    import matplotlib.pyplot as plt

    from tiebreak.evaluation import plots  # noqa: F401  (sets the Agg backend)

    rows = result["rows"]
    c = [r["cost"] for r in rows]
    f = [r["within_fraction"] for r in rows]
    colors = {"acceptable": "tab:green", "partial": "tab:orange", "unacceptable": "tab:red",
              "uncertain": "tab:gray"}
    fig, ax = plt.subplots(figsize=(6, 3.4))
    ax.plot(c, f, color="k", lw=1)
    ax.scatter(c, f, c=[colors.get(r["verdict"], "k") for r in rows], zorder=3)
    for name, key in (("acceptable", "critical_cost_acceptable"),
                      ("unacceptable", "critical_cost_unacceptable")):
        ax.axhline(result["thresholds"][name], color=colors[name], ls=":", lw=1)
        if result[key] is not None:
            ax.axvline(result[key], color=colors[name], ls="--", lw=1,
                       label=f"critical δ ({name}) = {result[key]:.2f}")
    ax.set_xlabel("extra cost δ of the preferred route")
    ax.set_ylabel("within-bounds fraction")
    ax.set_title(f"tie-break sweep: {result['persona']}", fontsize=9)
    ax.legend(fontsize=7)
    fig.tight_layout()
    return fig
