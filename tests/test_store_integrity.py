"""Hardening II: artifacts that cannot lie, recovery from incomplete artifacts, bad manifests
and locks held by another process. Every refusal is one TiebreakError line."""

import hashlib
import json
import multiprocessing as mp
import shutil
import time

import numpy as np
import pytest

from tiebreak.errors import TiebreakError
from tiebreak.store import (
    SELF_HASH,
    ArtifactStore,
    Outputs,
    artifact_key,
    canonical_json,
    npz_bytes,
    read_manifest,
)


def _outputs(verdict="holds"):
    return Outputs(arrays={"a": {"x": np.arange(3.0)}}, json={"r": {"verdict": verdict}},
                   summary={"personas": {"bomb": {"verdict": verdict}}})


def _never():
    raise AssertionError("recomputed instead of refusing")


def _one_line_error(excinfo, *fragments):
    msg = str(excinfo.value)
    assert "\n" not in msg and "\r" not in msg, msg
    assert "delete " in msg and "re-run" in msg, msg
    for f in fragments:
        assert f in msg, msg
    return msg


def _load(path):
    return json.loads((path / "manifest.json").read_text())


def _save(path, manifest, rehash=False):
    if rehash:  # a forger who also recomputes the self-hash
        body = {k: v for k, v in manifest.items() if k != SELF_HASH}
        manifest[SELF_HASH] = hashlib.sha256(canonical_json(body).encode()).hexdigest()
    (path / "manifest.json").write_text(json.dumps(manifest, indent=2))


@pytest.fixture
def art(tmp_path):
    store = ArtifactStore(tmp_path)
    return store, store.get_or_compute("s", {"p": 1}, {"up": "u/0"}, _outputs)


def test_written_manifest_carries_a_matching_self_hash_and_is_reused(art):
    store, a = art
    m = read_manifest(a.path)
    assert list(m)[:2] == ["stage", "key"] and list(m)[-1] == SELF_HASH  # order kept
    assert read_manifest(a.path / "manifest.json") == m
    b = store.get_or_compute("s", {"p": 1}, {"up": "u/0"}, _never)
    assert b.reused and b.summary == {"personas": {"bomb": {"verdict": "holds"}}}
    assert b.json("r") == {"verdict": "holds"} and b.arrays("a")["x"].tolist() == [0, 1, 2]


def test_edited_summary_is_refused(art):
    store, a = art
    m = _load(a.path)
    m["summary"]["personas"]["bomb"]["verdict"] = "fails"
    _save(a.path, m)
    with pytest.raises(TiebreakError) as e:
        store.find("s", a.key)
    _one_line_error(e, f"s/{a.key}", "manifest_sha256", str(a.path))
    with pytest.raises(TiebreakError):
        store.get_or_compute("s", {"p": 1}, {"up": "u/0"}, _never)
    with pytest.raises(TiebreakError, match="manifest_sha256"):
        read_manifest(a.path)


def test_dropped_and_replaced_file_is_refused(art):
    store, a = art
    m = _load(a.path)
    del m["files"]["r.json"]
    (a.path / "r.json").write_text('{"verdict": "fails"}')
    _save(a.path, m)
    with pytest.raises(TiebreakError) as e:
        store.find("s", a.key)
    _one_line_error(e, "manifest_sha256")
    # even with a recomputed self-hash the replaced file is not served
    _save(a.path, m, rehash=True)
    forged = store.find("s", a.key)
    with pytest.raises(TiebreakError) as e:
        forged.json("r")
    _one_line_error(e, "r.json is not listed in its manifest")


def test_directory_copied_onto_another_key_is_refused(tmp_path):
    store = ArtifactStore(tmp_path)
    one = store.get_or_compute("s", {"p": 1}, {}, _outputs)
    two = store.get_or_compute("s", {"p": 2}, {}, lambda: _outputs("fails"))
    shutil.rmtree(two.path)
    shutil.copytree(one.path, two.path)
    with pytest.raises(TiebreakError) as e:
        store.find("s", two.key)
    _one_line_error(e, f"belongs to s/{one.key}", str(two.path))
    with pytest.raises(TiebreakError):
        store.get_or_compute("s", {"p": 2}, {}, _never)
    # relabelled to the new key, with a recomputed self-hash: its config still gives it away
    m = _load(two.path)
    m["key"], m["id"] = two.key, f"s/{two.key}"
    _save(two.path, m, rehash=True)
    with pytest.raises(TiebreakError) as e:
        store.find("s", two.key)
    _one_line_error(e, f"hash to key {one.key}")


def test_unlisted_file_is_refused(art):
    store, a = art
    (a.path / "extra.npz").write_bytes(npz_bytes({"x": np.ones(2)}))
    (a.path / "extra.json").write_text("{}")
    found = store.find("s", a.key)
    for read in (lambda: found.arrays("extra"), lambda: found.json("extra"),
                 lambda: found.arrays("../a/a")):
        with pytest.raises(TiebreakError) as e:
            read()
        _one_line_error(e, "is not listed in its manifest")
    assert found.arrays("a")["x"].tolist() == [0, 1, 2]


