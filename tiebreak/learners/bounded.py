"""Planning against the risk bounds themselves, with the return so far in the state.

A verdict counts the episodes whose true return ends inside the bounds ``[L, U]``. Whether an
action is risky therefore depends on the return already collected, not on the state alone: with
the true reward on a lattice of step ``unit``, the augmented MDP over ``(s, g)`` (``g``, the
return so far in lattice units) makes the end-of-episode event ``g outside [L, U]`` a terminal
payoff (Bäuerle & Ott 2011, "Markov decision processes with average-value-at-risk criteria",
state augmentation by the accumulated reward). Backward induction on it gives

* the best in-bounds probability from every ``(t, s, g)`` (:func:`in_bounds_at`): the per-state
  risk of thesis §7.1, given the return so far, and
* the policy that maximises a recovered reward ``r_u`` subject to ending outside the bounds no
  more often than a reference, by the Lagrangian of that constraint (Altman 1999, *Constrained
  Markov Decision Processes*, ch. 3; :func:`bounded_policy`):

  ``W_t(s, g) = max_a sum_s' P(s'|s,a) [r_u(s, a, s') + W_{t+1}(s', g + r(s, a, s'))]``,
  ``W(s, g) = -mu 1[g outside [L, U]]`` where the episode ends (a terminal ``s``, or ``t = H``).

The deployed policy is Markov in ``s`` (every tabular stage reads ``[H, S, A]`` policies): the
augmented policy marginalised over the return so far at each step,
``pi_t(a|s) = sum_g d_t(s, g) 1[a = pi_t(s, g)] / sum_g d_t(s, g)``. It has the same state-action
occupancy, so the same expected rewards, but its return distribution may differ where ``g`` is
not a function of ``(t, s)``; the multiplier ``mu`` is therefore searched on the Markov policy's
own exact in-bounds probability.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np

from tiebreak.mdp import TabularMDP

MAX_BYTES = 4 * 2**30
"""Largest working set of one plan (:meth:`Augmented.bytes`) the augmented model is built for."""


@dataclass(frozen=True)
class Augmented:
    """A tabular model's transitions split by the true reward each pays, in lattice units."""

    unit: float
    """Lattice step of the true reward (every reward is a multiple of it)."""
    lo: int
    """Lowest return reachable within the horizon, in units (``g`` index 0)."""
    size: int
    """Lattice points ``G`` from ``lo`` to the highest reachable return."""
    shifts: tuple[int, ...]
    """The distinct rewards of a transition, in units."""
    blocks: tuple[object, ...]
    """Per shift: ``[S * A, S]`` CSR matrix of ``P(s'|s,a)`` over the transitions paying it."""
    terminal: np.ndarray
    """``[S]`` bool: arriving here ends the episode."""
    start: np.ndarray
    """``[S]`` start distribution."""
    horizon: int
    n_states: int
    n_actions: int
    gain: int
    """The most the rest of an episode can add to the return, from any state and step (units)."""
    loss: int
    """The most it can take away (units, >= 0)."""

    def bytes(self) -> int:
        """Working set of one plan: the ``[H, S, G]`` policy table, three ``[S * A, G]`` float
        arrays of a backward step and the ``[S, A, G]`` mass of a forward one."""
        sag = self.n_states * self.n_actions * self.size
        return self.horizon * self.n_states * self.size * _dtype(self.n_actions).itemsize \
            + 8 * 4 * sag

    def window(self, lower: float, upper: float) -> Augmented:
        """The lattice cut to the returns so far whose outcome is still open. From a return
        so far below ``lower - gain`` every episode ends below the bounds, so the cost grows
        linearly as it falls (:func:`backward` extrapolates it); above ``upper + loss`` every
        episode ends above them (``lower + loss`` without an upper bound: inside), so the
        value is constant (the lattice's clip)."""
        top = max(upper if np.isfinite(upper) else lower, self.lo * self.unit)
        lo = max(self.lo, int(np.floor(lower / self.unit + 1e-9)) - self.gain - 1)
        hi = min(self.lo + self.size - 1, int(np.ceil(top / self.unit - 1e-9)) + self.loss + 1)
        return replace(self, lo=lo, size=max(1, hi - lo + 1))

    @property
    def values(self) -> np.ndarray:
        """``[G]`` the return of each lattice point."""
        return (np.arange(self.size) + self.lo) * self.unit

    @property
    def origin(self) -> int:
        """Lattice index of the return 0 (clipped to the lattice)."""
        return int(self.index(np.zeros(1))[0])

    def index(self, returns: np.ndarray) -> np.ndarray:
        """Lattice index of returns (multiples of :attr:`unit`), clipped to the lattice."""
        k = np.round(np.asarray(returns, float) / self.unit).astype(np.int64) - self.lo
        return np.clip(k, 0, self.size - 1)


