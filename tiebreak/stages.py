"""The pipeline stages: each a plain function ``stage(cfg) -> Artifact``.

Every stage derives its artifact key from the config subtree that affects it and from the keys
of its inputs, so downstream stages find upstream artifacts without any registry, and
``tiebreak run`` (which chains the stages) reuses whatever is already computed.
"""

from __future__ import annotations

import importlib
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from functools import cached_property
from typing import Any

import numpy as np
from omegaconf import DictConfig, OmegaConf

from tiebreak.demos.personas import Persona
from tiebreak.demos.trajectories import Demonstrations
from tiebreak.errors import ConfigError, TiebreakError
from tiebreak.evaluation import risk as riskmod
from tiebreak.evaluation.rollout import sample_rollouts
from tiebreak.irl.maxent import maxent_irl_mdp
from tiebreak.learners.tabular import q_learning
from tiebreak.mdp import (
    TabularMDP,
    expected_return,
    finite_horizon_vi,
    greedy_policy,
    state_visitation,
    validate_mdp,
)
from tiebreak.store import Artifact, ArtifactStore, Outputs, artifact_key

# ----------------------------------------------------------------------------- context


def _plain(node: Any) -> Any:
    return OmegaConf.to_container(node, resolve=True) if OmegaConf.is_config(node) else node


@contextmanager
def progress(description: str, total: int) -> Iterator[Any]:
    """A rich progress bar on stderr; yields ``advance(i)`` (cheap: redraws ~10 Hz)."""
    from rich.console import Console
    from rich.progress import BarColumn, Progress, TextColumn, TimeRemainingColumn

    bar = Progress(TextColumn("{task.description}"), BarColumn(), TextColumn("{task.completed}/"
                   "{task.total}"), TimeRemainingColumn(), console=Console(stderr=True),
                   transient=True)
    task = bar.add_task(description, total=total)
    with bar:
        yield lambda i: bar.update(task, completed=i + 1)


@dataclass
class Context:
    """The composed config plus what every stage derives from it (env, model, keys)."""

    cfg: DictConfig

    @cached_property
    def store(self) -> ArtifactStore:
        return ArtifactStore(self.cfg.artifacts.root)

    @cached_property
    def env(self) -> Any:
        e = self.cfg.env
        params = {k: v for k, v in _plain(e).items() if k not in ("name", "kind", "factory")}
        if e.kind == "grid":
            from tiebreak.envs.grid import GridGameEnv, MapError

            try:
                return GridGameEnv(params)
            except MapError as err:
                raise ConfigError(f"env={e.name}: {err}") from err
        module, _, attr = str(e.factory).partition(":")
        try:
            factory = getattr(importlib.import_module(module), attr)
        except (ImportError, AttributeError, ValueError) as err:
            raise ConfigError(f"env.factory={e.factory}: cannot import ({err})") from err
        env = factory(params)
        if not hasattr(env.unwrapped, "tabular_model"):
            raise ConfigError(f"env.factory={e.factory} returned an env without tabular_model()")
        return env

    @cached_property
    def mdp(self) -> TabularMDP:
        mdp = self.env.unwrapped.tabular_model()
        try:
            validate_mdp(mdp)
        except ValueError as err:
            raise ConfigError(f"env={self.cfg.env.name}: invalid tabular model: {err}") from err
        return mdp

    def states_matching(self, token: str) -> np.ndarray:
        try:
            return self.env.unwrapped.states_matching(token)
        except ValueError as err:
            raise ConfigError(f"persona preference: {err}") from err

    @cached_property
    def personas(self) -> dict[str, Persona]:
        return {n: Persona.from_config(n, _plain(p)) for n, p in self.cfg.personas.items()}

    # config subtrees that define each stage's artifact
    def sub(self, *keys: str) -> dict[str, Any]:
        return {k: _plain(OmegaConf.select(self.cfg, k)) for k in keys}

    @property
    def train_spec(self) -> tuple[dict, dict]:
        keys = ("env", "learner", "seed") + (("rollout.seed",) if self.simulator else ())
        return self.sub(*keys), {}

    @property
    def demos_spec(self) -> tuple[dict, dict]:
        config = self.sub("env", "personas", "demos.n", "demos.seed")
        if self.simulator:  # recorded episodes are inputs: their content defines the artifact
            from tiebreak import highway_stages

            config["recorded"] = {n: highway_stages.recorded_digest(p.recorded)
                                  for n, p in self.cfg.personas.items() if p.recorded}
        return config, {}

    @property
    def simulator(self) -> bool:
        return self.cfg.env.kind == "highway"

    @property
    def irl_spec(self) -> tuple[dict, dict]:
        inputs = {"demos": self.key("demos")}
        if self.simulator:  # background trajectories include the optimal policy's
            inputs["train"] = self.key("train")
        return self.sub("env", "irl", "learner.gamma"), inputs

    @property
    def rollout_spec(self) -> tuple[dict, dict]:
        return self.sub("env", "rollout", "risk.gamma"), {"train": self.key("train"),
                                                          "irl": self.key("irl")}

    @property
    def evaluate_spec(self) -> tuple[dict, dict]:
        return (self.sub("env", "risk", "irl", "rollout", "learner.gamma", "plots"),
                {"train": self.key("train"), "demos": self.key("demos"),
                 "irl": self.key("irl"), "rollout": self.key("rollout")})

    def key(self, stage: str) -> str:
        config, inputs = getattr(self, f"{stage}_spec")
        return artifact_key(stage, config, inputs)

    def require(self, stage: str) -> Artifact:
        return self.store.require(stage, self.key(stage), PRODUCERS[stage])

    def compute(self, stage: str, fn: Any) -> Artifact:
        config, inputs = getattr(self, f"{stage}_spec")
        if self.simulator:
            from tiebreak import highway_stages

            fn = getattr(highway_stages, stage)
        return self.store.get_or_compute(stage, config, inputs, lambda: fn(self),
                                         seed=int(self.cfg.seed), composed=self.composed)

    @property
    def composed(self) -> dict[str, Any]:
        """The whole composed config (provenance in every manifest)."""
        return {k: _plain(v) for k, v in self.cfg.items() if k != "hydra"}


