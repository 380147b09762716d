"""Lookahead planning on copies of the simulator (highway-env).

For each first action ``a``: copy the env, simulate ``a`` and then ``depth`` decisions of a
fixed continuation action (IDLE by default), and score the copy's rewards
``sum_j gamma^j r_j`` with the episode cut at a crash. A branch that survives the lookahead
adds a leaf value, ``min(remaining decisions, leaf_horizon) * r_last + leaf_bonus`` (the last
reward rate held for the rest of the episode, plus e.g. the completion bonus), so that a crash
forfeits the rest of the episode instead of costing the same as reaching the lookahead's end.
The best-scoring first action is taken.
This is a one-step policy improvement over the continuation policy (Bertsekas' rollout
algorithm), exact in the simulator up to the sampled noise.

Two details matter:

* the copy's random generator is re-seeded from the planner's own generator, so the planner
  never sees the real episode's future noise (a deep copy would be clairvoyant);
* vehicles far from the ego vehicle are dropped from the copy (they cannot interact within the
  lookahead), which halves the cost of a simulated step.

Where :mod:`tiebreak.envs.lookahead_kernel` models the env exactly (the noisy highway) and every reward
has a ``batch`` form (a function of the raw observables), the copies of one round of samples are
simulated together in one compiled call, with the same seeds, noise and returns as the deep
copies (tests compare them); anything else is simulated on deep copies.
"""

from __future__ import annotations

import copy
from collections.abc import Callable
from typing import Any

import numpy as np

LANE_LEFT, IDLE, LANE_RIGHT = 0, 1, 2
RewardFn = Callable[[Any, int], float]


