"""Same config and seed: byte-identical tabular artifacts and identical verdicts."""

import json

import pytest

from tests.conftest import run_cli


def _files(root):
    return {p.relative_to(root).as_posix(): p.read_bytes()
            for p in sorted(root.glob("outputs/*/*/*"))
            if p.name != "manifest.json"
            and p.relative_to(root).parts[1] not in ("runs", "tensorboard")}  # logs, not results


@pytest.mark.slow  # end to end in subprocesses: .ci/run runs it (make test-slow)
def test_two_runs_are_byte_identical(tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    a.mkdir()
    b.mkdir()
    ra = json.loads(run_cli("run", "scale=smoke", "--json", cwd=a, check=True).stdout)
    rb = json.loads(run_cli("run", "scale=smoke", "--json", cwd=b, check=True).stdout)
    ra.pop("record"), rb.pop("record")  # run records are per invocation (time-stamped)
    assert ra == rb
    fa, fb = _files(a), _files(b)
    assert fa.keys() == fb.keys() and len(fa) > 20
    different = [k for k in fa if fa[k] != fb[k]]
    assert different == []
    # manifests agree except for timestamps and timings
    for mf in a.glob("outputs/*/*/manifest.json"):
        ma = json.loads(mf.read_text())
        mb = json.loads((b / mf.relative_to(a)).read_text())
        for m in (ma, mb):
            m.pop("created"), m.pop("timings"), m.pop("manifest_sha256")
            for v in m["summary"].values() if isinstance(m["summary"], dict) else []:
                if isinstance(v, dict):
                    for k in ("irl_s", "ms_per_pass", "rollouts_per_s"):
                        v.pop(k, None)
            m["summary"].pop("train_s", None)
        assert ma == mb, mf


def test_personas_judged_on_threads_give_the_sequential_result(tmp_path):
    """The evaluate loop judges a tabular task's personas on runner.workers threads; every
    number (and the order of warnings and arrays) is the one-thread run's."""
    from tiebreak import pipeline
    from tiebreak.api import compose

    out = []
    for workers in (1, 2):
        cfg = compose(["scale=smoke", f"artifacts.root={tmp_path / str(workers)}",
                       "plots=false", f"runner.workers={workers}"])
        art = pipeline.run(cfg)
        out.append((json.dumps(art.summary, sort_keys=True), sorted(art.manifest["files"])))
    assert out[0] == out[1]


def test_a_persona_failing_on_a_thread_stops_the_evaluation(tmp_path, monkeypatch):
    """A failure while one persona is judged on a thread reaches the caller as itself (the
    queued personas are cancelled); nothing of the evaluation is written."""
    import pytest

    from tiebreak import pipeline
    from tiebreak.api import compose
    from tiebreak.pipeline import evaluate

    cfg = compose(["scale=smoke", f"artifacts.root={tmp_path}", "plots=false",
                   "runner.workers=2"])
    for stage in ("train-optimal", "record-demos", "irl", "rollout"):
        pipeline.STAGES[stage](cfg)

    def broken(*args, **kwargs):
        raise RuntimeError("oracle broke")

    monkeypatch.setattr(evaluate, "_oracle", broken)
    with pytest.raises(RuntimeError, match="oracle broke"):
        pipeline.STAGES["evaluate"](cfg)
    assert not (tmp_path / "evaluate").exists() or not any((tmp_path / "evaluate").iterdir())
