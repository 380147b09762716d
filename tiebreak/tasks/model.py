"""Tabular envs that publish their model (``env.kind=tabular_model``): any registered gymnasium
id whose ``unwrapped`` exposes seals'/imitation's ``TabularModelPOMDP`` interface,
``transition_matrix [S, A, S]``, ``reward_matrix`` (``[S]``, ``[S, A]`` or ``[S, A, S]``),
``horizon`` and ``initial_state_dist``: seals' CliffWorld, RiskyPath, Branching, EarlyTerm,
InitShift and Random envs, or one of your own registered with gymnasium. ``seals/`` ids are
registered by importing seals (``pip install 'tiebreak[seals]'``); no other module is imported.

Reward timing: seals pays ``reward_matrix[s]`` of a 1-D reward for the state being *left*
(``step`` computes ``reward(old_state, action, new_state)`` from the old state's row), so the
start state's reward is paid and the state reached by the last step is not. That is not
tiebreak's arrival reward ``rewards[s']``; it is the transition reward ``r(s, a, s') = R[s]``
(and ``r(s, a, s') = R[s, a]`` for a 2-D one), which is how the model stores it. Returns
computed on the model equal the env's episode returns.

Episodes last ``horizon`` steps: the env's own, overridden by ``env.horizon``; an env without
one (RiskyPath) needs ``env.horizon``. No state of the base class is terminal; an env that
overrides ``terminal(state, n_actions_taken)`` with states that end the episode whatever the
step (EarlyTerm's state 2) gets those as terminal states, found by asking it at step 0.

IRL features are one-hot per env state (``env.features=state``). Failures (the risky-state
measure) are transitions paying at most ``env.failure.reward_at_most`` (CliffWorld's cliff,
paid on leaving it) or terminal arrivals paying at most ``env.failure.terminal_reward_at_most``.
"""

from __future__ import annotations

from collections.abc import Mapping
from functools import cached_property
from typing import Any, ClassVar

import numpy as np

from tiebreak.config import plain
from tiebreak.errors import ConfigError
from tiebreak.mdp import TabularMDP, validate_mdp
from tiebreak.tasks.base import StateGroups
from tiebreak.tasks.toytext import RegisteredTask


def matrix_model(transition_matrix: np.ndarray, reward_matrix: np.ndarray,
                 start: np.ndarray | None, horizon: int, terminal: np.ndarray | None = None,
                 failure: Mapping[str, float | None] | None = None) -> TabularMDP:
    """The :class:`TabularMDP` of a ``TabularModelPOMDP``'s matrices, a zero-reward sink
    appended (every terminal state moves there). A 1-D or 2-D reward, paid for the state (and
    action) being left, becomes the transition reward ``r(s, a, s')`` (module docstring).
    Raises ``ValueError`` with a one-line reason on malformed matrices."""
    T = np.asarray(transition_matrix, float)
    if T.ndim != 3 or T.shape[0] != T.shape[2]:
        raise ValueError(f"transition_matrix must have shape [S, A, S], got {list(T.shape)}")
    n, A, _ = T.shape
    R = np.asarray(reward_matrix, float)
    if not 1 <= R.ndim <= 3 or R.shape != T.shape[:R.ndim]:
        raise ValueError(f"reward_matrix must have shape {list(T.shape[:1])}, "
                         f"{list(T.shape[:2])} or {list(T.shape)}, got {list(R.shape)}")
    p0 = np.zeros(n)
    if start is None:  # seals' default: always state 0
        p0[0] = 1.0
    else:
        p0 = np.asarray(start, float)
        if p0.shape != (n,):
            raise ValueError(f"initial_state_dist must have shape [{n}], got {list(p0.shape)}")
    done = np.zeros(n, bool) if terminal is None else np.asarray(terminal, bool)
    S = n + 1
    sink = n
    P = np.zeros((S, A, S))
    P[:n, :, :n] = T
    P[np.append(done, True), :, :] = 0.0  # terminal states and the sink move to the sink
    P[np.append(done, True), :, sink] = 1.0
    rewards = np.zeros((S, A, S))
    rewards[:n, :, :n] = R.reshape(R.shape + (1,) * (3 - R.ndim))  # paid for (s[, a]) left
    rewards[np.append(done, True)] = 0.0  # a terminal state is never left: the episode is over
    f = dict(failure or {})
    below, terminal_below = f.get("reward_at_most"), f.get("terminal_reward_at_most")
    real = P > 0
    fail = np.zeros((S, A, S), bool)
    if below is not None:
        fail |= real & (rewards <= float(below))
    if terminal_below is not None:
        fail |= real & np.append(done, False)[None, None, :] & (rewards <= float(terminal_below))
    fail[np.append(done, True)] = False
    features = np.eye(S)[:, :n]  # one-hot per env state; the sink's row is zero
    labels = tuple([f"s{s}" for s in range(n)] + ["sink"])
    return TabularMDP(P, rewards, np.append(done, True), np.append(p0, 0.0), int(horizon),
                      features, sink, labels, fail)


