"""The IRL methods of the highway task, by ``irl.name`` (:attr:`HighwayTask.irl_methods`): the
choice model over the planner's candidate actions (the default), and sample-based MaxEnt IRL,
linear or deep, against background episodes with an importance-sampled partition function.
A method the registry lacks is refused by :meth:`HighwayTask.check_config` with the line of
:data:`REFUSED`."""

from __future__ import annotations

import functools
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
from omegaconf import OmegaConf

from tiebreak.config import plain
from tiebreak.errors import ConfigError
from tiebreak.seeds import episode_seeds, stream
from tiebreak.tasks.base import Recovered
from tiebreak.trajectories import Episodes

HighwayTask = Any  # tiebreak.tasks.highway.HighwayTask, which imports this module


@dataclass(frozen=True)
class HighwayIRL:
    """One IRL method on the highway task."""

    fit: Callable[[HighwayTask, Episodes, Mapping[str, np.ndarray]], Recovered]
    """The fit to a persona's demonstrations, given its background episodes (``setup``)."""
    background: bool
    """It fits against background episodes, which :meth:`HighwayTask.irl_setup` draws."""
    model_policy: bool = False
    """Its fitted model is itself a stochastic policy (the choice model's softmax over the
    planner's candidates), rolled out to check it against the demonstrations."""
    check: Callable[[Any], None] = lambda cfg: None
    """Its own config rules, before anything runs (one-line :class:`ConfigError`)."""
    needs_planner: bool = False
    """It fits over the lookahead planner's candidates, so the optimal policy's learner must
    plan (:attr:`HighwayLearner.plans`)."""
    compiled: bool = False
    """It needs every lookahead step of every candidate, which only the compiled lookahead
    (:mod:`tiebreak.envs.lookahead_kernel`) returns."""
    curve: tuple[str, str] | None = None
    """What its IRL curve plots, where not :mod:`tiebreak.irl.curves`'s entry of its name."""
    stepwise: bool = False
    """Its likelihood is a product over single decisions, so a demonstration's prefix is
    evidence as it stands (``relearn=segments``)."""


def weights(theta: np.ndarray) -> dict[str, np.ndarray]:
    """Fitted weights as saved: the features' ``theta`` and, with ``irl.absorbing=learned``,
    the ``absorbing`` weight that follows them."""
    from tiebreak.envs.highway import FEATURE_NAMES

    F = len(FEATURE_NAMES)
    return {"theta": theta[:F], **({"absorbing": theta[F:]} if len(theta) > F else {})}


def reward_spec(out: Mapping[str, Any]) -> dict[str, Any]:
    """The planner reward of a recovered user: linear weights or the network's."""
    if "theta" in out:
        spec = {"kind": "linear", "theta": [float(x) for x in out["theta"]]}
        if "absorbing" in out:  # irl.absorbing=learned: reward per step after a crash
            spec["absorbing"] = float(np.asarray(out["absorbing"]).ravel()[0])
        for key in ("true", "lane_change"):  # irl=choice: the true reward's weight, lane changes
            if key in out:
                spec[key] = float(np.asarray(out[key]).ravel()[0])
        return spec
    spec = {"kind": "network", "weights": {k[4:]: np.asarray(v).tolist()
                                           for k, v in out.items() if k.startswith("net_")}}
    if "raw_inputs" in out:  # irl=deep_choice: a network of the observables
        spec["inputs"] = network_inputs(out)
        for key in ("true", "lane_change"):
            spec[key] = float(np.asarray(out[key]).ravel()[0])
    return spec


def network_inputs(user: Mapping[str, np.ndarray]) -> str:
    """What an ``irl=deep_choice`` network reads (``irl.inputs``), from its recovered arrays:
    ``kinematics_inputs`` marks the ``Kinematics`` observation, otherwise the raw observables."""
    return "kinematics" if "kinematics_inputs" in user else "raw"


def _check(cfg: Any, ok: bool, key: str, rule: str) -> None:
    if not ok:
        raise ConfigError(f"{key}={OmegaConf.select(cfg, key)} is out of range: must be {rule}")


def _no_background(cfg: Any) -> str:
    return (f"irl={cfg.irl.name} has no background samples on env=highway: its IRL is the "
            "choice models (irl=deep_choice, the default, or irl=choice) or "
            "sample-based (irl=sampled or "
            "irl=deep_maxent)")


