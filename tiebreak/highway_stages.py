"""Stage computations for simulator envs (env.kind=highway); :mod:`tiebreak.stages` dispatches
here. Artifacts, keys and the CLI are shared with the tabular path."""

from __future__ import annotations

import hashlib
import os
import sys
import time
import zipfile
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from tiebreak.envs.runner import EpisodeBatch, run_parallel
from tiebreak.errors import TiebreakError
from tiebreak.evaluation import risk as riskmod
from tiebreak.irl.sampled import sampled_maxent_irl
from tiebreak.store import Outputs

DEMO_SEED, BACKGROUND_SEED, ROLLOUT_SEED = 20_000, 30_000, 40_000


def env_config(ctx: Any) -> dict[str, Any]:
    """The config :func:`tiebreak.envs.highway.make_highway_env` takes."""
    from omegaconf import OmegaConf

    e = OmegaConf.to_container(ctx.cfg.env, resolve=True)
    return {"highway": e["highway"], "noise": e["noise"], "reward": e["reward"],
            "features": e["phi"]}


def planner_spec(ctx: Any, reward: dict[str, Any]) -> dict[str, Any]:
    lc = ctx.cfg.learner
    return {"kind": "planner", "reward": reward, "depth": int(lc.depth),
            "samples": int(lc.samples), "resample_top": int(lc.resample_top),
            "prune": [float(x) for x in lc.prune],
            "gamma": float(lc.gamma)}


def _episodes(ctx: Any, spec: dict[str, Any], seeds: range, label: str) -> EpisodeBatch:
    from tiebreak.stages import progress

    with progress(label, len(seeds)) as advance:
        return run_parallel(env_config(ctx), spec, seeds, progress=advance)


def _quality(batch: EpisodeBatch, gamma: float = 1.0) -> dict[str, float]:
    return {"mean_return": float(batch.returns(gamma).mean()),
            "collision_rate": float(batch.collided.mean()), "episodes": len(batch)}


# ----------------------------------------------------------------------------- train


def train(ctx: Any) -> Outputs:
    lc = ctx.cfg.learner
    t0 = time.perf_counter()
    files: dict[str, Any] = {}
    summary: dict[str, Any] = {"learner": lc.name}
    if lc.name == "planner":
        spec = planner_spec(ctx, {"kind": "true"})
    else:
        spec, info = train_dqn(ctx)
        files["model.zip"] = spec.pop("path")
        spec["path"] = "model.zip"  # relative to the artifact directory
        summary.update(info)
    summary["train_s"] = time.perf_counter() - t0
    run_spec = dict(spec)
    if lc.name == "dqn":
        run_spec["path"] = str(files["model.zip"])
    t1 = time.perf_counter()
    base = rollout_base(ctx)  # the first rollouts' traffic: the rollout stage reuses them
    ev = _episodes(ctx, run_spec, range(base, base + int(lc.eval_episodes)),
                   f"evaluating {lc.name}")
    summary["evaluation"] = {**_quality(ev), "seconds": time.perf_counter() - t1,
                             "seconds_per_decision": (time.perf_counter() - t1)
                             / max(1, int(ev.lengths.sum()))}
    return Outputs(arrays={"evaluation": ev.arrays()}, json={"policy": spec}, summary=summary,
                   files=files)


