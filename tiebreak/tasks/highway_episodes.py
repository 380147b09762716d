"""Seeded episodes of highway policies, in parallel over worker processes (the highway task's
rollout engine; it sits above the envs, learners, demos and irl whose policies it runs).

Policies travel to workers as small picklable *specs* (plain dicts) and are built there:

* ``{"kind": "planner", "reward": {"kind": "true"} | {"kind": "linear", "theta": [...],
  "absorbing": a (optional: reward per step after a crash)}
  | {"kind": "network", "weights": {...}, "inputs": "raw" | "kinematics" (optional: of the
  raw observables or the Kinematics observation, not the features), "true": w, "lane_change": w (optional)},
  "depth": 5, "samples": 2, "resample_top": 2, "prune": [-60, 100], "gamma": 1}`` — lookahead on
  simulator copies (every key required: the values live in ``conf/learner/planner.yaml``);
* ``{"kind": "scripted", "params": {...}}`` — a :class:`~tiebreak.demos.drivers.ScriptedDriver`;
* ``{"kind": "dqn", "path": "model.zip"}`` — a Stable-Baselines3 DQN (trusted files only: SB3
  zips contain pickles; tiebreak loads them only from its own artifact store);
* ``{"kind": "random"}``.

A planner spec with ``"ties": {"epsilon": e}`` is the tie-break planner
(:class:`~tiebreak.learners.planner.TieBreakPlanner`): its ``reward`` only chooses among the
first actions within ``e`` of the best true-reward lookahead score.

A planner spec with ``"rationality": beta`` samples ``a ∝ exp(beta * score(a))`` instead of
the best action (a Boltzmann-rational, soft-optimal driver).

Any spec may add ``"epsilon"``: with that probability the action is uniform; the log-probability
of every episode's actions under this ε-soft policy is recorded (``logq``), which is what the
sample-based IRL needs for importance weights.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numpy as np

from tiebreak.trajectories import Episodes

N_ACTIONS = 5
LANE_CHANGES = (0, 2)  # LANE_LEFT, LANE_RIGHT of DiscreteMetaAction


class _Policy:
    def __init__(self, spec: Mapping[str, Any], env_cfg: Mapping[str, Any]):
        self.spec, self.kind = dict(spec), spec["kind"]
        self.epsilon = float(spec.get("epsilon", 0.0))
        self.rng = np.random.default_rng(0)
        if self.kind == "planner":
            from tiebreak.learners.planner import LookaheadPlanner

            bonus = leaf_bonus(spec["reward"], env_cfg)
            kw = {"depth": int(spec["depth"]), "gamma": float(spec["gamma"]),
                  "prune": tuple(spec["prune"]), "samples": int(spec["samples"]),
                  "leaf_horizon": float(spec.get("leaf_horizon", 10.0)),
                  "resample_top": int(spec["resample_top"])}
            if "ties" in spec:  # relearn=ties: the user's reward breaks true-reward ties
                from tiebreak.envs.highway import resolve_config
                from tiebreak.learners.planner import TieBreakPlanner

                self.impl = TieBreakPlanner(
                    reward_fn({"kind": "true"}, env_cfg), reward_fn(spec["reward"], env_cfg),
                    float(spec["ties"]["epsilon"]),
                    true_bonus=float(resolve_config(env_cfg)["reward"]["completion"]),
                    user_bonus=leaf_bonus(spec["reward"], env_cfg), **kw)
            else:
                self.impl = LookaheadPlanner(reward_fn(spec["reward"], env_cfg),
                                             leaf_bonus=bonus, **kw)
        elif self.kind == "scripted":
            from tiebreak.demos.drivers import DriverParams, ScriptedDriver

            params = DriverParams.from_config(spec.get("params", {}))
            self.look = crash_lookahead(params.lookahead, params.lookahead_samples) if (
                params.lookahead > 0) else None
            self.impl = ScriptedDriver(params, None if self.look is None else (
                lambda env: -self.look.scores(env)))
        elif self.kind == "dqn":
            import torch
            from stable_baselines3 import DQN

            torch.set_num_threads(1)
            self.impl = DQN.load(spec["path"], device="cpu")
        elif self.kind != "random":
            raise ValueError(f"unknown policy kind {self.kind!r}")

    def reset(self, seed: int) -> None:
        self.rng = np.random.default_rng([seed, 7])
        if self.kind == "planner":
            self.impl.reseed(seed + 1)
        elif self.kind == "scripted":
            self.impl.reset(seed)
            if self.look is not None:
                self.look.reseed(seed + 2)

    def act(self, env: Any, obs: np.ndarray) -> tuple[int, float]:
        """(action, log-probability of it under this ε-soft policy)."""
        if self.kind == "random":
            return int(self.rng.integers(N_ACTIONS)), -np.log(N_ACTIONS)
        probs = self._probs(env, obs)  # the base policy's action distribution
        if self.epsilon > 0 and self.rng.random() < self.epsilon:
            a = int(self.rng.integers(N_ACTIONS))
        else:
            a = int(self.rng.choice(N_ACTIONS, p=probs)) if probs.max() < 1 else int(
                probs.argmax())
        return a, float(np.log(self.epsilon / N_ACTIONS + (1 - self.epsilon) * probs[a]))

    def _probs(self, env: Any, obs: np.ndarray) -> np.ndarray:
        if self.kind == "planner" and "rationality" in self.spec:
            # Boltzmann-rational over the lookahead scores (a soft-optimal driver)
            scores = self.impl.scores(env)
            ok = np.isfinite(scores)
            z = np.where(ok, float(self.spec["rationality"]) * np.where(ok, scores, 0.0), -np.inf)
            p = np.exp(z - z[ok].max())
            return p / p.sum()
        if self.kind == "dqn":
            a = int(self.impl.predict(obs, deterministic=True)[0])
        else:
            a = int(self.impl.act(env))
        return np.eye(N_ACTIONS)[a]


def crash_lookahead(depth: int, samples: int) -> Any:
    """A lookahead planner whose score of an action is minus the probability (over ``samples``
    noise samples) that the ego vehicle crashes within ``depth`` decisions after it: a
    scripted driver's look ahead before it acts."""
    from tiebreak.envs.lookahead_kernel import R_CRASHED
    from tiebreak.learners.planner import LookaheadPlanner

    def crash(sim: Any, action: int) -> float:
        return -float(sim.vehicle.crashed)

    crash.batch = lambda raw, actions: -raw[..., R_CRASHED]  # type: ignore[attr-defined]
    return LookaheadPlanner(crash, depth=depth, samples=samples, prune=(-60.0, 100.0))


