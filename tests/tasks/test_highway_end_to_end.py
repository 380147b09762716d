"""The highway task end to end on scale=smoke (the issue's <= 3 min integration run)."""

import json
import os

import numpy as np
import pytest

from tests.conftest import run_cli

SMOKE = ["env=highway", "scale=smoke"]


@pytest.mark.slow  # end to end in subprocesses: .ci/run runs it (make test-slow)
def test_run_highway_smoke_json(tmp_path):
    proc = run_cli("run", *SMOKE, "--json", cwd=tmp_path, check=True)
    out = json.loads(proc.stdout)
    assert set(out["bounds"]) >= {"lower", "upper", "percentile", "delta"}
    assert set(out["optimal"]) >= {"mean_return", "collision_rate"}
    assert set(out["personas"]) == {"crasher", "aggressive", "cautious"}
    for p in out["personas"].values():
        assert set(p) >= {"verdict", "within_fraction", "evd", "collision_rate", "relearned"}
        assert set(p["relearned"]) >= {"kept_demos", "total_demos", "verdict",
                                          "within_fraction", "collision_rate"}
    # the crasher's demonstrations crash; removed ones are outside the bounds
    assert out["personas"]["crasher"]["demos"]["collision_rate"] > 0.5
    art = tmp_path / out["plots"]
    assert (art / "feature_means.png").stat().st_size > 1000
    assert (art / "returns_crasher.png").is_file()
    # every stage is reused on a second run
    again = json.loads(run_cli("run", *SMOKE, "--json", cwd=tmp_path, check=True).stdout)
    assert again.pop("record") != out.pop("record")  # a record per invocation
    assert again == out
    # a persona's result does not depend on the other personas (its own background samples)
    alone = json.loads(run_cli("run", *SMOKE, "~personas.aggressive", "~personas.cautious",
                               "--json", cwd=tmp_path, check=True).stdout)
    assert alone["personas"]["crasher"] == out["personas"]["crasher"]
    train = json.loads(run_cli("train", *SMOKE, "--json", cwd=tmp_path, check=True).stdout)
    ev = train["summary"]["evaluation"]
    assert train["reused"] and 0.0 <= ev["collision_rate"] <= 1.0 and ev["episodes"] == 6


@pytest.mark.slow  # SB3 DQN is an option, not the default learner: 75 s of the suite
def test_dqn_learner_trains_checkpoints_and_evaluates(tmp_path):
    proc = run_cli("train-optimal", *SMOKE, "learner=dqn", "learner.timesteps=300",
                   "learner.checkpoint_freq=100", "learner.eval_episodes=2", "--json",
                   cwd=tmp_path, check=True)
    out = json.loads(proc.stdout)
    assert out["summary"]["learner"] == "dqn" and out["summary"]["timesteps"] == 300
    art = tmp_path / out["path"]
    assert (art / "model.zip").stat().st_size > 1000
    assert list((tmp_path / "outputs" / "work").glob("train-*/ckpt/dqn_*_steps.zip"))


def test_highway_config_errors(tmp_path):
    bad = run_cli("run", "env=highway", "learner=qlearning", cwd=tmp_path)
    assert bad.returncode == 2 and "does not apply to env=highway" in bad.stderr
    bad = run_cli("run", "env=highway", "personas=grid", cwd=tmp_path)
    assert bad.returncode == 2 and "persona" in bad.stderr
    bad = run_cli("run", "env=highway", "env.noise.accel_std=-1", cwd=tmp_path)
    assert bad.returncode == 2 and "env.noise.accel_std" in bad.stderr
    bad = run_cli("run", "env=highway", "irl=sampled", "irl.rounds=0", cwd=tmp_path)
    assert bad.returncode == 2 and "irl.rounds=0 is out of range" in bad.stderr
    bad = run_cli("run", "env=highway", "irl=sampled", "irl.absorbing=sink", cwd=tmp_path)
    assert bad.returncode == 2 and "irl.absorbing=sink is unknown" in bad.stderr
    bad = run_cli("run", "env=highway", "irl.rounds=3", cwd=tmp_path)  # the default: deep_choice
    assert bad.returncode == 2 and "irl.rounds does not apply to irl=deep_choice" in bad.stderr
    bad = run_cli("run", "env=highway", "learner=dqn", "irl=choice", cwd=tmp_path)
    assert bad.returncode == 2 and "needs learner=planner" in bad.stderr
    bad = run_cli("run", "env=highway", "irl=deep_maxent", "irl.absorbing=learned", cwd=tmp_path)
    assert bad.returncode == 2 and "irl.absorbing does not apply to irl=deep_maxent" in bad.stderr
    bad = run_cli("run", "env=highway", "irl=deep_maxent", "irl.rounds=3", cwd=tmp_path)
    assert bad.returncode == 2 and "irl.rounds > 1 needs irl=sampled" in bad.stderr
    bad = run_cli("record-keyboard", cwd=tmp_path)
    assert bad.returncode == 2 and "no keyboard recorder" in bad.stderr
    bad = run_cli("irl", "--keyboard", cwd=tmp_path)
    assert bad.returncode == 2 and "No such option" in bad.stderr