def train_dqn(ctx: Any) -> tuple[dict[str, Any], dict[str, Any]]:
    """SB3 DQN (MlpPolicy) with checkpoints and TensorBoard logs in the store's work dir; an
    interrupted run of the same config resumes from its last checkpoint (model and replay
    buffer) and says so in the manifest (``resumed_from_step``). SB3 zips contain pickles:
    they are only ever loaded from this store's own work and artifact directories."""
    import torch
    from stable_baselines3 import DQN
    from stable_baselines3.common.callbacks import CheckpointCallback

    from tiebreak.envs.highway import make_highway_env

    torch.set_num_threads(1)  # 2x faster than torch's default on 2 cores
    lc = ctx.cfg.learner
    # checkpoints belong to the training config alone (not to the evaluation seeds in the key)
    from tiebreak.store import artifact_key

    work_key = artifact_key("dqn", ctx.sub("env", "learner", "seed"), {})
    work = ctx.store.root / "work" / f"train-{work_key}"
    work.mkdir(parents=True, exist_ok=True)
    env = make_highway_env(env_config(ctx))
    env.reset(seed=int(ctx.cfg.seed))
    try:
        import tensorboard  # noqa: F401

        tb = str(work / "tensorboard")
    except ImportError:
        tb = None
    ckpt_dir = work / "ckpt"
    latest = _latest_checkpoint(ckpt_dir)
    resumed = 0
    if latest is not None:  # an interrupted run of this config: continue from its checkpoint
        model = DQN.load(latest, env=env, device="cpu", tensorboard_log=tb)
        buffer = latest.with_name(latest.name.replace("dqn_", "dqn_replay_buffer_").replace(
            ".zip", ".pkl"))
        if buffer.is_file():
            try:
                model.load_replay_buffer(buffer)
            except Exception:  # cut by the kill: resume with an empty buffer
                pass
        resumed = int(model.num_timesteps)
    else:
        model = DQN("MlpPolicy", env, learning_rate=float(lc.learning_rate),
                    buffer_size=int(lc.buffer_size), learning_starts=int(lc.learning_starts),
                    batch_size=int(lc.batch_size), gamma=float(lc.gamma),
                    train_freq=int(lc.train_freq), target_update_interval=int(
                        lc.target_update_interval), exploration_fraction=float(
                        lc.exploration_fraction), policy_kwargs={"net_arch": list(lc.net_arch)},
                    tensorboard_log=tb, seed=int(ctx.cfg.seed), device="cpu", verbose=0)
    ckpt = CheckpointCallback(save_freq=int(lc.checkpoint_freq), save_path=str(ckpt_dir),
                              name_prefix="dqn", save_replay_buffer=True)
    remaining = max(0, int(lc.timesteps) - resumed)
    if remaining:
        model.learn(total_timesteps=remaining, callback=ckpt, progress_bar=_has_tqdm(),
                    reset_num_timesteps=resumed == 0)
    path = work / "model.zip"
    model.save(path)
    return {"kind": "dqn", "path": path}, {"timesteps": int(lc.timesteps),
                                           "resumed_from_step": resumed}


def _latest_checkpoint(directory: Path) -> Path | None:
    """The newest complete SB3 checkpoint (``dqn_<steps>_steps.zip``), if any."""
    best, best_steps = None, -1
    for p in directory.glob("dqn_*_steps.zip"):
        try:
            steps = int(p.stem.split("_")[1])
            zipfile.ZipFile(p).testzip()  # a checkpoint cut by a kill is not a valid zip
        except (ValueError, zipfile.BadZipFile, OSError):
            continue
        if steps > best_steps:
            best, best_steps = p, steps
    return best


def _has_tqdm() -> bool:
    try:
        import rich  # noqa: F401
        import tqdm  # noqa: F401

        return True
    except ImportError:
        return False


def optimal_spec(ctx: Any, train_art: Any) -> dict[str, Any]:
    spec = train_art.json("policy")
    if spec["kind"] == "dqn":
        spec["path"] = str(train_art.path / spec["path"])
    return spec


# ----------------------------------------------------------------------------- demos


def demos(ctx: Any) -> Outputs:
    from omegaconf import OmegaConf

    n = int(ctx.cfg.demos.n)
    arrays, summary = {}, {}
    for i, (name, p) in enumerate(ctx.cfg.personas.items()):
        if p.recorded:
            batch = load_recorded(p.recorded, name)
        else:
            spec = {"kind": "scripted", "params": OmegaConf.to_container(p.driver, resolve=True)}
            base = DEMO_SEED + 100_000 * int(ctx.cfg.demos.seed) + 1000 * i
            batch = _episodes(ctx, spec, range(base, base + n), f"demos: {name}")
        arrays[f"demos_{name}"] = batch.arrays()
        summary[name] = {**_quality(batch), "n": len(batch),
                         "mean_lane_changes": float(np.isin(batch.actions, (0, 2)).sum(1).mean())}
    return Outputs(arrays=arrays, summary=summary)


def load_demos(art: Any, name: str) -> EpisodeBatch:
    batch = EpisodeBatch.from_arrays(art.arrays(f"demos_{name}"))
    try:
        batch.validate()
    except ValueError as err:
        raise TiebreakError(f"artifact {art.id}: persona {name!r}: {err}") from err
    return batch


# ----------------------------------------------------------------------------- irl


