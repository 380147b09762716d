"""Structured-config schema (registered in Hydra's ConfigStore) and range validation.

The schema types every key, so an unknown key or a wrong type fails when Hydra composes the
config; :func:`validate` then checks ranges and consistency with one readable line per problem.
"""

from __future__ import annotations

import dataclasses
import math
import re
from dataclasses import dataclass, field
from typing import Any

from hydra.core.config_store import ConfigStore
from omegaconf import MISSING, DictConfig, OmegaConf, open_dict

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
class LearnerBase:
    """The keys every learner of the optimal policy has; each ``learner=`` option is a
    subclass (:data:`LEARNER_SCHEMAS`)."""

    name: str = MISSING  # qlearning | value_iteration (tabular); planner | dqn (highway)
    gamma: float = MISSING  # discount of the planning objective


@dataclass
class QLearningConfig(LearnerBase):
    """``learner=qlearning``: tabular Q-learning, checked against value iteration."""

    episodes: int = MISSING  # training episodes
    epsilon: float = MISSING  # epsilon-greedy exploration
    alpha: float = MISSING  # step size
    gap_tolerance: float | None = MISSING  # train until the value gap to value iteration is
                                           # within this (null: learner.episodes, unchecked)
    check_every: int = MISSING  # episodes between two exact checks of that gap
    allow_gap: bool = MISSING  # past learner.episodes: keep the policy (warned) or stop


@dataclass
class ValueIterationConfig(LearnerBase):
    """``learner=value_iteration``: exact backward induction on the task's model."""


@dataclass
class PlannerConfig(LearnerBase):
    """``learner=planner``: highway's lookahead planner on simulator copies."""

    depth: int = MISSING  # decisions simulated after the first (continuation IDLE)
    samples: int = MISSING  # noise samples averaged per first action (at most)
    resample_top: int = MISSING  # samples after the first go to this many best actions
    prune: list[float] = MISSING  # m kept behind/ahead of the ego in simulator copies
    eval_episodes: int = MISSING  # seeded evaluation episodes


@dataclass
class DQNConfig(LearnerBase):
    """``learner=dqn``: Stable-Baselines3 DQN on highway."""

    timesteps: int = MISSING  # environment steps
    learning_rate: float = MISSING
    buffer_size: int = MISSING
    learning_starts: int = MISSING
    batch_size: int = MISSING
    train_freq: int = MISSING
    target_update_interval: int = MISSING
    exploration_fraction: float = MISSING
    net_arch: list[int] = MISSING
    checkpoint_freq: int = MISSING  # steps between checkpoints
    eval_episodes: int = MISSING  # seeded evaluation episodes


@dataclass
class AutoLearnerConfig:
    """``learner=auto``: the placeholder the defaults resolve; any learner's key until then."""

    name: str = MISSING
    gamma: float | None = None
    episodes: int | None = None
    epsilon: float | None = None
    alpha: float | None = None
    gap_tolerance: float | None = None
    check_every: int | None = None
    allow_gap: bool | None = None
    depth: int | None = None
    samples: int | None = None
    resample_top: int | None = None
    prune: list[float] | None = None
    eval_episodes: int | None = None
    timesteps: int | None = None
    learning_rate: float | None = None
    buffer_size: int | None = None
    learning_starts: int | None = None
    batch_size: int | None = None
    train_freq: int | None = None
    target_update_interval: int | None = None
    exploration_fraction: float | None = None
    net_arch: list[int] | None = None
    checkpoint_freq: int | None = None


LEARNER_SCHEMAS: dict[str, type] = {
    "auto": AutoLearnerConfig, "qlearning": QLearningConfig,
    "value_iteration": ValueIterationConfig, "planner": PlannerConfig, "dqn": DQNConfig}
"""``learner=`` option -> its schema (``schema/learner/<option>`` in the ConfigStore)."""


