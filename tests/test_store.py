import json
import multiprocessing as mp
import time

import numpy as np
import pytest

from tiebreak.errors import MissingArtifactError, TiebreakError
from tiebreak.store import ArtifactStore, Outputs, artifact_key


def _outputs(v=1.0):
    return Outputs(arrays={"a": {"x": np.arange(3) * v}}, json={"r": {"v": v}},
                   summary={"v": v})


def test_reuse_and_no_overwrite(tmp_path):
    store = ArtifactStore(tmp_path)
    calls = []

    def compute(v):
        calls.append(v)
        return _outputs(v)

    a = store.get_or_compute("s", {"p": 1}, {}, lambda: compute(1))
    b = store.get_or_compute("s", {"p": 1}, {}, lambda: compute(1))
    c = store.get_or_compute("s", {"p": 2}, {}, lambda: compute(2))
    assert calls == [1, 2] and b.reused and not a.reused
    assert a.path != c.path
    assert a.arrays("a")["x"].tolist() == [0, 1, 2]
    assert c.json("r") == {"v": 2}
    assert json.loads((a.path / "manifest.json").read_text())["config"] == {"p": 1}
    # a different input id is a different artifact
    assert artifact_key("s", {"p": 1}, {"up": "x"}) != artifact_key("s", {"p": 1}, {})


def test_failed_compute_leaves_nothing(tmp_path):
    store = ArtifactStore(tmp_path)

    def boom():
        raise RuntimeError("boom")

    with pytest.raises(RuntimeError):
        store.get_or_compute("s", {"p": 1}, {}, boom)
    assert not any(p.name != ".locks" for p in (tmp_path / "s").iterdir()) if (
        tmp_path / "s").exists() else True


def test_hash_mismatch_is_refused(tmp_path):
    store = ArtifactStore(tmp_path)
    a = store.get_or_compute("s", {"p": 1}, {}, _outputs)
    (a.path / "r.json").write_text('{"v": 666}')
    with pytest.raises(TiebreakError, match="does not match its manifest"):
        store.find("s", a.key)


def test_missing_names_its_producer(tmp_path):
    with pytest.raises(MissingArtifactError, match="tiebreak record-demos"):
        ArtifactStore(tmp_path).require("demos", "abc", "record-demos")


def _slow_job(root, out):
    store = ArtifactStore(root)

    def compute():
        time.sleep(0.5)
        with open(out, "a") as f:
            f.write("x")
        return _outputs()

    store.get_or_compute("s", {"p": 1}, {}, compute)


def test_concurrent_jobs_compute_once(tmp_path):
    out = tmp_path / "count.txt"
    ctx = mp.get_context("spawn")
    procs = [ctx.Process(target=_slow_job, args=(tmp_path / "store", out)) for _ in range(3)]
    for p in procs:
        p.start()
    for p in procs:
        p.join(60)
    assert all(p.exitcode == 0 for p in procs)
    assert out.read_text() == "x"


def test_unwritable_root(tmp_path):
    root = tmp_path / "ro"
    root.mkdir()
    root.chmod(0o500)
    try:
        import os

        if os.access(root, os.W_OK):  # root user: permissions are not enforced
            pytest.skip("running as root; permissions not enforced")
        with pytest.raises(TiebreakError, match="not writable"):
            ArtifactStore(root / "x").get_or_compute("s", {}, {}, _outputs)
    finally:
        root.chmod(0o700)


def test_npz_bytes_are_deterministic_and_safe(tmp_path):
    from tiebreak.store import npz_bytes

    arrays = {"a": np.arange(5.0), "b": np.eye(3, dtype=np.int64)}
    first = npz_bytes(arrays)
    time.sleep(1.1)  # zip timestamps have 2 s resolution; np.savez would differ across runs
    assert npz_bytes(arrays) == first
    path = tmp_path / "x.npz"
    path.write_bytes(first)
    with np.load(path, allow_pickle=False) as z:
        assert np.array_equal(z["a"], arrays["a"]) and z["b"].dtype == np.int64


def test_stale_temporary_directory_is_cleaned(tmp_path):
    store = ArtifactStore(tmp_path)
    key = artifact_key("s", {"p": 1}, {})
    stale = tmp_path / "s" / f".tmp-{key}-killed"
    stale.mkdir(parents=True)
    (stale / "half.npz").write_bytes(b"partial")
    art = store.get_or_compute("s", {"p": 1}, {}, _outputs)
    assert not stale.exists() and (art.path / "manifest.json").is_file()


def test_disk_full_leaves_nothing(tmp_path, monkeypatch):
    import errno

    store = ArtifactStore(tmp_path)

    def full(path, data):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(ArtifactStore, "_put", staticmethod(full))
    with pytest.raises(TiebreakError, match="No space left"):
        store.get_or_compute("s", {"p": 1}, {}, _outputs)
    assert [p.name for p in (tmp_path / "s").iterdir()] == []


def test_artifact_root_that_is_a_file(tmp_path):
    root = tmp_path / "not-a-dir"
    root.write_text("x")
    with pytest.raises(TiebreakError, match="not writable|cannot write"):
        ArtifactStore(root).get_or_compute("s", {}, {}, _outputs)