PRODUCERS = {"train": "train-optimal", "demos": "record-demos", "irl": "irl",
             "rollout": "rollout", "evaluate": "evaluate"}


def optimal_reference(ctx: Context) -> tuple[np.ndarray, float]:
    """Exact optimum for the true reward (finite-horizon VI) and its expected return."""
    g = float(ctx.cfg.learner.gamma)
    _, Q = finite_horizon_vi(ctx.mdp, gamma=g)
    pi = greedy_policy(Q)
    return pi, expected_return(ctx.mdp, pi, gamma=g)


def as_time_indexed(policy: np.ndarray, horizon: int) -> np.ndarray:
    return np.ascontiguousarray(np.broadcast_to(policy, (horizon, *policy.shape[-2:])))


# ----------------------------------------------------------------------------- 1. train


def _train(ctx: Context) -> Outputs:
    lc, mdp = ctx.cfg.learner, ctx.mdp
    pi_vi, j_vi = optimal_reference(ctx)
    summary: dict[str, Any] = {"learner": lc.name, "optimal_value": j_vi}
    arrays: dict[str, np.ndarray] = {}
    if lc.name == "value_iteration":
        policy = pi_vi
        summary["value_gap"] = 0.0
    else:
        t0 = time.perf_counter()
        with progress("Q-learning", int(lc.episodes)) as advance:
            Q, ep_returns = q_learning(mdp, int(lc.episodes), float(lc.epsilon), float(lc.alpha),
                                       float(lc.gamma), int(ctx.cfg.seed),
                                       callback=lambda i: advance(i) if i % 200 == 0 else None)
        policy = as_time_indexed(greedy_policy(Q), mdp.horizon)
        j_q = expected_return(mdp, policy, gamma=float(lc.gamma))
        summary.update(value_gap=j_vi - j_q, policy_value=j_q, train_s=time.perf_counter() - t0,
                       episodes=int(lc.episodes))
        if j_vi - j_q > lc.gap_tolerance:
            summary["warning"] = (f"Q-learning is {j_vi - j_q:.3f} below value iteration; raise "
                                  "learner.episodes or use learner=value_iteration")
        arrays.update(q=Q, episode_returns=ep_returns)
    summary["policy_value"] = expected_return(mdp, policy, gamma=float(lc.gamma))
    arrays["policy"] = policy
    return Outputs(arrays={"policy": arrays}, summary=summary)


def train_optimal(cfg: DictConfig) -> Artifact:
    """Learn the optimal policy for the true reward (Q-learning or value iteration)."""
    return Context(cfg).compute("train", _train)