@dataclass
class IRLBase:
    """The keys every IRL method has; each ``irl=`` option is a subclass below (its file
    composes it: ``conf/irl/<option>.yaml`` names ``schema/irl/<option>`` first in its defaults)."""

    name: str = MISSING  # the method (tiebreak/tasks/tabular_irl.py, tasks/highway_irl.py)
    gamma: float = MISSING  # discount of soft planning and of the visitation counts
    iterations: int = MISSING  # optimiser steps
    planner_gamma: float = MISSING  # discount of the user policy's planner
    seed: int = MISSING  # network initialisation and highway background samples
    user_policy: str | None = MISSING  # tabular: mode (of the MaxEnt model) | greedy (hard
                                       # planner); null where the method has one (choice)


@dataclass
class MaxEntIRLConfig(IRLBase):
    """``irl=maxent``: linear MaxEnt IRL (Ziebart 2008) on the task's model."""

    optimizer: str | None = MISSING  # newton | lbfgs | adam (null: the sample-based Adam)
    tolerance: float | None = MISSING  # stop once the dual's gradient norm is at most this
    lr: float | None = MISSING  # Adam step size (optimizer=adam; the sample-based IRL)
    l2: float | None = MISSING  # L2 penalty on the reward weights (null: held-out selection)
    l2_grid: list[float] | None = MISSING  # with l2=null: the candidates
    folds: int | None = MISSING  # with l2=null: cross-validation folds over demonstrations
    absorbing: str | None = MISSING  # zero (terminals absorb at 0) | learned (docs/method.md)


@dataclass
class SampledIRLConfig(MaxEntIRLConfig):
    """``irl=sampled``: linear MaxEnt IRL on importance-weighted samples (highway; its
    ``name`` is ``maxent``)."""

    background_per_policy: int = MISSING  # episodes per background policy
    background_epsilon: float = MISSING  # their uniform-action probability
    rounds: int | None = None  # fits, each after sampling the last fit's epsilon-soft planner
                               # (guided cost learning; null or 1: background only)


@dataclass
class BoltzmannIRLConfig(IRLBase):
    """``irl=boltzmann``: linear, the Boltzmann-rational likelihood of a hard backup."""

    tau: float = MISSING  # temperature of the backup (0 < tau; -> 0: hard max)
    tolerance: float = MISSING  # L-BFGS stops at this gradient norm
    anchor: bool | None = MISSING  # the true reward as a feature outside the penalty (null:
                                   # where the task pays it on arrival)
    l2: float | None = MISSING  # L2 penalty (null: chosen by irl.selection)
    l2_grid: list[float] | None = MISSING  # with l2=null: the candidates
    folds: int | None = MISSING  # with selection=cv: cross-validation folds
    selection: str | None = MISSING  # with l2=null: auto (null: the same) | cv (folds) | ic
                                     # (information criterion)
    absorbing: str | None = MISSING  # zero | learned


@dataclass
class ChoiceIRLConfig(IRLBase):
    """``irl=choice``: a Boltzmann choice model over the lookahead planner's candidates."""

    tolerance: float = MISSING  # L-BFGS stops at this gradient norm
    anchor: bool | None = MISSING  # the true reward as a feature outside the penalty
    l2: float | None = MISSING  # L2 penalty (null: chosen by the information criterion)
    l2_grid: list[float] | None = MISSING  # with l2=null: the candidates
    selection: str = MISSING  # auto | ic (its penalty is chosen by the information criterion)


@dataclass
class DeepMaxEntIRLConfig(IRLBase):
    """``irl=deep_maxent``: a torch network reward (Wulfmeier 2016)."""

    lr: float = MISSING  # Adam step size
    hidden: list[int] = MISSING  # widths of sigmoid hidden layers
    weight_decay: float | None = MISSING  # Adam weight decay (null: none)
    patience: int | None = MISSING  # early stopping: steps without improvement (null: none)
    background_per_policy: int | None = None  # highway: episodes per background policy
    background_epsilon: float | None = None  # highway: their uniform-action probability
    rounds: int | None = None  # highway: 1 (the rounds refit a linear reward)


