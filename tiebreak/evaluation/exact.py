"""Exact return distributions of tabular policies (no sampling).

Probability mass is propagated over (state, accumulated return) pairs through the horizon. A
step moves the mass of every live source state ``s`` along each action ``a`` and successor
``s'`` and shifts it by that transition's discounted reward (``r(s')`` paid on arrival, or
``r(s, a, s')``)::

    M_{t+1}[s', k + gamma^t r(s, a, s') / step] += pi_t(a|s) P(s'|s,a) M_t[s, k]

over the model's successor lists (a handful per ``(s, a)``), in one compiled pass per step.
Mass that reached a terminal state stops (it is moved to a "done" row, as the episode ended).
The return axis is a lattice with step ``resolution``: when every discounted reward
``gamma^t r(s)`` is an integer multiple of it the result is exact (``exact=True``; the default
grid task with ``gamma = 1`` has rewards in multiples of 0.1); otherwise each shift is split
linearly between the two neighbouring lattice points (mean-preserving), with ``bins`` points;
undiscounted rewards off every decimal lattice (a step cost of 3/70) are rounded to a lattice
of 1e-9 of the largest reward instead (a return within ``H`` half-steps of the exact one).
Only the lattice points some partial sum occupies are held (a column per occupied point, not
one per point of the reachable range): CliffWalking's running totals span 10,000 points at
step 1 but occupy about a hundred, so a policy's distribution costs milliseconds, not seconds.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np

from tiebreak.mdp import TabularMDP


@dataclass(frozen=True)
class ReturnDistribution:
    values: np.ndarray
    """``[K]`` support points (ascending)."""
    probs: np.ndarray
    """``[K]`` probabilities (sum to 1)."""
    exact: bool
    """True when no lattice rounding was needed."""

    def mean(self) -> float:
        return float(self.values @ self.probs)

    def cdf(self, x: np.ndarray) -> np.ndarray:
        return np.cumsum(self.probs)[np.searchsorted(self.values, x, side="right") - 1] * (
            np.asarray(x) >= self.values[0])

    def quantile(self, q: float) -> float:
        """Smallest support value ``v`` with ``F(v) >= q`` (the ``inverted_cdf`` rule)."""
        c = np.cumsum(self.probs)
        return float(self.values[min(np.searchsorted(c, q - 1e-12), len(c) - 1)])

    def support_max(self, eps: float = 1e-12) -> float:
        return float(self.values[self.probs > eps].max())


def _lattice(values: np.ndarray, tol: float = 1e-9) -> float | None:
    """Largest step (among 1, 0.5, 0.1, 0.05, ..., 0.001, then the greatest common divisor in
    units of 1e-4 to 1e-6) of which every value is a multiple; None if there is none."""
    v = np.abs(values[np.abs(values) > tol])
    if v.size == 0:
        return 1.0
    for step in (1.0, 0.5, 0.25, 0.1, 0.05, 0.02, 0.01, 0.005, 0.001):
        if np.all(np.abs(v / step - np.round(v / step)) < 1e-6):
            return step
    for digits in (4, 5, 6):  # e.g. a generated 40x40 map's step cost 3/80 = 0.0375
        n = v * 10.0**digits
        if np.all(np.abs(n - np.round(n)) < 1e-6) and n.max() < 2.0**53:
            return float(np.gcd.reduce(np.round(n).astype(np.int64))) / 10.0**digits
    return None


def lattice_step(values: np.ndarray) -> float | None:
    """The lattice step of rewards ``values`` (as :func:`return_distribution` finds it for
    undiscounted returns); None where they lie on none."""
    return _lattice(np.unique(np.asarray(values, float)))


def return_distribution(mdp: TabularMDP, policy: np.ndarray, rewards: np.ndarray | None = None,
                        gamma: float = 1.0, bins: int = 4001) -> ReturnDistribution:
    """Distribution of ``sum_{t<H} gamma^t r(s_t, a_t, s_{t+1})`` under a ``[S, A]``/
    ``[H, S, A]`` policy (``rewards``: ``[S]`` on arrival or ``[S, A, S]``; default the
    model's)."""
    r = mdp.rewards if rewards is None else np.asarray(rewards, float)
    H = mdp.horizon
    disc = gamma ** np.arange(H)
    nxt, cum = mdp.successors()
    prob = np.diff(cum, axis=-1, prepend=0.0)  # [S, A, K] (padded successors: 0)
    paid = mdp.successor_rewards(r)
    values = np.unique(paid[prob > 0])
    step = _lattice(np.concatenate([values * d for d in disc])) if gamma == 1.0 or np.all(
        np.abs(values) < 1e-12) else None
    exact = step is not None
    rounded = not exact and gamma == 1.0
    if rounded:  # rewards off every decimal lattice: a fine one, each shift rounded to it
        step = 1e-9 * max(1.0, float(np.abs(values).max()))  # (a return within H step / 2)
    elif not exact:  # discounted: the range sets the interpolating lattice's step
        lo, hi = _return_range(mdp, r, disc)
        step = (hi - lo) / (int(bins) - 3) if hi > lo else 1.0
    ks = np.zeros(1, np.int64)  # occupied lattice points (return / step), ascending
    M = mdp.start.astype(float)[:, None]  # [S, len(ks)] mass per state and occupied point
    absorbing = mdp.terminal
    ended_k, ended_p = [ks], [M[absorbing].sum(0)]  # episodes that start in a terminal state
    M[absorbing] = 0.0
    for t in range(H):
        pi_t = policy if policy.ndim == 2 else policy[min(t, len(policy) - 1)]
        shift = paid * (disc[t] / step)
        M, ks = _step(M, ks, np.asarray(pi_t, float), nxt, prob,
                      np.rint(shift) if rounded else shift)
        ended_k.append(ks)
        ended_p.append(M[absorbing].sum(0))
        M[absorbing] = 0.0
        held = M.any(0)  # points whose mass has all ended (or none arrived at): dropped
        if not held.all():
            M, ks = M[:, held], ks[held]
    points, at = np.unique(np.concatenate([*ended_k, ks]), return_inverse=True)
    probs = np.bincount(at, weights=np.concatenate([*ended_p, M.sum(0)]))
    keep = probs > 1e-15
    return ReturnDistribution(points[keep] * step, probs[keep] / probs.sum(), exact)


def _step(M: np.ndarray, ks: np.ndarray, pi: np.ndarray, nxt: np.ndarray, prob: np.ndarray,
          shift: np.ndarray, compiled: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """One step of the propagation: the mass ``M [S, len(ks)]`` of live states moved along
    every ``(a, s')`` with ``pi[s, a] P(s'|s, a) > 0`` and shifted by ``shift [S, A, K]``
    lattice steps (split between the two neighbouring points where fractional), on the union
    of the points it lands on: ``(M' [S, len(points)], points)``. ``compiled=False``: the
    numpy reference of the kernel."""
    S = len(M)
    live = np.flatnonzero(M.any(1))
    k0 = np.floor(shift + 1e-9).astype(np.int64)
    frac = shift - k0
    frac[np.abs(frac) < 1e-9] = 0.0
    used = (pi[live][:, :, None] > 0) & (prob[live] > 0)  # [live, A, K]
    offsets = np.unique(np.concatenate([k0[live][used],
                                        k0[live][used & (frac[live] > 0)] + 1]))
    if not offsets.size:  # every episode has ended
        return np.zeros((S, 0)), ks[:0]
    points = np.unique((ks[None, :] + offsets[:, None]).ravel())
    pos = np.searchsorted(points, ks[None, :] + offsets[:, None])  # [offsets, len(ks)]
    out = np.zeros((S, len(points)))
    if compiled:
        _push(M, live, pi, nxt, prob, k0, frac, offsets, pos, out)
        return out, points
    src, a, k = np.nonzero(used)  # (the reference: one scatter over every move)
    src = live[src]
    for side, w in ((0, 1.0 - frac[src, a, k]), (1, frac[src, a, k])):
        c = pi[src, a] * prob[src, a, k] * w
        m = c != 0
        row = np.searchsorted(offsets, k0[src, a, k][m] + side)
        idx = nxt[src, a, k][m, None] * len(points) + pos[row]
        out += np.bincount(idx.ravel(), weights=(c[m, None] * M[src[m]]).ravel(),
                           minlength=out.size).reshape(out.shape)
    return out, points



@numba.njit(cache=True, nogil=True)
def _push(M, live, pi, nxt, prob, k0, frac, offsets, pos, out):
    """``out[s', pos[o, j]] += pi[s, a] P(s'|s, a) w M[s, j]`` for every live ``s``,
    action, successor and neighbour ``(o, w)`` in ``{(k0, 1 - frac), (k0 + 1, frac)}``
    (``pos[o]``: where ``ks + offsets[o]`` lies among the new points)."""
    A, K = nxt.shape[1], nxt.shape[2]
    Kc = M.shape[1]
    if Kc == 0:
        return
    for i in range(live.shape[0]):
        s = live[i]
        for a in range(A):
            pa = pi[s, a]
            if pa == 0.0:
                continue
            for k in range(K):
                q = pa * prob[s, a, k]
                if q == 0.0:
                    continue
                s2 = nxt[s, a, k]
                f = frac[s, a, k]
                for side in range(2):
                    c = q * (1.0 - f if side == 0 else f)
                    if c == 0.0:
                        continue
                    at = pos[np.searchsorted(offsets, k0[s, a, k] + side)]
                    dest, mass = out[s2], M[s]
                    if at[Kc - 1] - at[0] == Kc - 1:  # contiguous points: a plain axpy
                        b = at[0]
                        for j in range(Kc):
                            dest[b + j] += c * mass[j]
                    else:
                        for j in range(Kc):
                            dest[at[j]] += c * mass[j]


def _return_range(mdp: TabularMDP, r: np.ndarray, disc: np.ndarray) -> tuple[float, float]:
    """Smallest and largest *running* total any path can reach (forward max-plus / min-plus
    over reachable transitions): the lattice must hold every partial sum, not only the final
    returns, or mass would be clipped mid-episode."""
    nxt, _ = mdp.successors()
    rk = mdp.successor_rewards(r)
    hi = np.where(mdp.start > 0, 0.0, -np.inf)
    lo = np.where(mdp.start > 0, 0.0, np.inf)
    top, bottom = 0.0, 0.0
    for t in range(mdp.horizon):
        hi, lo = _step_range(mdp, hi, lo, float(disc[t]), nxt, rk)
        if np.isfinite(hi).any():
            top = max(top, float(hi[np.isfinite(hi)].max()))
            bottom = min(bottom, float(lo[np.isfinite(lo)].min()))
    return bottom, top


def _step_range(mdp: TabularMDP, hi: np.ndarray, lo: np.ndarray, scale: float,
                nxt: np.ndarray, rk: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """One step of max-plus / min-plus over the sparse successors of live states."""
    live = ~mdp.terminal
    src = np.broadcast_to(live[:, None, None], nxt.shape) & np.isfinite(hi)[:, None, None]
    to = nxt[src]
    hi_n = np.full(mdp.n_states, -np.inf)
    lo_n = np.full(mdp.n_states, np.inf)
    np.maximum.at(hi_n, to, (hi[:, None, None] + scale * rk)[src])
    np.minimum.at(lo_n, to, (lo[:, None, None] + scale * rk)[src])
    return hi_n, lo_n


def final_return_range(mdp: TabularMDP, gamma: float = 1.0) -> tuple[float, float]:
    """Smallest and largest *final* return over every path of the model (horizon included),
    over the sparse successor lists (cost ``H x S x A x successors``)."""
    nxt, _ = mdp.successors()
    rk = mdp.successor_rewards()
    hi = np.where(mdp.start > 0, 0.0, -np.inf)
    lo = np.where(mdp.start > 0, 0.0, np.inf)
    top, bottom = -np.inf, np.inf
    for t in range(mdp.horizon):
        hi, lo = _step_range(mdp, hi, lo, gamma**t, nxt, rk)
        ended = mdp.terminal & np.isfinite(hi)  # arrived in a terminal state: the episode ends
        if ended.any():
            top, bottom = max(top, float(hi[ended].max())), min(bottom, float(lo[ended].min()))
        hi, lo = np.where(mdp.terminal, -np.inf, hi), np.where(mdp.terminal, np.inf, lo)
    alive = np.isfinite(hi)  # episodes cut by the horizon
    if alive.any():
        top, bottom = max(top, float(hi[alive].max())), min(bottom, float(lo[alive].min()))
    return bottom, top


def wasserstein1(samples: np.ndarray, dist: ReturnDistribution) -> float:
    """W1 between the empirical distribution of ``samples`` and ``dist``: ∫ |F_n - F| dx."""
    x = np.sort(np.concatenate([samples, dist.values]))
    grid = np.unique(x)
    f_n = np.searchsorted(np.sort(samples), grid, side="right") / len(samples)
    f = np.cumsum(dist.probs)[np.clip(np.searchsorted(dist.values, grid, side="right") - 1,
                                      0, None)] * (grid >= dist.values[0])
    return float(np.sum(np.abs(f_n - f)[:-1] * np.diff(grid)))
