"""Structured-config schema (registered in Hydra's ConfigStore) and range validation.

The schema types every key, so an unknown key or a wrong type fails when Hydra composes the
config; :func:`validate` then checks ranges and consistency with one readable line per problem.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

from hydra.core.config_store import ConfigStore
from omegaconf import MISSING, DictConfig, OmegaConf

from tiebreak.errors import ConfigError


@dataclass
class CellSpec:
    reward: float | None = None  # paid on arrival; None: the env's step_penalty
    terminal: bool = False  # episode ends on arrival
    once: bool = False  # pays only on the first visit of an episode
    wall: bool = False  # impassable
    start: bool = False  # episodes start here (uniform over start cells)
    cost: float = 0.0  # extra cost paid on arrival (subtracted from the reward)


@dataclass
class EnvConfig:
    name: str = "grid"
    kind: str = "grid"  # grid (ASCII map) | factory (a user's tabular env) | highway
    factory: str | None = None  # "module:callable" returning an env with tabular_model()
    map: list[str] = field(default_factory=list)
    legend: dict[str, CellSpec] = field(default_factory=dict)
    step_penalty: float = -0.3  # reward of arriving in a cell with no reward of its own
    slip: float = 0.2  # probability of a perpendicular move (split evenly to both sides)
    horizon: int = 30  # steps per episode
    # IRL features: tabular "state" (one-hot per state) or "cell" (per grid cell); highway: the
    # normalisation constants of its 9 features phi (a dict, conf/env/highway.yaml)
    features: Any = "state"
    cost: float = 0.0  # the tie-break cost δ of env=tiebreak (interpolated into its legend)
    # toy-text (kind=toytext): a gymnasium id with a transition table, its make() kwargs, and
    # which transitions count as failures ({reward_at_most, terminal_reward_at_most})
    id: str | None = None
    kwargs: dict[str, Any] = field(default_factory=dict)
    failure: dict[str, Any] = field(default_factory=dict)
    # highway (kind=highway): highway-env's own config, control noise, true reward
    highway: dict[str, Any] = field(default_factory=dict)
    noise: dict[str, float] = field(default_factory=dict)
    reward: dict[str, Any] = field(default_factory=dict)


@dataclass
class LearnerConfig:
    name: str = "qlearning"  # qlearning | value_iteration
    gamma: float = 1.0  # discount of the planning objective
    episodes: int = 4000  # Q-learning episodes
    epsilon: float = 0.25  # ε-greedy exploration
    alpha: float = 0.1  # Q-learning step size
    gap_tolerance: float = 0.05  # warn when Q-learning's value gap to value iteration exceeds it
    # simulator learners (highway): lookahead planner and SB3 DQN
    depth: int = 5  # planner: decisions simulated after the first (continuation IDLE)
    samples: int = 2  # planner: noise samples averaged per first action (at most)
    resample_top: int = 2  # planner: samples after the first go to this many best actions (0: all)
    prune: list[float] = field(default_factory=lambda: [-60.0, 100.0])  # m kept around the ego
    eval_episodes: int = 200  # seeded evaluation episodes after training
    timesteps: int = 20_000  # DQN environment steps
    learning_rate: float = 5e-4
    buffer_size: int = 15_000
    learning_starts: int = 200
    batch_size: int = 32
    train_freq: int = 1
    target_update_interval: int = 50
    exploration_fraction: float = 0.7
    net_arch: list[int] = field(default_factory=lambda: [256, 256])
    checkpoint_freq: int = 2_000  # steps between DQN checkpoints


@dataclass
class IRLConfig:
    name: str = "maxent"  # maxent (linear) | deep_maxent (torch network, Wulfmeier 2016)
    gamma: float = 1.0  # discount of soft planning and of the visitation counts
    iterations: int = 300  # Adam steps (early stopping, see README)
    lr: float = 0.1  # Adam step size
    l2: float = 0.0  # L2 penalty on the reward weights
    planner_gamma: float = 1.0  # discount of the user policy's planner for the recovered reward
    # sample-based IRL (highway): background trajectories from ε-soft policies
    background_per_policy: int = 20  # episodes per background policy
    background_epsilon: float = 0.3  # uniform-action probability of background policies
    # deep MaxEnt IRL (irl=deep_maxent)
    hidden: list[int] = field(default_factory=lambda: [32])  # widths of sigmoid hidden layers
    weight_decay: float = 1e-4  # Adam weight decay
    patience: int | None = None  # early stopping: stop after this many non-improving steps
    seed: int = 0  # network initialisation


@dataclass
class RiskConfig:
    percentile: float = 5.0  # p: only p % of optimal rollouts fall below the lower bound
    gamma: float = 1.0  # discount of the evaluated return (1 = undiscounted episode return)
    acceptable: float = 0.8  # within-bounds fraction at or above which a policy is acceptable
    unacceptable: float = 0.2  # fraction at or below which it is unacceptable
    method: str = "monte_carlo"  # monte_carlo (rollouts) | exact (tabular return distributions)
    confidence: float = 0.95  # level of the bootstrap intervals
    bootstrap: int = 1000  # bootstrap resamples (0: no intervals)
    bootstrap_seed: int = 3


@dataclass
class PreferenceTerm:
    cells: list[str] = field(default_factory=list)  # map characters or "row,col"
    add: float | None = None  # added to the arrival reward of those cells
    value: float | None = None  # replaces the arrival reward of those cells
    failures: bool = False  # instead of cells: the task's failure transitions (a cliff, a bomb)


@dataclass
class PersonaConfig:
    env: str = "grid"  # env kind this persona is written for
    description: str = ""
    rationality: float = 10.0  # β of the Boltzmann-rational demonstrator
    gamma: float = 1.0  # the persona's own planning discount
    preferences: list[PreferenceTerm] = field(default_factory=list)
    driver: dict[str, Any] = field(default_factory=dict)  # highway: ScriptedDriver parameters
    recorded: str | None = None  # highway: directory of keyboard-recorded episodes (instead)
    params: dict[str, Any] = field(default_factory=dict)  # a user task's own persona parameters


@dataclass
class DemosConfig:
    n: int = 20  # demonstrations per persona
    seed: int = 2
    keyboard_persona: str = "human"  # record-demos --keyboard saves to <root>/keyboard/<name>


@dataclass
class RolloutConfig:
    n: int = 10_000  # rollouts per policy
    seed: int = 2


@dataclass
class SweepConfig:
    # tiebreak-sweep: the costs δ of env.cost to evaluate (thesis 3.2)
    costs: list[float] = field(default_factory=lambda: [round(0.1 * i, 2) for i in range(13)])
    persona: str | None = None  # the persona to track (default: the first)


@dataclass
class ArtifactsConfig:
    root: str = "outputs"


@dataclass
class TiebreakConfig:
    env: EnvConfig = MISSING
    learner: LearnerConfig = MISSING
    irl: IRLConfig = MISSING
    risk: RiskConfig = MISSING
    personas: dict[str, PersonaConfig] = MISSING
    demos: DemosConfig = field(default_factory=DemosConfig)
    rollout: RolloutConfig = field(default_factory=RolloutConfig)
    artifacts: ArtifactsConfig = field(default_factory=ArtifactsConfig)
    sweep: SweepConfig = field(default_factory=SweepConfig)
    seed: int = 0
    plots: bool = True


def register() -> None:
    ConfigStore.instance().store(name="tiebreak_schema", node=TiebreakConfig)


def _check(ok: bool, key: str, value: Any, rule: str) -> None:
    if not ok:
        raise ConfigError(f"{key}={value} is out of range: must be {rule}")


def validate(cfg: DictConfig) -> None:
    """Range and consistency checks; raises :class:`ConfigError` naming the key."""
    c = cfg
    for key in ("learner.gamma", "irl.gamma", "irl.planner_gamma", "risk.gamma"):
        v = OmegaConf.select(c, key)
        _check(0.0 < v <= 1.0, key, v, "in (0, 1]")
    _check(0.0 <= c.env.slip <= 1.0, "env.slip", c.env.slip, "in [0, 1]")
    for k, v in (c.env.noise or {}).items():
        _check(v >= 0, f"env.noise.{k}", v, ">= 0")
    _check(c.env.horizon >= 1, "env.horizon", c.env.horizon, ">= 1")
    _check(0.0 < c.risk.percentile < 100.0, "risk.percentile", c.risk.percentile, "in (0, 100)")
    _check(0.0 <= c.risk.unacceptable < c.risk.acceptable <= 1.0, "risk.acceptable",
           f"{c.risk.acceptable} (unacceptable={c.risk.unacceptable})",
           "0 <= risk.unacceptable < risk.acceptable <= 1")
    _check(0.0 <= c.learner.epsilon <= 1.0, "learner.epsilon", c.learner.epsilon, "in [0, 1]")
    _check(0.0 < c.learner.alpha <= 1.0, "learner.alpha", c.learner.alpha, "in (0, 1]")
    for key in ("learner.episodes", "irl.iterations", "demos.n", "rollout.n"):
        v = OmegaConf.select(c, key)
        _check(v >= 1, key, v, ">= 1")
    _check(c.irl.lr > 0 and math.isfinite(c.irl.lr), "irl.lr", c.irl.lr, "> 0")
    _check(c.irl.l2 >= 0, "irl.l2", c.irl.l2, ">= 0")
    if c.risk.method not in ("monte_carlo", "exact"):
        raise ConfigError(f"risk.method={c.risk.method} is unknown: expected monte_carlo or exact")
    _check(0.0 < c.risk.confidence < 1.0, "risk.confidence", c.risk.confidence, "in (0, 1)")
    _check(c.risk.bootstrap >= 0, "risk.bootstrap", c.risk.bootstrap, ">= 0")
    if c.irl.name not in ("maxent", "deep_maxent"):
        raise ConfigError(f"irl.name={c.irl.name} is unknown: expected maxent or deep_maxent")
    _check(c.irl.weight_decay >= 0, "irl.weight_decay", c.irl.weight_decay, ">= 0")
    if any(h < 1 for h in c.irl.hidden):
        raise ConfigError(f"irl.hidden={list(c.irl.hidden)} is out of range: widths must be >= 1")
    if not c.personas:
        raise ConfigError("no personas configured: select a personas group or add one")
    for name, p in c.personas.items():
        if p.env != c.env.kind and p.env != c.env.name:
            raise ConfigError(f"persona {name!r} is for env {p.env!r} but env={c.env.name}; "
                              "select personas written for this env")
        _check(p.rationality > 0, f"personas.{name}.rationality", p.rationality, "> 0")
        _check(0.0 < p.gamma <= 1.0, f"personas.{name}.gamma", p.gamma, "in (0, 1]")
        for i, term in enumerate(p.preferences):
            if not term.cells and not term.failures:
                raise ConfigError(f"personas.{name}.preferences[{i}] names no cells")