def background(ctx: Any, train_art: Any) -> EpisodeBatch:
    """Background trajectories from ε-soft versions of the optimal policy, every persona's
    driver and the uniform policy (the importance-sampling proposal of the IRL)."""
    from omegaconf import OmegaConf

    ic = ctx.cfg.irl
    eps, n = float(ic.background_epsilon), int(ic.background_per_policy)
    specs = [{"kind": "random"}, {**optimal_spec(ctx, train_art), "epsilon": eps}]
    specs += [{"kind": "scripted", "epsilon": eps,
               "params": OmegaConf.to_container(p.driver, resolve=True)}
              for p in ctx.cfg.personas.values()]
    batches = []
    for j, spec in enumerate(specs):
        base = BACKGROUND_SEED + 1000 * j
        batches.append(_episodes(ctx, spec, range(base, base + n), f"background {j + 1}/"
                                                                   f"{len(specs)}"))
    return EpisodeBatch.concat(batches)


def recover(ctx: Any, demo_batch: EpisodeBatch, bg: EpisodeBatch) -> dict[str, Any]:
    ic = ctx.cfg.irl
    g = float(ic.gamma)
    t0 = time.perf_counter()
    if ic.name == "deep_maxent":
        from tiebreak.irl.sampled import sampled_deep_maxent_irl

        deep = sampled_deep_maxent_irl(demo_batch.features, demo_batch.lengths, bg.features,
                                       bg.lengths, bg.logq, g, tuple(ic.hidden),
                                       int(ic.iterations), float(ic.lr),
                                       float(ic.weight_decay), int(ic.seed))
        return {**{f"net_{k}": v for k, v in deep.weights.items()}, "loss": deep.loss,
                "grad_norm": deep.grad_norm, "ess": deep.ess,
                "irl_s": time.perf_counter() - t0}
    res = sampled_maxent_irl(demo_batch.feature_sums(g), bg.feature_sums(g), bg.logq,
                             iterations=int(ic.iterations), lr=float(ic.lr), l2=float(ic.l2))
    return {"theta": res.theta, "loss": res.loss, "grad_norm": res.grad_norm, "ess": res.ess,
            "irl_s": time.perf_counter() - t0}


def reward_spec(out: Mapping[str, Any]) -> dict[str, Any]:
    """The planner reward of a recovered user: linear weights or the network's."""
    if "theta" in out:
        return {"kind": "linear", "theta": [float(x) for x in out["theta"]]}
    return {"kind": "network", "weights": {k[4:]: np.asarray(v).tolist()
                                           for k, v in out.items() if k.startswith("net_")}}


def _named_theta(out: Mapping[str, Any]) -> dict[str, float] | None:
    from tiebreak.envs.highway import FEATURE_NAMES

    if "theta" not in out:
        return None
    return dict(zip(FEATURE_NAMES, np.asarray(out["theta"]).tolist(), strict=True))


def irl(ctx: Any) -> Outputs:
    demos_art = ctx.require("demos")
    train_art = ctx.require("train")
    bg = background(ctx, train_art)
    arrays: dict[str, dict[str, np.ndarray]] = {"background": bg.arrays()}
    summary: dict[str, Any] = {"background_episodes": len(bg)}
    for name in ctx.cfg.personas:
        out = recover(ctx, load_demos(demos_art, name), bg)
        arrays[f"user_{name}"] = {k: v for k, v in out.items() if isinstance(v, np.ndarray)}
        summary[name] = {"theta": _named_theta(out),
                         "final_ess": float(out["ess"][-1]),
                         "final_grad_norm": float(out["grad_norm"][-1]),
                         "irl_s": out["irl_s"]}
    return Outputs(arrays=arrays, summary=summary)


def user_spec(ctx: Any, out: Mapping[str, Any]) -> dict[str, Any]:
    return planner_spec(ctx, reward_spec(out))


# ----------------------------------------------------------------------------- rollout


def rollout_base(ctx: Any) -> int:
    return ROLLOUT_SEED + 100_000 * int(ctx.cfg.rollout.seed)