def check_background(cfg: Any) -> None:
    """A sample-based method needs its background settings (checked before the env's)."""
    ic = cfg.irl
    if ic.get("background_per_policy") is None or ic.get("background_epsilon") is None:
        raise ConfigError(_no_background(cfg))


def _check_sampled_ranges(cfg: Any, network: bool = False) -> None:
    """The sample-based methods' ranges (after the env's and the learner's own checks);
    ``network``: the deep method, which has neither a learned absorbing weight nor rounds."""
    ic = cfg.irl
    _check(cfg, ic.background_per_policy >= 1, "irl.background_per_policy", ">= 1")
    if ic.get("absorbing") not in (None, "zero", "learned"):
        raise ConfigError(f"irl.absorbing={ic.absorbing} is unknown: expected zero or learned")
    if ic.get("absorbing") == "learned" and network:
        raise ConfigError("irl.absorbing=learned needs irl=sampled on highway (a weight of "
                          "its own for the steps after a crash)")
    _check(cfg, 0.0 < ic.background_epsilon <= 1.0, "irl.background_epsilon", "in (0, 1]")
    if ic.get("rounds") is not None:
        _check(cfg, ic.rounds >= 1, "irl.rounds", ">= 1")
        if ic.rounds > 1 and network:
            raise ConfigError("irl.rounds > 1 needs irl=sampled on highway (the rounds refit "
                              "the linear reward)")


def _fit_deep(task: HighwayTask, demos: Episodes, setup: Mapping[str, np.ndarray]
              ) -> Recovered:
    """Deep sample-based MaxEnt IRL: a network reward of the features after every step."""
    from tiebreak.irl.sampled import sampled_deep_maxent_irl

    ic = task.cfg.irl
    bg = Episodes.from_arrays(setup)
    t0 = time.perf_counter()
    deep = sampled_deep_maxent_irl(demos.features, demos.lengths, bg.features, bg.lengths,
                                   bg.extras["logq"], float(ic.gamma), tuple(ic.hidden),
                                   int(ic.iterations), float(ic.lr), float(ic.weight_decay or 0.0),
                                   int(ic.seed))
    arrays = {**{f"net_{k}": v for k, v in deep.weights.items()}, "loss": deep.loss,
              "grad_norm": deep.grad_norm, "ess": deep.ess}
    return _sampled_result(arrays, None, {"background": len(bg)}, t0)


def _fit_sampled(task: HighwayTask, demos: Episodes, setup: Mapping[str, np.ndarray]
                 ) -> Recovered:
    """Linear sample-based MaxEnt IRL, with ``irl.rounds`` of guided cost learning."""
    from tiebreak.envs.highway import FEATURE_NAMES
    from tiebreak.irl.sampled import sampled_maxent_irl

    ic = task.cfg.irl
    g = float(ic.gamma)
    bg = Episodes.from_arrays(setup)
    t0 = time.perf_counter()
    learned = ic.get("absorbing") == "learned"  # the steps after a crash: a weight

    def sums(eps: Episodes) -> np.ndarray:
        f = eps.feature_sums(g)
        return np.column_stack([f, eps.absorbed_sums(g)]) if learned else f

    names = [*FEATURE_NAMES, *(["absorbing"] if learned else [])]
    fD, fB, logq = sums(demos), sums(bg), bg.extras["logq"]
    res, rounds = None, int(ic.get("rounds") or 1)
    for k in range(rounds):
        if k:  # guided cost learning: sample where the last fit's planner drives
            extra = _round_samples(task, res.theta, k)
            fB = np.concatenate([fB, sums(extra)])
            logq = np.concatenate([logq, extra.extras["logq"]])
        res = sampled_maxent_irl(fD, fB, logq, iterations=int(ic.iterations),
                                 lr=float(ic.lr), l2=float(ic.l2),
                                 theta0=None if res is None else res.theta)
    arrays = {**weights(res.theta), "loss": res.loss, "grad_norm": res.grad_norm,
              "ess": res.ess}
    theta = dict(zip(names, res.theta.tolist(), strict=True))
    return _sampled_result(arrays, theta, {"rounds": rounds, "background": len(fB)}, t0)


