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
