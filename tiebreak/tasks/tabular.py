"""Tabular tasks: any env whose ``unwrapped`` exposes an exact :class:`~tiebreak.mdp.TabularMDP`
(``tabular_model()``). ``env.kind=grid`` builds the grid game from its ASCII map;
``env.kind=factory`` calls a user's ``module:callable``. Both share everything below: exact
planning, Q-learning checked against value iteration, Boltzmann personas, exact MaxEnt IRL,
vectorized rollouts, exact values and return distributions.
"""

from __future__ import annotations

import importlib
import sys
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from functools import cached_property
from typing import Any, ClassVar

import numpy as np

from tiebreak.config import memory_limit_gb, plain
from tiebreak.demos.personas import Persona
from tiebreak.envs.tabular_rollouts import sample_rollouts
from tiebreak.errors import ConfigError, TiebreakError
from tiebreak.learners.qlearning import q_learning
from tiebreak.mdp import (
    TabularMDP,
    boltzmann_policy,
    expected_return,
    finite_horizon_vi,
    greedy_policy,
    state_visitation,
    validate_mdp,
)
from tiebreak.progress import progress
from tiebreak.runners import serial_blas, threads
from tiebreak.store import Artifact, Outputs
from tiebreak.tasks import tabular_budget as budget
from tiebreak.tasks.base import Recovered, Relearner, StateGroups, Task
from tiebreak.tasks.tabular_irl import REFUSED as REFUSED_IRL
from tiebreak.tasks.tabular_irl import TABULAR_IRL, TabularIRL
from tiebreak.tasks.tabular_relearn import NEEDS, TABULAR_RELEARNERS
from tiebreak.trajectories import Episodes

TabularLearner = Callable[[Any, tuple[np.ndarray, float]],
                          tuple[np.ndarray, dict[str, Any], dict[str, np.ndarray]]]
"""A tabular learner: ``(task, (value iteration's policy, its value)) -> (policy, summary,
arrays)``."""


def as_time_indexed(policy: np.ndarray, horizon: int) -> np.ndarray:
    return np.ascontiguousarray(np.broadcast_to(policy, (horizon, *policy.shape[-2:])))