def leaf_bonus(spec: Mapping[str, Any], env_cfg: Mapping[str, Any]) -> float:
    """What surviving the lookahead earns under reward ``spec``: the completion bonus of the
    true reward, scaled by its weight in a linear reward that includes it (``"true"``)."""
    from tiebreak.envs.highway import resolve_config

    weight = 1.0 if spec["kind"] == "true" else float(spec.get("true", 0.0))
    return weight * float(resolve_config(env_cfg)["reward"]["completion"]) if weight else 0.0


def reward_fn(spec: Mapping[str, Any], env_cfg: Mapping[str, Any]) -> Callable[[Any, int], float]:
    """The planner's objective: the true reward, or a linear reward ``theta · phi(s)`` (plus,
    optionally, ``lane_change`` times the lane-change indicator of the action and ``true``
    times the true reward, whose completion bonus :func:`leaf_bonus` scales alike), or a
    network of the features. Each has a ``batch(raw, actions)`` form over the raw observables of
    :mod:`tiebreak.envs.lookahead_kernel`, so the planner can score all its copies at once."""
    from tiebreak.envs.highway import (
        REWARD_TERMS,
        features,
        features_batch,
        resolve_config,
        true_reward_terms,
        true_terms_batch,
    )

    cfg = resolve_config(env_cfg)
    if spec["kind"] == "true":
        w = cfg["reward"]
        weights = [float(w[k]) for k in REWARD_TERMS]

        def true(env: Any, action: int) -> float:
            raw = true_reward_terms(env, action, False, w)
            return float(sum(w[k] * raw[k] for k in REWARD_TERMS))

        def true_batch(raw: np.ndarray, actions: np.ndarray) -> np.ndarray:
            terms = true_terms_batch(raw, actions, w)
            total = np.zeros(terms.shape[:-1])
            for k, wk in enumerate(weights):  # the scalar sum's order
                total = total + wk * terms[..., k]
            return total

        true.batch = true_batch
        return true
    if spec["kind"] == "network":
        return _network(spec, env_cfg)
    theta = np.asarray(spec["theta"], float)
    linear = _with_terms(spec, env_cfg, lambda env: float(theta @ features(env, cfg["features"])),
                         lambda raw: features_batch(raw, cfg["features"]) @ theta)
    if "absorbing" in spec:  # the planner scores the steps after a crash with this reward
        linear.absorbing = float(spec["absorbing"])
    return linear


