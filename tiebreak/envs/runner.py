"""Seeded episodes of simulator policies (highway-env), in parallel over worker processes.

Policies travel to workers as small picklable *specs* (plain dicts) and are built there:

* ``{"kind": "planner", "reward": {"kind": "true"} | {"kind": "linear", "theta": [...]}
  | {"kind": "network", "weights": {...}},
  "depth": 3, "prune": [-40, 80]}`` — lookahead on simulator copies;
* ``{"kind": "scripted", "params": {...}}`` — a :class:`~tiebreak.demos.drivers.ScriptedDriver`;
* ``{"kind": "dqn", "path": "model.zip"}`` — a Stable-Baselines3 DQN (trusted files only: SB3
  zips contain pickles; tiebreak loads them only from its own artifact store);
* ``{"kind": "random"}``.

A planner spec with ``"rationality": beta`` samples ``a ∝ exp(beta * score(a))`` instead of
the best action (a Boltzmann-rational, soft-optimal driver).

Any spec may add ``"epsilon"``: with that probability the action is uniform; the log-probability
of every episode's actions under this ε-soft policy is recorded (``logq``), which is what the
sample-based IRL needs for importance weights.
"""

from __future__ import annotations

import multiprocessing as mp
import os
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

N_ACTIONS = 5


@dataclass(frozen=True)
class EpisodeBatch:
    """``N`` episodes of at most ``T`` decisions."""

    actions: np.ndarray
    """``[N, T]`` int, -1 after the episode ended."""
    features: np.ndarray
    """``[N, T+1, F]`` φ(s_0..s_T); zeros after the end."""
    rewards: np.ndarray
    """``[N, T]`` true reward per step; 0 after the end."""
    terms: np.ndarray
    """``[N, T, K]`` weighted true-reward terms per step (``REWARD_TERMS`` order)."""
    lengths: np.ndarray
    """``[N]`` decisions taken."""
    collided: np.ndarray
    """``[N]`` bool: the episode ended in a collision."""
    logq: np.ndarray
    """``[N]`` log-probability of the actions under the (ε-soft) policy; -inf-free."""
    seeds: np.ndarray
    """``[N]`` reset seeds."""

    def __len__(self) -> int:
        return len(self.lengths)

    def returns(self, gamma: float = 1.0) -> np.ndarray:
        T = self.rewards.shape[1]
        return (self.rewards * gamma ** np.arange(T)).sum(1)

    def feature_sums(self, gamma: float = 1.0) -> np.ndarray:
        """``[N, F]`` ``sum_{t<len} gamma^t phi(s_{t+1})``."""
        T = self.actions.shape[1]
        w = (np.arange(T)[None, :] < self.lengths[:, None]) * gamma ** np.arange(T)[None, :]
        return np.einsum("nt,ntf->nf", w, self.features[:, 1:])

    def subset(self, keep: np.ndarray) -> EpisodeBatch:
        return EpisodeBatch(*(getattr(self, f)[keep] for f in self.__dataclass_fields__))

    def arrays(self) -> dict[str, np.ndarray]:
        return {f: getattr(self, f) for f in self.__dataclass_fields__}

    @classmethod
    def from_arrays(cls, a: Mapping[str, np.ndarray]) -> EpisodeBatch:
        return cls(**{f: np.asarray(a[f]) for f in cls.__dataclass_fields__})

    @classmethod
    def concat(cls, batches: Sequence[EpisodeBatch]) -> EpisodeBatch:
        return cls(*(np.concatenate([getattr(b, f) for b in batches])
                     for f in cls.__dataclass_fields__))

    def validate(self) -> None:
        if len(self) == 0:
            raise ValueError("the demonstration set is empty")
        if not np.isfinite(self.features).all() or not np.isfinite(self.rewards).all():
            raise ValueError("demonstrations contain NaN/inf features or rewards")
        if np.any(self.lengths < 1) or np.any(self.lengths > self.actions.shape[1]):
            raise ValueError("demonstration lengths out of range (zero-length episode?)")
        step = np.arange(self.actions.shape[1])[None, :] < self.lengths[:, None]
        if np.any((self.actions[step] < 0) | (self.actions[step] >= N_ACTIONS)):
            raise ValueError(f"demonstration actions out of range 0..{N_ACTIONS - 1}")