class TabularTask(Task):
    """Shared implementation; subclasses only say how the env is made (:meth:`make_env`)."""

    learners: ClassVar[Mapping[str, TabularLearner]] = {
        "qlearning": lambda task, vi: task._train_q_learning(*vi),
        "value_iteration": lambda task, vi: (vi[0], {"value_gap": 0.0}, {}),
    }
    """``learner.name`` -> ``(policy, summary, arrays)`` from the exact ``(policy, value)``
    of value iteration (the check Q-learning is held to)."""
    irl_methods: ClassVar[Mapping[str, TabularIRL]] = TABULAR_IRL
    """``irl.name`` -> the method (:mod:`tiebreak.tasks.tabular_irl`)."""
    feature_kinds: ClassVar[tuple[str, ...]] = ("state", "cell", "type", "near")
    measures: ClassVar[dict[str, str]] = {"risky_visits": "risky visits",
                                          "failure_rate": "failures"}
    failure_measure: ClassVar[str | None] = "failure_rate"
    exact: ClassVar[bool] = True
    value_method: ClassVar[str] = "exact"
    horizon_from_env: ClassVar[bool] = False
    """The env itself may say how many steps an episode has (``env.horizon`` then optional)."""

    @classmethod
    def horizon_of(cls, cfg: Any) -> int:
        gen = cfg.env.get("generate")
        if cfg.env.horizon is None and gen:
            return 4 * max(int(gen.rows), int(gen.cols if gen.cols is not None else gen.rows))
        return int(cfg.env.horizon or 1)

    @classmethod
    def check_config(cls, cfg: Any) -> None:
        name = str(cfg.irl.name)
        if name not in cls.irl_methods:
            known = ", ".join(f"irl={k}" for k in cls.irl_methods)
            raise ConfigError(REFUSED_IRL.get(
                name, "irl={name} has no fit on a tabular task (env={env}): use one of {known}"
            ).format(name=name, env=cfg.env.name, known=known))
        method = cls.irl_methods[name]
        relearner = cls.relearners.get(str(cfg.relearn.name))
        needs = relearner.needs if relearner is not None else None
        if needs is not None and not getattr(method, needs):
            able = " or ".join(f"irl={k}" for k, m in cls.irl_methods.items()
                               if getattr(m, needs))
            raise ConfigError(f"relearn={cfg.relearn.name} needs {able}, not irl={name}: "
                              + NEEDS[needs])
        method.check(cfg)
        if cfg.relearn.get("samples") is not None:
            raise ConfigError(f"relearn.samples applies to env=highway only: env={cfg.env.name} "
                              "judges a state's risk exactly, on its model")
        if cfg.env.horizon is None and not cfg.env.get("generate") and not cls.horizon_from_env:
            raise ConfigError(f"env={cfg.env.name} sets no env.horizon (steps per episode)")
        kinds = str(cfg.env.features).split("+")
        if not kinds or any(k not in cls.feature_kinds for k in kinds) or len(set(kinds)) < len(
                kinds):
            joined = "'+'-joined distinct " if len(cls.feature_kinds) > 1 else ""
            raise ConfigError(f"env.features={cfg.env.features} is unknown: expected "
                              f"{joined}{' or '.join(cls.feature_kinds)}")

    @classmethod
    def estimate_bytes(cls, cfg: Any) -> dict[str, float]:
        out = super().estimate_bytes(cfg)
        need = budget.map_bytes(cfg, cls.horizon_of(cfg))
        if need is not None:
            out["env.map"] = need
        return out

    irl_threads = staticmethod(budget.irl_threads)
    evaluate_threads = staticmethod(budget.evaluate_threads)

    # ----------------------------------------------------------------- model

    def env_params(self) -> dict[str, Any]:
        """``env`` config without the pipeline's own keys (what the env constructor takes)."""
        return {k: v for k, v in plain(self.cfg.env).items()
                if k not in ("name", "kind", "factory") and v is not None}

    def make_env(self) -> Any:
        raise NotImplementedError

    @cached_property
    def env(self) -> Any:
        env = self.make_env()
        if not hasattr(env.unwrapped, "tabular_model"):
            raise ConfigError(f"env={self.cfg.env.name}: the env has no tabular_model()")
        return env

    @cached_property
    def mdp(self) -> TabularMDP:
        mdp = self.env.unwrapped.tabular_model()
        try:
            validate_mdp(mdp)
        except ValueError as err:
            raise ConfigError(f"env={self.cfg.env.name}: invalid tabular model: {err}") from err
        return mdp

    @property
    def n_actions(self) -> int:
        return self.mdp.n_actions

    @property
    def n_states(self) -> int:
        return self.mdp.n_states

    def states_matching(self, token: str) -> np.ndarray:
        try:
            return np.asarray(self.env.unwrapped.states_matching(token))
        except (ValueError, AttributeError) as err:
            raise ConfigError(f"persona preference: {err}") from err

    @cached_property
    def augmented(self) -> Any:
        """The model with the return so far in the state, on the true reward's lattice
        (:func:`tiebreak.learners.bounded.augment`), for the re-learning methods that plan
        against the bounds (``relearn=bounded``, ``relearn=segments``)."""
        from tiebreak.evaluation.exact import lattice_step
        from tiebreak.learners.bounded import augment

        name = f"relearn={self.cfg.relearn.name}"
        if float(self.cfg.risk.gamma) != 1.0 or float(self.cfg.irl.planner_gamma) != 1.0:
            raise ConfigError(f"{name} plans on the undiscounted return (the bounds' own): it "
                              "needs risk.gamma=1 and irl.planner_gamma=1")
        if self.irl_method.linear and self.cfg.irl.get("absorbing") == "learned":
            raise ConfigError(f"{name} plans on the task's own model, where ending is worth 0: "
                              "irl.absorbing=learned values it otherwise; use "
                              "irl.absorbing=zero")
        nxt, cum = self.mdp.successors()
        paid = self.mdp.successor_rewards()[np.diff(cum, axis=-1, prepend=0.0) > 0]
        unit = lattice_step(paid)
        if unit is None:
            raise ConfigError(f"{name} needs a true reward on a decimal lattice (every reward "
                              f"a multiple of 0.001 or so); env={self.cfg.env.name}'s is on "
                              "none: use relearn=ties")
        try:
            return augment(self.mdp, unit)
        except ValueError as err:
            raise ConfigError(f"{name} on env={self.cfg.env.name}: {err}: use relearn=ties "
                              "or a shorter env.horizon") from err

    @cached_property
    def optimum(self) -> tuple[np.ndarray, float]:
        """Exact optimum for the true reward (finite-horizon VI) and its expected return under
        the evaluated objective (``risk.gamma``)."""
        g = float(self.cfg.risk.gamma)
        _, Q = finite_horizon_vi(self.mdp, gamma=g)
        pi = greedy_policy(Q)
        return pi, expected_return(self.mdp, pi, gamma=g)

    @cached_property
    def risky(self) -> np.ndarray:
        """``[S]`` live states from which some action can make a failure transition."""
        mdp = self.mdp
        return ~mdp.terminal & (mdp.failure_prob().max(1) > 0)

    @property
    def irl_method(self) -> TabularIRL:
        """The method of ``irl.name`` (:data:`irl_methods`)."""
        return self.irl_methods[str(self.cfg.irl.name)]

    @property
    def anchored(self) -> bool:
        """Whether Boltzmann-rational IRL anchors on the true reward: ``irl.anchor``, or where
        it is null, whether the true reward is paid on arrival in a state (a per-transition
        reward has no state feature to anchor on)."""
        if not self.irl_method.anchors:
            return False
        anchor = self.cfg.irl.get("anchor")
        return bool(anchor) if anchor is not None else np.ndim(self.mdp.rewards) == 1

    def _check_anchor(self) -> None:
        if self.cfg.irl.get("anchor") and np.ndim(self.mdp.rewards) != 1:
            raise ConfigError(f"irl.anchor=true needs a true reward paid on arrival in a state; "
                              f"env={self.cfg.env.name} pays it per transition: set "
                              "irl.anchor=false")

    def preflight(self) -> None:
        _ = self.mdp  # the model's own errors first, not as a persona's
        self._check_anchor()
        relearner = self.relearners.get(str(self.cfg.relearn.name))
        if relearner is not None and relearner.bounded:
            plan = self.augmented.bytes()  # its refusals before any stage writes
            limit = memory_limit_gb(self.cfg)
            if limit is not None and plan > limit * 2**30:
                raise ConfigError(f"relearn={self.cfg.relearn.name} on env={self.cfg.env.name} "
                                  f"plans with about {plan / 2**30:.1f} GiB, more than the "
                                  f"{limit:.1f} GiB limit (limits.memory_gb): use "
                                  "relearn=ties or a shorter env.horizon")
        for name, p in self.cfg.personas.items():
            try:
                Persona.from_config(name, plain(p)).reward(self.mdp, self.states_matching)
            except ConfigError as err:  # which persona, and what to do about it
                raise ConfigError(
                    f"personas.{name}: {str(err).removeprefix('persona preference: ')}; its "
                    f"preferences do not fit env={self.cfg.env.name}: choose personas written "
                    "for this map (personas=<group>, or a personas file of your own: "
                    "docs/tasks.md)") from err
        line = self.cost_warning()
        if line:  # said before anything runs, so a run that takes hours is chosen knowingly
            sys.stderr.write(f"warning: {line}\n")

    def cost_warning(self) -> str | None:
        """:func:`tiebreak.tasks.tabular_budget.cost_warning` for this task's model."""
        return budget.cost_warning(self.cfg, self.mdp)

    # ----------------------------------------------------------------- stages

    def train(self) -> Outputs:
        lc, mdp = self.cfg.learner, self.mdp
        g = float(lc.gamma)
        _, Q_vi = finite_horizon_vi(mdp, gamma=g)
        pi_vi = greedy_policy(Q_vi)
        j_vi = expected_return(mdp, pi_vi, gamma=g)
        summary: dict[str, Any] = {"learner": lc.name, "optimal_value": j_vi}
        policy, more, arrays = self.learners[str(lc.name)](self, (pi_vi, j_vi))
        summary.update(more)
        summary["policy_value"] = expected_return(mdp, policy, gamma=g)
        arrays["policy"] = policy
        return Outputs(arrays={"policy": arrays}, summary=summary)

    def _train_q_learning(self, pi_vi: np.ndarray, j_vi: float
                          ) -> tuple[np.ndarray, dict[str, Any], dict[str, np.ndarray]]:
        """``learner=qlearning``: its greedy policy, checked against value iteration's value."""
        lc = self.cfg.learner
        Q, ep_returns, gap = self._q_learning(j_vi)
        policy = as_time_indexed(greedy_policy(Q), self.mdp.horizon)
        summary: dict[str, Any] = {"value_gap": gap, "train_s": self._train_s,
                                   "episodes": len(ep_returns),
                                   "max_episodes": int(lc.episodes)}
        if gap > lc.gap_tolerance:  # allowed: checked by _q_learning
            summary["warning"] = (f"Q-learning stopped {gap:.3f} below value iteration "
                                  f"after {len(ep_returns)} episodes "
                                  f"(learner.gap_tolerance={lc.gap_tolerance:g}); "
                                  "learner.allow_gap=true kept its policy")
        return policy, summary, {"q": Q, "episode_returns": ep_returns}

    def _q_learning(self, j_vi: float) -> tuple[np.ndarray, np.ndarray, float]:
        """Q-learning in chunks of ``learner.check_every`` episodes until its greedy policy's
        exact value gap to value iteration is within ``learner.gap_tolerance``, at most
        ``learner.episodes``; past the cap the run stops unless ``learner.allow_gap``."""
        lc, mdp, g = self.cfg.learner, self.mdp, float(self.cfg.learner.gamma)
        rng = np.random.default_rng(int(self.cfg.seed))
        cap, every = int(lc.episodes), int(lc.check_every)
        t0 = time.perf_counter()
        Q, returns, gap = None, [], np.inf
        with progress("Q-learning", cap) as advance:
            while sum(map(len, returns)) < cap:
                done = sum(map(len, returns))
                n = min(every, cap - done)
                Q, r = q_learning(mdp, n, float(lc.epsilon), float(lc.alpha), g, rng, Q0=Q)
                returns.append(r)
                advance(done + n - 1)
                pi = as_time_indexed(greedy_policy(Q), mdp.horizon)
                gap = j_vi - expected_return(mdp, pi, gamma=g)
                if gap <= lc.gap_tolerance:
                    break
        self._train_s = time.perf_counter() - t0
        episodes = sum(map(len, returns))
        if gap > lc.gap_tolerance and not lc.allow_gap:
            raise TiebreakError(
                f"Q-learning is {gap:.3f} below value iteration after {episodes} episodes "
                f"(learner.gap_tolerance={lc.gap_tolerance:g}): raise learner.episodes, use "
                "learner=value_iteration, or accept the gap with learner.allow_gap=true")
        return Q, np.concatenate(returns), float(gap)

    def optimal_policy(self, train: Artifact) -> np.ndarray:
        return train.arrays("policy")["policy"]

    def demonstrate(self, name: str, persona: Mapping[str, Any], n: int,
                    seeds: np.random.SeedSequence) -> Episodes:
        p = Persona.from_config(name, persona)
        return p.demonstrate(self.mdp, p.reward(self.mdp, self.states_matching), n, seeds)

    def oracle_policy(self, name: str, persona: Mapping[str, Any]) -> np.ndarray | None:
        """The persona's own reward (:meth:`Persona.reward`: the shape of the model's reward,
        or ``[S, A, S]`` with a term on failures) planned by finite-horizon backward induction
        on the task's model under the persona's ``gamma``: the deterministic greedy
        ``[H, S, A]`` policy (ties to the lowest action), the limit of the persona's Boltzmann
        demonstrator as its rationality grows. None for demonstrations read from a dataset
        (``minari``) or a recording (``recorded``): their reward is unknown."""
        if persona.get("minari") or persona.get("recorded"):
            return None
        p = Persona.from_config(name, persona)
        _, Q = finite_horizon_vi(self.mdp, p.reward(self.mdp, self.states_matching), p.gamma)
        return greedy_policy(Q)

    def reward_evidence(self, recovered: Mapping[str, np.ndarray], name: str,
                        persona: Mapping[str, Any]) -> dict[str, float] | None:
        """EPIC distances (:func:`~tiebreak.evaluation.epic.epic_distance`, the discount
        ``risk.gamma``) of the recovered reward to the true one (``epic_true``), and for a
        scripted persona to its own (``epic_persona``) and of its own to the true one
        (``persona_epic_true``: how far the preference itself lies); None where the recovered
        reward is not one of the model's (a learned absorbing state adds one)."""
        from tiebreak.evaluation.epic import epic_distance

        r = recovered.get("rewards")
        if r is None or np.asarray(r).shape[0] != self.mdp.n_states:
            return None
        g = float(self.cfg.risk.gamma)
        out = {"epic_true": epic_distance(self.mdp, self.mdp.rewards, r, g)}
        if not (persona.get("minari") or persona.get("recorded")):
            own = Persona.from_config(name, persona).reward(self.mdp, self.states_matching)
            out["epic_persona"] = epic_distance(self.mdp, own, r, g)
            out["persona_epic_true"] = epic_distance(self.mdp, own, self.mdp.rewards, g)
        return out

    def persona_value(self, name: str, persona: Mapping[str, Any], policy: np.ndarray
                      ) -> float | None:
        if persona.get("minari") or persona.get("recorded"):
            return None
        own = Persona.from_config(name, persona).reward(self.mdp, self.states_matching)
        return expected_return(self.mdp, policy, rewards=own, gamma=float(self.cfg.risk.gamma))

    def spaces(self) -> tuple[Any, Any]:
        import gymnasium as gym

        return gym.spaces.Discrete(self.n_states), gym.spaces.Discrete(self.n_actions)

    def imported(self, episodes: Episodes) -> Episodes:
        """States after the end become the sink; the reward of every step is recomputed from the
        model (a dataset's own rewards may follow another convention)."""
        mdp = self.mdp
        name = self.cfg.env.name
        if episodes.states is None:
            raise ConfigError(f"env={name}: the dataset holds features, not the states of a "
                              "tabular task")
        cut = ~episodes.terminated & (episodes.lengths < mdp.horizon)
        if cut.any():
            raise ConfigError(f"env={name}: {int(cut.sum())} dataset episode(s) end before the "
                              f"horizon of {mdp.horizon} steps without terminating (recorded "
                              "with another env.horizon?)")
        if (episodes.states[episodes.states >= 0] >= mdp.n_states).any() or (
                episodes.states[:, 0] < 0).any():
            raise ConfigError(f"env={name}: the dataset's states do not fit this task "
                              f"({mdp.n_states} states)")
        try:
            episodes = episodes.padded(mdp.horizon, mdp.sink)
        except ValueError as err:
            raise ConfigError(f"env={name}: {err}") from err
        step = episodes.step_mask()
        states = np.where(episodes.states < 0, mdp.sink, episodes.states)
        if states.min() < 0 or states.max() >= mdp.n_states or (
                np.where(step, episodes.actions, 0) >= mdp.n_actions).any():
            raise ConfigError(f"env={self.cfg.env.name}: the dataset's states or actions do not "
                              f"fit this task ({mdp.n_states} states, {mdp.n_actions} actions)")
        a = np.where(step, episodes.actions, 0)
        r = mdp.transition_rewards()[states[:, :-1], a, states[:, 1:]]
        return Episodes(episodes.actions, np.where(step, r, 0.0), episodes.lengths,
                        episodes.terminated, states, None, dict(episodes.extras))

    def irl_workers(self) -> int:
        """Personas fitted at once on threads (:meth:`recover_all`): ``runner.workers`` where
        Boltzmann-rational IRL runs one thread per fit (a given penalty, or one scored by the
        information criterion), else 1 (cross-validation threads its folds instead)."""
        per_fit = self.irl_method.thread_per_fit
        return threads(self.cfg.get("runner")) if per_fit is not None and per_fit(self) else 1

    def evaluate_workers(self) -> int:
        """:meth:`evaluate_threads`: a persona's evaluation is exact distributions and
        vectorised rollouts (numpy and numba release the GIL), and the model it reads is
        built before the threads start."""
        _ = self.mdp.matrix, self.optimum, self.risky, self.anchored  # cached once, shared
        relearner = self.relearners[str(self.cfg.relearn.name)]
        if relearner.fits_optimal:
            _ = self.optimal_fit
        # a bounded plan's working set, on the whole lattice: at most what the window holds
        plan = float(self.augmented.bytes()) if relearner.bounded else 0.0
        mdp = self.mdp
        return self.evaluate_threads(self.cfg, float(mdp.horizon) * mdp.n_states * mdp.n_actions,
                                     plan)

    def recover_all(self, jobs: Sequence[tuple[Episodes, Mapping[str, np.ndarray]]],
                    done: Callable[[int], None] = lambda n: None) -> list[Recovered]:
        """:meth:`recover` on every pair, on :meth:`irl_workers` threads (the IRL passes
        release the GIL); the first failure, or Ctrl-C, stops the others at their next pass."""
        n = min(self.irl_workers(), len(jobs))
        if n <= 1:  # (each fit holds serial_blas itself, on this thread)
            return super().recover_all(jobs, done)
        from concurrent.futures import ThreadPoolExecutor, as_completed

        _ = self.mdp.matrix, self.anchored  # cached before the threads share them
        stop = threading.Event()
        pool = ThreadPoolExecutor(n)
        with serial_blas():  # held until the other fits have stopped
            try:
                futures = [pool.submit(self.recover, d, s, stop) for d, s in jobs]
                for finished, f in enumerate(as_completed(futures), 1):
                    f.result()
                    done(finished)
                return [f.result() for f in futures]
            except BaseException:  # the others raise Abandoned at their next pass
                stop.set()
                raise
            finally:
                pool.shutdown(wait=True, cancel_futures=True)

    def recover(self, demos: Episodes, setup: Mapping[str, np.ndarray],
                stop: threading.Event | None = None) -> Recovered:
        """MaxEnt IRL (linear or deep) on the demonstrations, then the user policy: greedy for
        the recovered reward under ``irl.planner_gamma``. ``stop``: set by another thread to
        abandon a Boltzmann-rational fit at its next pass."""
        ic, method = self.cfg.irl, self.irl_method
        t0 = time.perf_counter()
        res, theta, summary = method.fit(self, demos, stop)
        irl_s = time.perf_counter() - t0
        policy = self.user_policy_for(res.rewards)
        arrays = {"theta": theta, "rewards": res.rewards, "loss": res.loss,
                  "grad_norm": res.grad_norm, "policy": policy}
        steps = int(res.iterations) if hasattr(res, "iterations") else len(res.loss)
        passes = int(getattr(res, "passes", 0)) or steps  # (deep: one pass per iteration)
        summary.update(iterations=steps, passes=passes, final_grad_norm=float(res.grad_norm[-1]))
        if getattr(res, "hessians", 0):
            summary["hessians"] = int(res.hessians)
        tol = float(ic.get("tolerance") or 0.0)
        if method.linear and tol > 0 and res.grad_norm[-1] > tol:
            summary["warning"] = (f"IRL stopped unconverged after {steps} iterations: "
                                  f"gradient norm {res.grad_norm[-1]:.3g} > irl.tolerance="
                                  f"{tol:g}; raise irl.iterations or irl.l2")
        return Recovered(arrays, summary,
                         {"irl_s": irl_s, "ms_per_pass": 1e3 * irl_s / max(1, passes)})

    def user_policy_for(self, rewards: np.ndarray, allowed: np.ndarray | None = None
                     ) -> np.ndarray:
        """The user policy for a recovered reward: ``irl.user_policy=mode`` takes the most likely
        action of the fitted MaxEnt model (soft backward induction), ``greedy`` the hard
        planner's best action; both on the model the IRL used, under ``irl.planner_gamma``."""
        plan, pg = self._plan_model(), float(self.cfg.irl.planner_gamma)
        soft = self.cfg.irl.user_policy != "greedy"
        return greedy_policy(finite_horizon_vi(plan, rewards, pg, allowed=allowed, soft=soft)[1])

    def user_policy(self, recovered: Mapping[str, np.ndarray]) -> np.ndarray:
        return recovered["policy"]

    def model_policy(self, recovered: Mapping[str, np.ndarray]) -> np.ndarray | None:
        """The demonstrator the fitted IRL believes in: ``pi_t(a|s) ∝ exp Q_t(s, a)`` for the
        recovered reward, with the hard backup for Boltzmann-rational IRL (its likelihood (1))
        and the soft one for MaxEnt IRL (its soft policy), on the model the IRL used."""
        if "rewards" not in recovered:
            return None
        ic = self.cfg.irl
        Q = finite_horizon_vi(self._plan_model(), recovered["rewards"], float(ic.gamma),
                              soft=not self.irl_method.hard_backup)[1]
        return boltzmann_policy(Q, 1.0, out=Q)

    def _plan_model(self) -> TabularMDP:
        if self.irl_method.linear and self.cfg.irl.absorbing == "learned":
            from tiebreak.irl.maxent import live_model

            return live_model(self.mdp)
        return self.mdp

    @property
    def epsilon_unit(self) -> float:
        """True-reward value of one unit of ``relearn.epsilon`` (1: epsilon is in the task's
        own reward units)."""
        return 1.0

    relearners: ClassVar[Mapping[str, Relearner]] = {**Task.relearners, **TABULAR_RELEARNERS}
    """``relearn.name`` -> its method (:mod:`tiebreak.tasks.tabular_relearn`)."""

    def relearn_slack(self, method: Any) -> float:
        """``relearn.epsilon`` (null: the task kind's) in true-reward units."""
        eps = method.get("epsilon")
        return float(eps if eps is not None else self.relearn_epsilon) * self.epsilon_unit

    def allowed_steps(self, episodes: Episodes, epsilon: float,
                      values: tuple[np.ndarray, np.ndarray] | None = None) -> np.ndarray:
        """``[N, T]`` bool: the steps whose decision the tie-break rule allows, an action whose
        true-reward value is at most ``epsilon`` below the best,
        ``Q*_t(s_t, a_t) >= V*_t(s_t) - epsilon`` (exact finite-horizon values, ``risk.gamma``);
        False after an episode's end. ``values``: those ``(V*, Q*)``, where already computed."""
        V, Q = values or finite_horizon_vi(self.mdp, gamma=float(self.cfg.risk.gamma))
        out = np.zeros(episodes.actions.shape, bool)
        T = min(episodes.horizon, Q.shape[0])
        step = episodes.step_mask()[:, :T]
        t = np.broadcast_to(np.arange(T), step.shape)
        s = np.where(step, episodes.states[:, :T], 0)
        a = np.where(step, episodes.actions[:, :T], 0)
        out[:, :T] = step & (Q[t, s, a] >= V[t, s] - epsilon - 1e-9)
        return out

    def irl_kwargs(self) -> dict[str, Any]:
        ic = self.cfg.irl
        out = {"iterations": int(ic.iterations),
               "l2": None if ic.l2 is None else float(ic.l2),
               "tol": float(ic.tolerance or 0.0),
               "l2_grid": list(ic.l2_grid or []), "folds": int(ic.folds or 0),
               "workers": self.irl_threads(self.cfg)}
        if self.irl_method.step_size:  # (Boltzmann-rational IRL runs L-BFGS, without one)
            out.update(lr=float(ic.lr or 0.0), optimizer=str(ic.optimizer))
        if ic.get("tau") is not None:
            out["tau"] = float(ic.tau)
        if ic.get("selection") is not None:
            out["selection"] = str(ic.selection)
        if self.anchored:  # (checked by preflight, before anything runs; here for API use)
            self._check_anchor()
            out["anchor"] = np.asarray(self.mdp.rewards, float)
        return out

    def irl_fit(self) -> Any:
        """The linear IRL of ``irl.name`` (and ``irl.absorbing``) on this task's model."""
        from tiebreak.irl.boltzmann import boltzmann_irl_mdp
        from tiebreak.irl.maxent import maxent_irl_absorbing, maxent_irl_mdp

        fits = {("maxent", "zero"): maxent_irl_mdp, ("maxent", "learned"): maxent_irl_absorbing,
                ("boltzmann", "zero"): boltzmann_irl_mdp}
        return fits[(str(self.cfg.irl.name), str(self.cfg.irl.get("absorbing") or "zero"))]

    @cached_property
    def optimal_fit(self) -> Any:
        """The reward MaxEnt IRL recovers from the optimal policy's own trajectories (the
        prior's centre for ``relearn=prior``): ``relearn.prior_rollouts`` rollouts of the
        exact optimum, from their own seed stream."""
        m = self.cfg.relearn
        seeds = np.random.SeedSequence([int(self.cfg.rollout.seed), 0x7072696F72])  # "prior"
        eps = sample_rollouts(self.mdp, self.optimum[0], int(m.prior_rollouts), seeds,
                              record=True).episodes()
        return self.irl_fit()(self.mdp, eps, float(self.cfg.irl.gamma), **self.irl_kwargs())

    def preference_value(self, user: Mapping[str, np.ndarray], policy: np.ndarray) -> float:
        return expected_return(self._plan_model(), policy, rewards=user["rewards"],
                               gamma=float(self.cfg.irl.planner_gamma))

    def rollout(self, policy: np.ndarray, n: int, seeds: np.random.SeedSequence, label: str,
                known: Episodes | None = None) -> Episodes:
        return sample_rollouts(self.mdp, policy, n, seeds, record=True).episodes()

    def value(self, policy: np.ndarray, episodes: Episodes) -> float:
        return expected_return(self.mdp, policy, gamma=float(self.cfg.risk.gamma))

    def optimal_value(self, policy: np.ndarray, episodes: Episodes) -> float:
        return self.optimum[1]  # value iteration's optimum, not the learned policy's value

    def measure(self, policy: np.ndarray | None, episodes: Episodes) -> dict[str, float]:
        """``risky_visits``: expected arrivals per episode in risky states (exact when the
        policy is known); ``failure_rate``: share of episodes with a failure transition."""
        step = episodes.step_mask()
        s, s2 = episodes.states[:, :-1], episodes.states[:, 1:]
        a = np.where(step, episodes.actions, 0)
        failed = (self.mdp.is_failure(s, a, s2) & step).any(1)
        if policy is not None:
            visits = float(state_visitation(self.mdp, policy)[self.risky].sum())
        else:
            visits = float((self.risky[s2] & step).sum(1).mean())
        return {"risky_visits": visits, "failure_rate": float(failed.mean())}

    def per_episode(self, episodes: Episodes) -> dict[str, np.ndarray]:
        """Per-episode arrivals in risky states and failure indicators (0/1)."""
        step = episodes.step_mask()
        s, s2 = episodes.states[:, :-1], episodes.states[:, 1:]
        a = np.where(step, episodes.actions, 0)
        failed = (self.mdp.is_failure(s, a, s2) & step).any(1)
        return {"risky_visits": (self.risky[s2] & step).sum(1).astype(float),
                "failure_rate": failed.astype(float)}

    def return_distribution(self, policy: np.ndarray, gamma: float) -> Any:
        from tiebreak.evaluation.exact import return_distribution

        try:
            return return_distribution(self.mdp, policy, gamma=gamma)
        except ValueError as err:
            raise ConfigError(str(err)) from err

    def return_range(self, gamma: float) -> tuple[float, float]:
        from tiebreak.evaluation.exact import final_return_range

        return final_return_range(self.mdp, gamma)

    def state_groups(self) -> StateGroups | None:
        """Every state its own group (a user's env without a picture); tasks with a map
        override this."""
        S = self.mdp.n_states
        of_state = np.arange(S)
        of_state[self.mdp.sink] = -1
        return StateGroups(of_state, [[int(s)] for s in range(S)])

    def policy_arrays(self, policy: np.ndarray) -> dict[str, np.ndarray]:
        return {"visitation": state_visitation(self.mdp, policy)}

    def layer_title(self, k: int) -> str:
        """The heatmap title of a cell's ``k``-th state (a toy-text shadow copy beyond 0)."""
        return "each cell's own state" if k == 0 else f"shadow copy {k} (another reward)"

    def figures(self, artifacts: Mapping[str, Artifact], personas: list[str]) -> dict[str, Any]:
        """Heatmaps over the map (:func:`tiebreak.tasks.tabular_figures.heatmaps`)."""
        from tiebreak.tasks.tabular_figures import heatmaps

        return heatmaps(self, artifacts, personas)


