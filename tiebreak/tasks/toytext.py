"""Tabular tasks from gymnasium's toy-text envs (``env.kind=toytext``), read from the
transition table ``env.unwrapped.P[s][a] = [(prob, next_state, reward, terminated), ...]``:
``FrozenLake-v1``, ``CliffWalking-v1``, ``Taxi-v4`` and any env that exposes the same table.

Everything but the model comes from :class:`~tiebreak.tasks.tabular.TabularTask` (exact
planning, Q-learning, personas, MaxEnt IRL, rollouts, exact return distributions).

The table's rewards sit on transitions. Where one ``(s, a)`` reaches the same ``s'`` by outcomes with
different rewards or terminal flags (slippery CliffWalking: a slip into the cliff pays -100 and
lands on the start, like a plain step onto the start that pays -1), ``r(s, a, s')`` would be
ambiguous, so every distinct arrival ``(s', reward, terminated)`` beyond the first becomes a
*shadow* copy of ``s'``: the same outgoing dynamics and picture cell, its own feature. The
model then pays exactly what the table pays on every path, and return distributions are exact;
every model state has one arrival reward, so the model stores them as rewards paid on arrival.

Failures (the risky-state measure) are transitions paying at most ``env.failure.reward_at_most``
(CliffWalking's -100, Taxi's -10) or terminal arrivals paying at most
``env.failure.terminal_reward_at_most`` (FrozenLake's holes, which pay 0 like any step).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import replace
from functools import cached_property
from typing import Any, ClassVar

import numpy as np

from tiebreak.config import plain
from tiebreak.errors import ConfigError
from tiebreak.mdp import SparseTransitions, TabularMDP
from tiebreak.tasks.base import StateGroups
from tiebreak.tasks.tabular import TabularTask

SPARSE_FROM = 256
"""Models of at least this many states hold their transitions as successor lists."""


def make_registered(env_id: str, kwargs: Mapping[str, Any] | None = None) -> Any:
    """``gymnasium.make`` of a registered id. An id with a ``module:`` part is refused: gymnasium
    would import that module, and a config runs no code but its plug-ins (env.kind, env.factory).
    seals' ids are registered by importing seals, done only for ``seals/`` ids."""
    import gymnasium as gym

    if ":" in env_id:
        raise ConfigError(f"env.id={env_id}: an id with a 'module:' part makes gymnasium import "
                          "that module; give a registered id (a task of your own plugs in by "
                          "env.kind=module:Class or env.factory)")
    if env_id.startswith("seals/"):
        try:
            import seals  # noqa: F401  (registers the seals/ ids)
        except ImportError as err:
            raise ConfigError(f"env.id={env_id} needs seals, which is not installed: pip "
                              "install 'tiebreak[seals]'") from err
    try:
        return gym.make(env_id, **dict(kwargs or {}))
    except Exception as err:  # unknown id, bad kwargs: gymnasium raises many kinds
        msg = " ".join(str(err).split())  # one line, whatever gymnasium's message holds
        raise ConfigError(f"env.id={env_id}: cannot make it ({msg})") from err


