"""What each IRL method's curve plots, by ``irl.name``: its objective, and the optimiser step
it is plotted against (by ``irl.optimizer`` where the method has several)."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

CURVES: Mapping[str, tuple[str, str | Mapping[str, str]]] = {
    "maxent": ("MaxEnt IRL dual objective",
               {"newton": "Newton step", "lbfgs": "L-BFGS iteration", "adam": "Adam step"}),
    "boltzmann": ("Boltzmann-rational IRL: penalised negative log-likelihood",
                  "L-BFGS iteration"),
    "choice": ("choice-model IRL: penalised negative log-likelihood", "L-BFGS iteration"),
    "deep_maxent": ("deep MaxEnt IRL: negative log-likelihood", "Adam step"),
    "deep_choice": ("network choice-model IRL: negative log-likelihood", "Adam step"),
}
"""``irl.name`` -> (objective, step or ``irl.optimizer`` -> step)."""


def curve_axes(ic: Any) -> tuple[str, str]:
    """The IRL curve's objective and the optimiser step it is plotted against."""
    objective, step = CURVES.get(str(ic.name), ("IRL objective", "step"))
    if isinstance(step, Mapping):
        step = step.get(str(ic.get("optimizer")), "step")
    return objective, step