# ----------------------------------------------------------------------------- 2. demos


def _demos(ctx: Context) -> Outputs:
    mdp, dc = ctx.mdp, ctx.cfg.demos
    arrays, summary = {}, {}
    for i, (name, persona) in enumerate(ctx.personas.items()):
        reward = persona.reward(mdp, ctx.states_matching)
        demos = persona.demonstrate(mdp, reward, int(dc.n), int(dc.seed) * 1000 + i)
        arrays[f"demos_{name}"] = {**demos.arrays(), "persona_reward": reward}
        true = demos.returns(mdp.rewards)
        failed = demos_failures(mdp, demos)
        summary[name] = {"n": len(demos), "mean_true_return": float(true.mean()),
                         "failed": int(failed.sum()), "mean_length": float(demos.lengths.mean())}
    return Outputs(arrays=arrays, summary=summary)


def demos_failures(mdp: TabularMDP, demos: Demonstrations) -> np.ndarray:
    """Demonstrations that end in a terminal state with a negative reward."""
    last = demos.states[np.arange(len(demos)), demos.lengths]
    return mdp.terminal[last] & (mdp.rewards[last] < 0)


def record_demos(cfg: DictConfig) -> Artifact:
    """Record ``demos.n`` demonstrations of every persona (seeded, reproducible)."""
    return Context(cfg).compute("demos", _demos)


def load_demos(art: Artifact, name: str, mdp: TabularMDP) -> Demonstrations:
    a = art.arrays(f"demos_{name}")
    demos = Demonstrations(a["states"], a["actions"], a["lengths"])
    try:
        demos.validate(mdp.n_states, mdp.n_actions)
    except ValueError as err:
        raise TiebreakError(f"artifact {art.id}: persona {name!r}: {err}") from err
    return demos


# ----------------------------------------------------------------------------- 3. irl


def learn_user(ctx: Context, demos: Demonstrations) -> dict[str, Any]:
    """MaxEnt IRL on demonstrations, then the user policy optimal for the recovered reward."""
    ic, mdp = ctx.cfg.irl, ctx.mdp
    t0 = time.perf_counter()
    if ic.name == "deep_maxent":
        from tiebreak.irl.deep import deep_maxent_irl

        res = deep_maxent_irl(mdp, demos, float(ic.gamma), hidden=list(ic.hidden),
                              iterations=int(ic.iterations), lr=float(ic.lr),
                              weight_decay=float(ic.weight_decay), patience=ic.patience,
                              seed=int(ic.seed))
        theta = np.zeros(0)
    else:
        res = maxent_irl_mdp(mdp, demos, float(ic.gamma), iterations=int(ic.iterations),
                             lr=float(ic.lr), l2=float(ic.l2))
        theta = res.theta
    irl_s = time.perf_counter() - t0
    _, Q = finite_horizon_vi(mdp, res.rewards, float(ic.planner_gamma))
    policy = greedy_policy(Q)
    _, j_opt = optimal_reference(ctx)
    evd = j_opt - expected_return(mdp, policy, gamma=float(ctx.cfg.learner.gamma))
    return {"theta": theta, "rewards": res.rewards, "loss": res.loss,
            "grad_norm": res.grad_norm, "policy": policy, "evd": float(evd),
            "irl_s": irl_s, "ms_per_iteration": 1e3 * irl_s / max(1, len(res.loss))}


def _irl(ctx: Context) -> Outputs:
    demos_art = ctx.require("demos")
    arrays, summary = {}, {}
    with progress("MaxEnt IRL", len(ctx.personas)) as advance:
        for i, name in enumerate(ctx.personas):
            out = learn_user(ctx, load_demos(demos_art, name, ctx.mdp))
            arrays[f"user_{name}"] = {k: v for k, v in out.items() if isinstance(v, np.ndarray)}
            summary[name] = {"evd": out["evd"], "ms_per_iteration": out["ms_per_iteration"],
                             "final_grad_norm": float(out["grad_norm"][-1]),
                             "iterations": len(out["loss"]), "irl_s": out["irl_s"]}
            advance(i)
    return Outputs(arrays=arrays, summary=summary)


def irl(cfg: DictConfig) -> Artifact:
    """Recover each persona's reward with MaxEnt IRL and learn its user policy."""
    return Context(cfg).compute("irl", _irl)


# ----------------------------------------------------------------------------- 4. rollout


