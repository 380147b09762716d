"""Demonstrations to and from Minari datasets (Farama's standard for offline RL data).

An :class:`~tiebreak.trajectories.Episodes` set becomes one Minari dataset: observations are the
tabular state indices (``Discrete``) or the simulator features (``Box``), actions, the true
reward of every step, and terminations / truncations at each episode's last step. Datasets are
written and read without Minari's data collector (no jax): ``minari[hdf5]`` suffices.
"""

from __future__ import annotations

import contextlib
import os
import warnings
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from tiebreak.trajectories import Episodes


@contextlib.contextmanager
def _datasets_path(root: str | os.PathLike[str] | None) -> Iterator[None]:
    """Minari finds datasets through ``MINARI_DATASETS_PATH``: point it at ``root``."""
    old = os.environ.get("MINARI_DATASETS_PATH")
    if root is not None:
        os.environ["MINARI_DATASETS_PATH"] = str(Path(root).expanduser().resolve())
    try:
        yield
    finally:
        if root is not None:
            if old is None:
                os.environ.pop("MINARI_DATASETS_PATH", None)
            else:
                os.environ["MINARI_DATASETS_PATH"] = old


def _minari() -> Any:
    try:
        import minari
    except ImportError as err:
        raise ImportError("Minari datasets need the optional extra: pip install "
                          "'tiebreak[minari]'") from err
    return minari


def to_minari(eps: Episodes, dataset_id: str, root: str | os.PathLike[str],
              observation_space: Any, action_space: Any, description: str = "") -> Path:
    """Write ``eps`` as the Minari dataset ``dataset_id`` under ``root``; returns its folder."""
    minari = _minari()
    from minari.data_collector.episode_buffer import EpisodeBuffer

    obs = eps.states if eps.states is not None else eps.features
    buffers = []
    for i, n in enumerate(eps.lengths.tolist()):
        end = np.zeros(n, bool)
        end[-1] = True
        buffers.append(EpisodeBuffer(
            id=i, seed=None, observations=np.asarray(obs[i, : n + 1]),
            actions=np.asarray(eps.actions[i, :n]), rewards=np.asarray(eps.rewards[i, :n]),
            terminations=end & bool(eps.terminated[i]), truncations=end & ~bool(
                eps.terminated[i]), infos={}))
    with _datasets_path(root), warnings.catch_warnings():
        warnings.simplefilter("ignore")  # "no environment spec": the spaces are given instead
        local = Path(minari.storage.get_dataset_path(dataset_id))
        if local.exists():
            minari.delete_dataset(dataset_id)
        minari.create_dataset_from_buffers(
            dataset_id, buffers, observation_space=observation_space,
            action_space=action_space, algorithm_name="tiebreak", description=description,
            data_format="hdf5")
    return local


def from_minari(dataset_id: str, root: str | os.PathLike[str] | None = None) -> Episodes:
    """Read a Minari dataset as :class:`Episodes` (states after an episode's end are -1)."""
    minari = _minari()
    with _datasets_path(root), warnings.catch_warnings():
        warnings.simplefilter("ignore")
        ds = minari.load_dataset(dataset_id)
        episodes = list(ds.iterate_episodes())
    if not episodes:
        raise ValueError(f"Minari dataset {dataset_id} holds no episode")
    T = max(len(e.actions) for e in episodes)
    N = len(episodes)
    first = np.asarray(episodes[0].observations)
    tabular = first.ndim == 1 and np.issubdtype(first.dtype, np.integer)
    actions = np.full((N, T), -1, np.int64)
    rewards = np.zeros((N, T))
    lengths = np.zeros(N, np.int64)
    terminated = np.zeros(N, bool)
    states = np.full((N, T + 1), -1, np.int64) if tabular else None
    features = None if tabular else np.zeros((N, T + 1, first.shape[-1]))
    for i, e in enumerate(episodes):
        n = len(e.actions)
        actions[i, :n] = np.asarray(e.actions).reshape(n)
        rewards[i, :n] = e.rewards
        lengths[i] = n
        terminated[i] = bool(np.asarray(e.terminations)[-1]) if n else False
        if tabular:
            states[i, : n + 1] = e.observations
        else:
            features[i, : n + 1] = e.observations
    return Episodes(actions, rewards, lengths, terminated, states, features)


def dataset_digest(dataset_id: str, root: str | os.PathLike[str] | None = None) -> str:
    """Content hash of a dataset's files (part of the demos artifact key)."""
    import hashlib

    minari = _minari()
    with _datasets_path(root):
        path = Path(minari.storage.get_dataset_path(dataset_id))
    if not path.is_dir():
        raise FileNotFoundError(f"no Minari dataset {dataset_id} under {path.parent}")
    h = hashlib.sha256()
    for f in sorted(p for p in path.rglob("*") if p.is_file()):
        h.update(f.relative_to(path).as_posix().encode())
        h.update(hashlib.sha256(f.read_bytes()).digest())
    return h.hexdigest()[:16]