@dataclass
class AutoIRLConfig:
    """``irl=auto``: the placeholder the defaults resolve (tiebreak/pipeline/defaults.py) and
    compose again as the chosen option; it takes any method's key until then, and the chosen
    method's schema refuses those that do not apply to it."""

    name: str = MISSING
    gamma: float | None = None
    iterations: int | None = None
    planner_gamma: float | None = None
    seed: int | None = None
    user_policy: str | None = None
    optimizer: str | None = None
    tolerance: float | None = None
    lr: float | None = None
    l2: float | None = None
    l2_grid: list[float] | None = None
    folds: int | None = None
    absorbing: str | None = None
    background_per_policy: int | None = None
    background_epsilon: float | None = None
    rounds: int | None = None
    tau: float | None = None
    anchor: bool | None = None
    selection: str | None = None
    hidden: list[int] | None = None
    weight_decay: float | None = None
    patience: int | None = None


IRL_SCHEMAS: dict[str, type] = {
    "auto": AutoIRLConfig, "maxent": MaxEntIRLConfig, "sampled": SampledIRLConfig,
    "boltzmann": BoltzmannIRLConfig, "choice": ChoiceIRLConfig,
    "deep_maxent": DeepMaxEntIRLConfig}
"""``irl=`` option -> its schema, stored in Hydra's ConfigStore as ``schema/irl/<option>``."""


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
    sequential: bool = MISSING  # roll user policies out in batches until the verdict settles
    batch: int = MISSING  # sequential: rollouts per policy between two looks
    max_rollouts: int | None = MISSING  # sequential: cap per policy (null: rollout.n)
    tolerance: float = MISSING  # absolute slack subtracted from the lower bound (zero-width bounds)
    features: Any = None  # bounds on the task's measures, e.g. {failure_rate: {max: 0.05}}
                          # (docs/method.md; untyped: a typed dict refuses new keys in struct)


@dataclass
class RelearnBase:
    """``relearn=filter`` (IRL on the kept demonstrations), and the key every re-learning
    method has; the others are subclasses (:data:`RELEARN_SCHEMAS`)."""

    name: str = MISSING  # filter | ties | segments | prior | failures (docs/method.md)


@dataclass
class TiesConfig(RelearnBase):
    """``relearn=ties`` and ``relearn=segments``: the recovered reward only breaks ties."""

    epsilon: float | None = MISSING  # true-reward slack per decision (null: the task kind's)


@dataclass
class PriorConfig(RelearnBase):
    """``relearn=prior``: MAP IRL with a prior centred on the optimal policy's reward."""

    strength: float = MISSING  # prior precision, divided by the kept demonstrations
    prior_rollouts: int = MISSING  # optimal rollouts the prior's reward is fitted on


@dataclass
class FailuresConfig(RelearnBase):
    """``relearn=failures``: the removed demonstrations as negative evidence."""

    weight: float = MISSING  # weight c in [0, 1) of the removed demonstrations


@dataclass
class AutoRelearnConfig:
    """``relearn=auto``: the placeholder the defaults resolve; any method's key until then."""

    name: str = MISSING
    epsilon: float | None = None
    strength: float | None = None
    prior_rollouts: int | None = None
    weight: float | None = None


RELEARN_SCHEMAS: dict[str, type] = {
    "auto": AutoRelearnConfig, "filter": RelearnBase, "ties": TiesConfig,
    "segments": TiesConfig, "prior": PriorConfig, "failures": FailuresConfig}
"""``relearn=`` option -> its schema (``schema/relearn/<option>`` in the ConfigStore)."""

OPTION_SCHEMAS: dict[str, dict[str, type]] = {
    "learner": LEARNER_SCHEMAS, "irl": IRL_SCHEMAS, "relearn": RELEARN_SCHEMAS}
"""Group -> option -> schema: the groups whose options each type their own keys."""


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
    minari_root: str | None = MISSING  # where personas' Minari datasets live (null: Minari's own)


