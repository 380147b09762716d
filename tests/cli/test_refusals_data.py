"""Hardening III, the data side (issue 24): dataset ids are ids, exports stay inside --out and
replace older ones atomically, reading creates nothing and allocates nothing before the checks,
and read-back demonstrations must be possible in the task's model."""

import json
import os
import re
import shutil
from pathlib import Path

import numpy as np
import pytest

from tests.conftest import run_cli
from tiebreak.demos import minari_io
from tiebreak.demos.minari_io import check_dataset_id
from tiebreak.errors import ConfigError
from tiebreak.tasks.base import impossible_step
from tiebreak.trajectories import Episodes

BOMB = "tiebreak/grid/bomb-v0"


def _one_line(proc, code=2):
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode == code and len(lines) == 1 and "Traceback" not in proc.stderr, (
        proc.stderr)
    return lines[0]


# ----------------------------------------------------------------------------- ids and paths


@pytest.mark.parametrize("dataset_id", ["tiebreak/grid/bomb-v0", "D4RL/door/human-v2",
                                        "cartpole-test-v0", "a_b/c-d-v10"])
def test_minari_ids_are_accepted(dataset_id):
    assert check_dataset_id(dataset_id) == dataset_id


@pytest.mark.parametrize("dataset_id", [
    "tiebreak/../../victim/x-v0", "../x-v0", "/usr", "/usr/x-v0", "tiebreak/grid/.x-v0",
    "tiebreak//x-v0", "tiebreak/grid/bomb", "tiebreak/grid/bo mb-v0", "x-v0\n", "a/b/c/d/e-v0",
    "tiebreak/grid/" + "x" * 300 + "-v0", "~/x-v0", "a.b/c-v0", "t/x-v0", "tiebreak/grid/é-v0"])
def test_paths_are_no_minari_ids(dataset_id):
    with pytest.raises(ValueError, match="is not a Minari dataset id"):
        check_dataset_id(dataset_id)


def test_an_env_name_with_a_path_writes_and_deletes_nothing(tmp_path):
    cwd = tmp_path / "a" / "b"
    cwd.mkdir(parents=True)
    victim = cwd / "victim" / "goal_only-v0"  # where out/tiebreak/../../victim/... resolves
    victim.mkdir(parents=True)
    (victim / "keep.txt").write_text("mine")
    for _ in range(2):
        line = _one_line(run_cli("export-demos", "--out", "out", "env.name=../../victim",
                                 "scale=smoke", "artifacts.root=st", cwd=cwd))
        assert "is not a Minari dataset id" in line and "env.name" in line
    assert (victim / "keep.txt").read_text() == "mine"
    assert not (cwd / "out").exists() and not (cwd / "st").exists()


@pytest.mark.parametrize("out", ["afile", "afile/sub"])
def test_export_to_a_file_says_out_must_be_a_directory(tmp_path, out):
    (tmp_path / "afile").write_text("x")
    line = _one_line(run_cli("export-demos", "--out", out, "scale=smoke", "artifacts.root=st",
                             cwd=tmp_path))
    assert "--out must be a directory" in line and "internal error" not in line
    assert (tmp_path / "afile").read_text() == "x" and not (tmp_path / "st").exists()


def test_a_persona_dataset_that_is_a_path_is_refused_before_anything_runs(tmp_path):
    line = _one_line(run_cli("run", "scale=smoke", "personas.bomb.minari=/usr",
                             "artifacts.root=st", cwd=tmp_path))
    assert line.startswith("error: personas.bomb.minari: '/usr' is not a Minari dataset id")
    assert not (tmp_path / "st").exists()


def test_reading_never_creates_the_datasets_root(tmp_path, monkeypatch):
    pytest.importorskip("h5py")
    new = tmp_path / "new" / "root"
    for read in (minari_io.from_minari, minari_io.dataset_digest):
        with pytest.raises(FileNotFoundError, match="is not a directory"):
            read(BOMB, new)
        monkeypatch.setenv("MINARI_DATASETS_PATH", str(new))  # Minari's own root: the same
        with pytest.raises(FileNotFoundError, match="is not a directory"):
            read(BOMB, None)
        monkeypatch.delenv("MINARI_DATASETS_PATH")
    assert not (tmp_path / "new").exists()