def table_model(P: Mapping[int, Mapping[int, list]], start: np.ndarray, horizon: int,
                failure: Mapping[str, float | None] | None = None
                ) -> tuple[TabularMDP, np.ndarray]:
    """The :class:`TabularMDP` of a toy-text table, with shadow states (module docstring).

    Returns the model and ``origin [S]``: the env state each model state copies (-1: the sink).
    """
    n_env = len(P)
    n_actions = len(P[0])
    start = np.asarray(start, float)
    # every distinct arrival (s', reward, terminated), in table order
    arrivals: dict[int, list[tuple[float, bool]]] = {}
    for s in range(n_env):
        for a in range(n_actions):
            for _, s2, r, done in P[s][a]:
                kinds = arrivals.setdefault(int(s2), [])
                if (float(r), bool(done)) not in kinds:
                    kinds.append((float(r), bool(done)))
    # the env state itself takes its first non-terminal arrival (or, if it has none and is not
    # a start state, its first); every other arrival kind becomes a shadow copy. A start state
    # stays live, so no episode starts in a terminal state.
    variant: dict[tuple[int, float, bool], int] = {}
    origin = list(range(n_env))
    env_terminal = np.zeros(n_env, bool)
    for s2 in range(n_env):
        kinds = arrivals.get(s2, [])
        live = [k for k in kinds if not k[1]]
        own = live[0] if live else (kinds[0] if kinds and start[s2] == 0 else None)
        for k in kinds:
            if k == own:
                variant[(s2, *k)] = s2
                env_terminal[s2] = k[1]
            else:
                variant[(s2, *k)] = len(origin)
                origin.append(s2)
    S = len(origin) + 1
    sink = S - 1
    terminal = np.zeros(S, bool)
    terminal[:n_env] = env_terminal
    for (_, _, done), idx in variant.items():
        if idx >= n_env:
            terminal[idx] = done
    terminal[sink] = True
    T = np.zeros((S, n_actions, S))
    R = np.zeros((S, n_actions, S))
    fail = np.zeros((S, n_actions, S), bool)
    f = dict(failure or {})
    below, terminal_below = f.get("reward_at_most"), f.get("terminal_reward_at_most")
    for m in range(S - 1):
        if terminal[m]:
            continue
        s = origin[m]
        for a in range(n_actions):
            for p, s2, r, done in P[s][a]:
                j = variant[(int(s2), float(r), bool(done))]
                T[m, a, j] += p
                R[m, a, j] = r
                fail[m, a, j] |= (below is not None and r <= below) or (
                    terminal_below is not None and bool(done) and r <= terminal_below)
    T[terminal] = 0.0
    T[terminal, :, sink] = 1.0
    p0 = np.zeros(S)
    p0[:n_env] = start
    features = np.eye(S)[:, : S - 1]
    origin_arr = np.append(np.asarray(origin), -1)
    labels = tuple([f"s{o}" if m < n_env else f"s{o}'" for m, o in enumerate(origin)] + ["sink"])
    mdp = TabularMDP(T, _arrival_form(T, R), terminal, p0, int(horizon), features, sink, labels,
                     fail)
    return mdp, origin_arr


def _arrival_form(T: np.ndarray, R: np.ndarray) -> np.ndarray:
    """``R [S, A, S]`` as the arrival reward ``r [S]`` where every transition into a state pays
    that state's one reward, else ``R`` itself. With the shadow states every model state has one
    arrival kind, so a toy-text table is always paid on arrival (which lets Boltzmann-rational
    IRL anchor on the true reward, docs/method.md)."""
    reached = T > 0
    r = np.where(reached, R, -np.inf).max(axis=(0, 1))
    r = np.where(np.isfinite(r), r, 0.0)  # a state nothing enters (a start state): any value
    if np.array_equal(np.where(reached, R, 0.0), np.where(reached, r[None, None, :], 0.0)):
        return r
    return R


def check_factors(factors: Mapping[str, Any]) -> tuple[list[int], list[list[int]]]:
    """``env.factors`` as ``(radix, groups)``, or a one-line :class:`ConfigError`."""
    usage = ("{radix: [digit sizes of the state index, most significant first], groups: "
             "[[digit positions], ...]} (docs/tasks.md)")
    if not factors:
        raise ConfigError(f"env.features=factored needs env.factors: {usage}")
    radix, groups = factors.get("radix"), factors.get("groups")
    if not isinstance(radix, list) or not radix or not all(
            isinstance(b, int) and not isinstance(b, bool) and b >= 1 for b in radix):
        raise ConfigError(f"env.factors.radix={radix}: expected a list of positive integers, "
                          f"env.factors: {usage}")
    if not isinstance(groups, list) or not groups or not all(
            isinstance(g, list) and g and all(isinstance(i, int) and not isinstance(i, bool)
                                              and 0 <= i < len(radix) for i in g)
            for g in groups):
        raise ConfigError(f"env.factors.groups={groups}: expected non-empty lists of digit "
                          f"positions 0-{len(radix) - 1}")
    return radix, groups


def factored_features(origin: np.ndarray, n_env: int, rewards: np.ndarray,
                      terminal: np.ndarray, factors: Mapping[str, Any]) -> np.ndarray:
    """``[S, F]`` features of an env whose state index is a mixed-radix number
    (``factors.radix``, most significant digit first: Taxi's taxi row, column, passenger,
    destination): one one-hot block per group of digits (``factors.groups``), over the group's
    joint value, and one indicator per kind ``(reward, terminal)`` of shadow arrival (Taxi's
    illegal moves and the drop-off). A shadow has its original's digits; the sink none."""
    radix, groups = check_factors(factors)
    if int(np.prod(radix)) != n_env:
        raise ConfigError(f"env.factors.radix={radix}: expected digit sizes whose product is "
                          f"the env's {n_env} states")
    S = len(origin)
    live = origin >= 0
    digits = np.zeros((S, len(radix)), np.int64)
    digits[live] = np.stack(np.unravel_index(origin[live], radix), axis=1)
    blocks = []
    for g in groups:
        sizes = [radix[i] for i in g]
        value = np.ravel_multi_index(tuple(digits[:, i] for i in g), sizes)
        block = np.zeros((S, int(np.prod(sizes))))
        block[np.flatnonzero(live), value[live]] = 1.0
        blocks.append(block)
    shadow = np.flatnonzero(live & (np.arange(S) >= n_env))
    kinds = sorted({(float(rewards[m]), bool(terminal[m])) for m in shadow})
    if kinds and np.ndim(rewards) == 1:
        block = np.zeros((S, len(kinds)))
        for j, kind in enumerate(kinds):
            block[[m for m in shadow if (float(rewards[m]), bool(terminal[m])) == kind], j] = 1.0
        blocks.append(block)
    return np.hstack(blocks)