class TabularModelTask(RegisteredTask):
    """A gymnasium env exposing ``transition_matrix``, ``reward_matrix``, ``horizon`` and
    ``initial_state_dist`` (``env.id``, ``env.kwargs``)."""

    kind = "tabular_model"
    example_id = "seals/CliffWorld7x4-v0, whose env has a transition_matrix"
    horizon_from_env: ClassVar[bool] = True

    def check_env(self, env: Any) -> None:
        missing = [k for k in ("transition_matrix", "reward_matrix")
                   if getattr(env.unwrapped, k, None) is None]
        if missing:
            raise ConfigError(f"env.id={self.cfg.env.id} has no {' or '.join(missing)}: env.kind="
                              "tabular_model reads the TabularModelPOMDP interface (seals)")

    @cached_property
    def n_env(self) -> int:
        return int(np.shape(self.env.unwrapped.transition_matrix)[0])

    def _horizon(self) -> int:
        e, u = self.cfg.env, self.env.unwrapped
        if e.horizon is not None:
            return int(e.horizon)
        own = getattr(u, "horizon", None)
        if own is None:
            limit = getattr(getattr(self.env, "spec", None), "max_episode_steps", None)
            hint = f" (gymnasium's time limit for it is {limit} steps)" if limit else ""
            raise ConfigError(f"env.id={e.id} has no horizon (an infinite one): set "
                              f"env.horizon{hint}")
        return int(own)

    def _terminal(self) -> np.ndarray | None:
        """States the env ends an episode in at any step (asked at step 0, when the base
        class's time limit cannot fire); None where the env cannot be asked."""
        ask = getattr(self.env.unwrapped, "terminal", None)
        if not callable(ask):
            return None
        try:
            return np.array([bool(ask(np.int64(s), 0)) for s in range(self.n_env)])
        except Exception:  # another signature or semantics: no terminal states
            return None

    @cached_property
    def mdp(self) -> TabularMDP:
        u, name = self.env.unwrapped, self.cfg.env.name
        try:
            mdp = matrix_model(u.transition_matrix, u.reward_matrix,
                               getattr(u, "initial_state_dist", None), self._horizon(),
                               self._terminal(), plain(self.cfg.env.failure))
            validate_mdp(mdp)
        except ValueError as err:
            raise ConfigError(f"env={name}: invalid tabular model: {err}") from err
        if (mdp.start[mdp.terminal] > 0).any():
            raise ConfigError(f"env={name}: an episode would start in a terminal state")
        return mdp

    # ----------------------------------------------------------------- the picture

    @cached_property
    def shape(self) -> tuple[int, int] | None:
        """``(height, width)`` of a grid env that draws its states row-major (seals' CliffWorld:
        ``draw_value_vec`` reshapes a state vector to ``[height, width]``); None otherwise."""
        u = self.env.unwrapped
        h, w = getattr(u, "height", None), getattr(u, "width", None)
        if (callable(getattr(u, "draw_value_vec", None)) and isinstance(h, int)
                and isinstance(w, int) and h * w == self.n_env):
            return h, w
        return None

    def accepted_tokens(self) -> str:
        states = f"s<index> (an env state, s0-s{self.n_env - 1})"
        if self.shape is None:
            return f"{states}; it draws no map, so neither map characters nor row,col"
        return f"row,col on the {self.shape[0]}x{self.shape[1]} map or {states}"

    def states_matching(self, token: str) -> np.ndarray:
        """``"s<index>"`` (an env state) or ``"row,col"`` (grid envs, :attr:`shape`). Map
        characters are refused: a model carries none."""
        token = str(token).strip()
        state = self.env_state_of(token)
        if state is None:
            raise ConfigError(f"persona preference: {token!r} names no state of "
                              f"env={self.cfg.env.name}, which accepts "
                              f"{self.accepted_tokens()}")
        return np.array([state])

    def state_groups(self) -> StateGroups:
        if self.shape is None:
            return super().state_groups()
        rows, cols = self.shape
        of_state = np.append(np.arange(self.n_env), -1)
        cells = np.array([[s // cols, s % cols] for s in range(self.n_env)])
        chars = np.full(self.shape, ".", dtype="<U1")
        chars.ravel()[np.flatnonzero(self.mdp.start[:-1] > 0)] = "S"
        return StateGroups(of_state, cells.tolist(), (rows, cols), cells, chars)
