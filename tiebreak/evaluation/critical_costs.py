"""The tie-break sweep's maths and figure (Tripathi 2023, §3.2): at what extra cost δ of the
preferred route does a preference stop being a tie-breaker? The sweep itself runs the pipeline
(:mod:`tiebreak.pipeline.sweep`). The critical costs are where the within-bounds fraction
crosses the acceptable and unacceptable thresholds, linearly interpolated between the two costs
that bracket the crossing.
"""

from __future__ import annotations

from typing import Any

import numpy as np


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