def test_keyboard_session_feeds_the_pipeline(tmp_path, monkeypatch):
    """Record two keyboard episodes (synthetic key events), then use them as a persona."""
    monkeypatch.setenv("SDL_VIDEODRIVER", "dummy")
    import pygame

    from tiebreak.api import compose
    from tiebreak.demos import keyboard
    from tiebreak.pipeline.stages import record_demos, record_keyboard

    overrides = [*SMOKE, f"artifacts.root={tmp_path}", "demos.n=2",
                 "env.highway.duration=4"]
    cfg = compose(overrides)
    original = keyboard.KeyboardRecorder.__init__

    def fast(self, env, **kw):
        def hook(episode, t):
            pygame.event.post(pygame.event.Event(pygame.KEYDOWN, key=pygame.K_UP))
            pygame.event.post(pygame.event.Event(pygame.KEYUP, key=pygame.K_UP))
        original(self, env, decision_interval_s=0.0, step_hook=hook)

    monkeypatch.setattr(keyboard.KeyboardRecorder, "__init__", fast)
    res = record_keyboard(cfg)
    assert res["n_saved"] == 2 and not res["quit_early"]
    directory = res["directory"]
    assert res["use_with"] == "personas=highway_keyboard"
    cfg2 = compose([*overrides, res["use_with"]])
    assert cfg2.personas.human.recorded == directory
    art = record_demos(cfg2)
    a = art.arrays("demos_human")
    step = np.arange(a["actions"].shape[1])[None, :] < a["lengths"][:, None]
    assert (a["actions"][step] == 3).all()  # FASTER every decision
    assert os.path.isdir(directory) and len(os.listdir(directory)) == 2


@pytest.mark.slow  # SB3 DQN is an option, not the default learner: 75 s of the suite
def test_interrupted_dqn_training_resumes_from_its_checkpoint(tmp_path):
    import signal
    import subprocess
    import sys
    import time

    args = ["train-optimal", *SMOKE, "learner=dqn", "learner.timesteps=700",
            "learner.checkpoint_freq=200", "learner.eval_episodes=1", "--json"]
    proc = subprocess.Popen([sys.executable, "-m", "tiebreak.cli", *args], cwd=tmp_path,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.time() + 180
    ckpts = []
    while not ckpts and time.time() < deadline and proc.poll() is None:
        ckpts = list((tmp_path / "outputs" / "work").glob("train-*/ckpt/dqn_*_steps.zip"))
        time.sleep(0.2)
    time.sleep(0.5)
    proc.send_signal(signal.SIGKILL)
    proc.wait(30)
    assert ckpts, "no checkpoint was written before the kill"
    assert not list((tmp_path / "outputs").glob("train/*/manifest.json"))
    out = json.loads(run_cli(*args, cwd=tmp_path, check=True).stdout)
    assert out["summary"]["resumed_from_step"] >= 200
    assert out["summary"]["timesteps"] == 700


@pytest.mark.slow  # SB3 DQN is an option, not the default learner: 75 s of the suite
def test_seeded_dqn_is_reproducible(tmp_path):
    args = ["train-optimal", *SMOKE, "learner=dqn", "learner.timesteps=300",
            "learner.eval_episodes=2", "--json"]
    evals = []
    for d in ("a", "b"):
        (tmp_path / d).mkdir()
        out = json.loads(run_cli(*args, cwd=tmp_path / d, check=True).stdout)
        ev = out["summary"]["evaluation"]
        evals.append((ev["mean_return"], ev["collision_rate"]))
        with np.load(tmp_path / d / out["path"] / "evaluation.npz", allow_pickle=False) as z:
            evals.append(z["actions"].tolist())
    assert evals[0] == evals[2] and evals[1] == evals[3]