class LookaheadPlanner:
    """Plans for any reward computed from the simulator state: ``reward_fn(env, action)``."""

    def __init__(self, reward_fn: RewardFn, depth: int = 3, gamma: float = 1.0,
                 continuation: int = IDLE, samples: int = 1, prune: tuple[float, float] = (
                     -80.0, 150.0), seed: int = 0, n_actions: int = 5,
                 leaf_horizon: float = 10.0, leaf_bonus: float = 0.0,
                 resample_top: int = 0, batched: bool = True):
        self.reward_fn, self.depth, self.gamma = reward_fn, int(depth), float(gamma)
        self.leaf_horizon, self.leaf_bonus = float(leaf_horizon), float(leaf_bonus)
        self.continuation, self.samples, self.prune = int(continuation), int(samples), prune
        self.n_actions, self.resample_top = int(n_actions), int(resample_top)
        self.batched = bool(batched)
        self.rng = np.random.default_rng(seed)

    def reseed(self, seed: int) -> None:
        self.rng = np.random.default_rng(seed)

    def _copy(self, env: Any) -> Any:
        base = env.unwrapped
        ego, vehicles, lo, hi = base.vehicle, base.road.vehicles, *self.prune
        x = ego.position[0]
        viewer, base.viewer = getattr(base, "viewer", None), None  # never copy a pygame window
        # copy only the vehicles kept; the road network and the config are never mutated by a
        # simulation step, so the copy shares them
        base.road.vehicles = [v for v in vehicles if v is ego or lo <= v.position[0] - x <= hi]
        net = base.road.network
        memo = {id(o): o for o in (net, base.config, *(lane for to in net.graph.values()
                                                        for ls in to.values() for lane in ls))}
        try:
            sim = copy.deepcopy(base, memo)
        finally:
            base.viewer, base.road.vehicles = viewer, vehicles
        sim.road.np_random = np.random.default_rng(self.rng.integers(2**63))
        sim.render_mode = None
        return sim

    def _simulate(self, sim: Any, action: int) -> None:
        sim.time += 1 / sim.config["policy_frequency"]
        sim._simulate(action)

    def _lookahead(self, env: Any, a: int) -> float:
        """One noise sample of the lookahead return of first action ``a``."""
        sim = self._copy(env)
        total, disc, act, r = 0.0, 1.0, a, 0.0
        for _j in range(self.depth + 1):
            self._simulate(sim, act)
            r = self.reward_fn(sim, act)
            total += disc * r
            if sim.vehicle.crashed:
                return self._absorbed(total, sim, disc * self.gamma, self.reward_fn)
            disc *= self.gamma
            act = self.continuation
        left = (sim.config["duration"] - sim.time) * sim.config["policy_frequency"]
        return total + disc * (min(max(left, 0.0), self.leaf_horizon) * r + (
            self.leaf_bonus if left > 0 else 0.0))

    def _absorbed(self, total: float, sim: Any, disc: float, fn: Any) -> float:
        """``total`` plus the steps after a crash, for a reward that values them (``absorbing``:
        reward per step in the absorbing state, held like a survivor's leaf for at most
        ``leaf_horizon`` decisions); unchanged for any other reward."""
        rate = getattr(fn, "absorbing", None)
        if rate is None:
            return total
        left = (sim.config["duration"] - sim.time) * sim.config["policy_frequency"]
        return total + disc * min(max(left, 0.0), self.leaf_horizon) * rate

    def _batch_returns(self, env: Any, todo: list[int], fns: list[Any],
                       bonuses: list[float]) -> np.ndarray | None:
        """``[len(fns), len(todo)]`` lookahead returns of first actions ``todo`` under each
        reward (one noise sample each, all rewards on the same copies) from one
        :func:`tiebreak.envs.lookahead_kernel.simulate` call; ``None`` where it does not apply."""
        if not self.batched or not all(hasattr(f, "batch") for f in fns):
            return None
        from tiebreak.envs import lookahead_kernel

        state = lookahead_kernel.extract(env, self.prune, self.depth)
        if state is None:
            return None
        D = self.depth + 1
        seeds = [self.rng.integers(2**63) for _ in todo]  # one per copy, as _copy draws them
        m = lookahead_kernel.draws_per_copy(state, D)
        noise = np.stack([np.random.default_rng(s).normal(size=m) for s in seeds])
        raw, done = lookahead_kernel.simulate(state, np.asarray(todo), self.continuation, D, noise)
        actions = np.full((len(todo), D), self.continuation)
        actions[:, 0] = todo
        cfg = env.unwrapped.config
        times, discs, time, disc = np.zeros(D), np.zeros(D + 1), state.time, 1.0
        for j in range(D):  # the copies' clocks and discounts, accumulated as they are
            time += 1 / cfg["policy_frequency"]
            disc *= self.gamma
            times[j], discs[j + 1] = time, disc
        discs[0] = 1.0
        lefts = (cfg["duration"] - times) * cfg["policy_frequency"]  # after each decision
        left = lefts[D - 1]
        survived = (done == D) & (raw[:, D - 1, lookahead_kernel.R_CRASHED] == 0)
        held = np.minimum(np.maximum(lefts[done - 1], 0.0), self.leaf_horizon)  # at a crash
        out = np.zeros((len(fns), len(todo)))
        for q, (fn, bonus) in enumerate(zip(fns, bonuses, strict=True)):
            r = np.asarray(fn.batch(raw, actions), float)
            total = np.zeros(len(todo))
            for j in range(D):  # the scalar loop's order of additions
                total = np.where(j < done, total + discs[j] * r[:, j], total)
            tail = min(max(left, 0.0), self.leaf_horizon) * r[:, D - 1] + (
                bonus if left > 0 else 0.0)
            rate = getattr(fn, "absorbing", None)
            crashed = total if rate is None else total + discs[done] * held * rate
            out[q] = np.where(survived, total + discs[D] * tail, crashed)
        return out

    def _returns(self, env: Any, todo: list[int]) -> np.ndarray:
        """One noise sample of the lookahead return of each first action in ``todo``."""
        batch = self._batch_returns(env, todo, [self.reward_fn], [self.leaf_bonus])
        if batch is not None:
            return batch[0]
        return np.array([self._lookahead(env, a) for a in todo])

    def scores(self, env: Any) -> np.ndarray:
        """``[n_actions]`` mean lookahead return of each first action.

        Every action gets one noise sample; each further sample (up to ``samples``) goes only
        to the ``resample_top`` actions with the best mean so far (a crash in one sample
        removes an action from the top, so the extra samples check the candidates' safety).
        """
        total = np.zeros(self.n_actions)
        count = np.zeros(self.n_actions)
        skip = self._no_ops(env)
        actions = [a for a in range(self.n_actions) if a not in skip]
        for k in range(self.samples):
            if k > 0 and self.resample_top:
                mean = total[actions] / count[actions]
                order = np.argsort(-mean, kind="stable")[: self.resample_top]
                todo = [actions[i] for i in order]
            else:
                todo = actions
            total[todo] += self._returns(env, todo)
            count[todo] += 1
        out = np.full(self.n_actions, -np.inf)  # no-ops: equivalent to IDLE, not simulated
        out[actions] = total[actions] / count[actions]
        return out

    def _lookahead_many(self, env: Any, a: int, fns: list[Any], bonuses: list[float]
                        ) -> np.ndarray:
        """One noise sample of the lookahead return of first action ``a`` under each of
        ``fns`` on one copy (the scalar loop of :meth:`_lookahead`, for several rewards)."""
        sim = self._copy(env)
        total, disc, act = np.zeros(len(fns)), 1.0, a
        r = np.zeros(len(fns))
        for _j in range(self.depth + 1):
            self._simulate(sim, act)
            r = np.array([fn(sim, act) for fn in fns], float)
            total += disc * r
            if sim.vehicle.crashed:
                return np.array([self._absorbed(total[q], sim, disc * self.gamma, fn)
                                 for q, fn in enumerate(fns)])
            disc *= self.gamma
            act = self.continuation
        left = (sim.config["duration"] - sim.time) * sim.config["policy_frequency"]
        return total + disc * (min(max(left, 0.0), self.leaf_horizon) * r + (
            np.asarray(bonuses, float) if left > 0 else 0.0))

    def candidate_returns(self, env: Any, fns: list[Any], bonuses: list[float]) -> np.ndarray:
        """``[n_actions, len(fns)]`` lookahead returns of every first action under each reward,
        the mean of ``samples`` noise samples, every sample on the same copies for all rewards
        (NaN for the no-ops, which the planner never simulates). For rewards linear in a
        feature vector, the planner's score of a reward ``w · f`` is ``w ·`` these columns
        (up to the sampled noise): what a choice model over the planner's candidates fits
        (:mod:`tiebreak.irl.choice`)."""
        skip = self._no_ops(env)
        actions = [a for a in range(self.n_actions) if a not in skip]
        total = np.zeros((len(fns), len(actions)))
        for _k in range(self.samples):
            batch = self._batch_returns(env, actions, fns, bonuses)
            if batch is None:
                batch = np.stack([self._lookahead_many(env, a, fns, bonuses) for a in actions],
                                 axis=1)
            total += batch
        out = np.full((self.n_actions, len(fns)), np.nan)
        out[actions] = (total / self.samples).T
        return out

    def candidate_steps(self, env: Any, fns: list[Any], bonuses: list[float]
                        ) -> dict[str, np.ndarray] | None:
        """:meth:`candidate_returns` of ``fns`` together with, for every candidate and noise
        sample, the raw observables after each lookahead decision (``raw`` ``[n_actions,
        samples, depth + 1, N_RAW]``) and the weight each step's reward has in the return
        (``weight``, same shape without the last axis: the discount, the leaf's held steps on
        the last, 0 after a crash), so that any reward ``r`` of the raw observables scores a
        candidate ``mean_samples sum_steps weight · r(raw)``: what a choice model with a network
        reward fits. NaN for the no-ops; ``None`` where the compiled lookahead does not apply."""
        skip = self._no_ops(env)
        actions = [a for a in range(self.n_actions) if a not in skip]
        D = self.depth + 1
        seen: list[np.ndarray] = []

        def record(raw: np.ndarray, _actions: np.ndarray) -> np.ndarray:
            seen.append(np.array(raw))
            return np.zeros(raw.shape[:2])

        def unit(j: int) -> Any:
            def fn(env: Any, action: int) -> float:  # never called: the batch path applies
                raise NotImplementedError

            fn.batch = lambda raw, _a: np.broadcast_to(np.eye(D)[j], raw.shape[:2])
            return fn

        record_fn = unit(0)
        record_fn.batch = record
        probe = [*fns, record_fn, *(unit(j) for j in range(D))]
        probe_bonuses = [*bonuses, 0.0, *([0.0] * D)]
        total = np.zeros((len(fns), len(actions)))
        raws, weights = [], []
        for _k in range(self.samples):
            seen.clear()
            batch = self._batch_returns(env, actions, probe, probe_bonuses)
            if batch is None:
                return None
            total += batch[:len(fns)]
            raws.append(seen[0])
            weights.append(batch[len(fns) + 1:].T)  # [len(actions), D]
        out = {"phi": np.full((self.n_actions, len(fns)), np.nan),
               "raw": np.full((self.n_actions, self.samples, D, seen[0].shape[-1]), np.nan),
               "weight": np.full((self.n_actions, self.samples, D), np.nan)}
        out["phi"][actions] = (total / self.samples).T
        out["raw"][actions] = np.stack(raws, axis=1)
        out["weight"][actions] = np.stack(weights, axis=1)
        return out

    @staticmethod
    def _no_ops(env: Any) -> list[int]:
        """Lane changes off the edge of the road (highway-env keeps the lane: same as IDLE)."""
        base = env.unwrapped
        ego = base.vehicle
        _from, _to, lane = ego.target_lane_index
        n = len(base.road.network.graph[_from][_to])
        return [a for a, edge in ((LANE_LEFT, lane == 0), (LANE_RIGHT, lane == n - 1)) if edge]

    def act(self, env: Any) -> int:
        s = self.scores(env)
        best = np.flatnonzero(s >= s.max() - 1e-9)
        return int(best[0]) if IDLE not in best else IDLE  # prefer IDLE on ties


