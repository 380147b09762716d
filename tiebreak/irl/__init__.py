"""Inverse reinforcement learning."""

from tiebreak.irl.maxent import MaxEntResult, maxent_irl, maxent_irl_mdp

__all__ = ["MaxEntResult", "maxent_irl", "maxent_irl_mdp"]