def _with_terms(spec: Mapping[str, Any], env_cfg: Mapping[str, Any],
                base: Callable[[Any], float], base_batch: Callable[[np.ndarray], np.ndarray]
                ) -> Callable[[Any, int], float]:
    """A learned reward of the state (``base``, and ``base_batch`` of the raw observables) plus
    the spec's ``lane_change`` times the lane-change indicator of the action and ``true`` times
    the true reward: the terms the choice models fit beside their features or network."""
    w_true, w_lane = float(spec.get("true", 0.0)), float(spec.get("lane_change", 0.0))
    true = reward_fn({"kind": "true"}, env_cfg) if w_true else None

    def reward(env: Any, action: int) -> float:
        r = base(env)
        if w_lane:
            r += w_lane * float(action in LANE_CHANGES)
        return r + (w_true * true(env, action) if true is not None else 0.0)

    def reward_batch(raw: np.ndarray, actions: np.ndarray) -> np.ndarray:
        r = base_batch(raw)
        if w_lane:
            r = r + w_lane * np.isin(actions, LANE_CHANGES)
        return r + (w_true * true.batch(raw, actions) if true is not None else 0.0)

    reward.batch = reward_batch
    return reward


def _network(spec: Mapping[str, Any], env_cfg: Mapping[str, Any]) -> Callable[[Any, int], float]:
    """A network reward: a small MLP of the features φ (deep MaxEnt IRL) or, with ``"inputs":
    "raw"`` or ``"kinematics"`` (``irl=deep_choice``), of the raw observables or the
    ``Kinematics`` observation (:func:`~tiebreak.envs.highway.observation_inputs`), plus ``true`` times the true reward
    and ``lane_change`` times the lane-change indicator where the spec has them."""
    from tiebreak.envs.highway import (
        features,
        features_batch,
        observation_inputs,
        raw_observables,
        resolve_config,
    )
    from tiebreak.irl.sampled import mlp_reward

    fp = resolve_config(env_cfg)["features"]
    weights = {k: np.asarray(v, float) for k, v in spec["weights"].items()}
    kind = spec.get("inputs", "features")
    if kind != "features":  # irl=deep_choice: raw or kinematics observables
        def inputs(env: Any) -> np.ndarray:
            return observation_inputs(raw_observables(env), fp, kind)

        def inputs_batch(raw: np.ndarray) -> np.ndarray:
            return observation_inputs(raw, fp, kind)
    else:
        def inputs(env: Any) -> np.ndarray:
            return features(env, fp)

        def inputs_batch(raw: np.ndarray) -> np.ndarray:
            return features_batch(raw, fp)

    def network_batch(raw: np.ndarray) -> np.ndarray:
        x = inputs_batch(raw)
        return mlp_reward(weights, x.reshape(-1, x.shape[-1])).reshape(x.shape[:-1])

    def network(env: Any) -> float:
        return float(mlp_reward(weights, inputs(env)[None, :])[0])

    return _with_terms(spec, env_cfg, network, network_batch)


def run_episodes(env_cfg: Mapping[str, Any], spec: Mapping[str, Any], seeds: Sequence[int],
                 progress: Callable[[int], None] | None = None) -> Episodes:
    """Run one episode per seed in this process."""
    from tiebreak.envs.highway import REWARD_TERMS, make_highway_env
    from tiebreak.envs.lookahead_kernel import N_RAW

    env = make_highway_env(env_cfg)
    T = int(env.unwrapped.config["duration"] * env.unwrapped.config["policy_frequency"])
    policy = _Policy(spec, env_cfg)
    N, K = len(seeds), len(REWARD_TERMS)
    F = None
    out: dict[str, Any] = {}
    for i, seed in enumerate(seeds):
        obs, info = env.reset(seed=int(seed))
        policy.reset(int(seed))
        if F is None:
            F = len(info["features"])
            out = {"actions": np.full((N, T), -1, np.int64), "features": np.zeros((N, T + 1, F)),
                   "rewards": np.zeros((N, T)), "terms": np.zeros((N, T, K)),
                   "lengths": np.zeros(N, np.int64), "collided": np.zeros(N, bool),
                   "logq": np.zeros(N), "seeds": np.asarray(seeds, np.int64),
                   "kinematics": np.full((N, T, 2), np.nan),
                   "raw": np.full((N, T, N_RAW), np.nan)}  # after each step
        out["features"][i, 0] = info["features"]
        for t in range(T):
            a, logp = policy.act(env, obs)
            obs, r, terminated, truncated, info = env.step(a)
            out["actions"][i, t], out["rewards"][i, t] = a, r
            out["terms"][i, t] = [info["true_rewards"][k] for k in REWARD_TERMS]
            out["features"][i, t + 1] = info["features"]
            out["kinematics"][i, t] = info["kinematics"]
            out["raw"][i, t] = info["raw"]
            out["logq"][i] += logp
            out["lengths"][i] = t + 1
            if terminated or truncated:
                out["collided"][i] = bool(info["collision"])
                break
        if progress is not None:
            progress(i)
    env.close()
    return Episodes(out["actions"], out["rewards"], out["lengths"], out["collided"],
                    features=out["features"],
                    extras={"terms": out["terms"], "logq": out["logq"], "seeds": out["seeds"],
                            "kinematics": out["kinematics"], "raw": out["raw"]})