def test_file_changed_after_find_is_refused_when_read(art):
    store, a = art
    found = store.find("s", a.key)
    (a.path / "a.npz").write_bytes(npz_bytes({"x": np.full(3, 9.0)}))
    with pytest.raises(TiebreakError) as e:
        found.arrays("a")
    _one_line_error(e, "a.npz does not match its manifest hash")


def test_listed_file_missing_is_refused(art):
    store, a = art
    (a.path / "a.npz").unlink()
    with pytest.raises(TiebreakError) as e:
        store.find("s", a.key)
    _one_line_error(e, "a.npz is listed in its manifest but missing")


def test_incomplete_directory_is_moved_aside_and_recomputed(tmp_path, capfd):
    store = ArtifactStore(tmp_path)
    key = artifact_key("s", {"p": 1}, {})
    final = tmp_path / "s" / key
    final.mkdir(parents=True)
    (final / "half.npz").write_bytes(b"partial")
    calls = []

    def compute():
        calls.append(1)
        return _outputs()

    a = store.get_or_compute("s", {"p": 1}, {}, compute)
    assert calls == [1] and not a.reused and (final / "manifest.json").is_file()
    assert not (final / "half.npz").exists()
    aside = list((tmp_path / "s").glob(f".incomplete-{key}-*"))
    assert len(aside) == 1 and (aside[0] / "half.npz").read_bytes() == b"partial"
    err = capfd.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "moved it aside" in err[0] and str(aside[0]) in err[0]
    # and from then on it is simply reused
    assert store.get_or_compute("s", {"p": 1}, {}, _never).reused


def _without_self_hash(m):
    m.pop(SELF_HASH)
    return json.dumps(m).encode()


@pytest.mark.parametrize("damage, fragment", [
    (lambda m: b'{"stage": "s", "key": ', "not valid JSON"),
    (lambda m: b"\xff\xfe\x00garbage", "not UTF-8"),
    (lambda m: b"[1, 2, 3]", "holds a JSON list, not an object"),
    (lambda m: json.dumps({**m, "files": {"a.npz": 3}}).encode(), "field `files`"),
    (lambda m: json.dumps({**m, "files": ["a.npz"]}).encode(), "field `files`"),
    (lambda m: json.dumps({**m, "inputs": {"up": 1}}).encode(), "field `inputs`"),
    (lambda m: json.dumps({**m, "config": "p=1"}).encode(), "field `config`"),
    (_without_self_hash, "field `manifest_sha256` is missing"),
])
def test_bad_manifest_is_one_line(art, damage, fragment):
    store, a = art
    mf = a.path / "manifest.json"
    mf.write_bytes(damage(json.loads(mf.read_text())))
    for call in (lambda: store.find("s", a.key), lambda: read_manifest(a.path),
                 lambda: read_manifest(mf),
                 lambda: store.get_or_compute("s", {"p": 1}, {"up": "u/0"}, _never)):
        with pytest.raises(TiebreakError) as e:
            call()
        _one_line_error(e, fragment, f"s/{a.key}", str(a.path))


def test_int_keyed_config_is_reused(tmp_path):
    """JSON turns int keys into strings; the key read back from the manifest still matches."""
    store = ArtifactStore(tmp_path)
    cfg = {"m": {1: "a", 10: "b", 2: "c"}, "v": np.float64(0.5)}
    store.get_or_compute("s", cfg, {}, _outputs)
    assert store.get_or_compute("s", cfg, {}, _never).reused


def _hold_lock(root, key, ready, release):
    with ArtifactStore(root).lock("s", key):
        ready.set()
        release.wait(30)


def test_lock_held_by_another_process_is_reported_and_times_out(tmp_path, capfd):
    key = artifact_key("s", {"p": 1}, {})
    ctx = mp.get_context("spawn")
    ready, release = ctx.Event(), ctx.Event()
    child = ctx.Process(target=_hold_lock, args=(tmp_path, key, ready, release))
    child.start()
    try:
        assert ready.wait(30)
        lock_file = tmp_path / ".locks" / f"s-{key}.lock"
        assert lock_file.read_text().strip() == str(child.pid)
        store = ArtifactStore(tmp_path, lock_timeout=1.5)
        t0 = time.monotonic()
        with pytest.raises(TiebreakError) as e:
            store.get_or_compute("s", {"p": 1}, {}, _never)
        waited = time.monotonic() - t0
        msg = str(e.value)
        assert "\n" not in msg
        assert f"artifact s/{key} is locked by pid {child.pid} for more than 1.5 s" in msg
        assert 1.5 <= waited < 4
        err = capfd.readouterr().err.strip().splitlines()
        assert len(err) == 1, err
        assert f"waiting for artifact s/{key}: locked by pid {child.pid}" in err[0]
    finally:
        release.set()
        child.join(30)
    assert child.exitcode == 0
    # released: the holder's pid is gone and the next run takes the lock at once
    assert lock_file.read_text() == ""
    t0 = time.monotonic()
    assert not ArtifactStore(tmp_path, lock_timeout=1.5).get_or_compute(
        "s", {"p": 1}, {}, _outputs).reused
    assert time.monotonic() - t0 < 1 and capfd.readouterr().err == ""
