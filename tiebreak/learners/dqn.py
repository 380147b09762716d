"""SB3 DQN on the highway env (``learner=dqn``: an option beside the lookahead planner), with
checkpoints that let an interrupted training resume."""

from __future__ import annotations

import os
import zipfile
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from omegaconf import DictConfig, OmegaConf

from tiebreak.config import plain
from tiebreak.store import ArtifactStore, artifact_key


def train_dqn(cfg: DictConfig, env_cfg: Mapping[str, Any]) -> tuple[dict[str, Any], dict[str, Any]]:
    """SB3 DQN (MlpPolicy) with checkpoints and TensorBoard logs in the store's work dir; an
    interrupted run of the same config resumes from its last checkpoint (model and replay
    buffer) and says so in the manifest (``resumed_from_step``). SB3 zips contain pickles:
    they are only ever loaded from this store's own work and artifact directories."""
    import torch
    from stable_baselines3 import DQN
    from stable_baselines3.common.callbacks import CheckpointCallback

    from tiebreak.envs.highway import make_highway_env

    torch.set_num_threads(1)  # small networks: more threads only contend with the simulator
    lc = cfg.learner
    # checkpoints belong to the training config alone (not to the evaluation seeds in the key)
    work_key = artifact_key("dqn", {k: plain(OmegaConf.select(cfg, k))
                                    for k in ("env", "learner", "seed")}, {})
    work = ArtifactStore(cfg.artifacts.root).root / "work" / f"train-{work_key}"
    work.mkdir(parents=True, exist_ok=True)
    env = make_highway_env(env_cfg)
    env.reset(seed=int(cfg.seed))
    try:  # beside the IRL scalars (tiebreak/pipeline/tblog.py)
        import tensorboard  # noqa: F401

        tb = str(Path(os.path.expanduser(str(cfg.artifacts.root))) / "tensorboard"
                 / f"dqn-{work_key}")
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
                    tensorboard_log=tb, seed=int(cfg.seed), device="cpu", verbose=0)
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
