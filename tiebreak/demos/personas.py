"""Scripted user personas: the true reward plus preference terms, demonstrated by a
Boltzmann-rational policy (soft-optimal with rationality ``beta``, Ziebart 2010 §6)."""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from tiebreak.envs.tabular_rollouts import sample_rollouts
from tiebreak.mdp import TabularMDP, boltzmann_policy, finite_horizon_vi
from tiebreak.trajectories import Episodes


@dataclass(frozen=True)
class Persona:
    """A demonstrator: which cells it likes or dislikes and how rationally it acts."""

    name: str
    rationality: float
    """``beta`` in ``pi(a|s) ∝ exp(beta Q(s, a))``; large is near-optimal for its reward."""
    preferences: tuple[dict[str, Any], ...]
    """Terms ``{cells: [tokens], add: x}`` (added on arrival) or ``{cells, value: x}``
    (replaces the arrival reward); tokens are map characters or ``"row,col"``. A term with
    ``failures: true`` applies to the model's failure transitions instead of cells."""
    gamma: float = 1.0
    description: str = ""

    @classmethod
    def from_config(cls, name: str, cfg: Mapping[str, Any]) -> Persona:
        prefs = tuple({"cells": list(p.get("cells") or []), "add": p.get("add"),
                       "value": p.get("value"), "failures": bool(p.get("failures", False))}
                      for p in cfg.get("preferences", []) or [])
        return cls(name, float(cfg["rationality"]), prefs, float(cfg.get("gamma", 1.0)),
                   str(cfg.get("description", "")))

    def reward(self, mdp: TabularMDP, states_matching: Callable[[str], np.ndarray]) -> np.ndarray:
        """The persona's reward: the true reward with its preference terms on arrival in the
        named states (``[S]`` for arrival rewards, ``[S, A, S]`` for transition rewards)."""
        r = mdp.rewards.astype(float).copy()
        if any(t.get("failures") for t in self.preferences):  # a term on transitions: full form
            r = np.array(mdp.transition_rewards(), dtype=float)
        arrive = (lambda idx: idx) if r.ndim == 1 else (lambda idx: (slice(None), slice(None),
                                                                     idx))
        for term in self.preferences:
            if term.get("failures"):
                fail = mdp.failures()
                if term.get("value") is not None:
                    r[fail] = float(term["value"])
                if term.get("add") is not None:
                    r[fail] += float(term["add"])
                continue
            idx = np.unique(np.concatenate([states_matching(str(c)) for c in term["cells"]]))
            if term.get("value") is not None:
                r[arrive(idx)] = float(term["value"])
            if term.get("add") is not None:
                r[arrive(idx)] += float(term["add"])
        r[arrive(mdp.sink)] = 0.0
        return r

    def policy(self, mdp: TabularMDP, reward: np.ndarray) -> np.ndarray:
        """Time-indexed ``[H, S, A]`` Boltzmann policy over the finite-horizon optimal Q."""
        _, Q = finite_horizon_vi(mdp, reward, self.gamma)
        return boltzmann_policy(Q, self.rationality, out=Q)  # (Q is ours: no second table)

    def demonstrate(self, mdp: TabularMDP, reward: np.ndarray, n: int,
                    seed: int | np.random.SeedSequence) -> Episodes:
        """``n`` demonstrations; their ``rewards`` are the *true* reward of each step."""
        ro = sample_rollouts(mdp, self.policy(mdp, reward), n, seed, rewards=mdp.rewards,
                             record=True)
        return ro.episodes()
