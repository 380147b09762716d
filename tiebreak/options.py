"""The per-option structured configs of the ``learner``, ``irl`` and ``relearn`` groups: one
schema per option (stored in Hydra's ConfigStore as ``schema/<group>/<option>`` and named first
in the defaults list of the option's file), each IRL option's own value rules, and the typing
of a composed config's option nodes (:func:`type_options`)."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any

from omegaconf import MISSING, DictConfig, OmegaConf, open_dict

from tiebreak.errors import ConfigError


def _auto(name: str, doc: str, schemas: list[type]) -> type:
    """The ``auto`` option's schema: every key of the group's options, untyped and null, so
    that any of them composes until the defaults pick the option, whose own schema then
    types them (its keys are written once, in the options' schemas)."""
    keys: dict[str, None] = {}
    for schema in schemas:
        keys.update(dict.fromkeys(f.name for f in dataclasses.fields(schema) if f.name != "name"))
    cls = dataclasses.make_dataclass(
        name, [("name", str, dataclasses.field(default=MISSING)),
               *((k, Any, dataclasses.field(default=None)) for k in keys)])
    cls.__doc__, cls.__module__ = doc, __name__
    return cls


def check_range(ok: bool, key: str, value: Any, rule: str) -> None:
    if not ok:
        raise ConfigError(f"{key}={value} is out of range: must be {rule}")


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


LEARNER_SCHEMAS: dict[str, type] = {
    "qlearning": QLearningConfig, "value_iteration": ValueIterationConfig,
    "planner": PlannerConfig, "dqn": DQNConfig}
AutoLearnerConfig = _auto("AutoLearnerConfig", "``learner=auto``: the placeholder the defaults resolve.",
                          list(LEARNER_SCHEMAS.values()))
LEARNER_SCHEMAS = {"auto": AutoLearnerConfig, **LEARNER_SCHEMAS}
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
                                       # planner); choice: model | planner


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
class DeepChoiceIRLConfig(IRLBase):
    """``irl=deep_choice``: the choice model with a network reward of the observables."""

    inputs: str = MISSING  # raw: gaps, speeds, heading, crash | kinematics: the Kinematics obs.
    lr: float = MISSING  # Adam step size
    hidden: list[int] = MISSING  # widths of sigmoid hidden layers
    weight_decay: float | None = MISSING  # on the network's weights (null: none)


IRL_SCHEMAS: dict[str, type] = {
    "maxent": MaxEntIRLConfig, "sampled": SampledIRLConfig, "boltzmann": BoltzmannIRLConfig,
    "choice": ChoiceIRLConfig, "deep_maxent": DeepMaxEntIRLConfig,
    "deep_choice": DeepChoiceIRLConfig}
AutoIRLConfig = _auto("AutoIRLConfig", "``irl=auto``: the placeholder the defaults resolve (tiebreak/pipeline/defaults.py).", list(IRL_SCHEMAS.values()))
IRL_SCHEMAS = {"auto": AutoIRLConfig, **IRL_SCHEMAS}
"""``irl=`` option -> its schema, stored in Hydra's ConfigStore as ``schema/irl/<option>``."""


@dataclass
class RelearnBase:
    """``relearn=filter`` (IRL on the kept demonstrations), and the key every re-learning
    method has; the others are subclasses (:data:`RELEARN_SCHEMAS`)."""

    name: str = MISSING  # filter | ties | bounded | segments | prior | failures (docs/method.md)


@dataclass
class TiesConfig(RelearnBase):
    """``relearn=ties``: the recovered reward only breaks ties."""

    epsilon: float | None = MISSING  # true-reward slack per decision (null: the task kind's)


@dataclass
class BoundedConfig(RelearnBase):
    """``relearn=bounded``: the recovered reward planned against the bounds (no keys of its
    own)."""


@dataclass
class SegmentsConfig(RelearnBase):
    """``relearn=segments``: each demonstration up to its first step into a risky state."""

    min_in_bounds: float | None = MISSING  # a state is risky where even the best continuation
    # ends inside the bounds with a lower probability (null: risk.acceptable); highway: where
    # the best first action's lookahead samples are crash-free in a lower share
    samples: int | None = None  # highway: lookahead noise samples per candidate in judging a
    # state (null: 8); tabular tasks judge exactly and refuse it


@dataclass
class PriorConfig(RelearnBase):
    """``relearn=prior``: MAP IRL with a prior centred on the optimal policy's reward."""

    strength: float = MISSING  # prior precision, divided by the kept demonstrations
    prior_rollouts: int = MISSING  # optimal rollouts the prior's reward is fitted on


@dataclass
class FailuresConfig(RelearnBase):
    """``relearn=failures``: the removed demonstrations as negative evidence."""

    weight: float = MISSING  # weight c in [0, 1) of the removed demonstrations


RELEARN_SCHEMAS: dict[str, type] = {
    "filter": RelearnBase, "ties": TiesConfig, "bounded": BoundedConfig,
    "segments": SegmentsConfig, "prior": PriorConfig,
    "failures": FailuresConfig}
AutoRelearnConfig = _auto("AutoRelearnConfig", "``relearn=auto``: the placeholder the defaults resolve.",
                          list(RELEARN_SCHEMAS.values()))
RELEARN_SCHEMAS = {"auto": AutoRelearnConfig, **RELEARN_SCHEMAS}
"""``relearn=`` option -> its schema (``schema/relearn/<option>`` in the ConfigStore)."""

OPTION_SCHEMAS: dict[str, dict[str, type]] = {
    "learner": LEARNER_SCHEMAS, "irl": IRL_SCHEMAS, "relearn": RELEARN_SCHEMAS}
"""Group -> option -> schema: the groups whose options each type their own keys."""


def _finite_positive(ic: Any, key: str, rule: str = "> 0") -> None:
    v = ic.get(key)
    check_range(v is not None and v > 0 and math.isfinite(v), f"irl.{key}", v, rule)


def _check_penalty(ic: Any) -> None:
    if ic.l2 is not None:
        check_range(ic.l2 >= 0, "irl.l2", ic.l2, ">= 0")
    for lam in ic.l2_grid or []:
        check_range(lam >= 0 and math.isfinite(lam), "irl.l2_grid", lam, "finite and >= 0")
    if ic.get("folds") is not None:
        check_range(ic.folds >= 2, "irl.folds", ic.folds, ">= 2")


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
    check_range(ic.tau is not None and 1e-6 <= ic.tau and math.isfinite(ic.tau), "irl.tau", ic.tau,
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


CHOICE_USER_POLICIES = ("model", "planner")
"""``irl.user_policy`` of ``irl=choice``: the policy judged as the user's."""

NETWORK_INPUTS = ("raw", "kinematics")
"""``irl.inputs`` of ``irl=deep_choice``: what its reward network reads
(:func:`tiebreak.envs.highway.observation_inputs`)."""


def _check_choice(ic: Any) -> None:
    """``irl=choice`` (:class:`ChoiceIRLConfig`)."""
    if ic.user_policy not in (None, *CHOICE_USER_POLICIES):  # null: the planner (as before)
        raise ConfigError(f"irl.user_policy={ic.user_policy} is unknown for irl=choice: "
                          "expected model (the fitted choice model, which samples its "
                          "candidates' softmax) or planner (the argmax planner for its reward)")
    check_range(ic.tolerance is not None and ic.tolerance >= 0 and math.isfinite(ic.tolerance),
           "irl.tolerance", ic.tolerance, ">= 0")
    if ic.selection not in ("auto", "ic"):
        raise ConfigError(f"irl.selection={ic.selection} does not apply to irl=choice: its "
                          "penalty is chosen by the information criterion (auto or ic)")
    _check_penalty(ic)
    if ic.l2 is None and not ic.l2_grid:
        raise ConfigError("irl.l2=null chooses the penalty from irl.l2_grid: it needs a "
                          "non-empty irl.l2_grid (or set irl.l2)")


def _check_network(ic: Any) -> None:
    _finite_positive(ic, "lr")
    if ic.weight_decay is not None:
        check_range(ic.weight_decay >= 0, "irl.weight_decay", ic.weight_decay, ">= 0")
    if any(h < 1 for h in ic.hidden or []):
        raise ConfigError(f"irl.hidden={list(ic.hidden)} is out of range: widths must be >= 1")


def _check_deep(ic: Any) -> None:
    """``irl=deep_maxent`` (:class:`DeepMaxEntIRLConfig`)."""
    _check_network(ic)
    _check_user_policy(ic)


def _check_deep_choice(ic: Any) -> None:
    """``irl=deep_choice`` (:class:`DeepChoiceIRLConfig`)."""
    _check_network(ic)
    check_range(ic.iterations >= 1, "irl.iterations", ic.iterations, ">= 1")
    if ic.inputs not in NETWORK_INPUTS:
        raise ConfigError(f"irl.inputs={ic.inputs} is unknown for irl=deep_choice: expected "
                          + " or ".join(NETWORK_INPUTS))
    if ic.user_policy not in (None, *CHOICE_USER_POLICIES):
        raise ConfigError(f"irl.user_policy={ic.user_policy} is unknown for irl=deep_choice: "
                          "expected model or planner")


IRL_CHECKS = {"maxent": _check_maxent, "boltzmann": _check_boltzmann, "choice": _check_choice,
              "deep_maxent": _check_deep, "deep_choice": _check_deep_choice}
"""``irl.name`` -> the method's own value rules (its keys are its schema's)."""


def schema_of(group: str, node: Any) -> type | None:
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


def not_a_key(group: str, key: str, schema: type) -> ConfigError:
    """A key the option's schema lacks: which options have it."""
    schemas = OPTION_SCHEMAS[group]
    chosen = [o for o, s in schemas.items() if s is schema and o != "auto"] or ["auto"]
    having = [o for o, s in schemas.items() if o != "auto" and key in s.__dataclass_fields__]
    if not having:
        return ConfigError(f"{group}.{key} is not a key of any {group} option")
    return ConfigError(f"{group}.{key} does not apply to "
                       f"{' or '.join(f'{group}={o}' for o in chosen)}: it is a key of "
                       f"{', '.join(f'{group}={o}' for o in having)}")


def schema_named(name: str) -> tuple[str, type] | None:
    """``(group, schema)`` of the option schema whose class is called ``name``."""
    return next(((g, s) for g, schemas in OPTION_SCHEMAS.items() for s in schemas.values()
                 if s.__name__ == name), None)


def refuse_foreign_keys(cfg: DictConfig) -> None:
    """A key of a ``learner``/``irl``/``relearn`` node that its option's schema lacks (one
    appended with ``+``): refused, naming the options that have it."""
    for group in OPTION_SCHEMAS:
        schema = schema_of(group, cfg[group])
        extra = [] if schema is None else sorted(
            set(cfg[group].keys()) - set(schema.__dataclass_fields__))
        if extra:
            raise not_a_key(group, extra[0], schema)


def type_options(cfg: DictConfig) -> None:
    """Every ``learner``/``irl``/``relearn`` node typed by its option's schema (a user's own
    option file that names no schema gets the one its ``name`` and keys match), a key the
    schema lacks (``+irl.tau=...``) refused, and no mandatory key left without a value."""
    refuse_foreign_keys(cfg)
    for group in OPTION_SCHEMAS:
        node = cfg[group]
        schema = schema_of(group, node)
        if schema is None:
            continue  # an unknown name: refused by validate and the task, in their words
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