class TieBreakPlanner(LookaheadPlanner):
    """The thesis's definition of a preference, enforced on the lookahead planner
    (``relearn=ties`` on simulator tasks): the user's recovered reward chooses among the
    first actions whose *true-reward* lookahead score is within ``epsilon`` of the best.

    Both rewards are scored on the same simulator copies (one noise sample serves both), so the
    planner costs one lookahead per candidate as before. Extra samples go to the
    ``resample_top`` candidates the rule would pick first (the allowed actions by the user's
    score, then the rest by the true score), so the chosen action's safety is checked as the
    plain planner checks its own. The loss bound is per decision and in lookahead units: the
    chosen action's estimated true score is within ``epsilon`` of the best estimate.
    """

    def __init__(self, true_fn: RewardFn, user_fn: RewardFn, epsilon: float,
                 true_bonus: float = 0.0, user_bonus: float = 0.0, **kw: Any):
        super().__init__(true_fn, leaf_bonus=true_bonus, **kw)
        self.user_fn, self.epsilon = user_fn, float(epsilon)
        self.user_bonus = float(user_bonus)

    def _lookahead_pair(self, env: Any, a: int) -> np.ndarray:
        """One noise sample of ``[true, user]`` lookahead returns of first action ``a`` (the
        loop of :meth:`LookaheadPlanner._lookahead` for two rewards; the plain planner keeps
        its own scalar loop, so its decisions stay bit-identical)."""
        sim = self._copy(env)
        total, disc, act = np.zeros(2), 1.0, a
        r = np.zeros(2)
        for _j in range(self.depth + 1):
            self._simulate(sim, act)
            r = np.array([self.reward_fn(sim, act), self.user_fn(sim, act)])
            total += disc * r
            if sim.vehicle.crashed:
                for q, fn in enumerate((self.reward_fn, self.user_fn)):
                    total[q] = self._absorbed(total[q], sim, disc * self.gamma, fn)
                return total
            disc *= self.gamma
            act = self.continuation
        left = (sim.config["duration"] - sim.time) * sim.config["policy_frequency"]
        tail = min(max(left, 0.0), self.leaf_horizon) * r
        if left > 0:  # the completion bonus, as each reward values it
            tail += (self.leaf_bonus, self.user_bonus)
        return total + disc * tail

    def _order(self, true: np.ndarray, user: np.ndarray, actions: list[int]) -> list[int]:
        """Candidates in the rule's order: allowed by the user's score, then the rest by the
        true score (stable, so ties keep the action order)."""
        best = max(true[a] for a in actions)
        allowed = [a for a in actions if true[a] >= best - self.epsilon - 1e-9]
        rest = [a for a in actions if a not in allowed]
        return (sorted(allowed, key=lambda a: -user[a])
                + sorted(rest, key=lambda a: -true[a]))

    def pair_scores(self, env: Any) -> tuple[np.ndarray, np.ndarray, list[int]]:
        """Mean ``(true, user)`` scores of every candidate and the candidates."""
        total = np.zeros((2, self.n_actions))
        count = np.zeros(self.n_actions)
        skip = self._no_ops(env)
        actions = [a for a in range(self.n_actions) if a not in skip]
        for k in range(self.samples):
            if k > 0 and self.resample_top:
                mean = total / np.maximum(count, 1)
                todo = self._order(mean[0], mean[1], actions)[: self.resample_top]
            else:
                todo = actions
            batch = self._batch_returns(env, todo, [self.reward_fn, self.user_fn],
                                        [self.leaf_bonus, self.user_bonus])
            if batch is None:
                batch = np.stack([self._lookahead_pair(env, a) for a in todo], axis=1)
            total[:, todo] += batch
            count[todo] += 1
        mean = total / np.maximum(count, 1)
        return mean[0], mean[1], actions

    def act(self, env: Any) -> int:
        true, user, actions = self.pair_scores(env)
        order = self._order(true, user, actions)
        top = [a for a in order if a in order[:1] or (
            true[a] >= max(true[b] for b in actions) - self.epsilon - 1e-9
            and user[a] >= user[order[0]] - 1e-9)]
        return IDLE if IDLE in top else int(top[0])  # prefer IDLE on ties, as the planner does