def _worker(args: tuple) -> Episodes:
    env_cfg, spec, seeds = args
    return run_episodes(env_cfg, spec, seeds)


def run_parallel(env_cfg: Mapping[str, Any], spec: Mapping[str, Any], seeds: Sequence[int],
                 runner: Mapping[str, Any] | None = None,
                 progress: Callable[[int], None] | None = None) -> Episodes:
    """:func:`run_episodes` over chunks of ``runner.chunk`` seeds on the configured runner
    (:mod:`tiebreak.runners`: a local process pool or Ray); episodes in seed order."""
    from tiebreak.runners import chunk_size, run_chunks

    seeds = list(seeds)
    chunk = chunk_size(runner)
    if len(seeds) <= chunk and (runner or {}).get("name", "local") == "local":
        return run_episodes(env_cfg, spec, seeds, progress)  # no pool for one chunk
    parts = [seeds[i:i + chunk] for i in range(0, len(seeds), chunk)]
    done = [0]

    def advance(batch: Episodes) -> None:
        done[0] += len(batch)
        if progress is not None:
            progress(done[0] - 1)

    batches = run_chunks(_worker, [(dict(env_cfg), dict(spec), p) for p in parts], runner,
                         advance)
    return Episodes.concat(batches)


def choice_columns() -> tuple[str, ...]:
    """The columns of :func:`candidate_features`: the true reward, the features φ, the
    lane-change indicator."""
    from tiebreak.envs.highway import FEATURE_NAMES

    return ("true", *FEATURE_NAMES, "lane_change")


DEEP_CHOICE_COLUMNS = ("true", "lane_change")
"""The linear columns of the network choice model (``irl=deep_choice``), beside its network."""


def _choice_fns(env_cfg: Mapping[str, Any], columns: Sequence[str] | None = None
                ) -> tuple[list[Any], list[float]]:
    """One reward per :func:`choice_columns` entry (or per entry of ``columns``, a subset) and
    the leaf bonus of each."""
    from tiebreak.envs.highway import FEATURE_NAMES

    F = len(FEATURE_NAMES)
    specs = {"true": {"kind": "true"},
             **{n: {"kind": "linear", "theta": np.eye(F)[k].tolist()}
                for k, n in enumerate(FEATURE_NAMES)},
             "lane_change": {"kind": "linear", "theta": [0.0] * F, "lane_change": 1.0}}
    chosen = [specs[c] for c in (columns or choice_columns())]
    return [reward_fn(s, env_cfg) for s in chosen], [leaf_bonus(s, env_cfg) for s in chosen]


class ReplayError(ValueError):
    """A recorded episode that the simulator, reset to its seed and fed its actions, does not
    reproduce."""


class NotCompiled(ValueError):
    """A replayed state that the compiled lookahead does not model (``steps=True`` needs it)."""