# ----------------------------------------------------------------------------- a real export


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    """A real export of the smoke grid's personas, and the config that made it."""
    pytest.importorskip("minari")
    from tiebreak.pipeline.compose import compose
    from tiebreak.pipeline.stages import export_demos

    base = tmp_path_factory.mktemp("export")
    cfg = compose(["scale=smoke", f"artifacts.root={base / 'st'}"])
    export_demos(cfg, str(base / "ds"))
    return cfg, base / "ds"


@pytest.fixture
def datasets(exported, tmp_path):
    """A private copy of the export."""
    shutil.copytree(exported[1], tmp_path / "ds")
    return tmp_path / "ds"


def test_an_export_has_minaris_layout_and_is_read_back(exported):
    cfg, root = exported
    folder = root / BOMB
    assert sorted(p.relative_to(folder).as_posix() for p in folder.rglob("*")) == [
        "data", "data/main_data.hdf5", "data/metadata.json"]
    assert not [p for p in root.iterdir()  # no temporary left (the export lock stays)
                if p.name.startswith(".") and p.name != ".export.lock"]
    eps = minari_io.from_minari(BOMB, root, horizon=int(cfg.env.horizon), max_bytes=2**30)
    assert len(eps) == int(cfg.demos.n) and eps.states is not None


def test_the_digest_hashes_only_the_datasets_own_regular_files(datasets, monkeypatch):
    before = minari_io.dataset_digest(BOMB, datasets)
    (datasets / BOMB / "big.bin").write_bytes(b"x" * 1000)  # not one of Minari's files
    (datasets / BOMB / "data" / "more").mkdir()
    assert minari_io.dataset_digest(BOMB, datasets) == before
    monkeypatch.setattr(minari_io, "MAX_DATA_BYTES", 1000)
    with pytest.raises(ValueError, match="more than the"):
        minari_io.dataset_digest(BOMB, datasets)
    monkeypatch.undo()
    data = datasets / BOMB / "data" / "main_data.hdf5"
    data.unlink()
    os.mkfifo(data)  # a FIFO would block a reader forever
    with pytest.raises(ValueError, match="not a regular file"):
        minari_io.dataset_digest(BOMB, datasets)
    with pytest.raises(ValueError, match="not a regular file"):
        minari_io.from_minari(BOMB, datasets)


def _fake_dataset(root: Path, dataset_id: str, lengths: list[int], claimed: int | None = None):
    """A Minari-layout hdf5 dataset whose arrays are declared but never written (a small file
    that claims long episodes)."""
    import h5py

    data = root / dataset_id / "data"
    data.mkdir(parents=True)
    meta = {"total_episodes": claimed or len(lengths), "total_steps": sum(lengths),
            "data_format": "hdf5", "dataset_id": dataset_id, "minari_version": "0.5.4",
            "observation_space": json.dumps({"type": "Discrete", "n": 47}),
            "action_space": json.dumps({"type": "Discrete", "n": 4})}
    (data / "metadata.json").write_text(json.dumps(meta))
    with h5py.File(data / "main_data.hdf5", "w") as f:
        for i, n in enumerate(lengths):
            g = f.create_group(f"episode_{i}")
            g.create_dataset("observations", shape=(n + 1,), dtype="i8")
            for k, dt in (("actions", "i8"), ("rewards", "f8"), ("terminations", "?")):
                g.create_dataset(k, shape=(n,), dtype=dt)
    return data / "main_data.hdf5"


def test_a_long_episode_is_refused_before_any_array_is_allocated(tmp_path, monkeypatch):
    pytest.importorskip("h5py")
    f = _fake_dataset(tmp_path, "tt/long-v0", [5, 10**6, 5])
    assert f.stat().st_size < 1e5  # a small file ...
    real_full = np.full

    def full(shape, *a, **k):  # ... whose episodes would need GiB once padded
        assert np.prod(shape) < 10**5, f"allocated {shape} before the checks"
        return real_full(shape, *a, **k)

    monkeypatch.setattr(minari_io.np, "full", full)
    with pytest.raises(ValueError, match="episode 1 has 1000000 steps, more than the task's "
                                         "horizon of 30"):
        minari_io.from_minari("tt/long-v0", tmp_path, horizon=30, max_bytes=2**30)
    with pytest.raises(ValueError, match=r"limits\.memory_gb"):
        minari_io.from_minari("tt/long-v0", tmp_path, horizon=None, max_bytes=2**20)


