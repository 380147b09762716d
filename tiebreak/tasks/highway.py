"""The highway task (``env.kind=highway``; thesis §4.2): highway-env's highway-fast-v0 with
control noise, a lookahead planner (or SB3 DQN) for the optimal policy, scripted or keyboard
drivers as personas, sample-based MaxEnt IRL with an importance-sampled partition function, and
seeded episodes run in parallel (:mod:`tiebreak.tasks.highway_episodes`)."""

from __future__ import annotations

import os
import sys
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
from omegaconf import DictConfig, OmegaConf

from tiebreak.config import plain
from tiebreak.demos.recorded import episode_files, keyboard_episode, load_recorded, recorded_digest
from tiebreak.errors import ConfigError, TiebreakError
from tiebreak.learners.dqn import train_dqn
from tiebreak.progress import progress
from tiebreak.seeds import episode_seeds, stream
from tiebreak.store import Artifact, Outputs
from tiebreak.tasks.base import Recovered, Relearner, Task, rollout_seeds
from tiebreak.tasks.highway_episodes import N_ACTIONS, run_parallel
from tiebreak.tasks.highway_irl import (
    HIGHWAY_IRL,
    HighwayIRL,
    check_background,
    network_inputs,
    reward_spec,
)
from tiebreak.tasks.highway_irl import REFUSED as REFUSED_IRL
from tiebreak.tasks.highway_relearn import relearn_segments, relearn_ties
from tiebreak.trajectories import Episodes


def _quality(eps: Episodes, gamma: float = 1.0) -> dict[str, float]:
    return {"mean_return": float(eps.returns(gamma).mean()),
            "collision_rate": float(eps.terminated.mean()), "episodes": len(eps)}


HIGHWAY_RANGES: dict[str, tuple[float, float]] = {
    "lanes_count": (1, 8),
    "vehicles_count": (0, 200),
    "duration": (1, 600),  # s
    "policy_frequency": (1, 15),  # Hz
    "simulation_frequency": (1, 60),  # Hz
    "vehicles_density": (0.01, 10),
    "ego_spacing": (0.01, 10),
}
"""Bounds of highway-env's counts: every step simulates every vehicle, so a count far above
the thesis's (3 lanes, 20 vehicles, 30 s at 1 and 5 Hz) would run for days."""
VEHICLE_TYPES = ("tiebreak.envs.highway.NoisyIDMVehicle",
                 "highway_env.vehicle.behavior.IDMVehicle",
                 "highway_env.vehicle.behavior.LinearVehicle",
                 "highway_env.vehicle.behavior.AggressiveVehicle",
                 "highway_env.vehicle.behavior.DefensiveVehicle")
"""The values of ``env.highway.other_vehicles_type``, a class path highway-env imports."""


EPISODE_LAYOUT = 4
"""The episodes' arrays (2: per-step ``kinematics``; 3: per-step raw observables, ``raw``; 4:
the ``Kinematics`` observation appended to ``raw``): in
the train and demos keys, so a store holding episodes of an older layout records them again
instead of mixing layouts."""


@dataclass(frozen=True)
class HighwayLearner:
    """One learner of the optimal policy on highway."""

    train: Callable[[Any], tuple[dict[str, Any], dict[str, Any], dict[str, Any]]]
    """``task -> (policy spec, files to keep, summary)``."""
    plans: bool
    """It is the lookahead planner, whose settings the user policies share (else they take
    the planner group's own defaults)."""
    ranges: Mapping[str, tuple[Callable[[Any], bool], str]]
    """``{key: (whether the learner config has it in range, the rule)}``, checked in order
    before anything runs."""


def _train_dqn(task: Any) -> tuple[dict[str, Any], dict[str, Any], dict[str, Any]]:
    """SB3 DQN (:func:`~tiebreak.learners.dqn.train_dqn`): its model saved beside the spec."""
    spec, info = train_dqn(task.cfg, task.env_config)
    files = {"model.zip": spec.pop("path")}
    spec["path"] = "model.zip"  # relative to the artifact directory
    return spec, files, info