class GridTask(TabularTask):
    """The grid game of an ASCII map (``conf/env/grid.yaml``; thesis §4.1)."""

    kind = "grid"

    def layer_title(self, k: int) -> str:
        """Layer ``k``: the one-shot cells of the bits of ``k`` already collected."""
        if k == 0:
            return "layer 0: no one-shot cell collected"
        bits = [str(i + 1) for i in range(k.bit_length()) if k >> i & 1]
        return f"layer {k}: one-shot cell {', '.join(bits)} collected"

    def make_env(self) -> Any:
        from tiebreak.envs.grid import GridGameEnv, MapError

        try:
            return GridGameEnv(self.env_params())
        except MapError as err:
            raise ConfigError(f"env={self.cfg.env.name}: {err}") from err

    STEP_COST = 0.3
    """The thesis grid's step cost (reward units): ``relearn.epsilon`` is given in its units."""

    @property
    def epsilon_unit(self) -> float:
        """``relearn.epsilon`` counts the thesis grid's step cost (0.3): a map whose step
        penalty differs (a generated map's is ``-3 / (rows + cols)``, scaled to its size)
        scales epsilon with it, so the tie-break admits the same loss in steps on every size.
        (A fixed 0.5 is 20 steps' worth on a 60x60 map: there the bomb-lover's re-learned
        policy failed in 47 % of its episodes.) A map without a step cost: 1."""
        step = abs(float(self.env.unwrapped.layout.step_penalty))
        return step / self.STEP_COST if step > 0 else 1.0

    def key_config(self, stage: str) -> dict[str, Any]:
        # the slack's unit defines the re-learned policies: a store written before the unit
        # existed (or for another unit) must not serve them
        if stage == "evaluate" and self.epsilon_unit != 1.0:
            return {**super().key_config(stage), "epsilon_unit": self.epsilon_unit}
        return super().key_config(stage)

    def state_groups(self) -> StateGroups:
        lay = self.env.unwrapped.layout
        cells = lay.open_cells
        return StateGroups(lay.cell_of_state(), [[int(r), int(c)] for r, c in cells],
                           tuple(lay.chars.shape), cells, lay.chars)


