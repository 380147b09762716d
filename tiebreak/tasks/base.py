"""The task protocol: everything that differs between env kinds, and nothing else.

The pipeline (:mod:`tiebreak.pipeline`) writes the stages, the artifact keys, the evaluate loop,
the CLI and the report once, against :class:`Task`. A task kind implements how to train the
optimal policy, make demonstrations, recover a user's reward and policy, roll a policy out into
:class:`~tiebreak.trajectories.Episodes` (true reward per step), value a policy, and its own
measures and figures. Policies are opaque to the pipeline: whatever :meth:`Task.optimal_policy`
and :meth:`Task.user_policy` return is only ever handed back to the same task.

Tasks are registered by ``env.kind`` (:mod:`tiebreak.tasks`); see docs/architecture.md for a
walkthrough of adding one.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np
from omegaconf import DictConfig

from tiebreak.errors import ConfigError, TiebreakError
from tiebreak.mdp import TabularMDP
from tiebreak.store import Artifact, Outputs
from tiebreak.trajectories import STEP_KEEP, Episodes


@dataclass(frozen=True)
class Recovered:
    """What IRL recovered for one demonstration set."""

    arrays: dict[str, np.ndarray]
    """Saved in the irl artifact (``user_<persona>``); :meth:`Task.user_policy` reads them back.
    Always holds ``loss`` and ``grad_norm`` (one entry per optimiser step)."""
    summary: dict[str, Any] = field(default_factory=dict)
    """Small JSON-able, deterministic facts (iterations, final gradient norm, named weights)."""
    timings: dict[str, float] = field(default_factory=dict)
    """Wall-clock seconds and rates (reported by the irl stage, kept out of verdicts)."""


@dataclass(frozen=True)
class StateGroups:
    """How states map to the cells of a picture (per-state risk, heatmaps)."""

    of_state: np.ndarray
    """``[S]`` group (cell) of every state; -1 for states outside the picture (the sink)."""
    labels: list[list[int]]
    """``[G]`` a JSON-able label of each group (grid: ``[row, col]``)."""
    shape: tuple[int, int] | None = None
    """The picture's ``(rows, cols)`` when groups are cells of a grid."""
    cells: np.ndarray | None = None
    """``[G, 2]`` ``(row, col)`` of each group in that picture."""
    chars: np.ndarray | None = None
    """``[rows, cols]`` map characters drawn over the heatmaps."""

    def picture(self, values: np.ndarray) -> np.ndarray | None:
        """``[G]`` group values as a ``rows x cols`` image (NaN off the groups)."""
        if self.shape is None or self.cells is None:
            return None
        img = np.full(self.shape, np.nan)
        img[tuple(self.cells.T)] = values
        return img


RelearnFit = Callable[..., "tuple[Any, Recovered] | None"]
"""``(task, method, user, kept, setup, removed)`` -> the re-learned policy and what it
recovered, or None when it has nothing to learn from (:meth:`Task.relearn`)."""


@dataclass(frozen=True)
class Relearner:
    """A re-learning method (``relearn.name`` -> this, in :attr:`Task.relearners`)."""

    fit: RelearnFit
    """The method itself."""
    needs: str | None = None
    """What it needs of the IRL method, by the name of the :class:`TabularIRL`-style flag
    (``"stepwise"``: a likelihood over single steps; ``"contrasts"``: linear weights to put a
    prior on or contrast); None: any IRL."""
    slack: bool = False
    """It reads ``relearn.epsilon``, a true-reward slack per decision (null: the task kind's
    :attr:`Task.relearn_epsilon`)."""
    fits_optimal: bool = False
    """It also fits a reward to the optimal policy's rollouts (one more IRL fit per run)."""
    bounded: bool = False
    """It plans against the risk bounds themselves (``fit`` takes them as ``bounds=``)."""
    same_when_all_kept: bool = False
    """With every demonstration kept it re-learns the policy already judged (so evaluate
    reuses that policy's verdict instead of re-learning it)."""