def candidate_features(env_cfg: Mapping[str, Any], planner: Mapping[str, Any],
                       seeds: Sequence[int], actions: np.ndarray, lengths: np.ndarray,
                       recorded: np.ndarray | None = None, steps: bool = False
                       ) -> dict[str, np.ndarray]:
    """Replay each episode (reset seed, its actions) and, at every decision, the planner's
    lookahead return of every candidate first action under each reward of
    :func:`choice_columns` (:meth:`~tiebreak.learners.planner.LookaheadPlanner.candidate_returns`,
    the planner seeded as the user planner of that seed is). Returns ``phi`` ``[N, T, A, K]``
    (NaN: a no-op candidate or past the episode's end) and ``chosen`` ``[N, T]`` (a no-op
    lane change, which keeps the lane, counts as IDLE; -1 past the end).

    ``recorded``: the episodes' ``[N, T+1, F]`` features; a replay that leaves them, or ends
    before the episode did, raises :class:`ReplayError` (another env config, or an episode that
    is not this simulator's).

    ``steps`` (``irl=deep_choice``): ``phi`` holds the :data:`DEEP_CHOICE_COLUMNS` only, and
    ``raw`` ``[N, T, A, samples, depth + 1, N_RAW]`` and ``weight`` (the same without the last
    axis) every candidate's lookahead steps
    (:meth:`~tiebreak.learners.planner.LookaheadPlanner.candidate_steps`)."""
    from tiebreak.envs.highway import make_highway_env
    from tiebreak.envs.lookahead_kernel import N_RAW
    from tiebreak.learners.planner import IDLE, LookaheadPlanner

    fns, bonuses = _choice_fns(env_cfg, DEEP_CHOICE_COLUMNS if steps else None)
    env = make_highway_env(env_cfg)
    T = int(env.unwrapped.config["duration"] * env.unwrapped.config["policy_frequency"])
    impl = LookaheadPlanner(fns[0], depth=int(planner["depth"]), gamma=float(planner["gamma"]),
                            prune=tuple(planner["prune"]), samples=int(planner["samples"]),
                            leaf_horizon=float(planner.get("leaf_horizon", 10.0)))
    N, S, D = len(seeds), impl.samples, impl.depth + 1
    phi = np.full((N, T, N_ACTIONS, len(fns)), np.nan)
    chosen = np.full((N, T), -1, np.int64)
    raw = np.full((N, T, N_ACTIONS, S, D, N_RAW), np.nan) if steps else None
    weight = np.full((N, T, N_ACTIONS, S, D), np.nan) if steps else None
    for i, seed in enumerate(seeds):
        _obs, info = env.reset(seed=int(seed))
        impl.reseed(int(seed) + 1)  # a seeded noise stream per episode: reproducible
        L = int(lengths[i])
        for t in range(L + 1):
            if recorded is not None and not np.allclose(info["features"], recorded[i, t],
                                                        atol=1e-6):
                raise ReplayError(f"episode {i} (seed {int(seed)}) does not replay: its "
                                  f"features differ at step {t}")
            if t == L:
                break
            if steps:
                got = impl.candidate_steps(env, fns, bonuses)
                if got is None:
                    raise NotCompiled(f"episode {i} (seed {int(seed)}) reaches a state at "
                                      f"step {t}")
                phi[i, t], raw[i, t], weight[i, t] = got["phi"], got["raw"], got["weight"]
            else:
                phi[i, t] = impl.candidate_returns(env, fns, bonuses)
            a = int(actions[i, t])
            chosen[i, t] = IDLE if a in impl._no_ops(env) else a
            _obs, _r, terminated, truncated, info = env.step(a)
            if (terminated or truncated) and t + 1 < L:
                raise ReplayError(f"episode {i} (seed {int(seed)}) does not replay: it ends "
                                  f"after {t + 1} of its {L} steps")
    env.close()
    return {"phi": phi, "chosen": chosen, **({"raw": raw, "weight": weight} if steps else {})}


def _candidates_worker(args: tuple) -> dict[str, np.ndarray]:
    return candidate_features(*args)


def candidate_features_parallel(env_cfg: Mapping[str, Any], planner: Mapping[str, Any],
                                seeds: Sequence[int], actions: np.ndarray, lengths: np.ndarray,
                                recorded: np.ndarray | None = None,
                                runner: Mapping[str, Any] | None = None, steps: bool = False
                                ) -> dict[str, np.ndarray]:
    """:func:`candidate_features` over chunks of episodes on the configured runner."""
    from tiebreak.runners import chunk_size, run_chunks

    seeds = [int(s) for s in seeds]
    chunk = chunk_size(runner)
    if len(seeds) <= chunk and (runner or {}).get("name", "local") == "local":
        return candidate_features(env_cfg, planner, seeds, actions, lengths, recorded, steps)
    cut = range(0, len(seeds), chunk)
    parts = run_chunks(_candidates_worker, [
        (dict(env_cfg), dict(planner), seeds[i:i + chunk], actions[i:i + chunk],
         lengths[i:i + chunk], None if recorded is None else recorded[i:i + chunk], steps)
        for i in cut], runner)
    return {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
