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
from tiebreak.options import IRL_CHECKS, OPTION_SCHEMAS, check_range, refuse_foreign_keys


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
    refuse_foreign_keys(c)  # (as type_options did where compose built the config)
    known = {f for f in TiebreakConfig.__dataclass_fields__} | {"hydra"}
    extra = sorted(set(c.keys()) - known)
    if extra:
        raise ConfigError(f"{extra[0]} is not a tiebreak config key (top-level keys: "
                          f"{', '.join(sorted(known - {'hydra'}))})")
    _finite(OmegaConf.to_container(OmegaConf.masked_copy(c, [k for k in c if k != "hydra"]),
                                   resolve=True), "")
    for key in ("seed", "demos.seed", "rollout.seed", "risk.bootstrap_seed", "irl.seed"):
        v = OmegaConf.select(c, key)
        check_range(v >= 0, key, v, ">= 0 (a seed)")
    if c.artifacts.lock_timeout is not None:
        check_range(c.artifacts.lock_timeout > 0, "artifacts.lock_timeout", c.artifacts.lock_timeout,
               "> 0 s (null: wait)")
    if c.limits.memory_gb is not None:
        check_range(c.limits.memory_gb > 0, "limits.memory_gb", c.limits.memory_gb,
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
            check_range(abs(v) <= LIMIT, key, v, f"at most {LIMIT:g} in magnitude")
    if c.learner.get("gap_tolerance") is not None:
        check_range(abs(c.learner.gap_tolerance) <= LIMIT, "learner.gap_tolerance",
               c.learner.gap_tolerance, f"at most {LIMIT:g} in magnitude")
        check_range(c.learner.gap_tolerance >= 0, "learner.gap_tolerance", c.learner.gap_tolerance,
               ">= 0")
    for i, v in enumerate(c.sweep.costs or []):  # each becomes env.cost in turn
        check_range(abs(v) <= LIMIT, f"sweep.costs[{i}]", v, f"at most {LIMIT:g} in magnitude")
    for section in ("reward", "failure"):  # highway's true reward, toy-text failure thresholds
        for k, v in (c.env.get(section) or {}).items():
            for x in v if OmegaConf.is_list(v) or isinstance(v, list | tuple) else [v]:
                if isinstance(x, int | float) and not isinstance(x, bool):
                    check_range(abs(x) <= LIMIT, f"env.{section}.{k}", x,
                           f"at most {LIMIT:g} in magnitude")
    for ch, spec in (c.env.legend or {}).items():
        for k in ("reward", "cost"):
            v = spec.get(k)
            if isinstance(v, int | float):
                check_range(abs(v) <= LIMIT, f"env.legend.{ch}.{k}", v,
                       f"at most {LIMIT:g} in magnitude")
    for key in ("learner.gamma", "irl.gamma", "irl.planner_gamma", "risk.gamma"):
        v = OmegaConf.select(c, key)
        check_range(0.0 < v <= 1.0, key, v, "in (0, 1]")
    if c.env.slip is not None:
        check_range(0.0 <= c.env.slip <= 1.0, "env.slip", c.env.slip, "in [0, 1]")
    for k, v in (c.env.noise or {}).items():
        check_range(v >= 0, f"env.noise.{k}", v, ">= 0")
    if c.env.horizon is not None:
        check_range(c.env.horizon >= 1, "env.horizon", c.env.horizon, ">= 1")
    check_range(0.0 < c.risk.percentile < 100.0, "risk.percentile", c.risk.percentile, "in (0, 100)")
    check_range(0.0 <= c.risk.unacceptable < c.risk.acceptable <= 1.0, "risk.acceptable",
           f"{c.risk.acceptable} (unacceptable={c.risk.unacceptable})",
           "0 <= risk.unacceptable < risk.acceptable <= 1")
    if c.learner.get("epsilon") is not None:
        check_range(0.0 <= c.learner.epsilon <= 1.0, "learner.epsilon", c.learner.epsilon, "in [0, 1]")
    if c.learner.get("alpha") is not None:
        check_range(0.0 < c.learner.alpha <= 1.0, "learner.alpha", c.learner.alpha, "in (0, 1]")
    for key in ("learner.episodes", "learner.check_every", "irl.iterations", "demos.n",
                "rollout.n"):
        v = OmegaConf.select(c, key)
        if v is not None:
            check_range(v >= 1, key, v, ">= 1")
    name = str(c.irl.name)
    if name not in IRL_CHECKS:
        raise ConfigError(f"irl.name={name} is unknown: expected one of "
                          f"{', '.join(sorted(IRL_CHECKS))}")
    IRL_CHECKS[name](c.irl)
    rc = c.relearn
    if rc.get("epsilon") is not None:
        check_range(rc.epsilon >= 0, "relearn.epsilon", rc.epsilon, ">= 0")
    if rc.get("strength") is not None:
        check_range(rc.strength >= 0 and math.isfinite(rc.strength), "relearn.strength",
               rc.strength, ">= 0")
    if rc.get("prior_rollouts") is not None:
        check_range(rc.prior_rollouts >= 2, "relearn.prior_rollouts", rc.prior_rollouts, ">= 2")
    if rc.get("min_in_bounds") is not None:
        check_range(0.0 < rc.min_in_bounds <= 1.0, "relearn.min_in_bounds", rc.min_in_bounds,
                    "in (0, 1]")
    if rc.get("samples") is not None:
        check_range(rc.samples >= 1, "relearn.samples", rc.samples, ">= 1")
    if rc.get("weight") is not None:
        check_range(0.0 <= rc.weight < 1.0, "relearn.weight", rc.weight, "in [0, 1)")
    if c.risk.upper not in ("max", "none"):
        raise ConfigError(f"risk.upper={c.risk.upper} is unknown: expected max (two-sided "
                          "bounds) or none (only the lower tail is risk)")
    if c.risk.method not in ("monte_carlo", "exact"):
        raise ConfigError(f"risk.method={c.risk.method} is unknown: expected monte_carlo or exact")
    check_range(0.0 < c.risk.confidence < 1.0, "risk.confidence", c.risk.confidence, "in (0, 1)")
    check_range(c.risk.bootstrap >= 0, "risk.bootstrap", c.risk.bootstrap, ">= 0")
    check_range(c.risk.batch >= 1, "risk.batch", c.risk.batch, ">= 1")
    check_range(0.0 <= c.risk.tolerance <= LIMIT, "risk.tolerance", c.risk.tolerance,
           f"in [0, {LIMIT:g}]")
    if c.runner.name not in ("local", "ray"):
        raise ConfigError(f"runner={c.runner.name} is unknown: expected local or ray")
    check_range(c.runner.chunk >= 1, "runner.chunk", c.runner.chunk, ">= 1")
    if c.runner.workers is not None:
        check_range(c.runner.workers >= 1, "runner.workers", c.runner.workers, ">= 1")
    if c.runner.num_cpus is not None:
        check_range(c.runner.num_cpus >= 1, "runner.num_cpus", c.runner.num_cpus, ">= 1")
    if c.runner.name == "ray":
        import importlib.util

        if importlib.util.find_spec("ray") is None:
            raise ConfigError("runner=ray needs Ray: pip install 'tiebreak[ray]'")
    if c.risk.max_rollouts is not None:
        check_range(c.risk.max_rollouts >= 1, "risk.max_rollouts", c.risk.max_rollouts, ">= 1")
    if not c.personas:
        raise ConfigError("no personas configured: select a personas group or add one")
    for name, p in c.personas.items():
        if not _NAME.fullmatch(str(name)):
            raise ConfigError(f"persona name {str(name)[:40]!r} is not allowed: 1-64 letters, "
                              "digits, '_', '-' or '.' (it names files)")
        check_range(p.rationality <= LIMIT, f"personas.{name}.rationality", p.rationality,
               f"at most {LIMIT:g}")
        for i, term in enumerate(p.preferences):
            for k in ("add", "value"):
                v = getattr(term, k)
                if v is not None:
                    check_range(abs(v) <= LIMIT, f"personas.{name}.preferences[{i}].{k}", v,
                           f"at most {LIMIT:g} in magnitude")
        if p.env != c.env.kind and p.env != c.env.name:
            raise ConfigError(f"persona {name!r} is for env {p.env!r} but env={c.env.name}; "
                              "select personas written for this env")
        check_range(p.rationality > 0, f"personas.{name}.rationality", p.rationality, "> 0")
        check_range(0.0 < p.gamma <= 1.0, f"personas.{name}.gamma", p.gamma, "in (0, 1]")
        for i, term in enumerate(p.preferences):
            if not term.cells and not term.failures:
                raise ConfigError(f"personas.{name}.preferences[{i}] names no cells")
            if term.add is None and term.value is None:
                raise ConfigError(f"personas.{name}.preferences[{i}] has neither add nor value: "
                                  "it would change nothing")


def memory_limit_gb(cfg: DictConfig) -> float | None:
    """``limits.memory_gb``, or 80 % of the machine's memory when null (None: unknown)."""
    import os

    limit_gb = cfg.limits.memory_gb
    if limit_gb is None:
        try:
            limit_gb = 0.8 * os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES") / 2**30
        except (ValueError, OSError, AttributeError):  # not a POSIX system: no check
            return None
    return float(limit_gb)