def _rollout(ctx: Context) -> Outputs:
    train_art, irl_art = ctx.require("train"), ctx.require("irl")
    rc, g = ctx.cfg.rollout, float(ctx.cfg.risk.gamma)
    policies = {"optimal": train_art.arrays("policy")["policy"]}
    for name in ctx.personas:
        policies[f"user_{name}"] = irl_art.arrays(f"user_{name}")["policy"]
    arrays, summary = {}, {}
    for i, (name, pi) in enumerate(policies.items()):
        t0 = time.perf_counter()
        ro = sample_rollouts(ctx.mdp, pi, int(rc.n), int(rc.seed) * 1000 + i, gamma=g)
        dt = time.perf_counter() - t0
        arrays[name] = ro.arrays()
        summary[name] = {"mean_return": float(ro.returns.mean()), "n": int(rc.n),
                         "rollouts_per_s": int(rc.n) / max(dt, 1e-9)}
    return Outputs(arrays=arrays, summary=summary)


def rollout(cfg: DictConfig) -> Artifact:
    """Roll out the optimal and every user policy; returns under the true reward."""
    return Context(cfg).compute("rollout", _rollout)


# ----------------------------------------------------------------------------- 5. evaluate


def risky_states(mdp: TabularMDP) -> np.ndarray:
    """Non-terminal states from which some action can end in a failure (negative terminal)."""
    failure = mdp.terminal & (mdp.rewards < 0)
    return ~mdp.terminal & (mdp.transitions[:, :, failure].sum(-1) > 0).any(1)


def _cell_map(ctx: Context, values: np.ndarray, layer: int | None = None) -> np.ndarray:
    """Per-state values onto the grid (summed over collected layers unless ``layer``)."""
    lay = ctx.env.unwrapped.layout
    grid = np.full(lay.chars.shape, np.nan)
    v = values[:-1].reshape(lay.n_layers, lay.n_open)
    v = v.sum(0) if layer is None else v[layer]
    grid[tuple(lay.open_cells.T)] = v
    return grid


def _cell_out_of_bounds(ctx: Context, policy: np.ndarray, bounds: riskmod.Bounds, i: int
                        ) -> tuple[np.ndarray, np.ndarray]:
    """Per-cell ``P(out of bounds | visited)`` and visit probability from recorded rollouts
    (the rollout stage's seeds, so the returns are the same episodes)."""
    cfg, mdp = ctx.cfg, ctx.mdp
    lay = ctx.env.unwrapped.layout
    ro = sample_rollouts(mdp, policy, int(cfg.rollout.n), int(cfg.rollout.seed) * 1000 + i + 1,
                         gamma=float(cfg.risk.gamma), record=True)
    out = ~riskmod.within_mask(ro.returns, bounds)
    return riskmod.state_risk(ro.states, out, lay.cell_of_state(), lay.n_open)


def _state_risk(ctx: Context, policy: np.ndarray, opt_risk: np.ndarray, opt_out: float,
                bounds: riskmod.Bounds, i: int) -> tuple[list[dict[str, Any]], np.ndarray]:
    """Excess out-of-bounds probability of the cells a user policy visits, over the optimal
    policy's (its overall out-of-bounds rate where it never visits the cell)."""
    lay = ctx.env.unwrapped.layout
    user_risk, visit = _cell_out_of_bounds(ctx, policy, bounds, i)
    base = np.where(np.isnan(opt_risk), opt_out, opt_risk)
    excess = user_risk - base
    order = np.argsort(-np.nan_to_num(excess * (visit > 0.01), nan=-np.inf))
    top = [{"cell": [int(x) for x in lay.open_cells[c]], "excess": float(excess[c]),
            "visit_probability": float(visit[c])} for c in order[:3]
           if np.isfinite(excess[c]) and visit[c] > 0.01 and excess[c] > 0]
    grid_map = np.full(lay.chars.shape, np.nan)
    grid_map[tuple(lay.open_cells.T)] = excess
    return top, grid_map