def _sampled_result(arrays: dict[str, np.ndarray], theta: dict[str, float] | None,
                    extra: dict[str, Any], t0: float) -> Recovered:
    return Recovered(arrays, {"theta": theta, "iterations": len(arrays["loss"]),
                              "final_ess": float(arrays["ess"][-1]),
                              "final_grad_norm": float(arrays["grad_norm"][-1]), **extra},
                     {"irl_s": time.perf_counter() - t0})


def _round_samples(task: HighwayTask, theta: np.ndarray, k: int) -> Episodes:
    """``irl.background_per_policy`` episodes of the ε-soft planner for weights ``theta``
    (round ``k`` of guided cost learning, Finn et al. 2016): background samples where the
    current model drives. Seeded by the round alone: every persona's planner meets the same
    traffic, and nothing depends on who else is in the run."""
    ic = task.cfg.irl
    spec = {**task.planner_spec(reward_spec(weights(theta))),
            "epsilon": float(ic.background_epsilon)}
    seeds = episode_seeds(stream(int(ic.seed), "background", f"round{k}"),
                          int(ic.background_per_policy))
    return task.episodes(spec, seeds.tolist(), f"IRL round {k + 1}")


def _fit_choice(task: HighwayTask, demos: Episodes, setup: Mapping[str, np.ndarray]
                ) -> Recovered:
    """``irl=choice`` (:mod:`tiebreak.irl.choice`): replay every demonstration from its
    reset seed, score every candidate first action of every decision by the lookahead
    returns of the reward's terms (:func:`~tiebreak.tasks.highway_episodes.candidate_features`)
    and fit the conditional logit of the actions taken."""
    from tiebreak.irl.choice import choice_irl
    from tiebreak.tasks.highway_episodes import choice_columns

    ic = task.cfg.irl
    t0 = time.perf_counter()
    cand = _replay(task, demos, "irl=choice", steps=False)
    t1 = time.perf_counter()
    cols = choice_columns()
    anchor = ic.get("anchor") is not False  # null: anchored (the true reward is known)
    free = np.array([c == "true" and anchor for c in cols])
    res = choice_irl(cand["phi"], cand["chosen"], len(demos), free,
                     [float(x) for x in ic.l2_grid or []],
                     None if ic.l2 is None else float(ic.l2), int(ic.iterations),
                     float(ic.tolerance))
    th = res.theta
    arrays = {"theta": th[1:-1], "true": th[:1], "lane_change": th[-1:], "loss": res.loss,
              "grad_norm": res.grad_norm}
    summary = {"theta": dict(zip(cols, th.tolist(), strict=True)),
               "iterations": res.iterations, "l2": res.l2,
               "criterion": {f"{k:g}": v for k, v in res.scores.items()},
               "accuracy": res.accuracy, "decisions": res.decisions, "nll": res.nll,
               "final_grad_norm": res.final_grad_max}
    if res.final_grad_max > float(ic.tolerance):
        # below the cap, L-BFGS stopped because its objective no longer decreased: more
        # iterations would not move it
        why = ("raise irl.iterations" if res.iterations >= int(ic.iterations) else
               "L-BFGS found no further decrease of the objective, so more iterations would "
               "not help")
        summary["warning"] = (f"IRL stopped unconverged after {res.iterations} iterations: "
                              f"gradient {res.final_grad_max:.3g} > irl.tolerance="
                              f"{float(ic.tolerance):g}; {why}")
    return Recovered(arrays, summary, {"irl_s": time.perf_counter() - t0, "replay_s": t1 - t0})


