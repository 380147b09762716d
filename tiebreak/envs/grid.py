"""The grid game: a stochastic gridworld defined by an ASCII map (Tripathi 2023, §4.1).

The map and the meaning of each character come from config (``conf/env/grid.yaml``), layered
over :data:`DEFAULT_CONFIG` like HighwayEnv's config dicts. A cell type may

* pay a ``reward`` on arrival (cells without one pay ``step_penalty``),
* be ``terminal`` (the episode ends on arrival),
* pay only ``once`` per episode (the +1 bonus): the state then carries a "collected" flag,
  otherwise the optimal policy would sit on the bonus bumping into a wall,
* be a ``wall`` (moving into it, or off the map, leaves the agent where it is),
* be the ``start``,
* add a ``cost`` paid on arrival on top of its reward (the tie-break detour's δ).

Dynamics: the intended move happens with probability ``1 - slip``; each perpendicular move
with probability ``slip / 2``.

State index: ``layer * n_open + cell`` where ``cell`` enumerates non-wall cells row-major and
``layer`` is the bit set of one-shot cells already collected *before* this step; the last
index is the absorbing sink. Standing on a one-shot cell whose bit is clear pays its reward;
every move out of that state sets the bit, so the reward is paid at most once.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np

from tiebreak.mdp import SparseTransitions, TabularMDP

ACTIONS = ("Right", "Up", "Left", "Down")
_DELTAS = np.array([[0, 1], [-1, 0], [0, -1], [1, 0]])

DEFAULT_CONFIG: dict[str, Any] = {
    "map": ["L L L L L", ". . . . .", ". . . B .", ". W + W .", "S . . . G"],
    "legend": {
        ".": {},
        "S": {"start": True},
        "G": {"reward": 20.0, "terminal": True},  # goal
        "B": {"reward": -3.0, "terminal": True},  # bomb: terminal failure
        "L": {"reward": -1.0},  # lava: costly, not terminal
        "+": {"reward": 1.0, "once": True},  # bonus between walls, paid once
        "W": {"wall": True},
    },
    "step_penalty": -0.3,  # reward of arriving in a cell without a reward of its own
    "slip": 0.2,  # probability of moving perpendicular to the intended direction
    "horizon": 30,  # steps per episode
    "features": "state",  # IRL features: "state", "cell", "type", "near" (next to a type), "+"-joined
}


class MapError(ValueError):
    """The grid map or legend is invalid."""


def _plain(obj: Any) -> Any:
    """OmegaConf containers to plain Python (without importing omegaconf here)."""
    if hasattr(obj, "items"):
        return {str(k): _plain(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple) or type(obj).__name__ == "ListConfig":
        return [_plain(v) for v in obj]
    return obj


def resolve_generated(cfg: dict[str, Any]) -> dict[str, Any]:
    """A config with ``generate`` gets its map drawn (:func:`generate_map`) and, where it sets
    them to null or leaves them out, the step penalty ``-3 / (rows + cols)`` (the 5x5 grid's -0.3, so a walk across
    any map costs about 3, less than the bomb) and the horizon ``4 x max(rows, cols)``."""
    gen = cfg.get("generate")
    if not gen:
        return cfg
    rows = int(gen["rows"])
    cols = rows if gen.get("cols") is None else int(gen["cols"])
    cfg = {**cfg, "map": generate_map(rows, cols, float(gen["wall"]), float(gen["lava"]),
                                      float(gen["bomb"]), int(gen["seed"]))}
    if cfg.get("step_penalty") is None:
        cfg["step_penalty"] = -3.0 / (rows + cols)
    if cfg.get("horizon") is None:
        cfg["horizon"] = 4 * max(rows, cols)
    return cfg


def parse_rows(rows: list[str] | str) -> list[list[str]]:
    """Rows of a map: whitespace-separated tokens if a row has spaces, else one char per cell."""
    if isinstance(rows, str):
        rows = [r for r in rows.strip("\n").splitlines() if r.strip()]
    grid = [r.split() if " " in r.strip() else list(r.strip()) for r in rows]
    if not grid or not grid[0]:
        raise MapError("map is empty")
    widths = {len(r) for r in grid}
    if len(widths) != 1:
        bad = next(i for i, r in enumerate(grid) if len(r) != len(grid[0]))
        raise MapError(
            f"map rows are ragged: row 0 has {len(grid[0])} cells, row {bad} has {len(grid[bad])}"
        )
    return grid


@dataclass(frozen=True)
class GridLayout:
    """A parsed map: cell coordinates, types and the derived state space."""

    chars: np.ndarray  # [H, W] map characters
    open_cells: np.ndarray  # [n_open, 2] (row, col) of non-wall cells, row-major
    cell_reward: np.ndarray  # [n_open] reward on arrival
    cell_terminal: np.ndarray  # [n_open] bool
    once_index: np.ndarray  # [n_open] bit index of one-shot cells, -1 otherwise
    start_cells: np.ndarray  # [n_start] indices into open_cells
    cell_pays_step: np.ndarray  # [n_open] bool: cell has no reward of its own
    step_penalty: float
    slip: float
    horizon: int

    @property
    def n_open(self) -> int:
        return len(self.open_cells)

    @property
    def n_layers(self) -> int:
        return 2 ** int((self.once_index >= 0).sum())

    @property
    def n_states(self) -> int:
        return self.n_open * self.n_layers + 1

    def cell_of_state(self) -> np.ndarray:
        """``[S]`` open-cell index of each state (-1 for the sink)."""
        return np.append(np.tile(np.arange(self.n_open), self.n_layers), -1)

    def near(self, kind: str) -> np.ndarray:
        """``[n_open]`` whether an open cell is a 4-neighbour of a ``kind`` cell without being
        one (the persona token ``near:<kind>`` and the ``near`` features)."""
        of_kind = self.chars == kind
        near = np.zeros_like(of_kind)
        near[1:] |= of_kind[:-1]
        near[:-1] |= of_kind[1:]
        near[:, 1:] |= of_kind[:, :-1]
        near[:, :-1] |= of_kind[:, 1:]
        at = tuple(self.open_cells.T)
        return near[at] & ~of_kind[at]

    def find(self, token: str) -> np.ndarray:
        """Open-cell indices matching a map character or a ``"row,col"`` coordinate."""
        if "," in token:
            parts = token.split(",")
            if len(parts) != 2 or not all(p.strip().lstrip("-").isdigit() for p in parts):
                raise MapError(f"cell {token!r} is no cell: expected a map character or "
                               "'row,col' with two integers")
            r, c = (int(p) for p in parts)
            hit = np.flatnonzero((self.open_cells[:, 0] == r) & (self.open_cells[:, 1] == c))
            if hit.size == 0:
                raise MapError(f"cell {token!r} is a wall or outside the map")
            return hit
        if token.startswith("near:"):  # a rule: open cells next to (4-neighbours of) a type
            kind = token[len("near:"):]
            if not (self.chars == kind).any():
                raise MapError(f"{token!r}: no cell of type {kind!r} on the map")
            hit = np.flatnonzero(self.near(kind))
            if hit.size == 0:
                raise MapError(f"{token!r}: no open cell lies next to a {kind!r} cell")
            return hit
        hit = np.flatnonzero(self.chars[tuple(self.open_cells.T)] == token)
        if hit.size == 0:
            raise MapError(f"no cell of type {token!r} on the map")
        return hit


def build_layout(config: Mapping[str, Any]) -> GridLayout:
    cfg = {**DEFAULT_CONFIG, **resolve_generated(_plain(dict(config)))}
    legend = {k: {**{"reward": None, "terminal": False, "once": False, "wall": False,
                     "start": False, "cost": 0.0}, **(v or {})} for k, v in cfg["legend"].items()}
    grid = parse_rows(cfg["map"])
    chars = np.array(grid)
    unknown = sorted(set(chars.ravel()) - set(legend))
    if unknown:
        raise MapError(f"unknown map character(s) {unknown}; the legend defines {sorted(legend)}")
    if not 0.0 <= float(cfg["slip"]) <= 1.0:
        raise MapError(f"slip={cfg['slip']} must be in [0, 1]")
    if int(cfg["horizon"]) < 1:
        raise MapError(f"horizon={cfg['horizon']} must be >= 1")
    wall = np.vectorize(lambda ch: bool(legend[ch]["wall"]))(chars)
    open_cells = np.argwhere(~wall)
    types = [legend[ch] for ch in chars[tuple(open_cells.T)]]
    step = float(cfg["step_penalty"])
    reward = np.array([(step if t["reward"] is None else float(t["reward"]))
                       - float(t["cost"] or 0.0) for t in types])
    terminal = np.array([bool(t["terminal"]) for t in types], dtype=bool)  # (a map of walls:
    once = np.array([bool(t["once"]) for t in types], dtype=bool)             # empty, still bool)
    once_index = np.full(len(types), -1)
    once_index[once] = np.arange(once.sum())
    if once.sum() > 8:
        raise MapError(f"{once.sum()} one-shot cells; at most 8 are supported (2^k state layers)")
    start = np.flatnonzero([bool(t["start"]) for t in types])
    if start.size == 0:
        raise MapError("map has no start cell (a legend entry with start: true)")
    if terminal[start].any():
        raise MapError("a start cell is also terminal: episodes would end before the first step")
    if not np.any(terminal & (reward > 0)):
        raise MapError("map has no goal (a terminal cell with a positive reward)")
    pays_step = np.array([t["reward"] is None for t in types])
    return GridLayout(chars, open_cells, reward, terminal, once_index, start, pays_step, step,
                      float(cfg["slip"]), int(cfg["horizon"]))


def generate_map(rows: int, cols: int | None, wall: float, lava: float, bomb: float,
                 seed: int, attempts: int = 100) -> list[str]:
    """A random map: start in the bottom-left corner, goal in the top-right one, each other cell
    a wall, lava or a bomb with the given densities (i.i.d., from ``seed``). Draws again (from
    the same seed's stream) until a path of open, non-terminal cells joins start and goal."""
    cols = rows if cols is None else int(cols)
    rows = int(rows)
    if rows < 2 or cols < 2:
        raise MapError(f"generate: {rows}x{cols} is too small (at least 2x2)")
    if min(wall, lava, bomb) < 0 or wall + lava + bomb >= 1:
        raise MapError(f"generate: densities wall={wall}, lava={lava}, bomb={bomb} must be >= 0 "
                       "and sum to less than 1")
    rng = np.random.default_rng(int(seed))
    for _ in range(attempts):
        u = rng.random((rows, cols))
        g = np.full((rows, cols), ".")
        g[u < wall] = "W"
        g[(u >= wall) & (u < wall + lava)] = "L"
        g[(u >= wall + lava) & (u < wall + lava + bomb)] = "B"
        g[rows - 1, 0], g[0, cols - 1] = "S", "G"
        if _joined(g != "W", g == "B", (rows - 1, 0), (0, cols - 1)):
            return [" ".join(r) for r in g]
    raise MapError(f"generate: no map with a path from start to goal in {attempts} draws "
                   f"(wall={wall}, bomb={bomb} are too dense)")


def _joined(open_: np.ndarray, blocked: np.ndarray, a: tuple[int, int], b: tuple[int, int]
            ) -> bool:
    """Is ``b`` reachable from ``a`` through open, unblocked cells? (array flood fill)"""
    free = open_ & ~blocked
    free[b] = True
    seen = np.zeros_like(free)
    seen[a] = True
    while True:
        grow = seen.copy()
        grow[1:] |= seen[:-1]
        grow[:-1] |= seen[1:]
        grow[:, 1:] |= seen[:, :-1]
        grow[:, :-1] |= seen[:, 1:]
        grow &= free
        if grow[b]:
            return True
        if (grow == seen).all():
            return False
        seen = grow


def _destinations(layout: GridLayout) -> np.ndarray:
    """``[n_open, 4]`` open-cell index reached by a deterministic move in each direction."""
    h, w = layout.chars.shape
    index = -np.ones((h, w), dtype=int)
    index[tuple(layout.open_cells.T)] = np.arange(layout.n_open)
    target = layout.open_cells[:, None, :] + _DELTAS[None]
    inside = (target >= 0).all(-1) & (target[..., 0] < h) & (target[..., 1] < w)
    tr, tc = np.clip(target[..., 0], 0, h - 1), np.clip(target[..., 1], 0, w - 1)
    dest = np.where(inside, index[tr, tc], -1)
    return np.where(dest >= 0, dest, np.arange(layout.n_open)[:, None])


def _features(layout: GridLayout, kind: str, S: int) -> np.ndarray:
    """``[S, F]`` IRL features of one kind (the sink's row is zero)."""
    n, L = layout.n_open, layout.n_layers
    if kind == "state":  # one-hot per state (cell x collected flags), sparse: O(S) memory
        from scipy.sparse import eye_array

        return eye_array(S, S - 1, format="csr")
    if kind == "cell":  # one-hot per open cell, shared by its flag layers
        of_cell = np.tile(np.arange(n), L)
    elif kind == "type":  # one-hot per map character: generalises across a large map
        _, of_cell = np.unique(layout.chars[tuple(layout.open_cells.T)], return_inverse=True)
        of_cell = np.tile(of_cell, L)
    elif kind == "near":  # per map character, next to one: proximity (Levine et al. 2011)
        from scipy.sparse import csr_array

        cols = [m for m in (layout.near(k) for k in np.unique(layout.chars)) if m.any()]
        mask = np.tile(np.stack(cols, 1) if cols else np.zeros((n, 0), bool), (L, 1))
        return csr_array(np.vstack([mask, np.zeros((1, mask.shape[1]), bool)]).astype(float))
    else:
        raise MapError(f"features={kind!r}: expected 'state', 'cell', 'type', 'near' or a "
                       "'+'-joined list of them")
    from scipy.sparse import csr_array

    return csr_array((np.ones(S - 1), (np.arange(S - 1), of_cell)),
                     shape=(S, int(of_cell.max()) + 1))


def build_model(layout: GridLayout, features: str = "state") -> TabularMDP:
    """The exact tabular model of the grid game (see the module docstring for the indexing)."""
    n, L, A = layout.n_open, layout.n_layers, 4
    S = layout.n_states
    sink = S - 1
    dest = _destinations(layout)
    probs = np.array([1.0 - layout.slip, layout.slip / 2, layout.slip / 2])
    # outcome o of action a moves in direction (a + [0, 1, 3][o]) % 4
    dirs = (np.arange(A)[:, None] + np.array([0, 1, 3])[None]) % 4  # [A, 3]
    layers = np.arange(L)
    bit = np.where(layout.once_index >= 0, 1 << np.maximum(layout.once_index, 0), 0)  # [n]
    next_layer = layers[:, None] | bit[None, :]  # [L, n]: leaving cell sets its bit
    src = layers[:, None] * n + np.arange(n)[None, :]  # [L, n]
    nxt = next_layer[:, :, None, None] * n + dest[None, :, dirs]  # [L, n, A, 3]
    # successor lists (three outcomes per action): memory and passes grow with S, not S^2
    next_states = np.full((S, A, 3), sink, dtype=np.int64)
    next_states[src.ravel()] = nxt.reshape(L * n, A, 3)
    p = np.broadcast_to(probs, (S, A, 3)).copy()
    term_state = np.append(np.tile(layout.cell_terminal, L), True)
    next_states[term_state] = sink
    p[term_state] = [1.0, 0.0, 0.0]
    P = SparseTransitions(next_states, p).canonical()
    # arrival reward: one-shot cells pay only in the layer where their bit is still clear
    collected = (layers[:, None] & bit[None, :]) > 0  # [L, n]
    R = np.where(collected, layout.step_penalty, layout.cell_reward[None, :]).ravel()
    R = np.append(R, 0.0)
    start = np.zeros(S)
    start[layout.start_cells] = 1.0 / len(layout.start_cells)
    from scipy.sparse import csr_array, hstack

    phi = csr_array(hstack([_features(layout, kind, S) for kind in str(features).split("+")],
                           format="csr"))
    if phi.shape[1] <= 64:  # a handful of type columns: dense is smaller and faster
        phi = phi.toarray()
    labels = tuple(
        [f"({int(layout.open_cells[c][0])},{int(layout.open_cells[c][1])}){'*' * bin(lay).count('1')}" for lay in range(L)
         for c in range(n)] + ["sink"]
    )
    return TabularMDP(P, R, term_state, start, layout.horizon, phi, sink, labels)


def reachable(mdp: TabularMDP) -> np.ndarray:
    """``[S]`` bool: states reachable from the start under some policy (array BFS)."""
    nxt, cum = mdp.successors()
    possible = np.diff(cum, axis=-1, prepend=0.0) > 0
    seen = mdp.start > 0
    while True:
        new = seen.copy()
        new[nxt[seen][possible[seen]]] = True
        if (new == seen).all():
            return seen
        seen = new


def check_solvable(layout: GridLayout, mdp: TabularMDP) -> None:
    """A goal must be reachable from the start; raise :class:`MapError` otherwise."""
    cells = layout.cell_of_state()
    seen = reachable(mdp)
    goal_cells = np.flatnonzero(layout.cell_terminal & (layout.cell_reward > 0))
    if not np.isin(cells[seen], goal_cells).any():
        raise MapError("no goal is reachable from the start")


class GridGameEnv(gym.Env):
    """Gymnasium env of the grid game; ``tabular_model()`` gives its exact MDP.

    Observation: the state index (``Discrete(S)``). Actions: Right, Up, Left, Down.
    ``info["rewards"]`` splits the reward into named terms (``cell``, ``step``).
    """

    metadata = {"render_modes": ["ansi"]}

    def __init__(self, config: Mapping[str, Any] | None = None, render_mode: str | None = None):
        self.config = {**DEFAULT_CONFIG, **resolve_generated(_plain(dict(config or {})))}
        self.layout = build_layout(self.config)
        self.model = build_model(self.layout, self.config["features"])
        check_solvable(self.layout, self.model)
        self._next, self._cum = self.model.successors()
        self.observation_space = gym.spaces.Discrete(self.model.n_states)
        self.action_space = gym.spaces.Discrete(4)
        self.render_mode = render_mode
        self._cells = self.layout.cell_of_state()
        layers = np.arange(self.layout.n_layers)[:, None]
        bit = np.where(self.layout.once_index >= 0, 1 << np.maximum(self.layout.once_index, 0), 0)
        pays_step = self.layout.cell_pays_step[None, :] | ((layers & bit[None, :]) > 0)
        self._step_part = np.append(np.where(pays_step, self.model.rewards[:-1].reshape(
            pays_step.shape), 0.0).ravel(), 0.0)  # reward split: step penalty vs the cell's own
        self.state = int(np.argmax(self.model.start))
        self.t = 0

    def tabular_model(self) -> TabularMDP:
        return self.model

    def states_matching(self, token: str) -> np.ndarray:
        """State indices of a map character (``"+"``) or a ``"row,col"`` cell."""
        return states_matching(self.layout, token)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self.state = int(self.np_random.choice(self.model.n_states, p=self.model.start))
        self.t = 0
        return self.state, {"position": self._position()}

    def step(self, action: int):
        if not self.action_space.contains(action):
            raise ValueError(f"action {action!r} is not in {self.action_space}")
        k = int((self._cum[self.state, action] < self.np_random.random()).sum())
        self.state = int(self._next[self.state, action, k])
        self.t += 1
        r = float(self.model.rewards[self.state])
        step = float(self._step_part[self.state])
        terminated = bool(self.model.terminal[self.state])
        truncated = self.t >= self.model.horizon and not terminated
        info = {"position": self._position(), "rewards": {"cell": r - step, "step": step}}
        return self.state, r, terminated, truncated, info

    def _position(self) -> tuple[int, int] | None:
        c = self._cells[self.state]
        return None if c < 0 else tuple(int(x) for x in self.layout.open_cells[c])

    def render(self) -> str:
        chars = self.layout.chars.copy()
        pos = self._position()
        if pos is not None:
            chars[pos] = "@"
        return "\n".join(" ".join(row) for row in chars)


def states_matching(layout: GridLayout, token: str) -> np.ndarray:
    """State indices of the cells a token names, in every collected-flag layer; for a one-shot
    cell only the layers where it still pays (a preference for it follows its payment rule)."""
    cells = layout.find(token)
    layers = np.arange(layout.n_layers)[:, None]
    idx = layers * layout.n_open + cells[None, :]
    bit = np.where(layout.once_index[cells] >= 0, 1 << np.maximum(layout.once_index[cells], 0), 0)
    pays = (layers & bit[None, :]) == 0
    return idx[pays]
