"""Seed streams derived from names (numpy ``SeedSequence``), not from integer arithmetic.

A stream is ``SeedSequence(seed, spawn_key=crc32(name) for each name)``: the stage's config seed
plus the names of what it seeds (stage, persona, policy). Streams of different names are
independent, any number of personas fits, and adding a persona leaves the others' seeds alone.
"""

from __future__ import annotations

import zlib

import numpy as np


def stream(seed: int, *names: str) -> np.random.SeedSequence:
    """The seed stream of ``names`` under the config seed ``seed``."""
    return np.random.SeedSequence(int(seed), spawn_key=tuple(zlib.crc32(n.encode())
                                                             for n in names))


def episode_seeds(ss: np.random.SeedSequence, n: int) -> np.ndarray:
    """``n`` reset seeds (uint32) of a stream; the first ``k`` do not depend on ``n``."""
    return ss.generate_state(int(n), dtype=np.uint32).astype(np.int64)
