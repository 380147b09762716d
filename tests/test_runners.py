"""Runners: the same seeds give the same episodes on the process pool, in process and on Ray
(a local Ray instance started by the test), whatever the chunking."""

import json

import numpy as np
import pytest

from tests.conftest import run_cli
from tiebreak.api import compose
from tiebreak.errors import ConfigError
from tiebreak.pipeline import validate

SHORT = ["env=highway", "scale=smoke", "env.highway.duration=4"]


def _env_cfg():
    from tiebreak.tasks.highway import HighwayTask

    return HighwayTask(compose(SHORT)).env_config


SPECS = [{"kind": "scripted", "params": {}, "epsilon": 0.3}, {"kind": "random"}]


def _same(a, b):
    for k, v in a.arrays().items():
        np.testing.assert_array_equal(v, b.arrays()[k], err_msg=k)


def test_local_episodes_do_not_depend_on_chunks_or_workers():
    from tiebreak.tasks.highway_episodes import run_parallel

    env_cfg, seeds = _env_cfg(), [11, 12, 13, 14, 15]
    for spec in SPECS:
        one = run_parallel(env_cfg, spec, seeds, {"name": "local", "chunk": 5})  # in process
        pool = run_parallel(env_cfg, spec, seeds, {"name": "local", "chunk": 1, "workers": 2})
        _same(one, pool)


@pytest.mark.slow  # end to end in subprocesses: .ci/run runs it (make test-slow)
def test_ray_gives_the_local_episodes():
    ray = pytest.importorskip("ray")
    from tiebreak.tasks.highway_episodes import run_parallel

    env_cfg, seeds = _env_cfg(), [21, 22, 23, 24]
    runner = {"name": "ray", "chunk": 1, "address": None, "num_cpus": 2,
              "object_store_mb": 128}
    try:
        for spec in SPECS:
            seen = []
            on_ray = run_parallel(env_cfg, spec, seeds, runner, progress=seen.append)
            local = run_parallel(env_cfg, spec, seeds, {"name": "local", "chunk": 2})
            _same(on_ray, local)
            assert sorted(seen) == [0, 1, 2, 3]  # progress counts every episode
    finally:
        ray.shutdown()


@pytest.mark.slow  # end to end in subprocesses: .ci/run runs it (make test-slow)
def test_runner_is_not_part_of_any_artifact_key(tmp_path):
    pytest.importorskip("ray")
    args = ["train-optimal", *SHORT, "learner.eval_episodes=2", "--json"]
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    local = json.loads(run_cli(*args, cwd=tmp_path / "a", check=True, real=True).stdout)
    proc = run_cli(*args, "runner=ray", "runner.num_cpus=2", "runner.chunk=1",
                   cwd=tmp_path / "b", check=True, real=True)
    on_ray = json.loads(proc.stdout)
    # Ray says nothing of its own (an earlier Ray printed a line about an auth token)
    assert not [line for line in proc.stderr.splitlines() if "token" in line.lower()]
    assert local["artifact"] == on_ray["artifact"]
    a = np.load(tmp_path / "a" / local["path"] / "evaluation.npz")
    b = np.load(tmp_path / "b" / on_ray["path"] / "evaluation.npz")
    for k in a.files:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)


@pytest.mark.parametrize("override, message", [
    ("runner.chunk=0", "runner.chunk=0 is out of range"),
    ("runner.workers=0", "runner.workers=0 is out of range"),
    ("runner.name=spark", "runner=spark is unknown")])
def test_bad_runner_settings_are_one_line(override, message):
    with pytest.raises(ConfigError, match=message):
        validate(compose([override]))


def test_serial_blas_holds_one_limit_for_nested_concurrent_and_failing_uses():
    """BLAS runs on one thread while any holder is inside, and gets its own setting back when
    the last leaves: nested, from several threads, after an exception, as a decorator."""
    import threading

    from threadpoolctl import threadpool_info

    from tiebreak.runners import serial_blas

    def blas() -> set[int]:
        return {i["num_threads"] for i in threadpool_info() if i["user_api"] == "blas"}

    before = blas()
    with serial_blas():
        assert blas() == {1}
        with serial_blas():
            assert blas() == {1}
        assert blas() == {1}  # the inner exit keeps the outer's limit
    assert blas() == before
    seen: list[set[int]] = []

    def hold() -> None:  # a fit on a thread of its own, inside the caller's hold
        with serial_blas():
            seen.append(blas())
        seen.append(blas())  # its exit does not lift the caller's limit

    with serial_blas():
        workers = [threading.Thread(target=hold) for _ in range(2)]
        for w in workers:
            w.start()
        for w in workers:
            w.join()
        assert blas() == {1}
    assert seen == [{1}] * 4 and blas() == before
    with pytest.raises(RuntimeError), serial_blas():
        raise RuntimeError("a failed fit")
    assert blas() == before

    @serial_blas()
    def fit() -> set[int]:
        return blas()

    assert fit() == {1} and fit() == {1} and blas() == before