def rollout(ctx: Any) -> Outputs:
    train_art, irl_art = ctx.require("train"), ctx.require("irl")
    n, base = int(ctx.cfg.rollout.n), rollout_base(ctx)
    seeds = range(base, base + n)  # the same traffic for every policy: paired comparison
    specs = {"optimal": optimal_spec(ctx, train_art)}
    for name in ctx.cfg.personas:
        specs[f"user_{name}"] = user_spec(ctx, irl_art.arrays(f"user_{name}"))
    arrays, summary = {}, {}
    for label, spec in specs.items():
        t0 = time.perf_counter()
        done = None
        if label == "optimal":  # train's evaluation ran the same policy on the first seeds
            done = EpisodeBatch.from_arrays(train_art.arrays("evaluation"))
            done = done.subset(np.isin(done.seeds, seeds))
        todo = [s for s in seeds if done is None or s not in set(done.seeds.tolist())]
        parts = [done] if done is not None and len(done) else []
        if todo:
            parts.append(_episodes(ctx, spec, todo, f"rollouts: {label}"))
        batch = EpisodeBatch.concat(parts)
        batch = batch.subset(np.argsort(batch.seeds, kind="stable"))
        arrays[label] = batch.arrays()
        summary[label] = {**_quality(batch, float(ctx.cfg.risk.gamma)),
                          "seconds": time.perf_counter() - t0}
    return Outputs(arrays=arrays, summary=summary)


# ----------------------------------------------------------------------------- evaluate


def evaluate(ctx: Any) -> Outputs:
    from tiebreak.envs.highway import FEATURE_NAMES

    cfg, rc = ctx.cfg, ctx.cfg.risk
    g = float(rc.gamma)
    demos_art, irl_art, ro_art = ctx.require("demos"), ctx.require("irl"), ctx.require("rollout")
    opt = EpisodeBatch.from_arrays(ro_art.arrays("optimal"))
    optimal = opt.returns(g)
    bounds = riskmod.risk_bounds(optimal, float(rc.percentile))
    bg = EpisodeBatch.from_arrays(irl_art.arrays("background"))
    n, base = int(cfg.rollout.n), ROLLOUT_SEED + 100_000 * int(cfg.rollout.seed)
    bounds_out: dict[str, Any] = {**bounds.to_dict(), "method": "monte_carlo", "lower_ci": None}
    if int(rc.bootstrap) > 0:
        from tiebreak.evaluation import stats

        ci, _ = stats.bootstrap(optimal, None, bounds.percentile, float(rc.confidence),
                                int(rc.bootstrap), int(rc.bootstrap_seed))
        bounds_out["lower_ci"] = ci.to_list()
    result: dict[str, Any] = {"bounds": bounds_out, "optimal": {
        "mean_return": float(optimal.mean()), "collision_rate": float(opt.collided.mean()),
        "within_fraction": riskmod.within_fraction(optimal, bounds)}, "personas": {}}
    arrays, figures, feature_means = {}, {}, {"optimal": opt.features[:, 1:].mean((0, 1))}
    for name in cfg.personas:
        demos = load_demos(demos_art, name)
        user = EpisodeBatch.from_arrays(ro_art.arrays(f"user_{name}"))
        before = user.returns(g)
        judged = riskmod.judge(before, optimal, bounds, rc)
        frac = judged["within_fraction"]
        keep = riskmod.within_mask(demos.returns(g), bounds)
        entry: dict[str, Any] = {
            **judged, "mean_return": float(before.mean()),
            "evd": float(optimal.mean() - before.mean()),
            "collision_rate": float(user.collided.mean()),
            "demo_collision_rate": float(demos.collided.mean()),
        }
        after: dict[str, Any] = {"kept_demos": int(keep.sum()), "total_demos": len(demos)}
        after_returns = None
        if keep.all():  # nothing removed: the re-learned policy is the same policy
            th = _named_theta(irl_art.arrays(f"user_{name}"))
            after.update(**judged, mean_return=entry["mean_return"], evd=entry["evd"],
                         collision_rate=entry["collision_rate"],
                         theta=th)
            after_returns = before
        elif keep.any():
            out = recover(ctx, demos.subset(keep), bg)
            batch = _episodes(ctx, user_spec(ctx, out), range(base, base + n),
                              f"re-learned: {name}")
            after_returns = batch.returns(g)
            after.update(**riskmod.judge(after_returns, optimal, bounds, rc),
                         mean_return=float(after_returns.mean()),
                         evd=float(optimal.mean() - after_returns.mean()),
                         collision_rate=float(batch.collided.mean()), theta=_named_theta(out))
            arrays[f"after_{name}"] = batch.arrays()
        else:
            after.update(verdict=riskmod.UNACCEPTABLE, within_fraction=None, mean_return=None,
                         evd=None, collision_rate=None, within_ci=None, settle_rollouts=None,
                         note="no demonstration lies within the bounds: nothing is acceptable")
        entry["after_filter"] = after
        result["personas"][name] = entry
        arrays[f"demos_{name}"] = {"true_returns": demos.returns(g), "kept": keep}
        feature_means[name] = demos.features[:, 1:][
            np.arange(demos.actions.shape[1])[None, :] < demos.lengths[:, None]].mean(0)
        if cfg.plots:
            from tiebreak.evaluation import plots

            figures[f"returns_{name}"] = plots.return_distributions(
                name, optimal, before, after_returns, bounds,
                (frac, after.get("within_fraction") or 0.0))
    if cfg.plots:
        import matplotlib.pyplot as plt

        from tiebreak.evaluation import plots

        figures["feature_means"] = plots.feature_means(feature_means, FEATURE_NAMES)
        plt.close("all")
    return Outputs(arrays=arrays, json={"result": result}, figures=figures, summary=result)


