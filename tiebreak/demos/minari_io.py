"""Demonstrations to and from Minari datasets (Farama's standard for offline RL data).

An :class:`~tiebreak.trajectories.Episodes` set becomes one Minari dataset: observations are the
tabular state indices (``Discrete``) or the simulator features (``Box``), actions, the true
reward of every step, and terminations / truncations at each episode's last step. Datasets are
written without Minari's data collector (no jax): ``minari[hdf5]`` suffices.

A dataset id is only ever a Minari id (``namespace/name-v<N>``), never a path: it becomes a
folder under the datasets root only after validation. Reading creates nothing and touches only a
dataset's own files (``data/metadata.json`` and ``data/main_data.hdf5``, regular files of a
bounded size); episode lengths are read from the file's layout and checked against the caller's
horizon and memory limit before any array is allocated. Writing is atomic: every dataset of an
export is written under a temporary root beside the old ones, read back, and only then renamed
into place, so an interrupted or failed export leaves the previous datasets as they were.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import re
import shutil
import stat
import tempfile
import warnings
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from tiebreak.trajectories import Episodes

_PART = re.compile(r"[A-Za-z0-9_-]+")  # Minari's own ids allow no '.', so no '..' either
_LAST = re.compile(r"[A-Za-z0-9_-]+-v[0-9]+")
MAX_ID_CHARS = 200
MAX_METADATA_BYTES = 1 << 16  # Minari's metadata.json is a few hundred bytes
MAX_DATA_BYTES = 8 << 30  # hashed on every key computation: a bound on that time
METADATA = Path("data") / "metadata.json"
MAIN_DATA = Path("data") / "main_data.hdf5"
_EXTRA = "Minari datasets need the optional extra: pip install 'tiebreak[minari]'"


def check_dataset_id(dataset_id: object) -> str:
    """``dataset_id`` if it is a Minari id, else ``ValueError``: ``namespace/name-v<N>`` with
    1-4 ``/``-separated parts of ASCII letters, digits, ``_`` and ``-`` (a namespace of at
    least two characters, as Minari requires). Only such an id becomes a path under a root."""
    text = str(dataset_id)
    parts = text.split("/")
    if (len(text) <= MAX_ID_CHARS and 1 <= len(parts) <= 4 and _LAST.fullmatch(parts[-1])
            and all(_PART.fullmatch(p) for p in parts)
            and (len(parts) == 1 or len(text) - len(parts[-1]) - 1 >= 2)):
        return text
    raise ValueError(f"{text[:80]!r} is not a Minari dataset id (namespace/name-v<N>: parts of "
                     "ASCII letters, digits, '_' and '-')")


def datasets_root(root: str | os.PathLike[str] | None) -> Path:
    """The datasets root, absolute: ``root``, else ``MINARI_DATASETS_PATH``, else Minari's
    default ``~/.minari/datasets`` (resolved here, never created)."""
    if root is None:
        root = os.environ.get("MINARI_DATASETS_PATH") or Path("~/.minari/datasets")
    return Path(root).expanduser().resolve()


def dataset_folder(dataset_id: str, root: str | os.PathLike[str] | None) -> Path:
    """The folder of a dataset under its root, checked to lie inside it (a symlinked part that
    leads out of the root is refused); creates nothing."""
    base = datasets_root(root)
    folder = (base / check_dataset_id(dataset_id)).resolve()
    if not folder.is_relative_to(base):
        raise ValueError(f"dataset {dataset_id} resolves to {folder}, outside {base}")
    return folder


def _regular(path: Path, limit: int, what: str) -> int:
    """Size of ``path`` if it is a regular file of at most ``limit`` bytes (FIFOs, devices and
    folders are never opened), else ``ValueError``."""
    try:
        st = path.stat()
    except FileNotFoundError:
        raise ValueError(f"{what}: {path} is missing") from None
    if not stat.S_ISREG(st.st_mode):
        raise ValueError(f"{what}: {path} is not a regular file")
    if st.st_size > limit:
        raise ValueError(f"{what}: {path} is {st.st_size / 2**30:.1f} GiB, more than the "
                         f"{limit / 2**30:.1f} GiB a dataset file may have")
    return st.st_size


def _located(dataset_id: str, root: str | os.PathLike[str] | None) -> Path:
    """The folder of an existing dataset, or ``FileNotFoundError`` naming what is missing."""
    folder = dataset_folder(dataset_id, root)
    base = datasets_root(root)
    if not base.is_dir():
        raise FileNotFoundError(f"the datasets root {base} is not a directory "
                                "(demos.minari_root)")
    if not folder.is_dir():
        raise FileNotFoundError(f"no Minari dataset {dataset_id} under {base}")
    return folder


@dataclass(frozen=True)
class _Layout:
    """What a dataset's metadata and file layout say, read before any episode's data."""

    folder: Path
    n_episodes: int
    tabular: bool
    n_features: int


def _space(text: object, what: str) -> dict[str, Any]:
    try:
        space = json.loads(text) if isinstance(text, str) else None
    except ValueError:
        space = None
    if not isinstance(space, dict) or space.get("type") not in ("Discrete", "Box"):
        raise ValueError(f"its {what} space is not Discrete or Box (tiebreak reads "
                         "tabular states or feature vectors)")
    return space


def _layout(dataset_id: str, root: str | os.PathLike[str] | None) -> _Layout:
    folder = _located(dataset_id, root)
    _regular(folder / METADATA, MAX_METADATA_BYTES, dataset_id)
    try:
        meta = json.loads((folder / METADATA).read_text())
    except (ValueError, RecursionError) as err:  # RecursionError: nesting too deep
        raise ValueError(f"{dataset_id}: {METADATA} is not readable JSON "
                         f"({type(err).__name__})") from None
    if not isinstance(meta, dict) or meta.get("data_format", "hdf5") != "hdf5":
        raise ValueError(f"{dataset_id}: not an hdf5 Minari dataset (tiebreak reads "
                         "data_format=hdf5)")
    n = meta.get("total_episodes")
    if not isinstance(n, int) or isinstance(n, bool) or n < 1:
        raise ValueError(f"Minari dataset {dataset_id} holds no episode")
    obs = _space(meta.get("observation_space"), "observation")
    if _space(meta.get("action_space"), "action")["type"] != "Discrete":
        raise ValueError(f"{dataset_id}: its actions are not Discrete")
    shape = obs.get("shape") or []
    if obs["type"] == "Box" and (len(shape) != 1 or not isinstance(shape[0], int)):
        raise ValueError(f"{dataset_id}: its observations are not one feature vector a step")
    _regular(folder / MAIN_DATA, MAX_DATA_BYTES, dataset_id)
    return _Layout(folder, n, obs["type"] == "Discrete", 0 if obs["type"] == "Discrete"
                   else int(shape[0]))


def _h5py() -> Any:
    try:
        import h5py
    except ImportError as err:
        raise ImportError(_EXTRA) from err
    return h5py


def _episode_lengths(file: Any, layout: _Layout, dataset_id: str) -> np.ndarray:
    """``[N]`` steps of every episode, from the shapes of its datasets (no data is read): every
    array must have the shape its spaces give, so reading an episode allocates no more."""
    h5py = _h5py()
    lengths = np.zeros(layout.n_episodes, np.int64)
    obs_tail = () if layout.tabular else (layout.n_features,)
    for i in range(layout.n_episodes):
        keys = ("observations", "actions", "rewards", "terminations")
        outside = ValueError(f"{dataset_id}: episode {i} refers to data outside {MAIN_DATA} "
                             "(an external link, storage or virtual dataset)")
        # links are looked at before they are followed: an external one opens another file
        if not isinstance(file.get(f"episode_{i}", getlink=True), h5py.HardLink | type(None)):
            raise outside
        group = file.get(f"episode_{i}")
        if isinstance(group, h5py.Group) and not all(
                isinstance(group.get(k, getlink=True), h5py.HardLink | type(None))
                for k in keys):
            raise outside
        parts = [group.get(k) if isinstance(group, h5py.Group) else None for k in keys]
        if not all(isinstance(p, h5py.Dataset) and p.ndim >= 1 for p in parts):
            raise ValueError(f"{dataset_id}: episode {i} is missing or not of Minari's layout")
        if any(p.external or p.is_virtual for p in parts):  # raw data in other files
            raise outside
        obs, act, rew, term = parts
        n = act.shape[0]
        expected = {"observations": (obs, (n + 1, *obs_tail)), "actions": (act, (n,)),
                    "rewards": (rew, (n,)), "terminations": (term, (n,))}
        for key, (d, shape) in expected.items():
            if d.shape not in (shape, (*shape, 1)):
                raise ValueError(f"{dataset_id}: episode {i}'s {key} have shape {d.shape}, "
                                 f"not {shape}")
        if not np.issubdtype(act.dtype, np.integer) or (
                layout.tabular and not np.issubdtype(obs.dtype, np.integer)):
            raise ValueError(f"{dataset_id}: episode {i}'s actions or states are not integers "
                             f"({act.dtype}, {obs.dtype})")
        lengths[i] = n
    return lengths


def from_minari(dataset_id: str, root: str | os.PathLike[str] | None = None,
                horizon: int | None = None, max_bytes: float | None = None) -> Episodes:
    """Read a Minari dataset as :class:`Episodes` (states after an episode's end are -1).

    ``horizon``: the most steps an episode may have; ``max_bytes``: what the arrays may take
    (both checked from the file's layout before anything is allocated)."""
    layout = _layout(dataset_id, root)
    h5py = _h5py()
    N = layout.n_episodes
    per_step = 8 * (3 + layout.n_features)  # states or features, actions, rewards
    if max_bytes is not None and N * ((horizon or 1) + 1) * per_step > max_bytes:
        raise ValueError(_too_big(dataset_id, N, horizon or 1, per_step, max_bytes))
    try:
        file = h5py.File(layout.folder / MAIN_DATA, "r")
    except OSError as err:
        raise ValueError(f"{dataset_id}: {MAIN_DATA} is unreadable ({err})") from None
    with file:
        try:
            return _read(file, layout, dataset_id, horizon, max_bytes, per_step)
        except (OSError, KeyError, RuntimeError, TypeError) as err:  # a damaged file
            raise ValueError(f"{dataset_id}: {MAIN_DATA} is unreadable ({err})") from None


def _read(file: Any, layout: _Layout, dataset_id: str, horizon: int | None,
          max_bytes: float | None, per_step: int) -> Episodes:
    N = layout.n_episodes
    lengths = _episode_lengths(file, layout, dataset_id)
    T = int(lengths.max())
    if horizon is not None and T > horizon:
        i = int(lengths.argmax())
        raise ValueError(f"{dataset_id}: episode {i} has {T} steps, more than the task's "
                         f"horizon of {horizon}")
    if max_bytes is not None and N * (max(T, horizon or 0) + 1) * per_step > max_bytes:
        raise ValueError(_too_big(dataset_id, N, T, per_step, max_bytes))
    actions = np.full((N, T), -1, np.int64)
    rewards = np.zeros((N, T))
    terminated = np.zeros(N, bool)
    states = np.full((N, T + 1), -1, np.int64) if layout.tabular else None
    features = None if layout.tabular else np.zeros((N, T + 1, layout.n_features))
    for i, n in enumerate(lengths.tolist()):  # shapes checked: no read allocates more
        g = file[f"episode_{i}"]
        try:
            obs = np.asarray(g["observations"][()])
            actions[i, :n] = np.asarray(g["actions"][()]).reshape(n)
            rewards[i, :n] = np.asarray(g["rewards"][()], float).reshape(n)
            term = np.asarray(g["terminations"][()]).reshape(n)
            terminated[i] = bool(term[-1]) if n else False
            if states is not None:
                states[i, : n + 1] = obs.reshape(n + 1)
            else:
                features[i, : n + 1] = obs.reshape(n + 1, layout.n_features)
        except (ValueError, TypeError, OSError) as err:
            raise ValueError(f"{dataset_id}: episode {i} does not fit its spaces "
                             f"({err})") from None
    return Episodes(actions, rewards, lengths, terminated, states, features)


def _too_big(dataset_id: str, n: int, steps: int, per_step: int, max_bytes: float) -> str:
    need = n * (steps + 1) * per_step
    return (f"{dataset_id}: {n} episode(s) of up to {steps} steps need about "
            f"{need / 2**30:.2f} GiB, more than the {max_bytes / 2**30:.1f} GiB limit "
            "(limits.memory_gb)")


def dataset_digest(dataset_id: str, root: str | os.PathLike[str] | None = None) -> str:
    """Content hash of a dataset's own files (part of the demos artifact key): its metadata
    and its hdf5 data, regular files of bounded size; nothing else below its folder."""
    folder = _located(dataset_id, root)
    files = sorted((MAIN_DATA, METADATA), key=lambda p: p.as_posix())
    limits = {MAIN_DATA: MAX_DATA_BYTES, METADATA: MAX_METADATA_BYTES}
    h = hashlib.sha256()
    for rel in files:
        _regular(folder / rel, limits[rel], dataset_id)
        f = hashlib.sha256()
        with open(folder / rel, "rb") as fh:
            for chunk in iter(lambda: fh.read(1 << 20), b""):
                f.update(chunk)
        h.update(rel.as_posix().encode())
        h.update(f.digest())
    return h.hexdigest()[:16]


# ----------------------------------------------------------------------------- writing


@contextlib.contextmanager
def _datasets_path(root: Path) -> Iterator[None]:
    """Minari finds datasets through ``MINARI_DATASETS_PATH``: point it at ``root``."""
    old = os.environ.get("MINARI_DATASETS_PATH")
    os.environ["MINARI_DATASETS_PATH"] = str(root)
    try:
        yield
    finally:
        if old is None:
            os.environ.pop("MINARI_DATASETS_PATH", None)
        else:
            os.environ["MINARI_DATASETS_PATH"] = old


def _minari() -> Any:
    try:
        import minari
    except ImportError as err:
        raise ImportError(_EXTRA) from err
    return minari


@dataclass(frozen=True)
class Export:
    """One dataset of an export: its episodes, id and description."""

    episodes: Episodes
    dataset_id: str
    description: str = ""


def export_folders(ids: Sequence[str], root: str | os.PathLike[str]) -> dict[str, Path]:
    """Each dataset's folder under ``root``, checked before anything is written: ids are ids,
    folders lie inside ``root``, and ``root`` and an existing folder are directories."""
    base = Path(root).expanduser()
    above = next((p for p in (base, *base.absolute().parents) if p.exists()), None)
    if above is not None and not above.is_dir():
        raise ValueError(f"--out {root}: {above} exists and is not a directory; --out must "
                         "be a directory")
    out = {}
    for dataset_id in ids:
        folder = dataset_folder(dataset_id, base)
        if folder.exists() and not folder.is_dir():
            raise ValueError(f"{folder} exists and is not a dataset folder")
        out[dataset_id] = folder
    return out


def _write_one(item: Export, tmp_root: Path, observation_space: Any, action_space: Any) -> None:
    minari = _minari()
    from minari.data_collector.episode_buffer import EpisodeBuffer

    eps = item.episodes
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
    with _datasets_path(tmp_root), warnings.catch_warnings():
        warnings.simplefilter("ignore")  # "no environment spec": the spaces are given instead
        minari.create_dataset_from_buffers(
            item.dataset_id, buffers, observation_space=observation_space,
            action_space=action_space, algorithm_name="tiebreak",
            description=item.description, data_format="hdf5")


def _same(a: Episodes, b: Episodes) -> bool:
    """The read-back dataset holds the episodes written (states or features, actions)."""
    obs_a = a.states if a.states is not None else a.features
    obs_b = b.states if b.states is not None else b.features
    mask = a.step_mask()
    if obs_b is None or not np.array_equal(a.lengths, b.lengths) or b.horizon > a.horizon:
        return False
    T = b.horizon
    return bool(np.array_equal(np.where(mask[:, :T], a.actions[:, :T], -1), b.actions)
                and all(np.array_equal(obs_a[i, : n + 1], obs_b[i, : n + 1])
                        for i, n in enumerate(a.lengths.tolist())))


def write_datasets(items: Sequence[Export], root: str | os.PathLike[str],
                   observation_space: Any, action_space: Any) -> dict[str, Path]:
    """Write every dataset of ``items`` under ``root``, replacing older ones atomically: all are
    written under a temporary root inside ``root`` and read back, then each is renamed into
    place (an old one moved aside first and removed last). Returns each id's folder."""
    folders = export_folders([item.dataset_id for item in items], root)
    base = Path(root).expanduser()
    _minari()  # the extra's message before anything is created
    base.mkdir(parents=True, exist_ok=True)
    base = base.resolve()
    with _export_lock(base):  # one export at a time under a root: no swap races another
        _recover(base)
        tmp = Path(tempfile.mkdtemp(prefix=".tmp-export-", dir=base))
        try:
            for item in items:
                _write_one(item, tmp, observation_space, action_space)
                back = from_minari(item.dataset_id, tmp)
                if not _same(item.episodes, back):
                    raise ValueError(f"{item.dataset_id} reads back other episodes than "
                                     "written")
            for item in items:
                _swap(tmp, base, item.dataset_id, folders[item.dataset_id])
        finally:
            shutil.rmtree(tmp, ignore_errors=True)
    return folders


@contextlib.contextmanager
def _export_lock(base: Path) -> Iterator[None]:
    """An exclusive lock on ``base/.export.lock`` (never through a link)."""
    import fcntl

    fd = os.open(base / ".export.lock", os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW, 0o644)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        yield
    finally:
        os.close(fd)


def _recover(base: Path) -> None:
    """Datasets a killed export left aside (``.old-export-*``, between its two renames) are put
    back where no newer one took their place; the aside folders are then removed."""
    for aside in base.glob(".old-export-*"):
        if aside.is_symlink() or not aside.is_dir():
            continue
        try:
            target = (aside / "target").read_text().strip()
            check_dataset_id(target)
        except (OSError, ValueError):
            target = ""
        if target and (aside / "dataset").is_dir() and not os.path.lexists(base / target):
            (base / target).parent.mkdir(parents=True, exist_ok=True)
            os.rename(aside / "dataset", base / target)
        shutil.rmtree(aside, ignore_errors=True)


def _swap(tmp: Path, base: Path, dataset_id: str, final: Path) -> None:
    """Rename the new dataset folder into place; the old one is moved aside and removed only
    once the new one is there (put back if the rename fails)."""
    new = tmp / dataset_id
    final.parent.mkdir(parents=True, exist_ok=True)
    for parent in list(Path(dataset_id).parents)[:-1]:  # its namespaces, not the root itself
        meta = tmp / parent / "namespace_metadata.json"  # Minari's namespace files, kept
        dest = base / parent / "namespace_metadata.json"
        if meta.is_file() and not os.path.lexists(dest):  # a link (even dangling) is kept
            fd = os.open(dest, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_NOFOLLOW, 0o644)
            with os.fdopen(fd, "wb") as f:
                f.write(meta.read_bytes())
    old = None
    if final.exists():
        aside = Path(tempfile.mkdtemp(prefix=".old-export-", dir=base))
        (aside / "target").write_text(dataset_id)  # where _recover puts it back after a kill
        old = aside / "dataset"
        os.rename(final, old)
    try:
        os.rename(new, final)
    except BaseException:
        if old is not None:
            os.rename(old, final)
        raise
    if old is not None:
        shutil.rmtree(old.parent, ignore_errors=True)


def to_minari(eps: Episodes, dataset_id: str, root: str | os.PathLike[str],
              observation_space: Any, action_space: Any, description: str = "") -> Path:
    """Write ``eps`` as the Minari dataset ``dataset_id`` under ``root`` (atomically replacing
    an older one); returns its folder."""
    return write_datasets([Export(eps, dataset_id, description)], root, observation_space,
                          action_space)[dataset_id]