class RegisteredTask(TabularTask):
    """A tabular task read from a registered gymnasium env (``env.id``, ``env.kwargs``) whose
    unwrapped env exposes a model in some form; subclasses say which (:meth:`check_env`) and
    build the :class:`TabularMDP` from it."""

    feature_kinds: ClassVar[tuple[str, ...]] = ("state",)
    example_id: ClassVar[str] = ""
    """Shown when ``env.id`` is missing."""

    @classmethod
    def check_config(cls, cfg: Any) -> None:
        super().check_config(cfg)
        if not cfg.env.id:
            raise ConfigError(f"env.kind={cls.kind} needs env.id (a registered gymnasium id, "
                              f"e.g. {cls.example_id})")
        if ":" in str(cfg.env.id):  # refused with the config, before any stage (--cfg too)
            make_registered(str(cfg.env.id))

    def check_env(self, env: Any) -> None:
        """Raise :class:`ConfigError` where the env lacks the model this kind reads."""

    def make_env(self) -> Any:
        e = self.cfg.env
        env = make_registered(str(e.id), plain(e.kwargs))
        self.check_env(env)
        return env

    @cached_property
    def env(self) -> Any:  # (no tabular_model(): the subclass builds the model itself)
        return self.make_env()

    def env_state_of(self, token: str) -> int | None:
        """The env state a ``"s<index>"`` or ``"row,col"`` token names (``row,col`` only where
        :attr:`shape` is a grid of states); None for any other form. A token of these forms
        that names no state is refused in one line."""
        refuse = ConfigError(f"persona preference: {token!r} names no state of "
                             f"env={self.cfg.env.name}, which accepts {self.accepted_tokens()}")
        if token.startswith("s") and token[1:].isdigit():
            if int(token[1:]) >= self.n_env:
                raise refuse
            return int(token[1:])
        if "," in token and self.shape is not None:
            try:
                r, c = (int(x) for x in token.split(","))
            except ValueError:
                raise refuse from None
            if not (0 <= r < self.shape[0] and 0 <= c < self.shape[1]):
                raise ConfigError(f"persona preference: cell {token!r} is outside the "
                                  f"{self.shape[0]}x{self.shape[1]} map")
            return r * self.shape[1] + c
        return None


