"""Recorded keyboard episodes on disk (``tiebreak record-keyboard``): their files, their
content digest (part of the demos artifact key), and reading them back as :class:`Episodes`."""

from __future__ import annotations

import hashlib
from collections.abc import Mapping
from pathlib import Path

import numpy as np

from tiebreak.errors import TiebreakError
from tiebreak.trajectories import Episodes


def episode_files(directory: str | Path) -> list[Path]:
    """The recorded episode files of a directory, in name order."""
    return sorted(Path(directory).glob("episode-*.npz"))


def recorded_digest(directory: str | Path) -> str:
    """Content hash of a directory of recorded episodes (part of the demos artifact key)."""
    h = hashlib.sha256()
    for f in episode_files(directory):
        h.update(f.name.encode())
        h.update(hashlib.sha256(f.read_bytes()).digest())
    return h.hexdigest()[:16]


def keyboard_episode(e: Mapping[str, np.ndarray]) -> Episodes:
    """One recorder episode (``KeyboardRecorder``'s dict) as a one-episode :class:`Episodes`:
    keyboard files use the same trajectory layout as every other set of episodes."""
    from tiebreak.envs.highway import REWARD_TERMS

    L = len(e["actions"])
    return Episodes(np.asarray(e["actions"], np.int64)[None], np.asarray(e["rewards"],
                                                                          float)[None],
                    np.array([L]), np.array([bool(e["collision"])]),
                    features=np.asarray(e["infos_features"], float)[None],
                    extras={"terms": np.zeros((1, L, len(REWARD_TERMS))), "logq": np.zeros(1),
                            "seeds": np.array([int(e["seed"])])})


def load_recorded(directory: str | Path, name: str) -> Episodes:
    """Keyboard episodes (``tiebreak record-keyboard``) as :class:`Episodes` (files in the
    trajectory layout; files of the recorder's own dict layout are read too)."""
    files = episode_files(directory)
    if not files:
        raise TiebreakError(f"persona {name!r}: no recorded episodes in {directory}; record "
                            "some with `tiebreak record-keyboard env=highway`")
    eps = []
    for f in files:
        try:
            with np.load(f, allow_pickle=False) as z:
                d = {k: z[k] for k in z.files}
            eps.append(keyboard_episode(d) if "infos_features" in d else Episodes.from_arrays(d))
        except Exception as e:
            raise TiebreakError(f"recorded episode {f} is unreadable ({e}); delete it") from e
    T = max(e.horizon for e in eps)
    return Episodes.concat([e.padded(T) for e in eps])