def relearn_filter(task: Task, method: DictConfig, user: Mapping[str, np.ndarray],
                   kept: Episodes | None, setup: Mapping[str, np.ndarray],
                   removed: Episodes | None) -> tuple[Any, Recovered] | None:
    """``filter`` (the thesis's remedy): IRL on the demonstrations kept within the bounds."""
    if kept is None:
        return None
    rec = task.recover(kept, setup)
    return task.user_policy(rec.arrays), rec


def segment_demos(task: Task, method: DictConfig, kept: Episodes | None,
                  removed: Episodes | None) -> tuple[Episodes, float] | None:
    """``relearn=segments``' inputs: every demonstration, within the bounds or not, and the
    ``relearn.min_in_bounds`` of its cut (null: ``risk.acceptable``); None without any."""
    parts = [e for e in (kept, removed) if e is not None]
    if not parts:
        return None
    rho = method.get("min_in_bounds")
    return (Episodes.concat(parts) if len(parts) > 1 else parts[0],
            float(task.cfg.risk.acceptable if rho is None else rho))


def segment_evidence(demos: Episodes, keep: np.ndarray) -> tuple[Episodes, dict[str, Any]]:
    """The demonstrations with the steps ``keep`` ``[N, T]`` marks as their evidence
    (``extras["step_keep"]``), those with none left out, and the counts the summary reports:
    kept steps, their share of all demonstrated steps, demonstrations cut and used."""
    has = keep.any(1)
    evidence = Episodes(demos.actions, demos.rewards, demos.lengths, demos.terminated,
                        demos.states, demos.features,
                        {**demos.extras, STEP_KEEP: keep}).subset(has)
    steps = int(demos.step_mask().sum())
    return evidence, {"kept_steps": int(keep.sum()),
                      "steps_share": float(keep.sum() / max(1, steps)),
                      "cut_demos": int((keep.sum(1) < demos.lengths).sum()),
                      "demos_used": int(has.sum())}