class HighwayTask(Task):
    """Continuous-state driving; policies are picklable specs run by the highway runner."""

    kind = "highway"
    learners: ClassVar[Mapping[str, HighwayLearner]] = {
        "planner": HighwayLearner(lambda task: (task.planner_spec({"kind": "true"}), {}, {}),
                                  plans=True, ranges={
                                      "depth": (lambda lc: lc.depth >= 0, ">= 0"),
                                      "samples": (lambda lc: lc.samples >= 1, ">= 1"),
                                      "resample_top": (lambda lc: lc.resample_top >= 0,
                                                       ">= 0")}),
        "dqn": HighwayLearner(_train_dqn, plans=False,
                              ranges={"timesteps": (lambda lc: lc.timesteps >= 1, ">= 1")}),
    }
    """``learner.name`` -> how the optimal policy is found (the first is the default)."""
    measures: ClassVar[dict[str, str]] = {"collision_rate": "collisions",
                                          "lane_changes": "lane changes",
                                          "mean_speed": "speed (m/s)",
                                          "headway": "headway (s)"}
    failure_measure: ClassVar[str | None] = "collision_rate"
    irl_inputs: ClassVar[tuple[str, ...]] = ("demos", "train")
    choice_learner: ClassVar[str | None] = "planner"
    relearners: ClassVar[Mapping[str, Relearner]] = {
        **Task.relearners, "ties": Relearner(relearn_ties, slack=True),
        "segments": Relearner(relearn_segments, needs="stepwise")}
    compiled_relearners: ClassVar[frozenset[str]] = frozenset({"segments"})
    """Re-learning methods that replay the demonstrations through the compiled lookahead."""
    irl_methods: ClassVar[Mapping[str, HighwayIRL]] = HIGHWAY_IRL
    """``irl.name`` -> the method (:mod:`tiebreak.tasks.highway_irl`)."""
    model_rollouts: ClassVar[int] = 200  # planner episodes: each decision simulates 5 lookaheads
    relearn_epsilon: ClassVar[float] = 1.0  # lookahead units: admits no first action the planner
                                            # expects to crash (a crash forfeits the completion bonus)

    @classmethod
    def check_config(cls, cfg: DictConfig) -> None:
        def check(ok: bool, key: str, rule: str) -> None:
            if not ok:
                raise ConfigError(f"{key}={OmegaConf.select(cfg, key)} is out of range: must be "
                                  f"{rule}")

        lc, name = cfg.learner, str(cfg.irl.name)
        if name not in cls.irl_methods:
            known = ", ".join(f"irl={k}" for k in cls.irl_methods)
            raise ConfigError(REFUSED_IRL[name](cfg) if name in REFUSED_IRL else
                              f"irl={name} has no fit on env=highway: use one of {known}")
        method = cls.irl_methods[name]
        if method.needs_planner and not cls.learners[str(lc.name)].plans:
            raise ConfigError(f"irl={name} fits a choice model over the lookahead planner's "
                              "candidates: it needs learner=planner (or irl=sampled)")
        if method.background:
            check_background(cfg)
        hw = cfg.env.highway or {}
        for key, (low, high) in HIGHWAY_RANGES.items():
            v = hw.get(key)
            if key in hw and not (isinstance(v, int | float) and not isinstance(v, bool)
                                  and low <= v <= high):
                rule = f">= {low}" if not isinstance(v, int | float) or v < low else (
                    f"in [{low}, {high}]")
                raise ConfigError(f"env.highway.{key}={v} is out of range: must be {rule}")
        kind = hw.get("other_vehicles_type")
        if kind is not None and kind not in VEHICLE_TYPES:  # highway-env imports this path
            raise ConfigError(f"env.highway.other_vehicles_type={kind} is not allowed: a config "
                              f"imports no code; use one of {', '.join(VEHICLE_TYPES)}")
        rname = str(cfg.relearn.name)
        relearner = cls.relearners.get(rname)
        if relearner is not None and relearner.needs and not getattr(method, relearner.needs):
            able = " or ".join(f"irl={k}" for k, m in cls.irl_methods.items()
                               if getattr(m, relearner.needs))
            raise ConfigError(f"relearn={rname} fits the kept prefixes of the demonstrations, "
                              f"which needs a likelihood over single decisions ({able}); "
                              f"irl={name} fits whole episodes")
        for who, other, needed in ((f"irl={name}", "irl=choice", method.compiled),
                                   (f"relearn={rname}", "relearn=filter",
                                    rname in cls.compiled_relearners)):
            if not needed:
                continue
            if kind not in (None, VEHICLE_TYPES[0]):
                raise ConfigError(f"{who} needs the compiled lookahead, which models "
                                  f"{VEHICLE_TYPES[0]} only: use {other}")
            if hw.get("fast_sim") is False:
                raise ConfigError(f"{who} needs the compiled lookahead, which runs on "
                                  f"env.highway.fast_sim=true only: use {other}")
        if hw.get("simulation_frequency", 5) < hw.get("policy_frequency", 1):
            raise ConfigError("env.highway.simulation_frequency must be >= policy_frequency")
        for key, (ok, rule) in cls.learners[str(lc.name)].ranges.items():
            check(ok(lc), f"learner.{key}", rule)  # in order: the first out of range says so
        check(lc.eval_episodes >= 1, "learner.eval_episodes", ">= 1")
        from tiebreak.demos.drivers import DriverParams

        for n, p in cfg.personas.items():  # a driver's parameters, before anything runs
            try:
                DriverParams.from_config(plain(p.get("driver") or {}))
            except (TypeError, ValueError) as err:
                raise ConfigError(f"personas.{n}.driver: {err}") from err
        method.check(cfg)

    def key_config(self, stage: str) -> dict[str, Any]:
        if stage == "train":  # its evaluation episodes are the first rollout seeds
            return {"rollout_seed": int(self.cfg.rollout.seed), "layout": EPISODE_LAYOUT}
        if stage == "demos":  # recorded episodes are inputs: their content defines the artifact
            from dataclasses import asdict

            from tiebreak.demos.drivers import DriverParams

            return {"recorded": {n: recorded_digest(p.recorded)
                                 for n, p in self.cfg.personas.items() if p.recorded},
                    "layout": EPISODE_LAYOUT,  # a driver's defaults drive too: all of them
                    "drivers": {n: asdict(DriverParams.from_config(plain(p.driver or {})))
                                for n, p in self.cfg.personas.items()
                                if not (p.recorded or p.get("minari"))}}
        return {}

    @property
    def n_actions(self) -> int:
        return N_ACTIONS

    @classmethod
    def horizon_of(cls, cfg: DictConfig) -> int:
        hw = cfg.env.highway or {}
        return int(hw.get("duration", 30) * hw.get("policy_frequency", 1))

    @classmethod
    def estimate_bytes(cls, cfg: DictConfig) -> dict[str, float]:
        out = super().estimate_bytes(cfg)  # a step: features 9 floats, terms 5, kinematics 2,
        return {k: v * (52 / 3 if k in ("rollout.n", "demos.n") else 1)  # raw observables 36
                for k, v in out.items()}

    def spaces(self) -> tuple[Any, Any]:
        import gymnasium as gym

        from tiebreak.envs.highway import FEATURE_NAMES

        return (gym.spaces.Box(-np.inf, np.inf, (len(FEATURE_NAMES),), np.float64),
                gym.spaces.Discrete(N_ACTIONS))

    def imported(self, episodes: Episodes) -> Episodes:
        from tiebreak.envs.highway import FEATURE_NAMES

        if episodes.features is None or episodes.features.shape[-1] != len(FEATURE_NAMES):
            raise ConfigError(f"env={self.cfg.env.name}: the dataset's observations are not "
                              f"highway's {len(FEATURE_NAMES)} features")
        T = self.horizon_of(self.cfg)
        if (~episodes.terminated & (episodes.lengths < T)).any():
            raise ConfigError(f"env={self.cfg.env.name}: dataset episodes end before the "
                              f"{T}-step horizon without a collision (another duration?)")
        try:
            return episodes.padded(self.horizon_of(self.cfg))
        except ValueError as err:
            raise ConfigError(f"env={self.cfg.env.name}: {err}") from err

    def preflight(self) -> None:
        for name, p in self.cfg.personas.items():
            if p.recorded and not episode_files(p.recorded):
                raise ConfigError(f"persona {name!r}: no recorded episodes in {p.recorded}; "
                                  "record some with `tiebreak record-keyboard env=highway`")

    def __init__(self, cfg: DictConfig):
        super().__init__(cfg)
        self._backgrounds: dict[tuple[str, str], Episodes] = {}

    @cached_property
    def env_config(self) -> dict[str, Any]:
        """The config :func:`tiebreak.envs.highway.make_highway_env` takes."""
        e = plain(self.cfg.env)
        return {"highway": e["highway"], "noise": e["noise"], "reward": e["reward"],
                "features": e["features"]}

    @cached_property
    def _planner_config(self) -> Any:
        """The lookahead settings of user policies: the learner's where it is the planner, else
        (``learner=dqn`` trains the optimal policy only) the planner group's own defaults."""
        if self.learners[str(self.cfg.learner.name)].plans:
            return self.cfg.learner
        from importlib import resources

        return OmegaConf.create(resources.files("tiebreak.conf").joinpath(
            "learner", "planner.yaml").read_text())

    def planner_spec(self, reward: dict[str, Any]) -> dict[str, Any]:
        lc = self._planner_config
        return {"kind": "planner", "reward": reward, "depth": int(lc.depth),
                "samples": int(lc.samples), "resample_top": int(lc.resample_top),
                "prune": [float(x) for x in lc.prune], "gamma": float(lc.gamma)}

    def episodes(self, spec: Mapping[str, Any], seeds: Any, label: str) -> Episodes:
        with progress(label, len(seeds)) as advance:
            return run_parallel(self.env_config, spec, seeds, plain(self.cfg.runner), advance)

    def rollout_seed_list(self, n: int) -> np.ndarray:
        return episode_seeds(rollout_seeds(self.cfg), n)

    # ----------------------------------------------------------------- train

    def train(self) -> Outputs:
        lc = self.cfg.learner
        t0 = time.perf_counter()
        summary: dict[str, Any] = {"learner": lc.name}
        spec, files, info = self.learners[str(lc.name)].train(self)
        summary.update(info)
        summary["train_s"] = time.perf_counter() - t0
        run_spec = dict(spec)
        if "model.zip" in files:  # the saved spec's path is relative to the artifact
            run_spec["path"] = str(files["model.zip"])
        t1 = time.perf_counter()
        # the first rollout seeds' traffic: the rollout stage reuses these episodes
        ev = self.episodes(run_spec, self.rollout_seed_list(int(lc.eval_episodes)).tolist(),
                           f"evaluating {lc.name}")
        spent = time.perf_counter() - t1
        summary["evaluation"] = {**_quality(ev), "seconds": spent,
                                 "seconds_per_decision": spent / max(1, int(ev.lengths.sum()))}
        return Outputs(arrays={"evaluation": ev.arrays()}, json={"policy": spec},
                       summary=summary, files=files)

    def optimal_policy(self, train: Artifact) -> dict[str, Any]:
        spec = train.json("policy")
        if spec["kind"] == "dqn":  # SB3 zips hold pickles: only this artifact's own, hashed one
            if spec.get("path") != "model.zip" or "model.zip" not in train.manifest["files"]:
                raise TiebreakError(f"artifact {train.id}: its policy does not name its own "
                                    f"model.zip; delete {train.path} and re-run")
            spec["path"] = str(train.path / spec["path"])
        return spec

    def known_episodes(self, train: Artifact) -> Episodes | None:
        return Episodes.from_arrays(train.arrays("evaluation"))

    # ----------------------------------------------------------------- demos and irl

    def demonstrate(self, name: str, persona: Mapping[str, Any], n: int,
                    seeds: np.random.SeedSequence) -> Episodes:
        if persona.get("recorded"):
            return load_recorded(persona["recorded"], name)
        spec = {"kind": "scripted", "params": dict(persona.get("driver") or {})}
        return self.episodes(spec, episode_seeds(seeds, n).tolist(), f"demos: {name}")

    def oracle_policy(self, name: str, persona: Mapping[str, Any]) -> dict[str, Any] | None:
        """A scripted driver: the driver itself, rolled out on the users' seeds (its verdict is
        the one the demonstrations should lead to); None for recorded or dataset drivers."""
        if persona.get("recorded") or persona.get("minari"):
            return None
        return {"kind": "scripted", "params": dict(persona.get("driver") or {})}

    def _background(self, label: str, spec: Mapping[str, Any]) -> Episodes:
        ic = self.cfg.irl
        seeds = episode_seeds(stream(int(ic.seed), "background", label),
                              int(ic.background_per_policy))
        key = (label, repr(sorted(spec.items())))
        if key not in self._backgrounds:  # shared by every persona of this run
            self._backgrounds[key] = self.episodes(spec, seeds.tolist(), f"background: {label}")
        return self._backgrounds[key]

    def irl_setup(self, upstream: Mapping[str, Artifact], name: str,
                  persona: Mapping[str, Any]) -> dict[str, np.ndarray]:
        """Background trajectories (the importance-sampling proposal of the IRL) from the
        uniform policy, an ε-soft optimal policy and, for a scripted persona, its own ε-soft
        driver: nothing of the other personas, so a persona's result does not depend on who
        else is in the run. None for ``irl=choice``, which replays the demonstrations."""
        if not self.irl_method.background:
            return {}
        eps = float(self.cfg.irl.background_epsilon)
        specs = {"random": {"kind": "random"},
                 "optimal": {**self.optimal_policy(upstream["train"]), "epsilon": eps}}
        if not (persona.get("recorded") or persona.get("minari")):  # a driver of its own
            specs[f"driver_{name}"] = {"kind": "scripted", "epsilon": eps,
                                       "params": dict(persona.get("driver") or {})}
        return Episodes.concat([self._background(label, spec)
                                for label, spec in specs.items()]).arrays()

    def recover(self, demos: Episodes, setup: Mapping[str, np.ndarray]) -> Recovered:
        """The fit of ``irl.name`` (:mod:`tiebreak.tasks.highway_irl`)."""
        return self.irl_method.fit(self, demos, setup)

    def irl_curve(self) -> tuple[str, str]:
        return self.irl_method.curve or super().irl_curve()

    @property
    def irl_method(self) -> HighwayIRL:
        """The method of ``irl.name`` (:data:`irl_methods`)."""
        return self.irl_methods[str(self.cfg.irl.name)]

    def user_policy(self, recovered: Mapping[str, np.ndarray]) -> dict[str, Any]:
        """The planner for the recovered reward, or with a choice model (``irl=choice``,
        ``irl=deep_choice``) and ``irl.user_policy=model`` the fitted model itself."""
        if self._judges_model:
            return self._model(recovered)
        return self.planner_spec(reward_spec(recovered))

    @property
    def _judges_model(self) -> bool:
        return self.irl_method.model_policy and self.cfg.irl.get("user_policy") == "model"

    def _model(self, recovered: Mapping[str, np.ndarray]) -> dict[str, Any]:
        """The fitted choice model, ``P(a) ∝ exp(score(a))`` over the planner's candidates
        (its rationality is the scale of the weights), every candidate scored on all the
        noise samples, as the fit scored them (no ``resample_top``)."""
        return {**self.planner_spec(reward_spec(recovered)), "rationality": 1.0,
                "resample_top": 0}

    def model_policy(self, recovered: Mapping[str, np.ndarray]) -> dict[str, Any] | None:
        """``irl=choice`` with the planner as the user policy: the fitted choice model, rolled
        out beside it (None where the model is itself the user policy)."""
        if not self.irl_method.model_policy or self._judges_model:
            return None
        return self._model(recovered)

    def preference_returns(self, user: Mapping[str, np.ndarray], episodes: Episodes
                           ) -> np.ndarray | None:
        """Per-episode return under the persona's recovered reward: the reward of the features
        after every step (what the user's planner maximises), summed over the episode."""
        from tiebreak.irl.sampled import mlp_reward

        phi = episodes.features[:, 1:]  # [N, T, F]: after each step
        if "raw_inputs" in user:  # irl=deep_choice: a network of the observables
            from tiebreak.envs.highway import observation_inputs
            from tiebreak.envs.lookahead_kernel import N_RAW

            raw = episodes.extras.get("raw")
            if raw is None or np.shape(raw)[-1] != N_RAW:  # kept none, or an older layout
                return None
            x = np.nan_to_num(observation_inputs(raw, self.env_config.get("features"),
                                                 network_inputs(user)))
            weights = {k[4:]: np.asarray(v, float) for k, v in user.items()
                       if k.startswith("net_")}
            r = mlp_reward(weights, x.reshape(-1, x.shape[-1])).reshape(x.shape[:2])
        elif "theta" in user:
            r = phi @ np.asarray(user["theta"], float)
        else:
            weights = {k[4:]: np.asarray(v, float) for k, v in user.items()
                       if k.startswith("net_")}
            r = mlp_reward(weights, phi.reshape(-1, phi.shape[-1])).reshape(phi.shape[:2])
        out = (r * episodes.step_mask()).sum(1)
        if "true" in user:  # irl=choice: a multiple of the true reward, and lane changes
            out = out + float(np.asarray(user["true"]).ravel()[0]) * episodes.returns(1.0)
        if "lane_change" in user:
            lane = np.isin(episodes.actions, (0, 2)) & episodes.step_mask()
            out = out + float(np.asarray(user["lane_change"]).ravel()[0]) * lane.sum(1)
        if "absorbing" in user:  # irl.absorbing=learned: the steps after a crash
            out = out + float(np.asarray(user["absorbing"]).ravel()[0]) * episodes.absorbed_sums()
        return out

    # ----------------------------------------------------------------- rollouts and measures

    def rollout(self, policy: Mapping[str, Any], n: int, seeds: np.random.SeedSequence,
                label: str, known: Episodes | None = None) -> Episodes:
        wanted = episode_seeds(seeds, n)
        parts, k = [], 0
        if known is not None and "seeds" in known.extras:  # a prefix of the same stream
            k = min(len(known), n)
            if not np.array_equal(known.extras["seeds"][:k], wanted[:k]):
                k = 0
            elif k:
                parts.append(known.subset(np.arange(k)))
        if k < n:
            parts.append(self.episodes(policy, wanted[k:].tolist(), f"rollouts: {label}"))
        return Episodes.concat(parts)

    def value(self, policy: Any, episodes: Episodes) -> float:
        return float(episodes.returns(float(self.cfg.risk.gamma)).mean())

    def measure(self, policy: Any | None, episodes: Episodes) -> dict[str, float]:
        return {k: float(v.mean()) for k, v in self.per_episode(episodes).items()}

    def per_episode(self, episodes: Episodes) -> dict[str, np.ndarray]:
        """Per-episode collisions (0/1), lane changes, mean forward speed [m/s] and mean time
        headway [s] (the
        gap ahead in the ego lane, capped at ``env.features.max_gap``, over the forward speed;
        episodes recorded without kinematics have neither)."""
        mask = episodes.step_mask()
        out = {"collision_rate": episodes.terminated.astype(float),
               "lane_changes": (np.isin(episodes.actions, (0, 2)) & mask).sum(1).astype(float)}
        kin = episodes.extras.get("kinematics")
        if kin is None or not np.isfinite(kin[..., 0][mask]).all():
            return out
        steps = np.maximum(mask.sum(1), 1)
        v = np.where(mask, kin[..., 0], 0.0)
        cap = float(self.env_config["features"].get("max_gap", 100.0))
        gap = np.minimum(np.nan_to_num(kin[..., 1], nan=cap, posinf=cap), cap)
        headway = np.where(mask, gap / np.maximum(kin[..., 0], 1.0), 0.0)
        out["mean_speed"] = v.sum(1) / steps
        out["headway"] = headway.sum(1) / steps
        return out

    def figures(self, artifacts: Mapping[str, Artifact], personas: list[str]) -> dict[str, Any]:
        """Mean features per step of the optimal policy and of each persona's demonstrations."""
        from tiebreak.envs.highway import FEATURE_NAMES
        from tiebreak.evaluation import plots

        def mean_features(eps: Episodes) -> np.ndarray:
            return eps.features[:, 1:][eps.step_mask()].mean(0)

        opt = Episodes.from_arrays(artifacts["rollout"].arrays("optimal"))
        means = {"optimal": mean_features(opt)}
        for name in personas:
            means[name] = mean_features(Episodes.from_arrays(
                artifacts["demos"].arrays(f"demos_{name}")))
        return {"feature_means": plots.feature_means(means, FEATURE_NAMES)}

    # ----------------------------------------------------------------- keyboard

    def record_keyboard(self) -> dict[str, Any]:
        """Drive with the arrow keys; every finished episode is saved at once (atomically)."""
        from tiebreak.demos.keyboard import HELP_TEXT, KeyboardRecorder, no_display
        from tiebreak.envs.highway import make_highway_env

        persona = str(self.cfg.demos.keyboard_persona)
        if no_display():  # before anything is written: SDL would open no window, read no key
            raise ConfigError("record-keyboard needs a display to read the keyboard from, and "
                              "none is set (DISPLAY, WAYLAND_DISPLAY): run it in a desktop "
                              "session, or under Xvfb (docs/tasks.md)")
        directory = Path(self.cfg.artifacts.root) / "keyboard" / persona
        directory.mkdir(parents=True, exist_ok=True)
        env = make_highway_env(self.env_config, render_mode="human")
        stamp = time.strftime("%Y%m%d-%H%M%S")
        saved: list[str] = []

        def save(episode: dict[str, np.ndarray]) -> None:
            path = directory / f"episode-{stamp}-{len(saved):03d}.npz"
            tmp = path.with_suffix(".tmp")
            with open(tmp, "wb") as f:  # the trajectory layout of every other episode set
                np.savez_compressed(f, **keyboard_episode(episode).arrays())
                f.flush()
                os.fsync(f.fileno())
            os.replace(tmp, path)
            saved.append(str(path))

        print(HELP_TEXT, file=sys.stderr)
        # every session new traffic: the session's time stamp names its stream
        seed = int(episode_seeds(stream(int(self.cfg.demos.seed), "keyboard", persona, stamp),
                                 1)[0])
        try:
            res = KeyboardRecorder(env).record(int(self.cfg.demos.n), seed, save)
        except (RuntimeError, ValueError) as err:  # no display, unexpected action space
            raise ConfigError(f"record-keyboard: {err}") from err
        finally:
            env.close()
        return {"stage": "record-keyboard", "directory": str(directory), "saved": saved,
                "n_saved": len(saved), "quit_early": res.quit_early,
                "use_with": "personas=highway_keyboard" if persona == "human"
                else f"personas.{persona}.recorded={directory}"}