def _dtype(n_actions: int) -> np.dtype:
    return np.dtype(np.int8 if n_actions <= 127 else np.int16)


def augment(mdp: TabularMDP, unit: float, max_bytes: int = MAX_BYTES) -> Augmented:
    """The augmented model of ``mdp`` on the lattice of step ``unit``.

    Raises ValueError where a reward is no multiple of ``unit`` or one plan's working set on
    the whole lattice would exceed ``max_bytes``."""
    from scipy.sparse import csr_array

    nxt, cum = mdp.successors()
    prob = np.diff(cum, axis=-1, prepend=0.0)  # [S, A, K] (padded successors: 0)
    S, A, K = nxt.shape
    rk = mdp.successor_rewards(mdp.rewards)
    u = np.round(rk / unit)
    live = prob > 0
    if np.any(np.abs(rk - u * unit)[live] > 1e-6 * max(1.0, unit)):
        raise ValueError(f"the true reward is not on a lattice of step {unit:g}")
    u = np.where(live, u, 0).astype(np.int64)
    H = int(mdp.horizon)
    terminal = np.asarray(mdp.terminal, bool)
    lo, hi = _reach(u, live, nxt, terminal, np.asarray(mdp.start) > 0, H)
    gain, loss = _to_go(u, live, nxt, terminal, H)
    size = hi - lo + 1
    need = Augmented(float(unit), int(lo), int(size), (), (), terminal, np.asarray(mdp.start),
                     H, S, A, int(gain), int(loss)).bytes()
    if need > max_bytes:
        raise ValueError(f"the return lattice has {size} points (returns {lo * unit:g} to "
                         f"{hi * unit:g} in steps of {unit:g}) over {S} states, {A} actions "
                         f"and {H} steps: {need / 2**30:.1f} GiB a plan, more than "
                         f"{max_bytes / 2**30:.1f}")
    shifts, blocks = [], []
    rows = np.repeat(np.arange(S * A), K).reshape(S, A, K)
    for k in np.unique(u[live]):
        sel = live & (u == k)
        m = csr_array((prob[sel], (rows[sel], nxt[sel])), shape=(S * A, S))
        m.sum_duplicates()
        shifts.append(int(k))
        blocks.append(m)
    return Augmented(float(unit), int(lo), int(size), tuple(shifts), tuple(blocks), terminal,
                     np.asarray(mdp.start, float), H, S, A, int(gain), int(loss))


