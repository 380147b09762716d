"""Demonstrations as fixed-shape integer arrays (npz-friendly, no pickle)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Demonstrations:
    """``N`` demonstrations of one persona in a tabular env."""

    states: np.ndarray
    """``[N, H+1]`` int: ``s_0 .. s_H``; after the episode ends, the env's sink state."""
    actions: np.ndarray
    """``[N, H]`` int: ``a_0 .. a_{H-1}``; -1 after the episode ends."""
    lengths: np.ndarray
    """``[N]`` int: number of steps actually taken (1..H)."""

    def __len__(self) -> int:
        return len(self.lengths)

    def subset(self, keep: np.ndarray) -> Demonstrations:
        return Demonstrations(self.states[keep], self.actions[keep], self.lengths[keep])

    def arrays(self, prefix: str = "") -> dict[str, np.ndarray]:
        return {f"{prefix}states": self.states, f"{prefix}actions": self.actions,
                f"{prefix}lengths": self.lengths}

    def returns(self, rewards: np.ndarray, gamma: float = 1.0) -> np.ndarray:
        """``[N]`` return of each demonstration under a state-arrival reward."""
        H = self.actions.shape[1]
        step = np.arange(H)[None, :] < self.lengths[:, None]
        return (np.where(step, rewards[self.states[:, 1:]], 0.0) * gamma ** np.arange(H)).sum(1)

    def validate(self, n_states: int, n_actions: int) -> None:
        """Raise ``ValueError`` with a one-line reason if the arrays are not a valid demo set."""
        s, a, n = self.states, self.actions, self.lengths
        if len(n) == 0:
            raise ValueError("the demonstration set is empty")
        if s.ndim != 2 or a.ndim != 2 or s.shape[0] != a.shape[0] != n.shape[0] \
                or s.shape[1] != a.shape[1] + 1:
            raise ValueError(f"inconsistent demo shapes: states {s.shape}, actions {a.shape}, "
                             f"lengths {n.shape}")
        for name, arr in (("states", s), ("actions", a), ("lengths", n)):
            if not np.issubdtype(arr.dtype, np.integer):
                raise ValueError(f"demo {name} must be integers (got {arr.dtype}; NaN/inf?)")
        if np.any(n < 1) or np.any(n > a.shape[1]):
            raise ValueError(f"demo lengths must be in 1..{a.shape[1]} (zero-length episode?)")
        step = np.arange(a.shape[1])[None, :] < n[:, None]
        if np.any(s < 0) or np.any(s >= n_states):
            raise ValueError(f"demo states out of range 0..{n_states - 1}")
        if np.any((a[step] < 0) | (a[step] >= n_actions)):
            raise ValueError(f"demo actions out of range 0..{n_actions - 1}")