class FactoryTask(TabularTask):
    """A user's tabular env: ``env.factory=module:callable`` called with the env config."""

    kind = "factory"

    @classmethod
    def check_config(cls, cfg: Any) -> None:
        super().check_config(cfg)
        if not cfg.env.factory:
            raise ConfigError("env.kind=factory needs env.factory=module:callable")

    def make_env(self) -> Any:
        module, _, attr = str(self.cfg.env.factory).partition(":")
        try:
            factory = getattr(importlib.import_module(module), attr)
        except (ImportError, AttributeError, ValueError) as err:
            raise ConfigError(f"env.factory={self.cfg.env.factory}: cannot import ({err})"
                              ) from err
        if not callable(factory):
            raise ConfigError(f"env.factory={self.cfg.env.factory} is a "
                              f"{type(factory).__name__}, not a callable returning an env")
        env = factory(self.env_params())
        if not hasattr(getattr(env, "unwrapped", None), "tabular_model"):
            kind = type(env).__name__
            what = "an env without tabular_model()" if hasattr(env, "unwrapped") else (
                f"{'an' if kind[:1] in 'aeiouAEIOU' else 'a'} {kind}, not an env")
            raise ConfigError(f"env.factory={self.cfg.env.factory} returned {what}: expected "
                              "a gymnasium env whose unwrapped env has tabular_model()")
        return env
