"""One trajectory type for every task: :class:`Episodes` (npz-friendly arrays, no pickle).

Tabular tasks fill ``states``; simulator tasks fill ``features``; both carry the *true* reward
of every step, so returns, bounds and filtering are computed the same way for every task.
Per-episode metadata that only some tasks have (reset seeds, log-probabilities, reward terms)
lives in ``extras``, each array with the episode axis first.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, fields

import numpy as np

_EXTRA = "extra_"  # prefix of extras in the flat array layout
STEP_KEEP = "step_keep"
"""The extra ``[N, T]`` bool of :meth:`Episodes.evidence_mask`."""


@dataclass(frozen=True)
class Episodes:
    """``N`` episodes of at most ``T`` steps."""

    actions: np.ndarray
    """``[N, T]`` int: ``a_0 .. a_{T-1}``; -1 after the episode ended."""
    rewards: np.ndarray
    """``[N, T]`` float: true reward of each step; 0 after the episode ended."""
    lengths: np.ndarray
    """``[N]`` int: steps actually taken (1..T)."""
    terminated: np.ndarray
    """``[N]`` bool: the episode ended in a terminal state (a goal, a bomb, a crash), not by
    the horizon."""
    states: np.ndarray | None = None
    """``[N, T+1]`` int, tabular tasks: ``s_0 .. s_T``; the model's sink after the end."""
    features: np.ndarray | None = None
    """``[N, T+1, F]`` float, simulator tasks: ``phi(s_0) .. phi(s_T)``; 0 after the end."""
    extras: Mapping[str, np.ndarray] = field(default_factory=dict)
    """Per-episode metadata, episode axis first (e.g. ``seeds``, ``logq``, ``terms``)."""

    def __len__(self) -> int:
        return len(self.lengths)

    @property
    def horizon(self) -> int:
        return self.actions.shape[1]

    def step_mask(self) -> np.ndarray:
        """``[N, T]`` bool: steps that happened."""
        return np.arange(self.horizon)[None, :] < self.lengths[:, None]

    def evidence_mask(self) -> np.ndarray:
        """``[N, T]`` bool: the steps that count as evidence of the demonstrator's choices: every
        step, or those ``extras["step_keep"]`` marks (segment filtering drops the rest; a
        likelihood over demonstrated steps reads only these)."""
        keep = self.extras.get(STEP_KEEP)
        step = self.step_mask()
        return step if keep is None else step & np.asarray(keep, bool)

    def returns(self, gamma: float = 1.0) -> np.ndarray:
        """``[N]`` ``sum_{t<len} gamma^t r_t`` of the true reward."""
        return (self.rewards * gamma ** np.arange(self.horizon)).sum(1)

    def feature_sums(self, gamma: float = 1.0) -> np.ndarray:
        """``[N, F]`` ``sum_{t<len} gamma^t phi(s_{t+1})``."""
        w = self.step_mask() * gamma ** np.arange(self.horizon)[None, :]
        return np.einsum("nt,ntf->nf", w, self.features[:, 1:])

    def absorbed_sums(self, gamma: float = 1.0) -> np.ndarray:
        """``[N]`` ``sum_{len<=t<T} gamma^t`` for terminated episodes (0 for the rest): the
        discounted steps an episode spends in the absorbing state after it terminates, up to
        the horizon (Kostrikov et al. 2019's absorbing transitions)."""
        after = ~self.step_mask() & self.terminated[:, None]
        return (after * gamma ** np.arange(self.horizon)[None, :]).sum(1)

    def subset(self, keep: np.ndarray) -> Episodes:
        def cut(a: np.ndarray | None) -> np.ndarray | None:
            return None if a is None else a[keep]

        return Episodes(self.actions[keep], self.rewards[keep], self.lengths[keep],
                        self.terminated[keep], cut(self.states), cut(self.features),
                        {k: v[keep] for k, v in self.extras.items()})

    def padded(self, T: int, pad_state: int = -1) -> Episodes:
        """The same episodes with room for ``T`` steps (actions -1, rewards 0, states
        ``pad_state`` and features 0 after the end)."""
        extra = T - self.horizon
        if extra < 0:
            raise ValueError(f"episodes of {self.horizon} steps do not fit a horizon of {T}")
        if extra == 0:
            return self

        def pad(a: np.ndarray | None, value: float) -> np.ndarray | None:
            if a is None:
                return None
            width = [(0, 0), (0, extra)] + [(0, 0)] * (a.ndim - 2)
            return np.pad(a, width, constant_values=value)

        extras = {k: pad(v, 0.0) if v.ndim >= 2 and v.shape[1] == self.horizon else v
                  for k, v in self.extras.items()}  # per-step extras (reward terms) too
        return Episodes(pad(self.actions, -1), pad(self.rewards, 0.0), self.lengths,
                        self.terminated, pad(self.states, pad_state), pad(self.features, 0.0),
                        extras)

    def arrays(self) -> dict[str, np.ndarray]:
        """The flat on-disk layout (see docs/reference.md, "Trajectories")."""
        out = {f.name: getattr(self, f.name) for f in fields(self)
               if f.name != "extras" and getattr(self, f.name) is not None}
        out.update({_EXTRA + k: v for k, v in self.extras.items()})
        return out

    @classmethod
    def from_arrays(cls, a: Mapping[str, np.ndarray]) -> Episodes:
        def get(k: str) -> np.ndarray | None:
            return np.asarray(a[k]) if k in a else None

        return cls(get("actions"), get("rewards"), get("lengths"), get("terminated"),
                   get("states"), get("features"),
                   {k[len(_EXTRA):]: np.asarray(v) for k, v in a.items() if k.startswith(_EXTRA)})

    @classmethod
    def concat(cls, parts: Sequence[Episodes]) -> Episodes:
        first = parts[0]

        def cat(name: str) -> np.ndarray | None:
            if getattr(first, name) is None:
                return None
            return np.concatenate([getattr(p, name) for p in parts])

        return cls(cat("actions"), cat("rewards"), cat("lengths"), cat("terminated"),
                   cat("states"), cat("features"),
                   {k: np.concatenate([p.extras[k] for p in parts]) for k in first.extras
                    if all(k in p.extras for p in parts)})  # extras every part records

    def validate(self, n_actions: int, n_states: int | None = None) -> None:
        """Raise ``ValueError`` with a one-line reason if these are not valid episodes."""
        a, n = self.actions, self.lengths
        if len(n) == 0:
            raise ValueError("the demonstration set is empty")
        if a is None or self.rewards is None or self.terminated is None:
            raise ValueError("episodes lack actions, rewards or terminal flags")
        if a.ndim != 2 or a.shape[0] != n.shape[0] or self.rewards.shape != a.shape:
            raise ValueError(f"inconsistent episode shapes: actions {a.shape}, rewards "
                             f"{self.rewards.shape}, lengths {n.shape}")
        for name, arr in (("actions", a), ("lengths", n)) + (
                (("states", self.states),) if self.states is not None else ()):
            if not np.issubdtype(arr.dtype, np.integer):
                raise ValueError(f"demo {name} must be integers (got {arr.dtype}; NaN/inf?)")
        if not np.isfinite(self.rewards).all() or (
                self.features is not None and not np.isfinite(self.features).all()):
            raise ValueError("demonstrations contain NaN/inf features or rewards")
        if np.any(n < 1) or np.any(n > a.shape[1]):
            raise ValueError(f"demo lengths must be in 1..{a.shape[1]} (zero-length episode?)")
        if np.any((a[self.step_mask()] < 0) | (a[self.step_mask()] >= n_actions)):
            raise ValueError(f"demo actions out of range 0..{n_actions - 1}")
        if self.states is not None:
            s = self.states
            if s.shape != (a.shape[0], a.shape[1] + 1):
                raise ValueError(f"inconsistent demo shapes: states {s.shape}, actions {a.shape}")
            if n_states is not None and (np.any(s < 0) or np.any(s >= n_states)):
                raise ValueError(f"demo states out of range 0..{n_states - 1}")