def _fit_deep_choice(task: HighwayTask, demos: Episodes, setup: Mapping[str, np.ndarray]
                     ) -> Recovered:
    """``irl=deep_choice`` (:mod:`tiebreak.irl.choice_deep`): the replay of :func:`_fit_choice`
    keeping every candidate's lookahead steps, and the conditional logit of a network reward
    of their raw observables or ``Kinematics`` observation (``irl.inputs``) beside the true
    reward and the lane-change indicator."""
    from tiebreak.envs.highway import observation_inputs
    from tiebreak.irl.choice_deep import deep_choice_irl
    from tiebreak.tasks.highway_episodes import DEEP_CHOICE_COLUMNS

    ic = task.cfg.irl
    t0 = time.perf_counter()
    cand = _replay(task, demos, "irl=deep_choice", steps=True)
    t1 = time.perf_counter()
    x = observation_inputs(cand["raw"], task.env_config.get("features"), str(ic.inputs))
    res = deep_choice_irl(cand["phi"], x, cand["weight"], cand["chosen"], len(demos),
                          tuple(int(h) for h in ic.hidden), int(ic.iterations), float(ic.lr),
                          float(ic.weight_decay or 0.0), int(ic.seed))
    cols = dict(zip(DEEP_CHOICE_COLUMNS, res.theta[:, None], strict=True))
    arrays = {**{f"net_{k}": v for k, v in res.weights.items()}, **cols,
              "raw_inputs": np.ones(1), "loss": res.loss, "grad_norm": res.grad_norm,
              **({"kinematics_inputs": np.ones(1)} if ic.inputs == "kinematics" else {})}
    summary = {"theta": {k: float(v[0]) for k, v in cols.items()}, "inputs": str(ic.inputs),
               "iterations": len(res.loss), "accuracy": res.accuracy,
               "decisions": res.decisions, "nll": res.nll,
               "final_grad_norm": float(res.grad_norm[-1])}
    return Recovered(arrays, summary, {"irl_s": time.perf_counter() - t0, "replay_s": t1 - t0})


def _replay(task: HighwayTask, demos: Episodes, method: str, steps: bool
            ) -> dict[str, np.ndarray]:
    """The choice models' replay of every demonstration from its reset seed
    (:func:`~tiebreak.tasks.highway_episodes.candidate_features`, ``steps`` for the network's),
    refusing in one line demonstrations it cannot replay. Only the decisions of
    :meth:`~tiebreak.trajectories.Episodes.evidence_mask` are choices (``chosen`` -1 at the
    others), and each episode is replayed up to its last such decision."""
    from tiebreak.tasks.highway_episodes import (
        NotCompiled,
        ReplayError,
        candidate_features_parallel,
    )

    name = task.cfg.env.name
    seeds = demos.extras.get("seeds")
    if seeds is None or len(seeds) != len(demos) or (np.asarray(seeds) < 0).any():
        raise ConfigError(f"{method} replays each demonstration from its reset seed, and "
                          f"these on env={name} carry none (a dataset without seeds?): use "
                          "irl=sampled")
    ev = demos.evidence_mask()
    upto = np.where(ev.any(1), ev.shape[1] - np.argmax(ev[:, ::-1], 1), 0)
    try:
        cand = candidate_features_parallel(
            task.env_config, task.planner_spec({"kind": "true"}), np.asarray(seeds),
            demos.actions, upto, demos.features, plain(task.cfg.runner), steps=steps)
    except NotCompiled as err:
        raise ConfigError(f"{method}: {err}, which the compiled lookahead does not model "
                          "(use irl=choice)") from err
    except ReplayError as err:
        raise ConfigError(f"{method}: {err}: the demonstrations were not recorded on "
                          f"env={name} as configured (use irl=sampled for them)") from err
    T = min(cand["chosen"].shape[1], ev.shape[1])
    cand["chosen"][:, :T][~ev[:, :T]] = -1
    return cand


HIGHWAY_IRL: Mapping[str, HighwayIRL] = {
    "choice": HighwayIRL(_fit_choice, background=False, model_policy=True,
                         needs_planner=True, stepwise=True),
    "maxent": HighwayIRL(_fit_sampled, background=True, check=_check_sampled_ranges,
                         curve=("sample-based MaxEnt IRL: objective", "Adam step")),
    "deep_maxent": HighwayIRL(_fit_deep, background=True,
                              check=functools.partial(_check_sampled_ranges, network=True)),
    "deep_choice": HighwayIRL(_fit_deep_choice, background=False, model_policy=True,
                              needs_planner=True, compiled=True, stepwise=True),
}
"""``irl.name`` -> the method on the highway task (``irl=sampled`` is ``maxent`` with
background samples)."""

REFUSED: Mapping[str, Callable[[Any], str]] = {
    "boltzmann": lambda cfg: (
        "irl=boltzmann needs a tabular task (exact backward induction); on highway its "
        "counterparts are the choice models (irl=deep_choice, the default, or "
        "irl=choice), or the sample-based irl=sampled or "
        "irl=deep_maxent"),
}
"""The line that refuses an IRL method other tasks have."""
