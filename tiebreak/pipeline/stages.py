"""The pipeline stages, each a plain function ``stage(cfg) -> Artifact``, written once against
the task protocol (:class:`tiebreak.tasks.Task`)."""

from __future__ import annotations

import time
from typing import Any

import numpy as np
from omegaconf import DictConfig, OmegaConf

from tiebreak.errors import ConfigError, TiebreakError
from tiebreak.pipeline import tblog
from tiebreak.pipeline.context import Context, touch
from tiebreak.pipeline.evaluate import evaluate_outputs, plot_outputs
from tiebreak.pipeline.tblog import log_dir, write_scalars
from tiebreak.progress import progress
from tiebreak.store import Artifact, Outputs, artifact_key
from tiebreak.tasks.base import rollout_seeds
from tiebreak.trajectories import Episodes

# ----------------------------------------------------------------------------- 1. train


def train_optimal(cfg: DictConfig) -> Artifact:
    """Learn the optimal policy for the true reward (the task's learner)."""
    return Context(cfg).compute("train", lambda ctx: ctx.task.train())


# ----------------------------------------------------------------------------- 2. demos


def episode_summary(ctx: Context, eps: Episodes, policy: Any = None) -> dict[str, Any]:
    """What every stage reports of a set of episodes: size, mean true return and length, and
    the task's measures."""
    return {"n": len(eps), "mean_true_return": float(eps.returns().mean()),
            "mean_length": float(eps.lengths.mean()), **ctx.task.measure(policy, eps)}


def _demos(ctx: Context) -> Outputs:
    n = int(ctx.cfg.demos.n)
    arrays, summary = {}, {}
    for name in ctx.personas:
        dataset = ctx.cfg.personas[name].minari
        if dataset:  # a persona's demonstrations from a Minari dataset
            eps = ctx.load_minari(name)
        else:
            eps = ctx.task.demonstrate(name, ctx.persona(name), n, ctx.seeds("demos", name))
        arrays[f"demos_{name}"] = eps.arrays()
        summary[name] = episode_summary(ctx, eps)
    return Outputs(arrays=arrays, summary=summary)


def record_demos(cfg: DictConfig) -> Artifact:
    """Record ``demos.n`` demonstrations of every persona (seeded, reproducible)."""
    return Context(cfg).compute("demos", _demos)


# ----------------------------------------------------------------------------- 3. irl


def _irl(ctx: Context) -> Outputs:
    demos_art = ctx.require("demos")
    upstream = {s: ctx.require(s) for s in ctx.task.irl_inputs}
    arrays: dict[str, dict[str, np.ndarray]] = {}
    summary: dict[str, Any] = {}
    setups = {name: ctx.task.irl_setup(upstream, name, ctx.persona(name))
              for name in ctx.personas}
    jobs = [(ctx.load_demos(demos_art, name), setups[name]) for name in ctx.personas]
    with progress("IRL", len(ctx.personas)) as advance:
        recovered = ctx.task.recover_all(jobs, lambda n: advance(n - 1))
    for name, rec in zip(ctx.personas, recovered, strict=True):
        if setups[name]:
            arrays[f"setup_{name}"] = setups[name]
        arrays[f"user_{name}"] = rec.arrays
        summary[name] = {**rec.summary, **rec.timings}
    return Outputs(arrays=arrays, summary=summary)


def _scalars(ctx: Context, art: Artifact, series: Any) -> None:
    """Every persona's TensorBoard series of ``art`` (``series(name)``: tag -> values), from the
    artifact itself: a reused artifact whose series are missing (computed before tensorboard
    was installed) gets them too."""
    if not tblog.available():
        return
    for name in ctx.personas:
        folder = log_dir(ctx.cfg, f"{art.stage}-{art.key}", name)
        if not (art.reused and folder.exists()):
            write_scalars(folder, series(name))


def irl(cfg: DictConfig) -> Artifact:
    """Recover each persona's reward by IRL (the task's default, or irl=...) and learn its user
    policy."""
    ctx = Context(cfg)
    art = ctx.compute("irl", _irl)

    def series(name: str) -> dict[str, Any]:
        a = art.arrays(f"user_{name}")
        return {"irl/objective": a["loss"], "irl/grad_norm": a["grad_norm"]}

    _scalars(ctx, art, series)
    return art


