"""Inverse reinforcement learning: one file per algorithm (``maxent``, ``boltzmann``, ``deep``,
``sampled``, ``choice``) on shared pieces (``linear``: the result type and feature counts;
``soft_planner`` and ``kernels``: MaxEnt's passes; ``crossval``: folds on threads; ``optim``)."""

from tiebreak.irl.linear import LinearIRLResult
from tiebreak.irl.maxent import MaxEntResult, maxent_irl, maxent_irl_mdp

__all__ = ["LinearIRLResult", "MaxEntResult", "maxent_irl", "maxent_irl_mdp"]
