"""Figures of an evaluation (matplotlib, Agg backend, returned as Figure objects)."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from tiebreak.evaluation.risk import Bounds  # noqa: E402


def _hist(ax, optimal: np.ndarray, user: np.ndarray, bounds: Bounds, title: str) -> None:
    lo = min(optimal.min(), user.min() if user.size else optimal.min())
    hi = max(optimal.max(), user.max() if user.size else optimal.max())
    bins = np.linspace(lo - 0.5, hi + 0.5, 60)
    top = bounds.upper if np.isfinite(bounds.upper) else hi + 0.5  # risk.upper=none: open
    ax.axvspan(bounds.lower, top, color="tab:green", alpha=0.15, label="risk bounds")
    ax.hist(optimal, bins=bins, alpha=0.6, density=True, label="optimal", color="tab:blue")
    if user.size:
        ax.hist(user, bins=bins, alpha=0.6, density=True, label="user", color="tab:orange")
    ax.axvline(bounds.lower, color="tab:green", ls="--", lw=1)
    ax.set_title(title, fontsize=9)
    ax.set_xlabel("true return")


def _sides(returns: np.ndarray, bounds: Bounds) -> str:
    from tiebreak.evaluation.risk import sides

    s = sides(returns, bounds)
    return f", below {s['below_fraction']:.2f}, above {s['above_fraction']:.2f}"


def return_distributions(name: str, optimal: np.ndarray, before: np.ndarray,
                         after: np.ndarray | None, bounds: Bounds, fractions: tuple) -> plt.Figure:
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.2), sharey=False)
    _hist(axes[0], optimal, before, bounds, f"{name}: before filtering (within {fractions[0]:.2f}"
          + _sides(before, bounds) + ")")
    if after is None:
        axes[1].text(0.5, 0.5, "no demonstration kept:\nnothing to re-learn", ha="center",
                     va="center", transform=axes[1].transAxes)
        axes[1].set_axis_off()
    else:
        _hist(axes[1], optimal, after, bounds,
              f"{name}: after filtering (within {fractions[1]:.2f}" + _sides(after, bounds) + ")")
    axes[0].set_ylabel("density")
    axes[0].legend(fontsize=7, loc="upper left")
    fig.tight_layout()
    return fig


def user_returns(optimal: np.ndarray, users: dict[str, tuple[np.ndarray, str]],
                 bounds: Bounds) -> plt.Figure:
    """Every persona's user policy against the optimal one, with the bounds (the thesis's
    Figure 5.5): the optimal policy's return density filled, each user's as a line, the label
    naming its verdict and within fraction."""
    fig, ax = plt.subplots(figsize=(7, 3.4))
    every = np.concatenate([optimal, *(r for r, _ in users.values() if r.size)])
    bins = np.linspace(every.min() - 0.5, every.max() + 0.5, 60)
    top = bounds.upper if np.isfinite(bounds.upper) else bins[-1]
    ax.axvspan(bounds.lower, top, color="tab:green", alpha=0.12, label="risk bounds")
    ax.hist(optimal, bins=bins, density=True, alpha=0.5, color="tab:blue", label="optimal")
    colours = plt.cm.tab10(np.arange(len(users)) % 9 + 1)  # tab10 but its blue (optimal)
    for (name, (r, verdict)), colour in zip(users.items(), colours, strict=True):
        if r.size:
            ax.hist(r, bins=bins, density=True, histtype="step", lw=1.6, color=colour,
                    label=f"{name}: {verdict}")
    ax.axvline(bounds.lower, color="tab:green", ls="--", lw=1)
    ax.set_xlabel("true return")
    ax.set_ylabel("density")
    ax.set_title("user policies against the optimal policy", fontsize=9)
    ax.legend(fontsize=7, loc="upper left")
    fig.tight_layout()
    return fig


DIVERGING = ("RdBu_r", "RdBu", "coolwarm", "bwr", "seismic")
"""Colour maps whose middle means zero: their scale is centred there."""


def grid_heatmaps(maps: list[np.ndarray], titles: list[str], chars: np.ndarray | None,
                  suptitle: str, cmap: str = "viridis", shared: bool = True) -> plt.Figure:
    """One heatmap per ``[rows, cols]`` array (NaN = wall), map characters overlaid; a
    diverging colour map (:data:`DIVERGING`) is centred at 0, symmetric about it."""
    fig, axes = plt.subplots(1, len(maps), figsize=(3.3 * len(maps), 3.2), squeeze=False)
    finite = np.concatenate([m[np.isfinite(m)] for m in maps]) if maps else np.zeros(1)
    vmin, vmax = (finite.min(), finite.max()) if shared and finite.size else (None, None)
    for ax, m, title in zip(axes[0], maps, titles, strict=True):
        lo, hi = vmin, vmax
        if cmap in DIVERGING:  # white is 0: the sign reads at a glance
            vals = finite if shared else m[np.isfinite(m)]
            top = float(np.abs(vals).max()) if vals.size else 0.0
            lo, hi = -(top or 1.0), top or 1.0
        im = ax.imshow(m, cmap=cmap, vmin=lo, vmax=hi)
        if chars is not None:
            for (i, j), ch in np.ndenumerate(chars):
                if ch != ".":
                    ax.text(j, i, ch, ha="center", va="center", color="w", fontsize=9)
        ax.set_title(title, fontsize=9)
        ax.set_xticks([])
        ax.set_yticks([])
        fig.colorbar(im, ax=ax, fraction=0.046, pad=0.04)
    fig.suptitle(suptitle, fontsize=10)
    fig.tight_layout()
    return fig


def irl_curves(curves: dict[str, tuple[np.ndarray, np.ndarray]], objective: str,
               step: str) -> plt.Figure:
    """Each persona's IRL ``objective`` and gradient norm against the optimiser's ``step``."""
    fig, axes = plt.subplots(1, 2, figsize=(9, 3))
    for name, (loss, gnorm) in curves.items():
        axes[0].plot(loss, label=name)
        axes[1].semilogy(gnorm, label=name)
    axes[0].set_title(objective, fontsize=9)
    axes[1].set_title("its gradient norm", fontsize=9)
    for ax in axes:
        ax.set_xlabel(step)
    axes[0].legend(fontsize=7)
    fig.tight_layout()
    return fig


def feature_means(means: dict[str, np.ndarray], names: tuple[str, ...]) -> plt.Figure:
    """Per-feature means of each persona's demonstrations vs the optimal policy's rollouts."""
    fig, ax = plt.subplots(figsize=(10, 3.4))
    width = 0.8 / len(means)
    x = np.arange(len(names))
    for i, (label, m) in enumerate(means.items()):
        ax.bar(x + i * width, m, width, label=label)
    ax.set_xticks(x + 0.4 - width / 2, names, rotation=30, ha="right", fontsize=8)
    ax.set_ylabel("mean feature value")
    ax.set_title("IRL features: demonstrations vs optimal policy", fontsize=9)
    ax.legend(fontsize=7)
    fig.tight_layout()
    return fig