def _evaluate(ctx: Context) -> Outputs:
    cfg, mdp = ctx.cfg, ctx.mdp
    rc, g = cfg.risk, float(cfg.risk.gamma)
    demos_art, irl_art, ro_art = ctx.require("demos"), ctx.require("irl"), ctx.require("rollout")
    optimal = ro_art.arrays("optimal")["returns"]
    exact = rc.method == "exact"
    if exact:  # bounds and fractions from exact return distributions, no sampling error
        from tiebreak.evaluation.exact import return_distribution

        d_opt = return_distribution(mdp, ctx.require("train").arrays("policy")["policy"],
                                    gamma=g)
        lower = d_opt.quantile(float(rc.percentile) / 100.0)
        bounds = riskmod.Bounds(lower, d_opt.support_max(), float(rc.percentile),
                                d_opt.mean() - lower, d_opt.mean())
    else:
        bounds = riskmod.risk_bounds(optimal, float(rc.percentile))

    def exact_fraction(policy: np.ndarray) -> float | None:
        if not exact:
            return None
        return return_distribution(mdp, policy, gamma=g).prob_within(bounds.lower, bounds.upper)

    risky = risky_states(mdp)
    grid = hasattr(ctx.env.unwrapped, "layout")
    bounds_out: dict[str, Any] = {**bounds.to_dict(), "method": str(rc.method), "lower_ci": None}
    if not exact and int(rc.bootstrap) > 0:
        from tiebreak.evaluation import stats

        ci, _ = stats.bootstrap(optimal, None, bounds.percentile, float(rc.confidence),
                                int(rc.bootstrap), int(rc.bootstrap_seed))
        bounds_out["lower_ci"] = ci.to_list()
    result: dict[str, Any] = {"bounds": bounds_out, "optimal": {
        "mean_return": float(optimal.mean()),
        "within_fraction": riskmod.within_fraction(optimal, bounds)}, "personas": {}}
    arrays: dict[str, dict[str, np.ndarray]] = {}
    figures: dict[str, Any] = {}
    curves = {}
    opt_risk = _cell_out_of_bounds(ctx, ctx.require("train").arrays("policy")["policy"], bounds,
                                   -1)[0] if grid else None
    for i, name in enumerate(ctx.personas):
        demos = load_demos(demos_art, name, mdp)
        user = irl_art.arrays(f"user_{name}")
        before = ro_art.arrays(f"user_{name}")["returns"]
        judged = riskmod.judge(before, optimal, bounds, rc, exact_fraction(user["policy"]))
        frac = judged["within_fraction"]
        demo_returns = demos.returns(mdp.rewards, g)
        keep = riskmod.within_mask(demo_returns, bounds)
        vis_before = state_visitation(mdp, user["policy"])
        entry: dict[str, Any] = {
            **judged, "mean_return": float(before.mean()),
            "evd": float(irl_art.summary[name]["evd"]),
            "risky_visits": float(vis_before[risky].sum()),
        }
        after_returns, vis_after = None, None
        after: dict[str, Any] = {"kept_demos": int(keep.sum()), "total_demos": len(demos)}
        if keep.any():
            relearned = learn_user(ctx, demos.subset(keep))
            ro = sample_rollouts(mdp, relearned["policy"], int(cfg.rollout.n),
                                 int(cfg.rollout.seed) * 1000 + 500 + i, gamma=g)
            after_returns = ro.returns
            judged2 = riskmod.judge(after_returns, optimal, bounds, rc,
                                    exact_fraction(relearned["policy"]))
            vis_after = state_visitation(mdp, relearned["policy"])
            after.update(**judged2, mean_return=float(after_returns.mean()),
                         evd=relearned["evd"], risky_visits=float(vis_after[risky].sum()))
            arrays[f"after_{name}"] = {"returns": after_returns, "policy": relearned["policy"],
                                       "rewards": relearned["rewards"], "visitation": vis_after}
        else:
            after.update(verdict=riskmod.UNACCEPTABLE, within_fraction=None, mean_return=None,
                         evd=None, risky_visits=None, within_ci=None, settle_rollouts=None,
                         note="no demonstration lies within the bounds: nothing is acceptable")
        entry["after_filter"] = after
        if grid:  # per-state risk (thesis §7.1): P(out of bounds | cell visited), user - optimal
            entry["state_risk"], risk_map = _state_risk(
                ctx, user["policy"], opt_risk, 1.0 - result["optimal"]["within_fraction"],
                bounds, i)
            arrays[f"risk_{name}"] = {"excess_out_of_bounds": risk_map}
        result["personas"][name] = entry
        arrays[f"demos_{name}"] = {"true_returns": demo_returns, "kept": keep,
                                   "visitation_before": vis_before}
        curves[name] = (user["loss"], user["grad_norm"])
        if cfg.plots:
            from tiebreak.evaluation import plots

            figures[f"returns_{name}"] = plots.return_distributions(
                name, optimal, before, after_returns, bounds,
                (frac, after.get("within_fraction") or 0.0))
            if grid:
                chars = ctx.env.unwrapped.layout.chars
                lay = ctx.env.unwrapped.layout
                figures[f"reward_{name}"] = plots.grid_heatmaps(
                    [_cell_map(ctx, user["rewards"], k) for k in range(min(lay.n_layers, 4))],
                    [f"bonus layer {k}" if lay.n_layers > 1 else "recovered reward"
                     for k in range(min(lay.n_layers, 4))], chars,
                    f"{name}: recovered reward (MaxEnt IRL)", cmap="RdBu_r")
                maps = [_cell_map(ctx, vis_before)]
                titles = ["user policy, before filtering"]
                if vis_after is not None:
                    maps.append(_cell_map(ctx, vis_after))
                    titles.append("re-learned, after filtering")
                figures[f"visitation_{name}"] = plots.grid_heatmaps(
                    maps, titles, chars, f"{name}: expected visits per episode", cmap="magma")
                figures[f"risk_{name}"] = plots.grid_heatmaps(
                    [arrays[f"risk_{name}"]["excess_out_of_bounds"]],
                    ["P(out of bounds | visited): user - optimal"], chars,
                    f"{name}: per-state risk", cmap="RdBu_r", shared=False)
    if cfg.plots:
        from tiebreak.evaluation import plots

        figures["irl_curves"] = plots.irl_curves(curves)
    out = Outputs(arrays=arrays, json={"result": result}, figures=figures, summary=result)
    if cfg.plots:
        import matplotlib.pyplot as plt

        plt.close("all")
    return out


