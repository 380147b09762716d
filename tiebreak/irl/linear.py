"""What every linear-reward IRL shares: its result type and the demonstrations' feature
counts and likelihood under a soft policy."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.sparse import issparse

from tiebreak.trajectories import Episodes


@dataclass(frozen=True)
class LinearIRLResult:
    """What a linear IRL (MaxEnt, Boltzmann-rational) recovered and how it got there."""

    theta: np.ndarray
    """``[F]`` reward weights."""
    rewards: np.ndarray
    """``[S]`` recovered arrival reward ``phi · theta`` (0 in the sink)."""
    loss: np.ndarray
    """``[iterations]`` (Adam) or ``[iterations + 1]`` (Newton, L-BFGS: the start included) dual objective ``p0·V_0 - theta·mu_D`` before each step (with the penalty chosen by Newton's cross-validation: of the final fit, warm-started from the next stronger penalty's)."""
    grad_norm: np.ndarray
    """``[iterations]`` ``||E[mu] - mu_D||_2`` before each step."""
    feature_expectations: np.ndarray
    """``[F]`` demonstrations' discounted feature counts ``mu_D``."""
    iterations: int = 0
    """Optimiser steps taken."""
    converged: bool = False
    """The stopping rule ``||grad||_2 <= tol`` was met."""
    l2: float = 0.0
    """The L2 penalty used (chosen by held-out likelihood when none was given)."""
    l2_scores: dict[float, float] = field(default_factory=dict)
    """Mean held-out log-likelihood per demonstration of every candidate penalty."""
    passes: int = 0
    """Soft backward + forward passes spent, the penalty's selection included."""
    hessians: int = 0
    """Exact Hessians computed (Newton's method; each about three passes' time at five
    features)."""


def hstack_features(blocks: Sequence[Any]) -> Any:
    """Feature blocks side by side, sparse if any block is."""
    if any(issparse(b) for b in blocks):
        from scipy.sparse import csr_array, hstack

        return csr_array(hstack([csr_array(b) for b in blocks], format="csr"))
    return np.hstack(blocks)


def demo_feature_expectations(features: np.ndarray, demos: Episodes,
                              gamma: float) -> np.ndarray:
    """``mu_D = mean_i sum_{t < len_i} gamma^t phi(s^i_{t+1})``."""
    H = demos.actions.shape[1]
    w = (np.arange(H)[None, :] < demos.lengths[:, None]) * gamma ** np.arange(H)[None, :]
    counts = np.bincount(demos.states[:, 1:].ravel(), weights=w.ravel(),
                         minlength=features.shape[0])  # discounted arrivals per state
    return np.asarray(features.T @ counts, float) / len(demos)


def demo_log_likelihood(pi: np.ndarray, demos: Episodes) -> float:
    """Mean over demonstrations of ``sum_t log pi_t(a_t | s_t)``: the max-causal-entropy
    likelihood (Ziebart 2010, eq. 6.7) of the steps actually taken, under a soft policy
    ``pi [H, S, A]``."""
    step = demos.step_mask()
    t = np.broadcast_to(np.arange(step.shape[1]), step.shape)
    s = np.where(step, demos.states[:, :-1], 0)
    p = pi[np.minimum(t, len(pi) - 1), s, np.where(step, demos.actions, 0)]
    return float(np.where(step, np.log(np.maximum(p, 1e-300)), 0.0).sum(1).mean())