@dataclass
class RolloutConfig:
    n: int = MISSING  # rollouts per policy
    seed: int = MISSING


@dataclass
class SweepConfig:
    costs: list[float] = MISSING  # cost-sweep: the costs δ of env.cost (thesis 3.2)
    persona: str | None = MISSING  # the persona to track (default: the first)


@dataclass
class ArtifactsConfig:
    root: str = MISSING
    lock_timeout: float | None = MISSING  # s to wait for another run's lock (null: no limit)


@dataclass
class RunnerConfig:
    name: str = MISSING  # local (process pool) | ray
    workers: int | None = MISSING  # local: processes (null: the CPU count)
    chunk: int = MISSING  # episodes per task sent to a worker
    address: str | None = MISSING  # ray: null (start a local instance) | auto | ray://host:port
    num_cpus: int | None = MISSING  # ray: CPUs of a local instance (null: all)
    object_store_mb: float | None = MISSING  # ray: object store of a local instance, MiB


@dataclass
class LimitsConfig:
    memory_gb: float | None = MISSING  # refuse runs estimated to need more (null: 80 % of RAM)


@dataclass
class TiebreakConfig:
    env: EnvConfig = MISSING
    learner: Any = MISSING  # one of LEARNER_SCHEMAS, as the learner option's file composes it
    irl: Any = MISSING  # one of IRL_SCHEMAS, as the irl option's file composes it
    risk: RiskConfig = MISSING
    relearn: Any = MISSING  # one of RELEARN_SCHEMAS, as the relearn option's file composes it
    personas: dict[str, PersonaConfig] = MISSING
    demos: DemosConfig = MISSING
    rollout: RolloutConfig = MISSING
    artifacts: ArtifactsConfig = MISSING
    sweep: SweepConfig = MISSING
    limits: LimitsConfig = MISSING
    runner: RunnerConfig = MISSING
    seed: int = MISSING
    plots: bool = MISSING
    profile: str = MISSING  # the rules that resolve the auto groups: default | thesis
    resolved: dict[str, str] = field(default_factory=dict)  # the defaults resolved, and why
                                                            # (written by compose; read-only)


def register() -> None:
    cs = ConfigStore.instance()
    cs.store(name="tiebreak_schema", node=TiebreakConfig)
    for group, schemas in OPTION_SCHEMAS.items():
        for option, schema in schemas.items():
            cs.store(group=f"schema/{group}", name=option, node=schema)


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


def _finite_positive(ic: Any, key: str, rule: str = "> 0") -> None:
    v = ic.get(key)
    _check(v is not None and v > 0 and math.isfinite(v), f"irl.{key}", v, rule)


def _check_penalty(ic: Any) -> None:
    if ic.l2 is not None:
        _check(ic.l2 >= 0, "irl.l2", ic.l2, ">= 0")
    for lam in ic.l2_grid or []:
        _check(lam >= 0 and math.isfinite(lam), "irl.l2_grid", lam, "finite and >= 0")
    if ic.get("folds") is not None:
        _check(ic.folds >= 2, "irl.folds", ic.folds, ">= 2")


def _check_user_policy(ic: Any) -> None:
    if ic.user_policy not in (None, "mode", "greedy"):
        raise ConfigError(f"irl.user_policy={ic.user_policy} is unknown: expected mode (the "
                          "MaxEnt model's most likely action) or greedy (the hard planner's)")


def _check_maxent(ic: Any) -> None:
    """``irl=maxent`` and ``irl=sampled`` (:class:`MaxEntIRLConfig`)."""
    _finite_positive(ic, "lr")
    if ic.optimizer not in (None, "newton", "lbfgs", "adam"):
        raise ConfigError(f"irl.optimizer={ic.optimizer} is unknown: expected newton, lbfgs "
                          "or adam")
    _check_penalty(ic)
    if ic.optimizer is not None and ic.l2 is None and (not ic.l2_grid or ic.folds is None):
        raise ConfigError("irl.l2=null chooses the penalty by held-out likelihood: it needs a "
                          "non-empty irl.l2_grid and irl.folds >= 2 (or set irl.l2)")
    _check_user_policy(ic)


