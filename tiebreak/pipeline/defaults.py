"""The method's defaults, resolved from what the task *is* (docs/method.md, "Defaults").

An env file describes a task (its map or id, dynamics, horizon, features, failures); it sets no
learner, IRL, remedy or risk option. Those groups default to ``auto``, and :func:`resolve`
replaces every ``auto`` by the option that one rule table chooses from the task kind's traits
(:class:`~tiebreak.tasks.Task`: ``exact``, ``learners``, ``relearners``,
``relearn_epsilon``). A group the user (or their own env file) chose is never changed.

``profile`` selects the table: ``default`` (the rules below) or ``thesis`` (the thesis's own
choices: Q-learning, MaxEnt IRL, filtering; ``+experiment=thesis``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from omegaconf import DictConfig, OmegaConf

from tiebreak.errors import ConfigError
from tiebreak.tasks import Task, task_class

AUTO = "auto"
GROUPS = ("learner", "irl", "relearn")
PROFILES = ("default", "thesis")


@dataclass(frozen=True)
class Choice:
    """One resolved default."""

    key: str
    """The group (``learner``) or key (``relearn.epsilon``) resolved."""
    value: str
    """The option or value chosen."""
    rule: str
    """Why, in words (``--info``, the run record)."""
    composed: bool = True
    """Whether the config is composed again with it chosen (a group); False: the task applies
    it where the key is null (``relearn.epsilon``), so sweeps and keys do not depend on it."""

    @property
    def override(self) -> str:
        return f"{self.key}={self.value}"


def _learner(cls: type[Task], profile: str, relearn: str | None = None,
             learner: str | None = None) -> Choice:
    if profile == "thesis" and "qlearning" in cls.learners:
        return Choice("learner", "qlearning", "thesis: tabular Q-learning, checked against "
                      "value iteration")
    if cls.exact and "value_iteration" in cls.learners:
        return Choice("learner", "value_iteration", "the task's model is known: plan exactly")
    return Choice("learner", next(iter(cls.learners)), "no model: the task's own learner")


def _irl(cls: type[Task], profile: str, relearn: str | None = None,
         learner: str | None = None) -> Choice:
    if not cls.exact and cls.choice_learner and profile != "thesis" and learner in (
            None, cls.choice_learner):
        return Choice("irl", "deep_choice", "no model, a lookahead planner: a Boltzmann choice "
                      "model over the planner's candidate actions with a network reward of "
                      "highway-env's Kinematics observation after each lookahead decision, "
                      "fitted on the demonstrated decisions")
    if not cls.exact:
        return Choice("irl", "sampled", ("thesis: " if profile == "thesis" else "")
                      + "no model: MaxEnt IRL on importance-weighted samples")
    if profile == "thesis":
        return Choice("irl", "maxent", "thesis: linear MaxEnt IRL")
    method = cls.relearners.get(str(relearn))
    if method is not None and method.needs == "contrasts":
        return Choice("irl", "maxent", f"relearn={relearn} puts a prior on (or contrasts) "
                      "linear MaxEnt IRL's weights")
    return Choice("irl", "boltzmann", "the task's model is known: Boltzmann-rational IRL, "
                  "exact, free of MaxEnt's termination bias (anchored on the true reward where "
                  "it is paid on arrival)")


def _relearn(cls: type[Task], profile: str, relearn: str | None = None,
             learner: str | None = None) -> Choice:
    if profile != "thesis" and "ties" in tuple(cls.relearners):
        return Choice("relearn", "ties", "the preference may only break ties among "
                      "actions within relearn.epsilon of the best true-reward value")
    return Choice("relearn", "filter", ("thesis: " if profile == "thesis" else "")
                  + "MaxEnt IRL again on the demonstrations within the bounds")


RULES = {"learner": _learner, "irl": _irl, "relearn": _relearn}


def pending(cfg: DictConfig) -> list[str]:
    """The groups of ``cfg`` still at ``auto``."""
    return [g for g in GROUPS if str(OmegaConf.select(cfg, f"{g}.name")) == AUTO]


def choices(cfg: DictConfig) -> list[Choice]:
    """The defaults to resolve in ``cfg`` (composed with its ``auto`` groups): one
    :class:`Choice` per ``auto`` group, and the values that follow from them."""
    profile = str(cfg.get("profile", "default"))
    if profile not in PROFILES:
        raise ConfigError(f"profile={profile} is unknown: expected {' or '.join(PROFILES)}")
    cls = task_class(str(cfg.env.kind))
    chosen = str(OmegaConf.select(cfg, "relearn.name"))
    learner = str(OmegaConf.select(cfg, "learner.name"))
    if learner == AUTO:  # the learner the rules resolve (the IRL may depend on it)
        learner = _learner(cls, profile).value
    out = [RULES[g](cls, profile, chosen, learner) for g in pending(cfg)]
    relearn = next((c.value for c in out if c.key == "relearn"), cfg.relearn.get("name"))
    method = cls.relearners.get(str(relearn))
    if method is not None and method.slack and OmegaConf.select(cfg, "relearn.epsilon") is None:
        out.append(Choice("relearn.epsilon", f"{cls.relearn_epsilon:g}",
                          f"the task kind's slack per decision ({cls.kind})", composed=False))
    return out


def record(found: list[Choice]) -> dict[str, str]:
    """What the config's ``resolved`` key keeps of the choices (key -> "value: rule")."""
    return {c.key: f"{c.value}: {c.rule}" for c in found}


def resolved_lines(cfg: DictConfig) -> list[str]:
    """``--info``'s lines for the resolved defaults of a composed config."""
    node: Any = cfg.get("resolved") or {}
    if not node:
        return ["Resolved defaults: none (every group was chosen)"]
    return ["Resolved defaults (key: option: why):"] + [f"  {k}: {v}" for k, v in node.items()]