class ToyTextTask(RegisteredTask):
    """A gymnasium env with a transition table ``P`` (``env.id``, ``env.kwargs``)."""

    kind = "toytext"
    example_id = "CliffWalking-v1"
    feature_kinds = ("state", "factored")

    @classmethod
    def check_config(cls, cfg: Any) -> None:
        super().check_config(cfg)
        if "factored" in str(cfg.env.features).split("+"):
            check_factors(plain(cfg.env.get("factors")) or {})

    def check_env(self, env: Any) -> None:
        if not isinstance(getattr(env.unwrapped, "P", None), dict):
            raise ConfigError(f"env.id={self.cfg.env.id} has no transition table "
                              "env.unwrapped.P")

    @cached_property
    def _model(self) -> tuple[TabularMDP, np.ndarray]:
        u = self.env.unwrapped
        start = getattr(u, "initial_state_distrib", None)
        if start is None:
            start = np.zeros(len(u.P))
            start[int(getattr(u, "start_state_index", 0))] = 1.0
        return table_model(u.P, start, int(self.cfg.env.horizon), plain(self.cfg.env.failure))

    @cached_property
    def mdp(self) -> TabularMDP:
        """The table's model; as successor lists from :data:`SPARSE_FROM` states on (a toy-text
        state has a few successors, so a dense ``[S, A, S]`` table is mostly zeros that every
        backward pass would multiply)."""
        from tiebreak.mdp import validate_mdp

        mdp, origin = self._model
        kinds = str(self.cfg.env.features).split("+")
        if kinds != ["state"]:  # "state" is the table's own one-hot
            blocks = [mdp.features if k == "state" else factored_features(
                origin, self.n_env, mdp.rewards, mdp.terminal, plain(self.cfg.env.factors))
                for k in kinds]
            mdp = replace(mdp, features=np.hstack(blocks))
        if mdp.n_states >= SPARSE_FROM:
            mdp = replace(mdp, transitions=SparseTransitions.from_dense(mdp.transitions))
        try:
            validate_mdp(mdp)
        except ValueError as err:
            raise ConfigError(f"env={self.cfg.env.name}: invalid table: {err}") from err
        return mdp

    # ----------------------------------------------------------------- the picture

    @cached_property
    def n_env(self) -> int:
        """Number of env states (the table's rows; shadows come on top)."""
        return len(self.env.unwrapped.P)

    @cached_property
    def shape(self) -> tuple[int, int] | None:
        """``(rows, cols)`` where the env's map is one cell per env state (FrozenLake's
        ``desc``, CliffWalking's ``shape``); None otherwise. Taxi's 7x11 ``desc`` is a drawing
        of 500 states (taxi cell, passenger, destination), not a grid of them."""
        u, n = self.env.unwrapped, self.n_env
        desc = getattr(u, "desc", None)
        if desc is not None and np.ndim(desc) == 2 and np.size(desc) == n:
            return tuple(int(x) for x in np.shape(desc))
        shape = getattr(u, "shape", None)
        if shape is not None and len(shape) == 2 and int(np.prod(shape)) == n:
            return tuple(int(x) for x in shape)
        return None

    @cached_property
    def chars(self) -> np.ndarray | None:
        """Map characters, one per env state: FrozenLake's own (S F H G); CliffWalking's drawn
        as S . C G; None where the map is not one cell per state (Taxi)."""
        if self.shape is None:
            return None
        u = self.env.unwrapped
        desc = getattr(u, "desc", None)
        if desc is not None and np.shape(desc) == self.shape:
            return np.vectorize(lambda b: b.decode() if isinstance(b, bytes) else str(b))(
                np.asarray(desc))
        chars = np.full(self.shape, ".", dtype="<U1")
        cliff = getattr(u, "_cliff", None)
        if cliff is not None and np.shape(cliff) == self.shape:
            chars[np.asarray(cliff, bool)] = "C"
        start = int(np.argmax(self._model[1][:-1] == int(np.argmax(self.mdp.start))))
        chars[np.unravel_index(start, self.shape)] = "S"
        goal = getattr(u, "goal_position", None)  # not every version names it
        if goal is None:
            goal = (self.shape[0] - 1, self.shape[1] - 1)
        chars[tuple(goal)] = "G"
        return chars

    def key_config(self, stage: str) -> dict[str, Any]:
        # rewards stored on arrival (the anchor applies): IRL written before must not serve
        if stage in ("irl", "evaluate"):
            return {**super().key_config(stage), "rewards": "arrival"}
        return super().key_config(stage)

    def accepted_tokens(self) -> str:
        """What a preference token may be on this env (for the refusal's message)."""
        states = f"s<index> (an env state, s0-s{self.n_env - 1})"
        if self.shape is None:
            return (f"{states}; its map is not one cell per state, so neither map characters "
                    "nor row,col")
        rows, cols = self.shape
        chars = " ".join(sorted(set(self.chars.ravel()) - {"."}))
        return f"row,col on the {rows}x{cols} map, a map character ({chars}) or {states}"

    def states_matching(self, token: str) -> np.ndarray:
        """Model states of ``"row,col"`` and map characters (maps of one cell per env state),
        or ``"s<index>"`` (an env state); shadows of those states included. A token that names
        no state is refused, never read as something else."""
        origin = self._model[1]
        token = str(token).strip()
        refuse = ConfigError(f"persona preference: {token!r} names no state of "
                             f"env={self.cfg.env.name}, which accepts {self.accepted_tokens()}")
        state = self.env_state_of(token)
        if state is not None:
            env_states = [state]
        elif self.chars is not None and len(token) == 1:
            env_states = np.flatnonzero(self.chars.ravel() == token).tolist()
        else:
            raise refuse
        hit = np.flatnonzero(np.isin(origin, env_states))
        if hit.size == 0:
            raise refuse
        return hit

    def state_groups(self) -> StateGroups:
        origin = self._model[1]
        if self.shape is None:  # every env state its own group, shadows with their original
            return StateGroups(origin, [[int(s)] for s in range(self.n_env)])
        rows, cols = self.shape
        cells = np.array([[s // cols, s % cols] for s in range(rows * cols)])
        return StateGroups(origin, cells.tolist(), (rows, cols), cells, self.chars)