def _check_boltzmann(ic: Any) -> None:
    """``irl=boltzmann`` (:class:`BoltzmannIRLConfig`)."""
    _check(ic.tau is not None and 1e-6 <= ic.tau and math.isfinite(ic.tau), "irl.tau", ic.tau,
           ">= 1e-06 (a smooth backup)")
    if ic.selection not in (None, "auto", "cv", "ic"):
        raise ConfigError(f"irl.selection={ic.selection} is unknown: expected auto (an "
                          "information criterion up to 256 weights, else cross-validation), "
                          "cv or ic")
    _check_penalty(ic)
    if ic.l2 is None and (not ic.l2_grid or ic.folds is None and ic.selection != "ic"):
        raise ConfigError("irl.l2=null chooses the penalty by held-out likelihood: it needs a "
                          "non-empty irl.l2_grid and irl.folds >= 2 (or set irl.l2)")
    _check_user_policy(ic)


def _check_choice(ic: Any) -> None:
    """``irl=choice`` (:class:`ChoiceIRLConfig`)."""
    if ic.user_policy is not None:
        raise ConfigError("irl.user_policy does not apply to irl=choice: its user policy is "
                          "the planner for the fitted reward")
    _check(ic.tolerance is not None and ic.tolerance >= 0 and math.isfinite(ic.tolerance),
           "irl.tolerance", ic.tolerance, ">= 0")
    if ic.selection not in ("auto", "ic"):
        raise ConfigError(f"irl.selection={ic.selection} does not apply to irl=choice: its "
                          "penalty is chosen by the information criterion (auto or ic)")
    _check_penalty(ic)
    if ic.l2 is None and not ic.l2_grid:
        raise ConfigError("irl.l2=null chooses the penalty from irl.l2_grid: it needs a "
                          "non-empty irl.l2_grid (or set irl.l2)")


def _check_deep(ic: Any) -> None:
    """``irl=deep_maxent`` (:class:`DeepMaxEntIRLConfig`)."""
    _finite_positive(ic, "lr")
    if ic.weight_decay is not None:
        _check(ic.weight_decay >= 0, "irl.weight_decay", ic.weight_decay, ">= 0")
    if any(h < 1 for h in ic.hidden or []):
        raise ConfigError(f"irl.hidden={list(ic.hidden)} is out of range: widths must be >= 1")
    _check_user_policy(ic)


IRL_CHECKS = {"maxent": _check_maxent, "boltzmann": _check_boltzmann, "choice": _check_choice,
              "deep_maxent": _check_deep}
"""``irl.name`` -> the method's own value rules (its keys are its schema's)."""


def _schema_of(group: str, node: Any) -> type | None:
    """The schema of a ``learner``/``irl``/``relearn`` node: its own, or (a user's option file
    that names none) the first of the group whose ``name`` matches and that has its keys."""
    own = node._metadata.object_type
    if dataclasses.is_dataclass(own):
        return own
    schemas, name, keys = OPTION_SCHEMAS[group], str(node.get("name")), set(node.keys())
    if name in schemas and keys <= set(schemas[name].__dataclass_fields__):
        return schemas[name]
    for option, schema in schemas.items():  # e.g. name maxent with background keys: sampled
        if option != "auto" and keys <= set(schema.__dataclass_fields__):
            return schema
    return schemas.get(name)


def _not_a_key(group: str, key: str, schema: type) -> ConfigError:
    """A key the option's schema lacks: which options have it."""
    schemas = OPTION_SCHEMAS[group]
    chosen = [o for o, s in schemas.items() if s is schema and o != "auto"] or ["auto"]
    having = [o for o, s in schemas.items() if o != "auto" and key in s.__dataclass_fields__]
    if not having:
        return ConfigError(f"{group}.{key} is not a key of any {group} option")
    return ConfigError(f"{group}.{key} does not apply to "
                       f"{' or '.join(f'{group}={o}' for o in chosen)}: it is a key of "
                       f"{', '.join(f'{group}={o}' for o in having)}")