class Task(ABC):
    """One env kind. Subclasses set the class attributes and implement the abstract methods."""

    kind: ClassVar[str]
    """The ``env.kind`` this task is registered under."""
    learners: ClassVar[Mapping[str, Any]]
    """``learner.name`` -> how the task trains with it (the first is the default)."""
    measures: ClassVar[dict[str, str]]
    """Task-specific measures of a policy's episodes: key -> column label. The first is shown
    in the verdict table before and after filtering; all go to ``--json`` and the report."""
    failure_measure: ClassVar[str | None] = None
    """The :attr:`measures` key that is a fraction of failed episodes (a bomb, a crash), if
    any: a user policy that fails far more often than its demonstrations is warned about."""
    relearn_epsilon: ClassVar[float] = 0.5
    """The default ``relearn.epsilon`` of ``relearn=ties``, in the task's own slack units
    (tabular: thesis grid step costs; highway: lookahead units per decision)."""
    exact: ClassVar[bool] = False
    """Whether the task's model is known: :meth:`return_distribution` exists
    (``risk.method=exact``), and the defaults plan and fit IRL exactly (docs/method.md)."""
    model_rollouts: ClassVar[int] = 2000
    """Rollouts of the fitted IRL model's own stochastic policy in the fidelity check (at
    most ``rollout.n``): enough to set its rates against the demonstrations' far wider
    intervals."""
    choice_learner: ClassVar[str | None] = None
    """The learner whose candidate actions a choice model can be fitted over (``irl=choice``,
    the default where the model is unknown and that learner is used): a lookahead planner."""
    value_method: ClassVar[str] = "monte_carlo"
    """How :meth:`value` computes ``J``: ``exact`` or ``monte_carlo`` (reported with EVD)."""

    def __init__(self, cfg: DictConfig):
        self.cfg = cfg

    # ----------------------------------------------------------------- config and keys

    @classmethod
    def check_config(cls, cfg: DictConfig) -> None:
        """Kind-specific range checks (raise :class:`ConfigError`); the learner check is
        generic."""
        return None

    @classmethod
    def estimate_bytes(cls, cfg: DictConfig) -> dict[str, float]:
        """The largest arrays a run of this config would allocate, by name, in bytes (checked
        against ``limits.memory_gb`` before anything runs). Rollout and demonstration arrays are
        estimated from the horizon ``T`` the task reports in :meth:`horizon_of`."""
        T = cls.horizon_of(cfg)
        per_step = 8 * 3 * (T + 1)  # states or features, actions, rewards
        n_pol = 1 + len(cfg.personas)
        out = {"rollout.n": float(cfg.rollout.n) * per_step * n_pol,
               "demos.n": float(cfg.demos.n) * per_step * len(cfg.personas),
               "risk.bootstrap": 8.0 * float(cfg.risk.bootstrap) * min(float(cfg.rollout.n),
                                                                        4096.0)}
        return out

    @classmethod
    def horizon_of(cls, cfg: DictConfig) -> int:
        """Steps per episode of this config (for size estimates)."""
        return int(cfg.env.horizon or 1)

    def key_config(self, stage: str) -> dict[str, Any]:
        """Extra content that defines a stage's artifact (e.g. recorded files' digests)."""
        return {}

    irl_inputs: ClassVar[tuple[str, ...]] = ("demos",)
    """Upstream stages the irl stage reads (a simulator's background needs ``train``)."""

    @property
    @abstractmethod
    def n_actions(self) -> int:
        """Number of discrete actions (demonstration validation)."""

    @property
    def n_states(self) -> int | None:
        """Number of states for tabular tasks (demonstration validation), else None."""
        return None

    def preflight(self) -> None:
        """Check what only the task can check (its env, persona cells, recorded files) before
        the first stage writes anything; raise :class:`ConfigError`."""
        return None

    # ----------------------------------------------------------------- stages

    @abstractmethod
    def train(self) -> Outputs:
        """Learn the optimal policy for the true reward (the train artifact's content)."""

    @abstractmethod
    def optimal_policy(self, train: Artifact) -> Any:
        """The optimal policy stored in a train artifact."""

    def known_episodes(self, train: Artifact) -> Episodes | None:
        """Episodes of the optimal policy already run by :meth:`train` on the rollout seeds
        (the rollout stage reuses those with matching ``extras["seeds"]``)."""
        return None

    @abstractmethod
    def demonstrate(self, name: str, persona: Mapping[str, Any], n: int,
                    seeds: np.random.SeedSequence) -> Episodes:
        """``n`` demonstrations of one persona (its config node as plain containers)."""

    def oracle_policy(self, name: str, persona: Mapping[str, Any]) -> Any | None:
        """The policy optimal for the persona's *own* reward, planned exactly: a deterministic
        policy in this task's format (:meth:`return_distribution` and :meth:`rollout` take it),
        whose verdict is the one the demonstrations should lead to (the oracle verdict,
        docs/method.md). A task whose personas are scripted policies rather than rewards
        (highway's drivers) returns the script itself: the demonstrator, rolled out on the
        users' seeds. None (the default) where the task cannot plan the persona's reward
        exactly, or the reward is unknown (demonstrations read from a dataset or a recording).
        """
        return None

    def spaces(self) -> tuple[Any, Any]:
        """Gymnasium observation and action spaces of this task's episodes (the observation is
        the tabular state or the simulator features): the layout of exported datasets."""
        raise ConfigError(f"env={self.cfg.env.name} has no dataset layout")

    def imported(self, episodes: Episodes) -> Episodes:
        """Episodes read from a dataset, made this task's own (e.g. the true reward recomputed
        from the model, padding states set to the sink); validated by the caller."""
        return episodes

    def model(self) -> TabularMDP | None:
        """The task's tabular model where it has one (an :attr:`exact` task holds it as
        ``mdp``), else None."""
        mdp = getattr(self, "mdp", None) if self.exact else None
        return mdp if isinstance(mdp, TabularMDP) else None

    def episode_horizon(self) -> int:
        """Steps per episode of this task: its model's horizon where it has one (the env may
        set it), else :meth:`horizon_of` the config. Read datasets are held to it."""
        mdp = self.model()
        return int(mdp.horizon) if mdp is not None else self.horizon_of(self.cfg)

    def check_demos(self, episodes: Episodes, source: str) -> None:
        """Raise :class:`ConfigError` naming ``source``, the episode and the step if read-back
        episodes (raw: states -1 after each episode's end) are impossible in the task's model:
        a state or action out of range, a start state or a transition of probability 0, an
        episode marked terminated in a state that does not end episodes. Tasks without a
        model (simulators) have nothing to check against."""
        mdp = self.model()
        if mdp is None or episodes.states is None:
            return
        problem = impossible_step(mdp, episodes)
        if problem:
            raise ConfigError(f"{source}: {problem}")

    def irl_setup(self, upstream: Mapping[str, Artifact], name: str,
                  persona: Mapping[str, Any]) -> dict[str, np.ndarray]:
        """Arrays one persona's IRL needs besides its demonstrations (a simulator's background
        samples); saved in the irl artifact as ``setup_<persona>`` and handed to
        :meth:`recover` again when the evaluate loop re-learns. Must not depend on the other
        personas."""
        return {}

    @abstractmethod
    def recover(self, demos: Episodes, setup: Mapping[str, np.ndarray]) -> Recovered:
        """Recover a reward from demonstrations and learn the user policy optimal for it."""

    def recover_all(self, jobs: Sequence[tuple[Episodes, Mapping[str, np.ndarray]]],
                    done: Callable[[int], None] = lambda n: None) -> list[Recovered]:
        """:meth:`recover` on every ``(demonstrations, setup)`` pair (one per persona; they
        share nothing), results in order; ``done(n)`` once ``n`` fits have finished. A task
        whose fits release the GIL may run them on threads."""
        out = []
        for i, (demos, setup) in enumerate(jobs):
            out.append(self.recover(demos, setup))
            done(i + 1)
        return out

    def evaluate_workers(self) -> int:
        """Personas the evaluate loop judges at once, on threads: 1 here (a simulator's
        rollouts already fill the runner's processes). A task whose evaluation is array work
        that releases the GIL, and whose methods are safe to call from several threads at
        once, may raise it."""
        return 1

    relearners: ClassVar[Mapping[str, Relearner]] = {
        "filter": Relearner(relearn_filter, same_when_all_kept=True)}
    """``relearn.name`` -> its method; a task kind adds its own (tabular: ``ties``,
    ``bounded``, ``segments``, ``prior``, ``failures``; highway: ``ties``, ``segments``)."""

    def relearn(self, method: DictConfig, user: Mapping[str, np.ndarray], kept: Episodes | None,
                setup: Mapping[str, np.ndarray], removed: Episodes | None = None,
                bounds: Any = None, user_verdict: str | None = None
                ) -> tuple[Any, Recovered] | None:
        """The re-learned policy of ``relearn.name`` (:attr:`relearners`) and what it
        recovered; None when it has nothing to learn from (``kept``: the demonstrations within
        the bounds; ``removed``: those outside, for the methods that use them; ``bounds``: the
        risk bounds, and ``user_verdict`` the user policy's, for the methods that plan against
        them)."""
        r = self.relearners.get(str(method.name))
        if r is None:
            raise ConfigError(f"relearn={method.name} does not apply to env={self.cfg.env.name}")
        if r.bounded:
            if bounds is None:
                raise TiebreakError(f"relearn={method.name} plans against the risk bounds: "
                                    "call relearn with bounds=")
            return r.fit(self, method, user, kept, setup, removed, bounds=bounds,
                         user_verdict=user_verdict)
        return r.fit(self, method, user, kept, setup, removed)

    def preference_value(self, user: Mapping[str, np.ndarray], policy: Any) -> float | None:
        """Expected return of ``policy`` under the persona's recovered reward (exact on tabular
        tasks; None where the task cannot say): the scale of ``preference_kept``."""
        return None

    def persona_value(self, name: str, persona: Mapping[str, Any], policy: Any
                      ) -> float | None:
        """Expected return of ``policy`` under a scripted persona's *own* reward (the true
        reward plus its preference terms; exact on tabular tasks), the scale of
        ``preference_kept_own``; None where the task cannot say or the persona's reward is
        unknown (recorded and Minari demonstrations)."""
        return None

    def preference_returns(self, user: Mapping[str, np.ndarray], episodes: Episodes
                           ) -> np.ndarray | None:
        """``[N]`` return of each episode under the persona's recovered reward, where the task
        cannot value policies exactly (:meth:`preference_value` is None): ``preference_kept``
        is then estimated from rollouts, with a bootstrap interval. None: not reported."""
        return None

    @abstractmethod
    def user_policy(self, recovered: Mapping[str, np.ndarray]) -> Any:
        """The user policy of saved :attr:`Recovered.arrays`."""

    def irl_curve(self) -> tuple[str, str]:
        """What the IRL curve plots: its objective and the optimiser step on its x axis."""
        from tiebreak.irl.curves import curve_axes

        return curve_axes(self.cfg.irl)

    def model_policy(self, recovered: Mapping[str, np.ndarray]) -> Any:
        """The fitted IRL model's own stochastic policy (the demonstrator it believes in, noise
        included), rolled out to tell a noisy demonstrator from a recovered reward that misses
        part of the preference (docs/method.md, "Fidelity"); None where the task has none."""
        return None

    @abstractmethod
    def rollout(self, policy: Any, n: int, seeds: np.random.SeedSequence, label: str,
                known: Episodes | None = None) -> Episodes:
        """``n`` episodes of a policy. Every policy of a run gets the same ``seeds`` (a
        paired comparison); ``known`` episodes may be reused where their seeds match."""

    @abstractmethod
    def value(self, policy: Any, episodes: Episodes) -> float:
        """``J(policy)``: the expected true-reward return (exactly, or from ``episodes``)."""

    def optimal_value(self, policy: Any, episodes: Episodes) -> float:
        """``J`` of the optimum, the reference of EVD (default: :meth:`value`)."""
        return self.value(policy, episodes)

    @abstractmethod
    def measure(self, policy: Any | None, episodes: Episodes) -> dict[str, float]:
        """The :attr:`measures` of a policy (None for demonstrations) and its episodes."""

    def reward_evidence(self, recovered: Mapping[str, np.ndarray], name: str,
                        persona: Mapping[str, Any]) -> dict[str, float] | None:
        """How far the recovered reward lies from the true one and from the persona's own
        where the task knows it (tabular: EPIC distances, :mod:`tiebreak.evaluation.epic`);
        None where the task cannot say."""
        return None

    def per_episode(self, episodes: Episodes) -> dict[str, np.ndarray]:
        """``[N]`` per-episode values of the :attr:`measures` that are means over episodes
        (lane changes, speed), for their intervals in the fidelity check; none by default."""
        return {}

    def return_distribution(self, policy: Any, gamma: float) -> Any:
        """The exact return distribution (:class:`~tiebreak.evaluation.exact.ReturnDistribution`)
        of a policy; only where :attr:`exact`."""
        raise ConfigError(f"risk.method=exact needs a tabular task; env={self.cfg.env.name} "
                          "has none: use risk.method=monte_carlo")

    def return_range(self, gamma: float) -> tuple[float, float] | None:
        """Smallest and largest true return any policy can reach, where the task knows them
        (the evaluate loop warns when the bounds contain all of it)."""
        return None

    def state_groups(self) -> StateGroups | None:
        """Cells for per-state risk and heatmaps (tabular tasks with a picture), else None."""
        return None

    def policy_arrays(self, policy: Any) -> dict[str, np.ndarray]:
        """Arrays describing a policy that the figures use (e.g. expected visits per state)."""
        return {}

    def figures(self, artifacts: Mapping[str, Artifact], personas: list[str]) -> dict[str, Any]:
        """Task-specific matplotlib figures, drawn from saved artifacts only."""
        return {}

    def record_keyboard(self) -> dict[str, Any]:
        """Record a person at the keyboard (``tiebreak record-keyboard``)."""
        raise ConfigError(f"env={self.cfg.env.name} has no keyboard recorder "
                          "(env=highway has one)")