# ----------------------------------------------------------------------------- 4. rollout


def _rollout(ctx: Context) -> Outputs:
    task = ctx.task
    train_art, irl_art = ctx.require("train"), ctx.require("irl")
    n, seeds = int(ctx.cfg.rollout.n), rollout_seeds(ctx.cfg)
    policies = {"optimal": task.optimal_policy(train_art)}
    for name in ctx.personas:
        policies[f"user_{name}"] = task.user_policy(irl_art.arrays(f"user_{name}"))
    arrays, summary = {}, {}
    sequential = bool(ctx.cfg.risk.sequential)
    fixed = {"optimal": policies["optimal"]} if sequential else policies  # users: below
    for label, policy in fixed.items():
        t0 = time.perf_counter()
        known = task.known_episodes(train_art) if label == "optimal" else None
        eps = task.rollout(policy, n, seeds, label, known)
        dt = time.perf_counter() - t0
        arrays[label] = eps.arrays()
        summary[label] = {**episode_summary(ctx, eps), "rollouts_per_s": n / max(dt, 1e-9)}
    if sequential:
        from tiebreak.pipeline.sequential import roll_until_settled

        users = {k: v for k, v in policies.items() if k != "optimal"}
        optimal = Episodes.from_arrays(arrays["optimal"]).returns(float(ctx.cfg.risk.gamma))
        spent: dict[str, float] = {}
        rolled = roll_until_settled(ctx, users, optimal, spent)
        for label, eps in rolled.items():
            arrays[label] = eps.arrays()
            summary[label] = {**episode_summary(ctx, eps),
                              "rollouts_per_s": len(eps) / max(spent[label], 1e-9)}
    return Outputs(arrays=arrays, summary=summary)


def rollout(cfg: DictConfig) -> Artifact:
    """Roll out the optimal and every user policy on the same seeds; true-reward returns."""
    return Context(cfg).compute("rollout", _rollout)


# ----------------------------------------------------------------------------- 5. evaluate


def evaluate(cfg: DictConfig) -> Artifact:
    """Bounds, verdicts, demonstration filtering and re-learning; figures when ``plots``."""
    ctx = Context(cfg)
    art = ctx.compute("evaluate", evaluate_outputs)

    def series(name: str) -> dict[str, Any]:
        e = art.summary["personas"][name]
        after = e.get("relearned") or {}
        return {"evaluate/evd": [e["evd"]], "evaluate/within": [e["within_fraction"]],
                **({"evaluate/evd_after": [after["evd"]]} if after.get("evd") is not None
                   else {})}

    _scalars(ctx, art, series)
    if cfg.plots:
        plots(cfg)
    return art


def plots(cfg: DictConfig) -> Artifact:
    """Figures of an evaluation, drawn from its saved arrays (recomputes nothing)."""
    return Context(cfg).compute("plots", plot_outputs)


def run(cfg: DictConfig) -> Artifact:
    """All stages in order; each one reuses its artifact when it already exists."""
    Context(cfg).preflight()  # nothing is written before the task's and the data's checks pass
    for fn in (train_optimal, record_demos, irl, rollout):
        fn(cfg)
    return evaluate(cfg)


# ----------------------------------------------------------------------------- extras


def sweep_config(ctx: Context) -> dict[str, Any]:
    tracked = ctx.cfg.sweep.persona or ctx.personas[0]  # the first in config order by default
    return {**ctx.sub("env", "personas", "demos", "irl", "learner", "risk", "rollout", "sweep",
                      "relearn", "seed"), "tracked": tracked}