def _reach(u: np.ndarray, live: np.ndarray, nxt: np.ndarray, terminal: np.ndarray,
           start: np.ndarray, H: int) -> tuple[int, int]:
    """The lowest and highest return so far any state reaches within ``H`` steps, in units
    (forward envelopes of the partial sums: a goal's reward counts once, not ``H`` times)."""
    S = len(terminal)
    top = np.where(start, 0, np.iinfo(np.int64).min // 4)
    bot = np.where(start, 0, np.iinfo(np.int64).max // 4)
    lo = hi = 0
    src = np.broadcast_to(np.arange(S)[:, None, None], nxt.shape)
    for _ in range(H):
        go = live & ~terminal[src] & (top[src] > np.iinfo(np.int64).min // 8)
        if not go.any():
            break
        new_top = np.full(S, np.iinfo(np.int64).min // 4)
        new_bot = np.full(S, np.iinfo(np.int64).max // 4)
        np.maximum.at(new_top, nxt[go], top[src[go]] + u[go])
        np.minimum.at(new_bot, nxt[go], bot[src[go]] + u[go])
        reached = new_top > np.iinfo(np.int64).min // 8
        hi, lo = max(hi, int(new_top[reached].max())), min(lo, int(new_bot[reached].min()))
        top, bot = new_top, new_bot
    return lo, hi


def _to_go(u: np.ndarray, live: np.ndarray, nxt: np.ndarray, terminal: np.ndarray, H: int
           ) -> tuple[int, int]:
    """The most the rest of an episode can add to, and take from, the return, over every
    state and step (backward envelopes of the rewards still to come), in units."""
    S = len(terminal)
    top, bot = np.zeros(S, np.int64), np.zeros(S, np.int64)
    gain = loss = 0
    big = np.iinfo(np.int64).max // 4
    for _ in range(H):
        nt = np.where(terminal[nxt], 0, top[nxt]) + u
        nb = np.where(terminal[nxt], 0, bot[nxt]) + u
        top = np.where(live, nt, -big).max((1, 2))
        bot = np.where(live, nb, big).min((1, 2))
        top[terminal], bot[terminal] = 0, 0
        gain, loss = max(gain, int(top.max())), max(loss, int(-bot.min()))
    return gain, loss


def outside(aug: Augmented, lower: float, upper: float) -> np.ndarray:
    """``[G]`` 1.0 where a final return lies outside ``[lower, upper]`` (upper may be inf)."""
    v, tol = aug.values, 1e-9 * max(1.0, abs(lower))
    return ((v < lower - tol) | (v > upper + tol)).astype(float)


def _pull(W: np.ndarray, k: int, slope: float = 0.0) -> np.ndarray:
    """``X[:, g] = W[:, g + k]``. Beyond the lattice's top the value is its last (constant
    there, :meth:`Augmented.window`); below its bottom it falls by ``slope`` a unit (the
    value's slope where every episode ends below the bounds)."""
    if k == 0:
        return W
    X = np.empty_like(W)
    if k > 0:
        X[:, :-k], X[:, -k:] = W[:, k:], W[:, -1:]
    else:
        n = min(-k, W.shape[1])
        X[:, n:] = W[:, :W.shape[1] - n]
        X[:, :n] = W[:, :1] + slope * (np.arange(n) + k)[None, :]
    return X


def _push(y: np.ndarray, k: int, out: np.ndarray) -> None:
    """``out[:, g + k] += y[:, g]`` (mass moved by a reward of ``k`` units); mass beyond an
    end of the lattice stays at that end (its outcome is settled there)."""
    G = y.shape[1]
    if k == 0:
        out += y
    elif k > 0:
        n = min(k, G)
        out[:, k:] += y[:, :G - n] if n < G else 0.0
        out[:, -1] += y[:, G - n:].sum(1)
    else:
        n = min(-k, G)
        out[:, :G - n] += y[:, n:]
        out[:, 0] += y[:, :n].sum(1)


def backward(aug: Augmented, reward_sa: np.ndarray, end: np.ndarray, mu: float,
             record: Callable[[int, np.ndarray], None] | None = None, tail_slope: float = 0.0
             ) -> np.ndarray:
    """Backward induction on the augmented model: ``[H, S, G]`` greedy action of ``W``
    (module docstring) for the expected recovered reward ``reward_sa [S, A]`` and the payoff
    ``-mu end`` where the episode ends. ``tail_slope``: the cost added per unit of return
    below the lattice's bottom (where every episode ends below the bounds). ``record(t, W_t)``
    sees each step's values with the terminal states' payoff in place (``t = H .. 0``), for
    :func:`in_bounds_at`."""
    S, A, G, H = aug.n_states, aug.n_actions, aug.size, aug.horizon
    payoff = -mu * end
    W = np.broadcast_to(payoff, (S, G)).copy()
    pol = np.empty((H, S, G), _dtype(A))
    base = np.asarray(reward_sa, float).reshape(S * A, 1)
    for t in range(H - 1, -1, -1):
        W[aug.terminal] = payoff
        if record is not None:
            record(t + 1, W)
        Q = np.zeros((S * A, G))
        for k, B in zip(aug.shifts, aug.blocks, strict=True):
            Q += B @ _pull(W, k, mu * tail_slope)
        Q += base
        Q = Q.reshape(S, A, G)
        pol[t] = Q.argmax(1)
        W = Q.max(1)
    if record is not None:
        W[aug.terminal] = payoff
        record(0, W)
    return pol


def in_bounds_at(aug: Augmented, end: np.ndarray, t: np.ndarray, s: np.ndarray,
                 g: np.ndarray) -> np.ndarray:
    """The best probability of ending inside the bounds from each ``(t, s, g)`` (``t`` in
    ``0..H``; a terminal ``s`` scores its own return): ``1 + W_t`` of :func:`backward` for
    ``mu = 1`` and no reward of its own."""
    out = np.full(len(t), np.nan)
    by_t = {int(k): np.nonzero(t == k)[0] for k in np.unique(t)}

    def record(step: int, W: np.ndarray) -> None:
        i = by_t.get(step)
        if i is not None and len(i):
            out[i] = 1.0 + W[s[i], g[i]]

    backward(aug, np.zeros((aug.n_states, aug.n_actions)), end, 1.0, record)
    return out


def markov(aug: Augmented, pol: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The augmented policy ``pol [H, S, G]`` marginalised over the return so far (module
    docstring): ``[H, S, A]`` Markov policy (a state it never reaches at ``t`` takes the
    augmented action at return 0) and the ``[G]`` distribution of the augmented policy's final
    return (the lattice's ends hold the mass beyond them)."""
    S, A, G, H = aug.n_states, aug.n_actions, aug.size, aug.horizon
    d = np.zeros((S, G))
    d[:, aug.origin] = aug.start
    out = np.zeros((H, S, A))
    final = np.zeros(G)
    acts = np.arange(A)[None, :, None]
    for t in range(H):
        final += d[aug.terminal].sum(0)
        d[aug.terminal] = 0.0
        x = (pol[t][:, None, :] == acts) * d[:, None, :]  # [S, A, G]
        occ = x.sum(2)
        mass = occ.sum(1)
        seen = mass > 0
        out[t, seen] = occ[seen] / mass[seen, None]
        out[t, ~seen, pol[t][~seen, aug.origin]] = 1.0
        flat = x.reshape(S * A, G)
        d = np.zeros((S, G))
        for k, B in zip(aug.shifts, aug.blocks, strict=True):
            _push(B.T @ flat, k, d)
    final += d.sum(0)
    return out, final


@dataclass(frozen=True)
class BoundedPlan:
    """What :func:`bounded_policy` found."""

    policy: np.ndarray
    """``[H, S, A]`` Markov policy (stochastic where the marginal mixes actions)."""
    mu: float
    """The multiplier of the end-of-episode cost it was planned with (0: unconstrained)."""
    evaluations: int
    """Backward passes spent searching ``mu``."""


def bounded_policy(aug: Augmented, reward_sa: np.ndarray, cost: np.ndarray,
                   feasible: Callable[[np.ndarray], bool], tail_slope: float = 0.0,
                   iterations: int = 24) -> BoundedPlan | None:
    """The policy that maximises ``reward_sa - mu E[cost(final return)]`` (``cost [G]`` on
    the lattice) with the smallest ``mu`` whose Markov policy is ``feasible``.

    ``mu = 0`` first (the recovered reward's own optimum); then a geometric search for a
    feasible ``mu`` (up to ``1e9`` times the reward's scale) and bisection on ``log mu``
    (feasibility grows with ``mu``: the cost's weight). None where no ``mu`` is feasible (the
    caller falls back to the optimal policy). ``tail_slope``: :func:`backward`'s."""
    if not np.isfinite(reward_sa).all():
        raise ValueError("the recovered reward is not finite")
    n = 0

    def at(mu: float) -> tuple[np.ndarray, bool]:
        nonlocal n
        n += 1
        policy, _ = markov(aug, backward(aug, reward_sa, cost, mu, tail_slope=tail_slope))
        return policy, bool(feasible(policy))

    policy, ok = at(0.0)
    if ok:
        return BoundedPlan(policy, 0.0, n)
    scale = max(float(np.abs(reward_sa).max()) * aug.horizon, 1e-9)
    lo, hi, best = 0.0, scale, None
    while hi <= 1e9 * scale:
        policy, ok = at(hi)
        if ok:
            best = (policy, hi)
            break
        lo, hi = hi, hi * 10.0
    if best is None:
        return None
    while lo == 0.0 and hi > 1e-6 * scale:  # feasible at the first try: how far down
        policy, ok = at(hi / 10.0)
        if ok:
            hi, best = hi / 10.0, (policy, hi / 10.0)
        else:
            lo = hi / 10.0
    while lo > 0.0 and n < iterations and hi / lo > 1.0 + 1e-3:
        mid = float(np.sqrt(lo * hi))
        policy, ok = at(mid)
        if ok:
            hi, best = mid, (policy, mid)
        else:
            lo = mid
    return BoundedPlan(best[0], best[1], n)
