"""What every stage derives from the composed config: the task, the store, artifact keys.

A stage's artifact key hashes the config subtree that affects it, the task's extra key content
and the keys of its inputs, so downstream stages find upstream artifacts without a registry and
``tiebreak run`` reuses whatever is already computed.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from functools import cached_property
from typing import Any

import numpy as np
from omegaconf import DictConfig, OmegaConf

from tiebreak.config import memory_limit_gb, plain
from tiebreak.errors import ConfigError, TiebreakError
from tiebreak.progress import stage as progress_stage
from tiebreak.runners import serial_blas
from tiebreak.seeds import stream
from tiebreak.store import Artifact, ArtifactStore, Outputs, artifact_key
from tiebreak.tasks import Task, task_class
from tiebreak.trajectories import Episodes

TOUCHED: list[dict[str, Any]] = []
"""Artifacts produced or reused in this process since the last :func:`take_touched` (run
records list them)."""


def take_touched() -> list[dict[str, Any]]:
    """The artifacts touched since the last call, each once, in order."""
    seen, out = set(), []
    for t in TOUCHED:
        if t["id"] not in seen:
            seen.add(t["id"])
            out.append(t)
    TOUCHED.clear()
    return out


def touch(art: Artifact) -> Artifact:
    TOUCHED.append({"id": art.id, "path": str(art.path), "reused": bool(art.reused)})
    return art


PRODUCERS = {"train": "train-optimal", "demos": "record-demos", "irl": "irl",
             "rollout": "rollout", "evaluate": "evaluate", "plots": "evaluate"}


def validate(cfg: DictConfig) -> None:
    """Generic checks (:func:`tiebreak.config.validate`), then the task kind's own."""
    from tiebreak.config import validate as validate_generic

    validate_generic(cfg)
    cls = task_class(str(cfg.env.kind))
    if cfg.learner.name not in cls.learners:
        raise ConfigError(f"learner={cfg.learner.name} does not apply to env={cfg.env.name}: "
                          f"use learner={' or learner='.join(cls.learners)}")
    if cfg.risk.method == "exact" and not cls.exact:
        raise ConfigError(f"risk.method=exact needs a tabular task; env={cfg.env.name} has "
                          "continuous states: use risk.method=monte_carlo")
    if cfg.risk.sequential and cfg.risk.method == "exact":
        raise ConfigError("risk.sequential=true needs sampled returns; risk.method=exact has "
                          "no sampling error to stop on: use one of them")
    if cfg.relearn.name not in tuple(cls.relearners):
        raise ConfigError(f"relearn={cfg.relearn.name} does not apply to env={cfg.env.name}: "
                          f"use relearn={' or relearn='.join(tuple(cls.relearners))}")
    from tiebreak.evaluation.features import check as check_features

    check_features(OmegaConf.to_container(cfg.risk.features) if cfg.risk.get("features")
                   else None, cls.measures, str(cfg.env.name))
    cls.check_config(cfg)
    _check_datasets(cfg)
    _check_memory(cfg, cls.estimate_bytes(cfg))


def _check_datasets(cfg: DictConfig) -> None:
    """A persona's ``minari`` is a dataset id, never a path (checked before anything runs)."""
    for name, p in cfg.personas.items():
        if p.get("minari"):
            from tiebreak.demos.minari_io import check_dataset_id

            try:
                check_dataset_id(p.minari)
            except ValueError as err:
                raise ConfigError(f"personas.{name}.minari: {err}") from err


def _check_memory(cfg: DictConfig, needs: dict[str, float]) -> None:
    """Refuse, before anything runs, a config whose arrays would not fit in memory."""
    limit_gb = memory_limit_gb(cfg)
    if limit_gb is None:
        return
    key, need = max(needs.items(), key=lambda kv: kv[1])
    if need / 2**30 > limit_gb:
        value = OmegaConf.select(cfg, key)
        if key == "env.map":
            gen = cfg.env.get("generate")
            shown = (f"a generated {gen.rows}-row map" if gen else f"a {len(value)}-row map") + (
                f" with env.features={cfg.env.features}")
        else:
            shown = f"{key}={value}"
        raise ConfigError(f"{shown} needs about {need / 2**30:.1f} GiB, more than the "
                          f"{limit_gb:.1f} GiB limit (limits.memory_gb)")


EVALUATE_LAYOUT = 2
"""The evaluation's summary layout (2: a persona's re-learned policy under ``relearned``, not
``after_filter``), in its key: a store's older evaluations are evaluated again, not reused
in a layout the readers no longer know; their run records still read."""