# ----------------------------------------------------------------------------- keyboard


def keyboard_dir(ctx: Any) -> Path:
    return Path(ctx.cfg.artifacts.root) / "keyboard" / str(ctx.cfg.demos.keyboard_persona)


def _episode_files(directory: str | Path) -> list[Path]:
    return sorted(Path(directory).glob("episode-*.npz"))


def recorded_digest(directory: str | Path) -> str:
    """Content hash of a directory of recorded episodes (part of the demos artifact key)."""
    h = hashlib.sha256()
    for f in _episode_files(directory):
        h.update(f.name.encode())
        h.update(hashlib.sha256(f.read_bytes()).digest())
    return h.hexdigest()[:16]


def load_recorded(directory: str | Path, name: str) -> EpisodeBatch:
    """Keyboard episodes (``record-demos --keyboard``) as an :class:`EpisodeBatch`."""
    from tiebreak.envs.highway import REWARD_TERMS

    files = _episode_files(directory)
    if not files:
        raise TiebreakError(f"persona {name!r}: no recorded episodes in {directory}; record "
                            "some with `tiebreak record-demos env=highway --keyboard`")
    eps = []
    for f in files:
        try:
            with np.load(f, allow_pickle=False) as z:
                eps.append({k: z[k] for k in z.files})
        except Exception as e:
            raise TiebreakError(f"recorded episode {f} is unreadable ({e}); delete it") from e
    T = max(len(e["actions"]) for e in eps)
    F = eps[0]["infos_features"].shape[1]
    N = len(eps)
    out = {"actions": np.full((N, T), -1, np.int64), "features": np.zeros((N, T + 1, F)),
           "rewards": np.zeros((N, T)), "terms": np.zeros((N, T, len(REWARD_TERMS))),
           "lengths": np.zeros(N, np.int64), "collided": np.zeros(N, bool),
           "logq": np.zeros(N), "seeds": np.zeros(N, np.int64)}
    for i, e in enumerate(eps):
        L = len(e["actions"])
        out["actions"][i, :L], out["rewards"][i, :L] = e["actions"], e["rewards"]
        out["features"][i, : L + 1] = e["infos_features"]
        out["lengths"][i], out["collided"][i] = L, bool(e["collision"])
        out["seeds"][i] = int(e["seed"])
    return EpisodeBatch(**out)


def record_keyboard(ctx: Any) -> dict[str, Any]:
    """Drive with the arrow keys; every finished episode is saved at once (atomically)."""
    from tiebreak.demos.keyboard import HELP_TEXT, KeyboardRecorder
    from tiebreak.envs.highway import make_highway_env

    directory = keyboard_dir(ctx)
    directory.mkdir(parents=True, exist_ok=True)
    env = make_highway_env(env_config(ctx), render_mode="human")
    stamp = time.strftime("%Y%m%d-%H%M%S")
    saved: list[str] = []

    def save(episode: dict[str, np.ndarray]) -> None:
        path = directory / f"episode-{stamp}-{len(saved):03d}.npz"
        tmp = path.with_suffix(".tmp")
        with open(tmp, "wb") as f:
            np.savez_compressed(f, **episode)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
        saved.append(str(path))

    print(HELP_TEXT, file=sys.stderr)
    seed = DEMO_SEED + 100_000 * int(ctx.cfg.demos.seed) + 999 * 1000
    try:
        res = KeyboardRecorder(env).record(int(ctx.cfg.demos.n), seed, save)
    finally:
        env.close()
    return {"stage": "record-demos", "keyboard": True, "directory": str(directory),
            "saved": saved, "n_saved": len(saved), "quit_early": res.quit_early,
            "use_with": "personas=highway_keyboard" if ctx.cfg.demos.keyboard_persona == "human"
            else f"personas.{ctx.cfg.demos.keyboard_persona}.recorded={directory}"}
