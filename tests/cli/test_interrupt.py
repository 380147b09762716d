"""SIGKILL in the middle of a stage: nothing half-written, and the same command finishes the
work reusing every stage that completed."""

import os
import signal
import subprocess
import sys
import time

import pytest

from tests.conftest import run_cli

# Adam with no stopping rule and a fixed penalty: an IRL stage that lasts (about 2 s a persona)
ARGS = ["run", "scale=smoke", "irl=maxent", "irl.optimizer=adam", "irl.tolerance=0",
        "irl.l2=0.01", "irl.iterations=30000", "plots=false"]


@pytest.mark.slow  # end to end in subprocesses: .ci/run runs it (make test-slow)
@pytest.mark.parametrize("sig", [signal.SIGKILL, signal.SIGINT])
def test_kill_mid_stage_then_resume(tmp_path, sig):
    env = {**os.environ, "COLUMNS": "200"}
    # a suite started in the background inherits SIGINT ignored: give the child the default
    proc = subprocess.Popen([sys.executable, "-m", "tiebreak.cli", *ARGS], cwd=tmp_path, env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    demos = tmp_path / "outputs" / "demos"
    deadline = time.time() + 120
    while not list(demos.glob("*/manifest.json")) and time.time() < deadline:
        time.sleep(0.05)
    time.sleep(0.5)  # inside the IRL stage (about 2 s per persona)
    proc.send_signal(sig)
    rc = proc.wait(30)
    if sig == signal.SIGINT:
        assert rc == 130  # "interrupted: finished artifacts are kept; re-run to resume"
    done = {p.parent.parent.name for p in (tmp_path / "outputs").glob("*/*/manifest.json")}
    assert done == {"train", "demos"}
    # no half-written artifact: every artifact directory has its manifest
    for d in (tmp_path / "outputs").glob("[!.]*/[!.]*"):
        assert (d / "manifest.json").is_file(), d
    stamps = {p: p.stat().st_mtime for p in (tmp_path / "outputs").glob("*/*/manifest.json")}
    run_cli(*ARGS, cwd=tmp_path, check=True)
    assert all(p.stat().st_mtime == t for p, t in stamps.items())  # reused, not recomputed
    stages = {p.parent.parent.name for p in (tmp_path / "outputs").glob("*/*/manifest.json")}
    assert stages == {"train", "demos", "irl", "rollout", "evaluate"}