def impossible_step(mdp: TabularMDP, episodes: Episodes) -> str | None:
    """The first step (episode-major) of ``episodes`` the model cannot produce, in words, or
    None. Steps after an episode's end are not looked at."""
    S, A = mdp.n_states, mdp.n_actions
    s = np.asarray(episodes.states, np.int64)
    a = np.asarray(episodes.actions, np.int64)
    N, T = a.shape
    n = np.clip(np.asarray(episodes.lengths, np.int64), 0, T)[:, None]
    t = np.arange(T + 1)[None, :]
    seen = t <= n  # s_0 .. s_len
    acted = (t < n)[:, :T]  # a_0 .. a_{len-1}
    s_ok = (s >= 0) & (s < S)
    a_ok = (a >= 0) & (a < A)
    sc, ac = np.clip(s, 0, S - 1), np.clip(a, 0, A - 1)
    # codes by priority (the lowest wins at one step): 1 state, 2 start, 3 action,
    # 4 transition, 5 terminal flag; written lowest priority first
    code = np.zeros((N, T + 1), np.int8)
    last = sc[np.arange(N), n[:, 0]]
    wrong_end = np.asarray(episodes.terminated, bool) & ~np.asarray(mdp.terminal)[last]
    code[np.arange(N)[wrong_end], n[wrong_end, 0]] = 5
    p = mdp.probability(sc[:, :-1], ac, sc[:, 1:])
    code[:, :T][acted & a_ok & s_ok[:, :-1] & s_ok[:, 1:] & (p <= 0)] = 4
    code[:, :T][acted & ~a_ok] = 3
    code[:, 0][s_ok[:, 0] & (np.asarray(mdp.start)[sc[:, 0]] <= 0)] = 2
    code[seen & ~s_ok] = 1
    hits = np.flatnonzero(code)
    if not len(hits):
        return None
    i, k = divmod(int(hits[0]), T + 1)
    labels = mdp.state_labels

    def named(x: int) -> str:
        lab = labels[x] if 0 <= x < len(labels) else ""
        if not lab or lab == f"s{x}":
            return str(x)
        return f"{x} {lab}" if lab.startswith("(") else f"{x} ({lab})"

    where = f"episode {i} step {k}"
    c = int(code[i, k])
    if c == 1:
        return f"{where}: state {s[i, k]} is outside the model's states 0..{S - 1}"
    if c == 2:
        return f"{where}: start state {named(s[i, 0])} has probability 0 in the model"
    if c == 3:
        return f"{where}: action {a[i, k]} is outside the model's actions 0..{A - 1}"
    if c == 4:
        return (f"{where}: state {named(s[i, k])} -> {named(s[i, k + 1])} under action "
                f"{a[i, k]} has probability 0 in the model")
    return (f"{where}: the episode is marked terminated in state {named(s[i, k])}, which does "
            "not end episodes in the model")


def rollout_seeds(cfg: DictConfig) -> np.random.SeedSequence:
    """The rollout stage's stream: every policy of a run is rolled out on it (paired)."""
    from tiebreak.seeds import stream

    return stream(int(cfg.rollout.seed), "rollout")


def sequential_seeds(cfg: DictConfig, batch: int) -> np.random.SeedSequence:
    """The stream of sequential batch ``batch`` (``risk.sequential``): every user and
    re-learned policy gets the same batches (paired), disjoint from the optimal policy's
    rollout stream, which sets the bounds."""
    from tiebreak.seeds import stream

    return stream(int(cfg.rollout.seed), "rollout", "sequential", str(int(batch)))