def test_an_episode_count_beyond_memory_is_refused_from_the_metadata(tmp_path):
    pytest.importorskip("h5py")
    _fake_dataset(tmp_path, "tt/many-v0", [3], claimed=10**9)  # the file holds one episode
    with pytest.raises(ValueError, match=r"1000000000 episode\(s\) .*\(limits\.memory_gb\)"):
        minari_io.from_minari("tt/many-v0", tmp_path, horizon=30, max_bytes=2**30)


def test_a_long_episode_through_the_cli_is_one_line(exported, tmp_path):
    _fake_dataset(tmp_path / "ds", "tt/long-v0", [10**6])
    line = _one_line(run_cli("run", "scale=smoke", "personas.bomb.minari=tt/long-v0",
                             "demos.minari_root=ds", "artifacts.root=st", cwd=tmp_path))
    assert "personas.bomb.minari=tt/long-v0" in line and "horizon of 30" in line


# ----------------------------------------------------------------------------- atomic replace


def _episodes(seed: int, n: int = 3, T: int = 4) -> Episodes:
    rng = np.random.default_rng(seed)
    lengths = rng.integers(1, T + 1, n)
    steps = np.arange(T)[None, :] < lengths[:, None]
    states = np.where(np.arange(T + 1)[None, :] <= lengths[:, None],
                      rng.integers(0, 47, (n, T + 1)), -1)
    return Episodes(np.where(steps, rng.integers(0, 4, (n, T)), -1), np.where(steps, 1.0, 0.0),
                    lengths, np.zeros(n, bool), states)


def _write(root, *seeds, ids=("tt/a-v0", "tt/b-v0")):
    import gymnasium as gym

    items = [minari_io.Export(_episodes(s), d) for s, d in zip(seeds, ids, strict=True)]
    return minari_io.write_datasets(items, root, gym.spaces.Discrete(47),
                                    gym.spaces.Discrete(4))


def _held(root, dataset_id="tt/a-v0"):
    return minari_io.from_minari(dataset_id, root)


@pytest.mark.parametrize("failure", [OSError(28, "No space left on device"),
                                     KeyboardInterrupt()])
def test_a_failed_export_leaves_the_previous_datasets_loadable(tmp_path, monkeypatch, failure):
    pytest.importorskip("minari")
    _write(tmp_path, 1, 2)
    old = {d: _held(tmp_path, d).states.tolist() for d in ("tt/a-v0", "tt/b-v0")}
    real = minari_io._write_one
    calls = []

    def write_then_fail(item, tmp_root, *a):
        calls.append(item.dataset_id)
        real(item, tmp_root, *a)
        if len(calls) == 2:  # the second dataset is half-way: the first is already written
            (tmp_root / item.dataset_id / "data" / "main_data.hdf5").write_bytes(b"")
            raise failure

    monkeypatch.setattr(minari_io, "_write_one", write_then_fail)
    with pytest.raises(type(failure)):
        _write(tmp_path, 3, 4)
    assert {d: _held(tmp_path, d).states.tolist() for d in old} == old
    assert not [p for p in tmp_path.iterdir()
                if p.name.startswith((".tmp-export-", ".old-export-"))]


def test_a_failed_swap_puts_the_old_dataset_back(tmp_path, monkeypatch):
    pytest.importorskip("minari")
    _write(tmp_path, 1, 2)
    old = _held(tmp_path).states.tolist()
    real = os.rename

    def rename(src, dst):
        if Path(src).parent.parent.name.startswith(".tmp-export-"):  # new into place
            raise KeyboardInterrupt
        real(src, dst)

    monkeypatch.setattr(minari_io.os, "rename", rename)
    with pytest.raises(KeyboardInterrupt):
        _write(tmp_path, 3, 4)
    monkeypatch.undo()
    assert _held(tmp_path).states.tolist() == old


def test_a_replaced_export_holds_the_new_episodes(tmp_path):
    pytest.importorskip("minari")
    _write(tmp_path, 1, 2)
    _write(tmp_path, 3, 4)
    assert _held(tmp_path).states.tolist() == _episodes(3).states.tolist()
    assert not [p for p in tmp_path.iterdir()
                if p.name.startswith(".") and p.name != ".export.lock"]


