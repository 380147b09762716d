"""Structured-config schema (registered in Hydra's ConfigStore) and range validation.

The schema types every key, so an unknown key or a wrong type fails when Hydra composes the
config; :func:`validate` then checks ranges and consistency with one readable line per problem.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from typing import Any

from hydra.core.config_store import ConfigStore
from omegaconf import MISSING, DictConfig, OmegaConf

from tiebreak.errors import ConfigError


def plain(node: Any) -> Any:
    """An OmegaConf node as plain Python containers (anything else unchanged)."""
    return OmegaConf.to_container(node, resolve=True) if OmegaConf.is_config(node) else node


@dataclass
class CellSpec:
    reward: float | None = None  # paid on arrival; None: the env's step_penalty
    terminal: bool = False  # episode ends on arrival
    once: bool = False  # pays only on the first visit of an episode
    wall: bool = False  # impassable
    start: bool = False  # episodes start here (uniform over start cells)
    cost: float = 0.0  # extra cost paid on arrival (subtracted from the reward)


@dataclass
class GenerateSpec:
    rows: int = MISSING  # cells
    cols: int | None = None  # null: square
    wall: float = MISSING  # density of walls
    lava: float = MISSING  # density of lava cells
    bomb: float = MISSING  # density of bombs
    seed: int = MISSING  # seed of the draw


# Every value of the groups below lives in conf/ (one place); the schema only types the keys.
# A key that only some options use is `None` where it does not apply.


@dataclass
class EnvConfig:
    name: str = MISSING
    kind: str = MISSING  # a registered task kind (grid, factory, toytext, highway) or module:Class
    factory: str | None = None  # kind=factory: "module:callable" returning a tabular env
    # tabular (grid, factory, toytext)
    map: list[str] = field(default_factory=list)  # grid: rows of map characters
    legend: dict[str, CellSpec] = field(default_factory=dict)  # grid: what each character is
    generate: GenerateSpec | None = None  # grid: draw the map (conf/env/generated.yaml)
    step_penalty: float | None = None  # grid: reward of arriving in a cell without its own
    slip: float | None = None  # grid: probability of a perpendicular move (half to each side)
    horizon: int | None = None  # tabular: steps per episode
    # IRL features: tabular "state" (one-hot per state) or "cell" (per grid cell); highway: the
    # normalisation constants of its 9 features phi (a dict, conf/env/highway.yaml)
    features: Any = None
    cost: float | None = None  # the tie-break cost δ of env=two_routes (interpolated in its legend)
    # toy-text (kind=toytext): a gymnasium id with a transition table, its make() kwargs, and
    # which transitions count as failures ({reward_at_most, terminal_reward_at_most})
    id: str | None = None
    kwargs: dict[str, Any] = field(default_factory=dict)
    failure: dict[str, Any] = field(default_factory=dict)
    # toy-text features=factored: the state index's mixed-radix digits and their one-hot groups
    factors: dict[str, Any] = field(default_factory=dict)
    # highway (kind=highway): highway-env's own config, control noise, true reward
    highway: dict[str, Any] = field(default_factory=dict)
    noise: dict[str, float] = field(default_factory=dict)
    reward: dict[str, Any] = field(default_factory=dict)


@dataclass
class LearnerConfig:
    name: str = MISSING  # qlearning | value_iteration (tabular); planner | dqn (highway)
    gamma: float = MISSING  # discount of the planning objective
    # qlearning
    episodes: int | None = None  # training episodes
    epsilon: float | None = None  # ε-greedy exploration
    alpha: float | None = None  # step size
    gap_tolerance: float | None = None  # train until the value gap to value iteration is within
    check_every: int | None = None  # episodes between two exact checks of that gap
    allow_gap: bool | None = None  # past learner.episodes: keep the policy (warned) or stop
    # planner (highway lookahead)
    depth: int | None = None  # decisions simulated after the first (continuation IDLE)
    samples: int | None = None  # noise samples averaged per first action (at most)
    resample_top: int | None = None  # samples after the first go to this many best actions
    prune: list[float] | None = None  # m kept behind/ahead of the ego in simulator copies
    eval_episodes: int | None = None  # planner and dqn: seeded evaluation episodes
    # dqn (Stable-Baselines3)
    timesteps: int | None = None  # environment steps
    learning_rate: float | None = None
    buffer_size: int | None = None
    learning_starts: int | None = None
    batch_size: int | None = None
    train_freq: int | None = None
    target_update_interval: int | None = None
    exploration_fraction: float | None = None
    net_arch: list[int] | None = None
    checkpoint_freq: int | None = None  # steps between checkpoints


@dataclass
class IRLConfig:
    name: str = MISSING  # maxent (linear) | deep_maxent (torch network, Wulfmeier 2016) |
                         # boltzmann (linear, hard backup: Boltzmann-rational likelihood) |
                         # choice (linear, a choice model over a planner's candidates)
    gamma: float = MISSING  # discount of soft planning and of the visitation counts
    iterations: int = MISSING  # optimiser steps
    lr: float | None = None  # Adam step size (maxent with optimizer=adam, deep_maxent)
    planner_gamma: float = MISSING  # discount of the user policy's planner
    l2: float | None = None  # maxent: L2 penalty on the reward weights
    absorbing: str | None = None  # maxent: zero (terminals absorb at 0) | learned (docs/method)
    tolerance: float | None = None  # maxent: stop once the dual's gradient norm is at most this
    optimizer: str | None = None  # maxent: newton | lbfgs | adam
    l2_grid: list[float] | None = None  # maxent with l2=null: candidates for held-out selection
    folds: int | None = None  # maxent with l2=null: cross-validation folds over demonstrations
    user_policy: str | None = None  # tabular: mode (of the MaxEnt model) | greedy (hard planner)
    tau: float | None = None  # boltzmann: temperature of the backup (0 < tau; -> 0: hard max)
    selection: str | None = None  # boltzmann with l2=null: auto | cv (folds) | ic (criterion)
    anchor: bool | None = None  # boltzmann, choice: the true reward as a feature outside the
                                # penalty
    # deep_maxent
    hidden: list[int] | None = None  # widths of sigmoid hidden layers
    weight_decay: float | None = None  # Adam weight decay
    patience: int | None = None  # early stopping: steps without improvement (null: none)
    seed: int = MISSING  # network initialisation and highway background samples
    # sample-based IRL (highway): background trajectories from ε-soft policies
    background_per_policy: int | None = None  # episodes per background policy
    background_epsilon: float | None = None  # uniform-action probability of those policies
    rounds: int | None = None  # sample-based IRL: fits, each after sampling the last fit's
                               # ε-soft planner (guided cost learning; 1: background only)


@dataclass
class RiskConfig:
    percentile: float = MISSING  # p: only p % of optimal rollouts fall below the lower bound
    gamma: float = MISSING  # discount of the evaluated return (1: the episode return)
    acceptable: float = MISSING  # within-bounds fraction at or above which a policy is acceptable
    unacceptable: float = MISSING  # fraction at or below which it is unacceptable
    method: str = MISSING  # monte_carlo (rollouts) | exact (tabular return distributions)
    confidence: float = MISSING  # level of the bootstrap intervals
    bootstrap: int = MISSING  # bootstrap resamples (0: no intervals)
    bootstrap_seed: int = MISSING
    upper: str = MISSING  # max: two-sided bounds (the thesis's) | none: only the lower tail
    sequential: bool = False  # roll user policies out in batches until the verdict settles
    batch: int = 50  # sequential: rollouts per policy between two looks
    max_rollouts: int | None = None  # sequential: cap per policy (null: rollout.n)
    tolerance: float = 0.0  # absolute slack subtracted from the lower bound (zero-width bounds)
    features: Any = None  # bounds on the task's measures, e.g. {failure_rate: {max: 0.05}}
                          # (docs/method.md; untyped: a typed dict refuses new keys in struct)


@dataclass
class RelearnConfig:
    name: str = MISSING  # filter (IRL on the kept demonstrations) | tiebreak (epsilon-constrained)
    epsilon: float | None = None  # tiebreak: true-reward slack per decision
    strength: float | None = None  # prior: prior precision, divided by the kept demonstrations
    prior_rollouts: int | None = None  # prior: optimal rollouts the prior's reward is fitted on
    weight: float | None = None  # failures: weight c in [0, 1) of the removed demonstrations


@dataclass
class PreferenceTerm:
    cells: list[str] = field(default_factory=list)  # map characters or "row,col"
    add: float | None = None  # added to the arrival reward of those cells
    value: float | None = None  # replaces the arrival reward of those cells
    failures: bool = False  # instead of cells: the task's failure transitions (a cliff, a bomb)


@dataclass
class PersonaConfig:
    # A persona entry: absent keys mean "no such term" (no preferences, no driver, no file);
    # rationality and gamma are the Boltzmann demonstrator's β and discount when not given.
    env: str = MISSING  # the env name or kind this persona is written for
    description: str = ""
    rationality: float = 10.0  # β of the Boltzmann-rational demonstrator
    gamma: float = 1.0  # the persona's own planning discount
    preferences: list[PreferenceTerm] = field(default_factory=list)
    driver: dict[str, Any] = field(default_factory=dict)  # highway: ScriptedDriver parameters
    recorded: str | None = None  # highway: directory of keyboard-recorded episodes (instead)
    params: dict[str, Any] = field(default_factory=dict)  # a user task's own persona parameters
    minari: str | None = None  # demonstrations from this Minari dataset id (instead)


@dataclass
class DemosConfig:
    n: int = MISSING  # demonstrations per persona
    seed: int = MISSING
    keyboard_persona: str = MISSING  # record-keyboard saves to <root>/keyboard/<name>
    minari_root: str | None = None  # where personas' Minari datasets live (null: Minari's own)


@dataclass
class RolloutConfig:
    n: int = MISSING  # rollouts per policy
    seed: int = MISSING


@dataclass
class SweepConfig:
    costs: list[float] = MISSING  # cost-sweep: the costs δ of env.cost (thesis 3.2)
    persona: str | None = None  # the persona to track (default: the first)


@dataclass
class ArtifactsConfig:
    root: str = MISSING
    lock_timeout: float | None = None  # s to wait for another run's lock (null: no limit)


@dataclass
class RunnerConfig:
    name: str = MISSING  # local (process pool) | ray
    workers: int | None = None  # local: processes (null: the CPU count)
    chunk: int = MISSING  # episodes per task sent to a worker
    address: str | None = None  # ray: null (start a local instance) | auto | ray://host:port
    num_cpus: int | None = None  # ray: CPUs of a local instance (null: all)
    object_store_mb: float | None = None  # ray: object store of a local instance, MiB


@dataclass
class LimitsConfig:
    memory_gb: float | None = None  # refuse runs estimated to need more (null: 80 % of RAM)


@dataclass
class TiebreakConfig:
    env: EnvConfig = MISSING
    learner: LearnerConfig = MISSING
    irl: IRLConfig = MISSING
    risk: RiskConfig = MISSING
    relearn: RelearnConfig = MISSING
    personas: dict[str, PersonaConfig] = MISSING
    demos: DemosConfig = MISSING
    rollout: RolloutConfig = MISSING
    artifacts: ArtifactsConfig = MISSING
    sweep: SweepConfig = MISSING
    limits: LimitsConfig = MISSING
    runner: RunnerConfig = MISSING
    seed: int = MISSING
    plots: bool = MISSING
    profile: str = "default"  # the rules that resolve the auto groups: default | thesis
    resolved: dict[str, str] = field(default_factory=dict)  # the defaults resolved, and why
                                                            # (written by compose; read-only)


def register() -> None:
    ConfigStore.instance().store(name="tiebreak_schema", node=TiebreakConfig)


def _check(ok: bool, key: str, value: Any, rule: str) -> None:
    if not ok:
        raise ConfigError(f"{key}={value} is out of range: must be {rule}")


_NAME = re.compile(r"[A-Za-z0-9_][A-Za-z0-9_.-]{0,63}")  # fullmatch: "$" passes "a\n"
LIMIT = 1e6  # |value| above which a reward, cost or rationality is surely a typo (overflows)


def _finite(node: Any, path: str) -> None:
    """Every float of the config is finite (NaN and inf would reach bounds and JSON)."""
    if isinstance(node, dict):
        for k, v in node.items():
            _finite(v, f"{path}.{k}" if path else str(k))
    elif isinstance(node, list):
        for i, v in enumerate(node):
            _finite(v, f"{path}[{i}]")
    elif isinstance(node, float) and not math.isfinite(node):
        raise ConfigError(f"{path}={node} is not a finite number")


def validate(cfg: DictConfig) -> None:
    """Range and consistency checks; raises :class:`ConfigError` naming the key."""
    c = cfg
    known = {f for f in TiebreakConfig.__dataclass_fields__} | {"hydra"}
    extra = sorted(set(c.keys()) - known)
    if extra:
        raise ConfigError(f"{extra[0]} is not a tiebreak config key (top-level keys: "
                          f"{', '.join(sorted(known - {'hydra'}))})")
    _finite(OmegaConf.to_container(OmegaConf.masked_copy(c, [k for k in c if k != "hydra"]),
                                   resolve=True), "")
    for key in ("seed", "demos.seed", "rollout.seed", "risk.bootstrap_seed", "irl.seed"):
        v = OmegaConf.select(c, key)
        _check(v >= 0, key, v, ">= 0 (a seed)")
    if c.artifacts.lock_timeout is not None:
        _check(c.artifacts.lock_timeout > 0, "artifacts.lock_timeout", c.artifacts.lock_timeout,
               "> 0 s (null: wait)")
    if c.limits.memory_gb is not None:
        _check(c.limits.memory_gb > 0, "limits.memory_gb", c.limits.memory_gb,
               "> 0 (null: 80 % of the machine's memory)")
    if not _NAME.fullmatch(str(c.demos.keyboard_persona)):
        raise ConfigError(f"demos.keyboard_persona={c.demos.keyboard_persona} is not allowed: "
                          "1-64 letters, digits, '_', '-' or '.' (it names a directory)")
    root = str(c.artifacts.root).strip()
    if not root:
        raise ConfigError("artifacts.root is empty: name the directory of the artifact store")
    for key in ("env.step_penalty", "env.cost", "learner.gap_tolerance"):
        v = OmegaConf.select(c, key)
        if v is not None:
            _check(abs(v) <= LIMIT, key, v, f"at most {LIMIT:g} in magnitude")
    if c.learner.gap_tolerance is not None:
        _check(c.learner.gap_tolerance >= 0, "learner.gap_tolerance", c.learner.gap_tolerance,
               ">= 0")
    for i, v in enumerate(c.sweep.costs or []):  # each becomes env.cost in turn
        _check(abs(v) <= LIMIT, f"sweep.costs[{i}]", v, f"at most {LIMIT:g} in magnitude")
    for section in ("reward", "failure"):  # highway's true reward, toy-text failure thresholds
        for k, v in (c.env.get(section) or {}).items():
            for x in v if OmegaConf.is_list(v) or isinstance(v, list | tuple) else [v]:
                if isinstance(x, int | float) and not isinstance(x, bool):
                    _check(abs(x) <= LIMIT, f"env.{section}.{k}", x,
                           f"at most {LIMIT:g} in magnitude")
    for ch, spec in (c.env.legend or {}).items():
        for k in ("reward", "cost"):
            v = spec.get(k)
            if isinstance(v, int | float):
                _check(abs(v) <= LIMIT, f"env.legend.{ch}.{k}", v,
                       f"at most {LIMIT:g} in magnitude")
    for key in ("learner.gamma", "irl.gamma", "irl.planner_gamma", "risk.gamma"):
        v = OmegaConf.select(c, key)
        _check(0.0 < v <= 1.0, key, v, "in (0, 1]")
    if c.env.slip is not None:
        _check(0.0 <= c.env.slip <= 1.0, "env.slip", c.env.slip, "in [0, 1]")
    for k, v in (c.env.noise or {}).items():
        _check(v >= 0, f"env.noise.{k}", v, ">= 0")
    if c.env.horizon is not None:
        _check(c.env.horizon >= 1, "env.horizon", c.env.horizon, ">= 1")
    _check(0.0 < c.risk.percentile < 100.0, "risk.percentile", c.risk.percentile, "in (0, 100)")
    _check(0.0 <= c.risk.unacceptable < c.risk.acceptable <= 1.0, "risk.acceptable",
           f"{c.risk.acceptable} (unacceptable={c.risk.unacceptable})",
           "0 <= risk.unacceptable < risk.acceptable <= 1")
    if c.learner.epsilon is not None:
        _check(0.0 <= c.learner.epsilon <= 1.0, "learner.epsilon", c.learner.epsilon, "in [0, 1]")
    if c.learner.alpha is not None:
        _check(0.0 < c.learner.alpha <= 1.0, "learner.alpha", c.learner.alpha, "in (0, 1]")
    for key in ("learner.episodes", "learner.check_every", "irl.iterations", "demos.n",
                "rollout.n"):
        v = OmegaConf.select(c, key)
        if v is not None:
            _check(v >= 1, key, v, ">= 1")
    lbfgs_only = c.irl.name in ("boltzmann", "choice")
    if not lbfgs_only or c.irl.lr is not None:  # (boltzmann and choice run L-BFGS only)
        _check(c.irl.lr is not None and c.irl.lr > 0 and math.isfinite(c.irl.lr), "irl.lr",
               c.irl.lr, "> 0")
    if c.irl.name != "boltzmann" and c.irl.tau is not None:
        raise ConfigError(f"irl.tau applies to irl=boltzmann, not irl={c.irl.name}")
    if not lbfgs_only and (c.irl.anchor is not None or c.irl.selection is not None):
        raise ConfigError("irl.anchor and irl.selection apply to irl=boltzmann and irl=choice, "
                          f"not irl={c.irl.name}")
    if c.irl.name == "choice":
        for key in ("optimizer", "user_policy", "folds", "lr", "hidden", "weight_decay",
                    "patience"):
            if OmegaConf.select(c, f"irl.{key}") is not None:
                raise ConfigError(f"irl.{key} does not apply to irl=choice: it runs L-BFGS on "
                                  "the choice likelihood, its penalty chosen by the information "
                                  "criterion, and its user policy is the planner")
        _check(c.irl.tolerance is not None and c.irl.tolerance >= 0
               and math.isfinite(c.irl.tolerance), "irl.tolerance", c.irl.tolerance, ">= 0")
    if c.irl.name == "choice" and c.irl.selection not in (None, "auto", "ic"):
        raise ConfigError(f"irl.selection={c.irl.selection} does not apply to irl=choice: its "
                          "penalty is chosen by the information criterion (auto or ic)")
    if c.irl.name == "boltzmann":
        _check(c.irl.tau is not None and 1e-6 <= c.irl.tau and math.isfinite(c.irl.tau),
               "irl.tau", c.irl.tau, ">= 1e-06 (a smooth backup)")
        if c.irl.optimizer is not None:
            raise ConfigError(f"irl.optimizer={c.irl.optimizer} applies to irl=maxent: "
                              "irl=boltzmann runs L-BFGS")
    if c.irl.l2 is not None:
        _check(c.irl.l2 >= 0, "irl.l2", c.irl.l2, ">= 0")
    if c.irl.name == "choice" and c.irl.l2 is None and not c.irl.l2_grid:
        raise ConfigError("irl.l2=null chooses the penalty from irl.l2_grid: it needs a "
                          "non-empty irl.l2_grid (or set irl.l2)")
    if (c.irl.name == "maxent" and c.irl.optimizer is not None or c.irl.name == "boltzmann") and (
            c.irl.l2 is None) and (
            not c.irl.l2_grid or c.irl.folds is None and c.irl.selection != "ic"):
        raise ConfigError("irl.l2=null chooses the penalty by held-out likelihood: it needs a "
                          "non-empty irl.l2_grid and irl.folds >= 2 (or set irl.l2)")
    for lam in c.irl.l2_grid or []:
        _check(lam >= 0 and math.isfinite(lam), "irl.l2_grid", lam, "finite and >= 0")
    if c.irl.selection not in (None, "auto", "cv", "ic"):
        raise ConfigError(f"irl.selection={c.irl.selection} is unknown: expected auto (an "
                          "information criterion up to 256 weights, else cross-validation), "
                          "cv or ic")
    if c.irl.folds is not None:
        _check(c.irl.folds >= 2, "irl.folds", c.irl.folds, ">= 2")
    if c.irl.optimizer not in (None, "newton", "lbfgs", "adam"):
        raise ConfigError(f"irl.optimizer={c.irl.optimizer} is unknown: expected newton, lbfgs "
                          "or adam")
    if c.irl.user_policy not in (None, "mode", "greedy"):
        raise ConfigError(f"irl.user_policy={c.irl.user_policy} is unknown: expected mode (the "
                          "MaxEnt model's most likely action) or greedy (the hard planner's)")
    if c.relearn.epsilon is not None:
        _check(c.relearn.epsilon >= 0, "relearn.epsilon", c.relearn.epsilon, ">= 0")
    if c.relearn.strength is not None:
        _check(c.relearn.strength >= 0 and math.isfinite(c.relearn.strength),
               "relearn.strength", c.relearn.strength, ">= 0")
    if c.relearn.prior_rollouts is not None:
        _check(c.relearn.prior_rollouts >= 2, "relearn.prior_rollouts", c.relearn.prior_rollouts,
               ">= 2")
    if c.relearn.weight is not None:
        _check(0.0 <= c.relearn.weight < 1.0, "relearn.weight", c.relearn.weight, "in [0, 1)")
    if c.risk.upper not in ("max", "none"):
        raise ConfigError(f"risk.upper={c.risk.upper} is unknown: expected max (two-sided "
                          "bounds) or none (only the lower tail is risk)")
    if c.risk.method not in ("monte_carlo", "exact"):
        raise ConfigError(f"risk.method={c.risk.method} is unknown: expected monte_carlo or exact")
    _check(0.0 < c.risk.confidence < 1.0, "risk.confidence", c.risk.confidence, "in (0, 1)")
    _check(c.risk.bootstrap >= 0, "risk.bootstrap", c.risk.bootstrap, ">= 0")
    _check(c.risk.batch >= 1, "risk.batch", c.risk.batch, ">= 1")
    _check(0.0 <= c.risk.tolerance <= LIMIT, "risk.tolerance", c.risk.tolerance,
           f"in [0, {LIMIT:g}]")
    if c.runner.name not in ("local", "ray"):
        raise ConfigError(f"runner={c.runner.name} is unknown: expected local or ray")
    _check(c.runner.chunk >= 1, "runner.chunk", c.runner.chunk, ">= 1")
    if c.runner.workers is not None:
        _check(c.runner.workers >= 1, "runner.workers", c.runner.workers, ">= 1")
    if c.runner.num_cpus is not None:
        _check(c.runner.num_cpus >= 1, "runner.num_cpus", c.runner.num_cpus, ">= 1")
    if c.runner.name == "ray":
        import importlib.util

        if importlib.util.find_spec("ray") is None:
            raise ConfigError("runner=ray needs Ray: pip install 'tiebreak[ray]'")
    if c.risk.max_rollouts is not None:
        _check(c.risk.max_rollouts >= 1, "risk.max_rollouts", c.risk.max_rollouts, ">= 1")
    if c.irl.name not in ("maxent", "deep_maxent", "boltzmann", "choice"):
        raise ConfigError(f"irl.name={c.irl.name} is unknown: expected maxent, deep_maxent, "
                          "boltzmann or choice")
    if c.irl.weight_decay is not None:
        _check(c.irl.weight_decay >= 0, "irl.weight_decay", c.irl.weight_decay, ">= 0")
    if any(h < 1 for h in c.irl.hidden or []):
        raise ConfigError(f"irl.hidden={list(c.irl.hidden)} is out of range: widths must be >= 1")
    if not c.personas:
        raise ConfigError("no personas configured: select a personas group or add one")
    for name, p in c.personas.items():
        if not _NAME.fullmatch(str(name)):
            raise ConfigError(f"persona name {str(name)[:40]!r} is not allowed: 1-64 letters, "
                              "digits, '_', '-' or '.' (it names files)")
        _check(p.rationality <= LIMIT, f"personas.{name}.rationality", p.rationality,
               f"at most {LIMIT:g}")
        for i, term in enumerate(p.preferences):
            for k in ("add", "value"):
                v = getattr(term, k)
                if v is not None:
                    _check(abs(v) <= LIMIT, f"personas.{name}.preferences[{i}].{k}", v,
                           f"at most {LIMIT:g} in magnitude")
        if p.env != c.env.kind and p.env != c.env.name:
            raise ConfigError(f"persona {name!r} is for env {p.env!r} but env={c.env.name}; "
                              "select personas written for this env")
        _check(p.rationality > 0, f"personas.{name}.rationality", p.rationality, "> 0")
        _check(0.0 < p.gamma <= 1.0, f"personas.{name}.gamma", p.gamma, "in (0, 1]")
        for i, term in enumerate(p.preferences):
            if not term.cells and not term.failures:
                raise ConfigError(f"personas.{name}.preferences[{i}] names no cells")
            if term.add is None and term.value is None:
                raise ConfigError(f"personas.{name}.preferences[{i}] has neither add nor value: "
                                  "it would change nothing")
