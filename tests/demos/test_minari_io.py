"""Demonstrations to Minari and back: identical arrays, identical verdicts."""

import json

import numpy as np
import pytest

from tests.conftest import run_cli

pytest.importorskip("minari")


def _import(names, env="grid"):
    return [f"personas.{n}.minari=tiebreak/{env}/{n}-v0" for n in names] + [
        "demos.minari_root=ds"]


@pytest.mark.parametrize("env, personas", [
    ("grid", ["goal_only", "bomb", "detour", "passage"]),
    pytest.param("cliff_walking", ["edge", "margin", "careful"],
                 marks=pytest.mark.slow),  # (the same path as the grid's: make test-slow)
])
def test_round_trip_gives_identical_arrays_and_verdicts(tmp_path, env, personas):
    import minari

    base = [f"env={env}", "scale=smoke", "plots=false", "rollout.n=2000"]
    out = json.loads(run_cli("export-demos", *base, "--out", "ds", "--json", cwd=tmp_path,
                             check=True).stdout)
    assert out["datasets"] == {n: f"tiebreak/{env}/{n}-v0" for n in personas}
    import os

    os.environ["MINARI_DATASETS_PATH"] = str(tmp_path / "ds")
    try:  # a real Minari dataset, readable by Minari itself
        ds = minari.load_dataset(f"tiebreak/{env}/{personas[0]}-v0")
        assert ds.total_episodes == 10
    finally:
        os.environ.pop("MINARI_DATASETS_PATH")
    a = json.loads(run_cli("run", *base, "--json", cwd=tmp_path, check=True).stdout)
    b = json.loads(run_cli("run", *base, *_import(personas, env), "--json", cwd=tmp_path,
                           check=True).stdout)
    for entry in b["personas"].values():
        assert entry["oracle"] is None  # a dataset's reward is unknown: no oracle verdict
        assert "epic_persona" not in entry["reward_evidence"]  # nor a distance to it
        assert entry["relearned"]["preference_kept_own"] is None  # nor its own preference
    for entry in (*a["personas"].values(), *b["personas"].values()):
        entry.pop("oracle")
        entry["relearned"].pop("preference_kept_own")
        for key in ("epic_persona", "persona_epic_true"):  # the scripted persona's own reward
            entry["reward_evidence"].pop(key, None)
    assert a["personas"] == b["personas"] and a["bounds"] == b["bounds"]
    demos = sorted((tmp_path / "outputs" / "demos").glob("*/"))
    assert len(demos) == 2  # the imported set is its own artifact (keyed by the files' hash)
    for name in personas:
        x, y = (dict(np.load(d / f"demos_{name}.npz")) for d in demos)
        assert x.keys() == y.keys() and all(np.array_equal(x[k], y[k]) for k in x)


def test_a_missing_dataset_is_one_line(tmp_path):
    proc = run_cli("run", "scale=smoke", "personas.bomb.minari=tiebreak/grid/nope-v0",
                   "demos.minari_root=ds", cwd=tmp_path)
    assert proc.returncode == 2 and "personas.bomb.minari=tiebreak/grid/nope-v0" in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1


def test_a_dataset_of_another_horizon_or_kind_is_refused(tmp_path):
    run_cli("export-demos", "scale=smoke", "env.horizon=3", "--out", "ds", cwd=tmp_path,
            check=True)
    proc = run_cli("run", "scale=smoke", *_import(["bomb"]), cwd=tmp_path)
    assert proc.returncode == 2 and "end before the horizon of 30 steps" in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1


def test_keyboard_episodes_of_different_lengths_load_as_one_set(tmp_path):
    from tiebreak.demos.recorded import keyboard_episode, load_recorded

    for i, L in enumerate((3, 5)):
        ep = {"actions": np.full(L, 3), "rewards": np.ones(L), "infos_features":
              np.zeros((L + 1, 9)), "collision": np.array(L == 3), "seed": np.array(i)}
        np.savez(tmp_path / f"episode-x-{i:03d}.npz", **keyboard_episode(ep).arrays())
    eps = load_recorded(tmp_path, "human")
    assert eps.lengths.tolist() == [3, 5] and eps.actions.shape == (2, 5)
    assert eps.extras["terms"].shape == (2, 5, 5) and eps.terminated.tolist() == [True, False]