@dataclass
class Context:
    """The composed config plus what every stage derives from it."""

    cfg: DictConfig

    @cached_property
    def task(self) -> Task:
        return task_class(str(self.cfg.env.kind))(self.cfg)

    @cached_property
    def store(self) -> ArtifactStore:
        import os

        return ArtifactStore(os.path.expanduser(str(self.cfg.artifacts.root)),
                             lock_timeout=self.cfg.artifacts.lock_timeout)

    @property
    def personas(self) -> list[str]:
        """Persona names in config order."""
        return list(self.cfg.personas)

    def persona(self, name: str) -> dict[str, Any]:
        return plain(self.cfg.personas[name])

    def seeds(self, stage: str, *names: str) -> np.random.SeedSequence:
        """The seed stream of a stage (and persona): ``<stage>.seed`` spawned by names."""
        return stream(int(OmegaConf.select(self.cfg, f"{stage}.seed")), stage, *names)

    def sub(self, *keys: str) -> dict[str, Any]:
        out = {k: plain(OmegaConf.select(self.cfg, k)) for k in keys}
        if isinstance(out.get("env"), dict) and not out["env"].get("factors"):
            out["env"].pop("factors", None)  # (unset: the keys of stores written before it)
        return out

    # ----------------------------------------------------------------- artifact specs

    def spec(self, stage: str) -> tuple[dict[str, Any], dict[str, str]]:
        """``(config, inputs)`` that define a stage's artifact."""
        if stage == "train":
            config, inputs = self.sub("env", "learner", "seed"), {}
        elif stage == "demos":
            config, inputs = self.sub("env", "personas", "demos.n", "demos.seed"), {}
            datasets = {n: self.minari_digest(n) for n in self.personas
                        if self.cfg.personas[n].minari}
            if datasets:  # imported demonstrations: their content defines the artifact
                config["minari"] = datasets
        elif stage == "irl":
            config = self.sub("env", "irl", "learner.gamma")
            inputs = {s: self.key(s) for s in self.task.irl_inputs}
        elif stage == "rollout":
            config = self.sub("env", "rollout")
            if self.cfg.risk.sequential:  # the users' rollouts stop on the verdicts' intervals
                config["risk"] = {k: plain(self.cfg.risk[k]) for k in (
                    "sequential", "percentile", "upper", "gamma", "confidence", "acceptable",
                    "unacceptable", "batch", "max_rollouts", "tolerance")}
            inputs = {"train": self.key("train"), "irl": self.key("irl")}
        elif stage == "evaluate":
            config = self.sub("env", "risk", "irl", "rollout", "learner.gamma", "relearn")
            config["layout"] = EVALUATE_LAYOUT
            inputs = {s: self.key(s) for s in ("train", "demos", "irl", "rollout")}
        elif stage == "plots":  # drawn from saved arrays: the evaluation alone defines them
            config, inputs = {}, {"evaluate": self.key("evaluate")}
        else:
            raise KeyError(stage)
        extra = self.task.key_config(stage)
        if extra:
            config = {**config, "task": extra}
        return config, inputs

    def key(self, stage: str) -> str:
        return artifact_key(stage, *self.spec(stage))

    def require(self, stage: str) -> Artifact:
        return touch(self.store.require(stage, self.key(stage), PRODUCERS[stage]))

    def compute(self, stage: str, fn: Callable[[Context], Outputs]) -> Artifact:
        config, inputs = self.spec(stage)
        def run() -> Outputs:
            # BLAS on one thread in every stage: the numbers then do not depend on how many
            # threads of ours run beside it (runner.workers), and small BLAS calls inside
            # threaded fits do not wake a pool that spins against them
            with progress_stage(stage), serial_blas():
                return fn(self)

        return touch(self.store.get_or_compute(stage, config, inputs, run,
                                                seed=self.stage_seed(stage),
                                                composed=self.composed))

    def stage_seed(self, stage: str) -> int | None:
        """The config seed of a stage (provenance in its manifest)."""
        key = {"train": "seed", "demos": "demos.seed", "irl": "irl.seed",
               "rollout": "rollout.seed", "evaluate": "rollout.seed"}.get(stage)
        return None if key is None else int(OmegaConf.select(self.cfg, key))

    @property
    def composed(self) -> dict[str, Any]:
        """The whole composed config (provenance in every manifest)."""
        return {k: plain(v) for k, v in self.cfg.items() if k != "hydra"}

    # ----------------------------------------------------------------- loading

    def preflight(self, demos: bool = True) -> None:
        """What only the task and the data can check, before any stage writes: the task's own
        checks and (``demos``: the command reads demonstrations) every persona dataset's
        presence and digest, so a missing dataset stops a run before its train artifact."""
        self.task.preflight()
        if demos:
            for name in self.personas:
                if self.cfg.personas[name].minari:
                    self.minari_digest(name)

    def minari_digest(self, name: str) -> str:
        from tiebreak.demos.minari_io import dataset_digest

        cache = self.__dict__.setdefault("_digests", {})  # hashed once per context
        if name in cache:
            return cache[name]
        dataset = str(self.cfg.personas[name].minari)
        try:
            cache[name] = dataset_digest(dataset, self.cfg.demos.minari_root)
        except (OSError, ValueError, ImportError) as err:
            raise ConfigError(f"personas.{name}.minari={dataset}: {err}") from err
        return cache[name]

    def load_minari(self, name: str) -> Episodes:
        """A persona's demonstrations read from its Minari dataset: held to the task's horizon
        and the memory limit before any array is allocated, checked step by step against the
        task's model, then made the task's own (:meth:`Task.imported`) and validated."""
        from tiebreak.demos.minari_io import from_minari

        dataset = str(self.cfg.personas[name].minari)
        source = f"personas.{name}.minari={dataset}"
        limit_gb = memory_limit_gb(self.cfg)
        try:
            raw = from_minari(dataset, self.cfg.demos.minari_root,
                              horizon=self.task.episode_horizon(),
                              max_bytes=None if limit_gb is None else limit_gb * 2**30)
        except (OSError, ValueError, ImportError) as err:
            raise ConfigError(f"{source}: {err}") from err
        self.task.check_demos(raw, source)
        eps = self.task.imported(raw)
        try:
            eps.validate(self.task.n_actions, self.task.n_states)
        except ValueError as err:
            raise ConfigError(f"{source}: {err}") from err
        return eps

    def load_episodes(self, art: Artifact, group: str, persona: str | None = None) -> Episodes:
        eps = Episodes.from_arrays(art.arrays(group))
        try:
            eps.validate(self.task.n_actions, self.task.n_states)
        except ValueError as err:
            who = f"persona {persona!r}" if persona else group
            raise TiebreakError(f"artifact {art.id}: {who}: {err}") from err
        return eps

    def load_demos(self, art: Artifact, name: str) -> Episodes:
        return self.load_episodes(art, f"demos_{name}", name)