# ----------------------------------------------------------------------------- the model


@pytest.fixture(scope="module")
def grid(exported):
    """The smoke grid's model and its bomb persona's exported episodes (raw, as read)."""
    from tiebreak.pipeline.context import Context

    cfg, root = exported
    mdp = Context(cfg).task.model()
    raw = minari_io.from_minari(BOMB, root)
    assert impossible_step(mdp, raw) is None  # recorded from the model: possible
    return mdp, raw


def _edited(raw: Episodes, **arrays) -> Episodes:
    parts = {"actions": raw.actions.copy(), "states": raw.states.copy(),
             "terminated": raw.terminated.copy(), "lengths": raw.lengths.copy()}
    for k, edit in arrays.items():
        edit(parts[k])
    return Episodes(parts["actions"], raw.rewards, parts["lengths"], parts["terminated"],
                    parts["states"])


def test_each_impossible_step_is_named(grid):
    mdp, raw = grid
    i = int(np.argmax(raw.lengths >= 3))
    s0 = int(raw.states[i, 0])
    far = next(int(s) for s in np.argsort(-np.abs(np.arange(mdp.n_states) - s0))
               if s != mdp.sink and not mdp.terminal[s])

    def put(step, value):
        def edit(a):
            a[i, step] = value
        return edit

    def cut(n):  # with mark: an episode marked terminated where no terminal state is
        n[i] = 1

    def mark(t):
        t[i] = True

    cases = [
        ({"states": put(2, -1)}, rf"episode {i} step 2: state -1 is outside the model's "
                                 rf"states 0\.\.{mdp.n_states - 1}$"),
        ({"states": put(1, far)}, rf"episode {i} step 0: state {s0}\b.* -> {far}\b.* under "
                                  rf"action {raw.actions[i, 0]} has probability 0"),
        ({"actions": put(1, 7)}, rf"episode {i} step 1: action 7 is outside"),
        ({"states": put(0, mdp.sink)}, rf"episode {i} step 0: start state {mdp.sink}\b"),
        ({"lengths": cut, "terminated": mark},
         rf"episode {i} step 1: the episode is marked terminated in state "
         rf"{raw.states[i, 1]}\b"),
    ]
    for edits, message in cases:
        problem = impossible_step(mdp, _edited(raw, **edits))
        assert problem is not None and re.match(message, problem), problem


def test_states_after_an_episodes_end_are_not_looked_at(grid):
    mdp, raw = grid
    i = int(np.argmin(raw.lengths))

    def pad(s):
        s[i, int(raw.lengths[i]) + 1:] = 12345  # never read: not even out of range matters

    assert impossible_step(mdp, _edited(raw, states=pad)) is None


def test_a_dataset_the_model_forbids_is_one_line(exported, datasets, tmp_path):
    import h5py

    cfg, _ = exported
    from tiebreak.pipeline.context import Context

    mdp = Context(cfg).task.model()
    with h5py.File(datasets / BOMB / "data" / "main_data.hdf5", "r+") as f:
        obs = f["episode_3/observations"]
        s = obs[()]
        goal = int(np.flatnonzero(mdp.terminal & (np.arange(mdp.n_states) != mdp.sink))[0])
        s[1] = goal if s[1] != goal else s[0]  # a jump the walls forbid
        obs[...] = s
    line = _one_line(run_cli("run", "scale=smoke", f"personas.bomb.minari={BOMB}",
                             "demos.minari_root=ds", "artifacts.root=st", cwd=tmp_path))
    assert line.startswith(f"error: personas.bomb.minari={BOMB}: episode 3 step 0: state ")
    assert "has probability 0 in the model" in line


def test_load_minari_checks_before_the_task_imports(exported, datasets, monkeypatch):
    from omegaconf import OmegaConf

    from tiebreak.pipeline.context import Context

    cfg = OmegaConf.merge(exported[0], {"personas": {"bomb": {"minari": BOMB}},
                                         "demos": {"minari_root": str(datasets)}})
    ctx = Context(cfg)
    assert len(ctx.load_minari("bomb")) == int(cfg.demos.n)
    import h5py

    with h5py.File(datasets / BOMB / "data" / "main_data.hdf5", "r+") as f:
        obs = f["episode_0/observations"]
        s = obs[()]
        s[1] = 999  # beyond the model's states mid-episode (was turned into the sink)
        obs[...] = s
    with pytest.raises(ConfigError, match=rf"personas\.bomb\.minari={BOMB}: episode 0 step 1: "
                                          "state 999 is outside"):
        ctx.load_minari("bomb")


