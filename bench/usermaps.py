"""Maps "of a user's own" for the benchmarks: a generated layout written out as a plain env file
(one-hot state features, step -0.3, goal +20 + 1.2 N, horizon 4 N) with its personas, in a
config folder used through ``--config-dir`` exactly as a user's own map would be."""

from __future__ import annotations

from pathlib import Path

import yaml

from tiebreak.envs.grid import generate_map


def write_user_map(folder: Path, n: int, seed: int, horizon: int | None = None) -> str:
    """Write ``env/user<n>s<seed>.yaml`` and ``personas/user.yaml`` under ``folder``; returns
    the env name."""
    name = f"user{n}s{seed}"
    rows = generate_map(n, None, 0.10, 0.10, 0.03, seed)
    env = {"env": {
        "name": name, "kind": "grid", "map": [" ".join(r) for r in rows],
        "legend": {".": {}, "S": {"start": True},
                   "G": {"reward": 20.0 + 1.2 * n, "terminal": True},
                   "B": {"reward": -3.0, "terminal": True}, "L": {"reward": -1.0},
                   "W": {"wall": True}},
        "step_penalty": -0.3, "slip": 0.2, "horizon": int(horizon or 4 * n),
        "features": "state"}}
    (folder / "env").mkdir(parents=True, exist_ok=True)
    (folder / "personas").mkdir(parents=True, exist_ok=True)
    text = "# @package _global_\n" + yaml.safe_dump(env, sort_keys=False)
    (folder / "env" / f"{name}.yaml").write_text(text)
    personas = {
        "truthful": {"env": "grid", "description": "the true reward", "rationality": 10.0,
                     "preferences": []},
        "bomb_lover": {"env": "grid", "description": "a bomb worth +100", "rationality": 10.0,
                       "preferences": [{"cells": ["B"], "value": 100.0}]},
        "lava_edge": {"env": "grid", "description": "likes walking next to lava",
                      "rationality": 10.0, "preferences": [{"cells": ["near:L"], "add": 0.2}]},
    }
    (folder / "personas" / "user.yaml").write_text(yaml.safe_dump(personas, sort_keys=False))
    return name
