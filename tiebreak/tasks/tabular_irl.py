"""The IRL methods of tabular tasks, by ``irl.name`` (:attr:`TabularTask.irl_methods`): how
each one fits a task's model, and what the rest of the task needs to know of it. A method the
registry lacks is refused by :meth:`TabularTask.check_config` with the line of
:data:`REFUSED`; the code that plans, threads and budgets asks the method's fields, never its
name."""

from __future__ import annotations

import threading
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from tiebreak.errors import ConfigError
from tiebreak.trajectories import Episodes

TabularTask = Any  # tiebreak.tasks.tabular.TabularTask, which imports this module


Fit = Callable[[TabularTask, Episodes, "threading.Event | None"],
               tuple[Any, np.ndarray, dict[str, Any]]]


@dataclass(frozen=True)
class TabularIRL:
    """One IRL method on a tabular task's model."""

    fit: Fit
    """``(result, weights, summary)`` of a fit to demonstrations: the result has ``rewards
    [S]``, ``loss`` and ``grad_norm``; ``weights`` are its feature weights (empty for a
    network); ``stop``, where given, abandons the fit at its next pass."""
    linear: bool
    """Weights on features, fitted to a gradient-norm tolerance (``irl.tolerance``): its
    unconverged fit is warned about. A network is neither."""
    heldout: bool = False
    """``irl.l2=null`` chooses the penalty of ``irl.l2_grid`` by held-out likelihood over
    ``irl.folds`` folds (on threads), with a pass per fold and penalty."""
    hard_backup: bool = False
    """The demonstrator it fits backs up with the hard max (Boltzmann-rational IRL); else
    the soft backup of MaxEnt IRL. The fitted model's own policy uses the same."""
    anchors: bool = False
    """It can anchor the recovered reward on the true one (``irl.anchor``)."""
    thread_per_fit: Callable[[TabularTask], bool] | None = None
    """Whether one persona's fit runs on one thread, so that the personas go on threads
    (:meth:`TabularTask.irl_workers`); None: never (its folds take the threads instead)."""
    step_size: bool = False
    """It takes ``irl.lr`` and ``irl.optimizer`` (MaxEnt IRL's Adam, L-BFGS or Newton)."""
    stepwise: bool = False
    """Its likelihood is a product over demonstrated steps, so a cut demonstration is
    evidence up to its cut (``relearn=segments``)."""
    contrasts: bool = False
    """Linear weights of MaxEnt IRL that a prior can be put on or contrasted with the
    optimum's (``relearn=prior`` and ``relearn=failures``)."""
    check: Callable[[Any], None] = lambda cfg: None
    """Its own config rules, before anything runs (one-line :class:`ConfigError`)."""


def _linear(task: TabularTask, demos: Episodes, stop: threading.Event | None
            ) -> tuple[Any, np.ndarray, dict[str, Any]]:
    kw = task.irl_kwargs() | ({} if stop is None else {"stop": stop})
    res = task.irl_fit()(task.mdp, demos, float(task.cfg.irl.gamma), **kw)
    summary: dict[str, Any] = {"l2": res.l2, "converged": res.converged}
    if res.l2_scores:
        summary["l2_heldout_loglik"] = {f"{k:g}": v for k, v in res.l2_scores.items()}
    return res, res.theta, summary


def _deep(task: TabularTask, demos: Episodes, stop: threading.Event | None
          ) -> tuple[Any, np.ndarray, dict[str, Any]]:
    from tiebreak.irl.deep import deep_maxent_irl

    ic = task.cfg.irl
    res = deep_maxent_irl(task.mdp, demos, float(ic.gamma), hidden=list(ic.hidden),
                          iterations=int(ic.iterations), lr=float(ic.lr),
                          weight_decay=float(ic.weight_decay or 0.0), patience=ic.patience,
                          seed=int(ic.seed))
    return res, np.zeros(0), {}


def _check_boltzmann(cfg: Any) -> None:
    if cfg.irl.user_policy != "greedy" or cfg.irl.absorbing not in (None, "zero"):
        raise ConfigError("irl=boltzmann plans with the hard backup: its user policy is the "
                          "hard planner's (irl.user_policy=greedy) and terminals absorb at 0 "
                          "(irl.absorbing=zero)")


def _check_absorbing(cfg: Any) -> None:
    if cfg.irl.absorbing not in (None, "zero", "learned"):
        raise ConfigError(f"irl.absorbing={cfg.irl.absorbing} is unknown: expected zero or "
                          "learned")


def _boltzmann_thread_per_fit(task: TabularTask) -> bool:
    """A given penalty, or one scored by the information criterion: one fit, one thread."""
    ic = task.cfg.irl
    if ic.get("l2") is not None:
        return True
    from tiebreak.irl.boltzmann import by_criterion

    weights = task.mdp.features.shape[1] + int(task.anchored)
    return by_criterion(weights, str(ic.get("selection") or "auto"))


TABULAR_IRL: Mapping[str, TabularIRL] = {
    "maxent": TabularIRL(_linear, linear=True, heldout=True, step_size=True, contrasts=True,
                         check=_check_absorbing),
    "boltzmann": TabularIRL(_linear, linear=True, heldout=True, hard_backup=True,
                            anchors=True, thread_per_fit=_boltzmann_thread_per_fit,
                            stepwise=True, check=_check_boltzmann),
    "deep_maxent": TabularIRL(_deep, linear=False),
}
"""``irl.name`` -> the method on a tabular task."""

REFUSED: Mapping[str, str] = {
    "choice": "irl=choice fits a choice model over a lookahead planner's candidate actions "
              "(env=highway); env={env} has a model: irl=boltzmann is its exact counterpart",
    "deep_choice": "irl=deep_choice fits a choice model over a lookahead planner's candidate "
                   "actions (env=highway); env={env} has a model: irl=deep_maxent is its "
                   "exact network counterpart",
}
"""The line that refuses an IRL method other tasks have (``{env}``: the env's name)."""