class _Policy:
    def __init__(self, spec: Mapping[str, Any], env_cfg: Mapping[str, Any]):
        self.spec, self.kind = dict(spec), spec["kind"]
        self.epsilon = float(spec.get("epsilon", 0.0))
        self.rng = np.random.default_rng(0)
        if self.kind == "planner":
            from tiebreak.learners.planner import LookaheadPlanner

            bonus = 0.0
            if spec["reward"]["kind"] == "true":  # surviving earns the completion bonus
                from tiebreak.envs.highway import resolve_config

                bonus = float(resolve_config(env_cfg)["reward"]["completion"])
            self.impl = LookaheadPlanner(reward_fn(spec["reward"], env_cfg),
                                         depth=int(spec.get("depth", 3)),
                                         gamma=float(spec.get("gamma", 1.0)),
                                         prune=tuple(spec.get("prune", (-40.0, 80.0))),
                                         samples=int(spec.get("samples", 1)),
                                         leaf_horizon=float(spec.get("leaf_horizon", 10.0)),
                                         leaf_bonus=bonus,
                                         resample_top=int(spec.get("resample_top", 0)))
        elif self.kind == "scripted":
            from tiebreak.demos.drivers import DriverParams, ScriptedDriver

            self.impl = ScriptedDriver(DriverParams.from_config(spec.get("params", {})))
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


def reward_fn(spec: Mapping[str, Any], env_cfg: Mapping[str, Any]) -> Callable[[Any, int], float]:
    """The planner's objective: the true reward, or a linear reward ``theta · phi(s)``."""
    from tiebreak.envs.highway import REWARD_TERMS, features, resolve_config, true_reward_terms

    cfg = resolve_config(env_cfg)
    if spec["kind"] == "true":
        w = cfg["reward"]

        def true(env: Any, action: int) -> float:
            raw = true_reward_terms(env, action, False, w)
            return float(sum(w[k] * raw[k] for k in REWARD_TERMS))

        return true
    if spec["kind"] == "network":  # deep IRL reward: a small MLP on the features
        from tiebreak.irl.sampled import mlp_reward

        weights = {k: np.asarray(v, float) for k, v in spec["weights"].items()}

        def network(env: Any, action: int) -> float:
            return float(mlp_reward(weights, features(env, cfg["features"])[None, :])[0])

        return network
    theta = np.asarray(spec["theta"], float)

    def linear(env: Any, action: int) -> float:
        return float(theta @ features(env, cfg["features"]))

    return linear


def run_episodes(env_cfg: Mapping[str, Any], spec: Mapping[str, Any], seeds: Sequence[int],
                 progress: Callable[[int], None] | None = None) -> EpisodeBatch:
    """Run one episode per seed in this process."""
    from tiebreak.envs.highway import REWARD_TERMS, make_highway_env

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
                   "logq": np.zeros(N), "seeds": np.asarray(seeds, np.int64)}
        out["features"][i, 0] = info["features"]
        for t in range(T):
            a, logp = policy.act(env, obs)
            obs, r, terminated, truncated, info = env.step(a)
            out["actions"][i, t], out["rewards"][i, t] = a, r
            out["terms"][i, t] = [info["true_rewards"][k] for k in REWARD_TERMS]
            out["features"][i, t + 1] = info["features"]
            out["logq"][i] += logp
            out["lengths"][i] = t + 1
            if terminated or truncated:
                out["collided"][i] = bool(info["collision"])
                break
        if progress is not None:
            progress(i)
    env.close()
    return EpisodeBatch(**out)


def _worker(args: tuple) -> EpisodeBatch:
    env_cfg, spec, seeds = args
    return run_episodes(env_cfg, spec, seeds)


def run_parallel(env_cfg: Mapping[str, Any], spec: Mapping[str, Any], seeds: Sequence[int],
                 workers: int | None = None, chunk: int = 5,
                 progress: Callable[[int], None] | None = None) -> EpisodeBatch:
    """:func:`run_episodes` split over ``workers`` processes (default: the CPU count)."""
    seeds = list(seeds)
    workers = min(workers or os.cpu_count() or 1, max(1, len(seeds) // chunk))
    if workers <= 1:
        return run_episodes(env_cfg, spec, seeds, progress)
    parts = [seeds[i:i + chunk] for i in range(0, len(seeds), chunk)]
    done, batches = 0, []
    with mp.get_context("fork").Pool(workers) as pool:
        for b in pool.imap(_worker, [(dict(env_cfg), dict(spec), p) for p in parts]):
            batches.append(b)
            done += len(b)
            if progress is not None:
                progress(done - 1)
    return EpisodeBatch.concat(batches)