def cost_sweep(cfg: DictConfig) -> Artifact:
    """Evaluate the pipeline over ``sweep.costs`` of ``env.cost`` (see pipeline/sweep.py)."""
    from tiebreak.evaluation.critical_costs import plot
    from tiebreak.pipeline.sweep import sweep

    ctx = Context(cfg)

    def compute() -> Outputs:
        res = sweep(cfg, run)  # its one figure is cheap: always drawn, so `plots` is no key
        return Outputs(json={"sweep": res}, figures={"cost_sweep": plot(res)}, summary=res)

    return touch(ctx.store.get_or_compute("sweep", sweep_config(ctx), {}, compute,
                                           seed=int(cfg.seed)))


def report(cfg: DictConfig) -> Artifact:
    """A self-contained HTML page of the evaluation of this config (and its sweep, if run)."""
    from tiebreak.errors import MissingArtifactError
    from tiebreak.evaluation.report import render

    ctx = Context(cfg)
    sweep = ctx.store.find("sweep", artifact_key("sweep", sweep_config(ctx), {}))
    try:
        upstream = {s: ctx.require(s) for s in ("train", "demos", "irl", "rollout", "evaluate")}
    except MissingArtifactError:
        if sweep is None:  # nothing to report on
            raise
        upstream = {}  # only the sweep has run: the page reports it alone
    evaluation = upstream.get("evaluate")
    figures = ctx.store.find("plots", ctx.key("plots")) if evaluation else None
    text = OmegaConf.to_yaml({k: v for k, v in cfg.items() if k != "hydra"}, resolve=True)
    inputs = {"evaluate": evaluation.id if evaluation else "",
              "plots": figures.id if figures else "", "sweep": sweep.id if sweep else ""}

    def compute() -> Outputs:
        page = render(evaluation, upstream, figures, sweep, text)
        return Outputs(files={"report.html": page.encode()},
                       summary={"report": "report.html", "personas": ctx.personas})

    return touch(ctx.store.get_or_compute("report", {"config": ctx.composed}, inputs, compute))


def export_demos(cfg: DictConfig, out: str, fmt: str = "minari") -> dict[str, Any]:
    """Every persona's demonstrations (recorded first if needed) as datasets under ``out``:
    Minari ids ``tiebreak/<env>/<persona>-v0``. Ids and folders are checked before anything is
    written; older datasets are replaced atomically (:func:`write_datasets`)."""
    if fmt != "minari":
        raise ConfigError(f"--format {fmt}: expected minari")
    from tiebreak.demos.minari_io import Export, check_dataset_id, export_folders, write_datasets

    ctx = Context(cfg)
    ids = {name: f"tiebreak/{cfg.env.name}/{name}-v0" for name in ctx.personas}
    for name, dataset in ids.items():  # names become path parts only once they are ids
        try:
            check_dataset_id(dataset)
        except ValueError as err:
            raise ConfigError(f"export-demos: env.name and persona {name!r} give a bad id: {err}") from err
    try:
        export_folders(list(ids.values()), out)
    except ValueError as err:
        raise ConfigError(f"export-demos: {err}") from err
    art = record_demos(cfg)
    obs_space, act_space = ctx.task.spaces()
    items = [Export(ctx.load_demos(art, name), d,
                    f"tiebreak persona {name} on env={cfg.env.name} ({art.id})")
             for name, d in ids.items()]
    try:
        write_datasets(items, out, obs_space, act_space)
    except ImportError as err:
        raise ConfigError(str(err)) from err
    except (OSError, ValueError) as err:
        raise TiebreakError(f"export-demos: writing under --out {out} failed "
                            f"({getattr(err, 'strerror', None) or err}); datasets not yet "
                            "replaced are kept as they were") from err
    return {"stage": "export-demos", "format": fmt, "root": str(out), "datasets": ids,
            "demos": art.id,
            "use_with": [f"personas.{n}.minari={d}" for n, d in ids.items()]
            + [f"demos.minari_root={out}"]}


def record_keyboard(cfg: DictConfig) -> dict[str, Any]:
    """A person at the keyboard (tasks that have a recorder)."""
    return Context(cfg).task.record_keyboard()


STAGES = {"train-optimal": train_optimal, "record-demos": record_demos, "irl": irl,
          "rollout": rollout, "evaluate": evaluate}
COMMANDS = {**STAGES, "run": run, "cost-sweep": cost_sweep, "report": report}