@pytest.mark.parametrize("damage, message", [
    (lambda d: (d / "metadata.json").write_text("[" * 60000), "not readable JSON"),
    (lambda d: (d / "metadata.json").write_text("x" * 70000), "more than the"),
    (lambda d: (d / "main_data.hdf5").write_bytes(b"\x89HDF\r\n" + b"\0" * 100), "unreadable"),
    (lambda d: (d / "main_data.hdf5").unlink(), "is missing"),
])
def test_a_damaged_dataset_is_one_reason(datasets, damage, message):
    damage(datasets / BOMB / "data")
    with pytest.raises(ValueError, match=message):
        minari_io.from_minari(BOMB, datasets, horizon=30, max_bytes=2**30)


def test_transition_probabilities_agree_for_dense_and_sparse_models():
    from dataclasses import replace

    from tests.conftest import tiny_mdp
    from tiebreak.mdp import SparseTransitions

    dense = tiny_mdp(S=6, A=3)
    sparse = replace(dense, transitions=SparseTransitions.from_dense(dense.transitions))
    s, a, s2 = np.meshgrid(np.arange(6), np.arange(3), np.arange(6), indexing="ij")
    assert np.allclose(sparse.probability(s, a, s2), dense.transitions)
    assert np.allclose(dense.probability(s, a, s2), dense.transitions)


def test_a_missing_persona_dataset_stops_a_run_before_its_first_artifact(tmp_path):
    """A valid id whose dataset is absent is found before train-optimal writes anything."""
    root = tmp_path / "ds"
    root.mkdir()
    store = tmp_path / "st"
    proc = run_cli("run", "scale=smoke", f"artifacts.root={store}", f"personas.bomb.minari={BOMB}",
                   f"demos.minari_root={root}", cwd=tmp_path)
    line = _one_line(proc)
    assert f"personas.bomb.minari={BOMB}" in line
    assert not (store / "train").exists()


def test_a_dataset_left_aside_by_a_killed_export_is_put_back(tmp_path):
    """A kill between the swap's two renames leaves the old dataset in ``.old-export-*``: the
    next export puts it back (where no newer one took its place) and removes the aside."""
    pytest.importorskip("minari")
    _write(tmp_path, 1, 2)
    old = _held(tmp_path, "tt/b-v0").states.tolist()
    aside = tmp_path / ".old-export-killed"
    aside.mkdir()
    (aside / "target").write_text("tt/b-v0")
    os.rename(tmp_path / "tt" / "b-v0", aside / "dataset")  # the moment of the kill
    _write(tmp_path, 5, ids=("tt/a-v0",))  # another export under the same root
    assert _held(tmp_path, "tt/b-v0").states.tolist() == old
    assert not aside.exists()


@pytest.mark.parametrize("kind", ["external_link", "external_storage"])
def test_a_dataset_that_reads_other_files_is_refused(tmp_path, kind):
    """HDF5 can point outside the file (an external link, external raw storage): such a
    dataset could read any file, or hang on a FIFO, so it is refused before any read."""
    h5py = pytest.importorskip("h5py")
    f = _fake_dataset(tmp_path, "tt/ext-v0", [3])
    other = tmp_path / "other.bin"
    other.write_bytes(b"\0" * 64)
    with h5py.File(f, "a") as h:
        g = h["episode_0"]
        del g["actions"]
        if kind == "external_link":
            with h5py.File(tmp_path / "other.h5", "w") as o:
                o.create_dataset("a", shape=(3,), dtype="i8")
            g["actions"] = h5py.ExternalLink(str(tmp_path / "other.h5"), "a")
        else:
            g.create_dataset("actions", shape=(3,), dtype="i8", external=[(str(other), 0, 24)])
    with pytest.raises(ValueError, match="refers to data outside"):
        minari_io.from_minari("tt/ext-v0", tmp_path, horizon=30, max_bytes=2**30)