def evaluate(cfg: DictConfig) -> Artifact:
    """Bounds, verdicts, demonstration filtering, re-learning and plots."""
    return Context(cfg).compute("evaluate", _evaluate)


# ----------------------------------------------------------------------------- run


STAGES = {"train-optimal": train_optimal, "record-demos": record_demos, "irl": irl,
          "rollout": rollout, "evaluate": evaluate}


def run(cfg: DictConfig) -> Artifact:
    """All stages in order; each one reuses its artifact when it already exists."""
    arts = {}
    for name, fn in STAGES.items():
        arts[name] = fn(cfg)
    return arts["evaluate"]


def tiebreak_sweep(cfg: DictConfig) -> Artifact:
    """Evaluate the pipeline over ``sweep.costs`` of ``env.cost`` (see evaluation/sweep.py)."""
    from tiebreak.evaluation import sweep

    ctx = Context(cfg)
    config = sweep_config(ctx)

    def compute() -> Outputs:
        res = sweep.tiebreak_sweep(cfg)
        figs = {"tiebreak_sweep": sweep.plot(res)} if cfg.plots else {}
        return Outputs(json={"sweep": res}, figures=figs, summary=res)

    return ctx.store.get_or_compute("sweep", config, {}, compute, seed=int(cfg.seed))


def report(cfg: DictConfig) -> Artifact:
    """A self-contained HTML page of the evaluation of this config (and its sweep, if run)."""
    from tiebreak.evaluation.report import render

    ctx = Context(cfg)
    upstream = {s: ctx.require(s) for s in ("train", "demos", "irl", "rollout", "evaluate")}
    sweep = ctx.store.find("sweep", artifact_key("sweep", sweep_config(ctx), {}))
    text = OmegaConf.to_yaml({k: v for k, v in cfg.items() if k != "hydra"}, resolve=True)
    inputs = {"evaluate": upstream["evaluate"].id, "sweep": sweep.id if sweep else ""}

    def compute() -> Outputs:
        page = render(upstream["evaluate"], upstream, sweep, text)
        return Outputs(files={"report.html": page.encode()},
                       summary={"report": "report.html", "personas": list(ctx.cfg.personas)})

    return ctx.store.get_or_compute("report", {"config": ctx.composed}, inputs, compute)


def sweep_config(ctx: Context) -> dict[str, Any]:
    return ctx.sub("env", "personas", "demos", "irl", "learner", "risk", "rollout", "sweep",
                   "seed", "plots")


COMMANDS = {**STAGES, "run": run, "tiebreak-sweep": tiebreak_sweep, "report": report}