def type_options(cfg: DictConfig) -> None:
    """Every ``learner``/``irl``/``relearn`` node typed by its option's schema (a user's own
    option file that names no schema gets the one its ``name`` and keys match), a key the
    schema lacks (``+irl.tau=...``) refused, and no mandatory key left without a value."""
    for group in OPTION_SCHEMAS:
        node = cfg[group]
        schema = _schema_of(group, node)
        if schema is None:
            continue  # an unknown name: refused by validate and the task, in their words
        extra = sorted(set(node.keys()) - set(schema.__dataclass_fields__))
        if extra:
            raise _not_a_key(group, extra[0], schema)
        if not dataclasses.is_dataclass(node._metadata.object_type):
            try:
                typed = OmegaConf.merge(OmegaConf.structured(schema), node)
            except Exception as e:  # a wrong type: OmegaConf's ValidationError
                raise ConfigError(f"{group}: {str(e).splitlines()[0]}") from e
            with open_dict(cfg):
                cfg[group] = typed
    missing = sorted(m for k in cfg if k != "hydra" and OmegaConf.is_config(cfg[k])
                     for m in OmegaConf.missing_keys(cfg[k]))  # (full keys)
    if missing:
        raise ConfigError(f"{missing[0]} has no value: set it ({missing[0]}=...) or select an "
                          "option file that does")


def validate(cfg: DictConfig) -> None:
    """Range and consistency checks; raises :class:`ConfigError` naming the key."""
    c = cfg
    for group in OPTION_SCHEMAS:  # (type_options has run where compose built the config)
        schema = _schema_of(group, c[group])
        extra = [] if schema is None else sorted(
            set(c[group].keys()) - set(schema.__dataclass_fields__))
        if extra:
            raise _not_a_key(group, extra[0], schema)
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
    for key in ("env.step_penalty", "env.cost"):
        v = OmegaConf.select(c, key)
        if v is not None:
            _check(abs(v) <= LIMIT, key, v, f"at most {LIMIT:g} in magnitude")
    if c.learner.get("gap_tolerance") is not None:
        _check(abs(c.learner.gap_tolerance) <= LIMIT, "learner.gap_tolerance",
               c.learner.gap_tolerance, f"at most {LIMIT:g} in magnitude")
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
    if c.learner.get("epsilon") is not None:
        _check(0.0 <= c.learner.epsilon <= 1.0, "learner.epsilon", c.learner.epsilon, "in [0, 1]")
    if c.learner.get("alpha") is not None:
        _check(0.0 < c.learner.alpha <= 1.0, "learner.alpha", c.learner.alpha, "in (0, 1]")
    for key in ("learner.episodes", "learner.check_every", "irl.iterations", "demos.n",
                "rollout.n"):
        v = OmegaConf.select(c, key)
        if v is not None:
            _check(v >= 1, key, v, ">= 1")
    name = str(c.irl.name)
    if name not in IRL_CHECKS:
        raise ConfigError(f"irl.name={name} is unknown: expected maxent, deep_maxent, "
                          "boltzmann or choice")
    IRL_CHECKS[name](c.irl)
    rc = c.relearn
    if rc.get("epsilon") is not None:
        _check(rc.epsilon >= 0, "relearn.epsilon", rc.epsilon, ">= 0")
    if rc.get("strength") is not None:
        _check(rc.strength >= 0 and math.isfinite(rc.strength), "relearn.strength",
               rc.strength, ">= 0")
    if rc.get("prior_rollouts") is not None:
        _check(rc.prior_rollouts >= 2, "relearn.prior_rollouts", rc.prior_rollouts, ">= 2")
    if rc.get("weight") is not None:
        _check(0.0 <= rc.weight < 1.0, "relearn.weight", rc.weight, "in [0, 1)")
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
