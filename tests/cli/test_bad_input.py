"""Rows of docs/robustness.md not covered next to their modules."""

import numpy as np
import pytest

from tests.conftest import run_cli
from tiebreak.envs.grid import GridGameEnv, MapError
from tiebreak.trajectories import Episodes


def test_map_whose_only_path_crosses_a_terminal():
    with pytest.raises(MapError, match="no goal is reachable"):
        GridGameEnv({"map": ["S B G"]})


def _demos(**kw):
    d = {"states": np.zeros((2, 4), np.int64), "actions": np.zeros((2, 3), np.int64),
         "lengths": np.array([3, 3])}
    d.update(kw)
    n = len(d["lengths"])
    return Episodes(d["actions"], np.zeros(d["actions"].shape), d["lengths"], np.zeros(n, bool),
                    d["states"])


@pytest.mark.parametrize("kw, message", [
    ({"states": np.full((2, 4), np.nan)}, "integers"),
    ({"actions": np.full((2, 3), 7)}, "actions out of range"),
    ({"states": np.full((2, 4), 99)}, "states out of range"),
    ({"lengths": np.array([0, 3])}, "zero-length"),
    ({"states": np.zeros((0, 4), np.int64), "actions": np.zeros((0, 3), np.int64),
      "lengths": np.zeros(0, np.int64)}, "empty"),
])
def test_bad_tabular_demonstrations(kw, message):
    with pytest.raises(ValueError, match=message):
        _demos(**kw).validate(n_states=10, n_actions=4)


def _batch(**kw):
    n, T, F = 2, 3, 9
    a = {"actions": np.zeros((n, T), np.int64), "features": np.zeros((n, T + 1, F)),
         "rewards": np.zeros((n, T)), "terms": np.zeros((n, T, 5)),
         "lengths": np.full(n, T), "collided": np.zeros(n, bool), "logq": np.zeros(n),
         "seeds": np.arange(n)}
    a.update(kw)
    return Episodes(a["actions"], a["rewards"], a["lengths"], a["collided"],
                    features=a["features"],
                    extras={"terms": a["terms"], "logq": a["logq"], "seeds": a["seeds"]})


@pytest.mark.parametrize("kw, message", [
    ({"features": np.full((2, 4, 9), np.inf)}, "NaN/inf"),
    ({"actions": np.full((2, 3), 5)}, "out of range"),
    ({"lengths": np.array([0, 3])}, "zero-length"),
])
def test_bad_simulator_demonstrations(kw, message):
    with pytest.raises(ValueError, match=message):
        _batch(**kw).validate(n_actions=5)


def test_corrupted_artifact_is_refused_with_one_line(tmp_path):
    run_cli("record-demos", "scale=smoke", cwd=tmp_path, check=True)
    npz = next((tmp_path / "outputs" / "demos").glob("*/demos_bomb.npz"))
    npz.write_bytes(npz.read_bytes()[:100])  # truncated
    proc = run_cli("irl", "scale=smoke", cwd=tmp_path)
    assert proc.returncode == 1
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "does not match its manifest" in lines[0]
    assert not (tmp_path / "outputs" / "irl").exists()
