"""Every shipped tabular env end to end, evaluate and figures included (Taxi died there once: its
7x11 drawing was read as a grid of its 500 states), the TabularModelPOMDP kind (seals) against
the env's own episodes, and the refusals of preference tokens and env ids, one line each."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest

from tests.conftest import run_cli
from tiebreak import pipeline
from tiebreak.api import compose
from tiebreak.errors import ConfigError
from tiebreak.mdp import expected_return, finite_horizon_vi, greedy_policy
from tiebreak.pipeline import Context
from tiebreak.pipeline.stages import plots
from tiebreak.tasks.model import matrix_model

needs_seals = pytest.mark.skipif(importlib.util.find_spec("seals") is None,
                                 reason="seals is not installed (the dev extras install it)")

# the method's choices stated explicitly (the env files carry none), the run shrunk
METHOD = ["learner=value_iteration", "irl=boltzmann", "relearn=ties"]
SMALL = ["rollout.n=500", "demos.n=10", "risk.bootstrap=0",
         "irl.l2=1.0", "irl.tolerance=1e-3"]  # one penalty (no held-out selection), few steps
TAXI = ["env=taxi", "env.horizon=25"]  # an optimal delivery takes at most 18 steps


def _cfg(tmp_path: Path, *overrides: str):
    cfg = compose([*METHOD, *SMALL, f"artifacts.root={tmp_path}", *overrides])
    pipeline.validate(cfg)  # what the CLI checks first
    return cfg


def _run(cfg) -> dict:
    out = pipeline.run(cfg).summary
    assert out["bounds"]["lower"] <= out["bounds"]["upper"]
    assert set(out["personas"]) == set(cfg.personas)
    for p in out["personas"].values():
        assert p["verdict"] in ("acceptable", "partial", "unacceptable")
    return out


@pytest.mark.parametrize("env", ["grid", "two_routes", "generated", "cliff_walking",
                                 "frozen_lake"])
def test_every_shipped_tabular_env_runs_end_to_end(env, tmp_path):
    """(Taxi and seals' CliffWorld below, with their figures.)"""
    _run(_cfg(tmp_path, f"env={env}", "plots=false"))


def test_taxi_end_to_end_without_a_picture(tmp_path):
    cfg = _cfg(tmp_path, *TAXI, "plots=false")
    task = Context(cfg).task
    groups = task.state_groups()
    assert task.shape is None and task.chars is None and groups.shape is None
    assert len(groups.labels) == 500 and groups.of_state.max() == 499
    assert task.mdp.sparse  # 1005 model states: successor lists
    out = _run(cfg)["personas"]  # evaluate's per-state risk died on the 7x11 drawing
    assert out["joyrider"]["verdict"] == "unacceptable"  # it circles instead of delivering
    assert out["careful"]["within_fraction"] > out["joyrider"]["within_fraction"]


@needs_seals
def test_seals_cliffworld_end_to_end_with_its_picture(tmp_path):
    cfg = _cfg(tmp_path, "env=seals_cliffworld")
    out = _run(cfg)["personas"]
    assert out["careful"]["verdict"] == "acceptable"
    assert out["edge"]["verdict"] != "acceptable"  # blind to the cliff (unacceptable at 20 demos)
    assert out["edge"]["failure_rate"] > out["careful"]["failure_rate"]
    figures = {f.name for f in Path(plots(cfg).path).iterdir()}
    assert {"reward_edge.png", "visitation_edge.png"} <= figures


@needs_seals
def test_seals_model_pays_on_leaving_and_matches_the_env():
    import gymnasium as gym

    env = gym.make("seals/CliffWorld7x4-v0")
    u = env.unwrapped
    mdp = matrix_model(u.transition_matrix, u.reward_matrix, u.initial_state_dist, u.horizon)
    n = u.transition_matrix.shape[0]
    r = mdp.transition_rewards()[:n, :, :n]
    assert np.array_equal(r, np.broadcast_to(u.reward_matrix[:, None, None], r.shape))  # R[s left]
    assert not mdp.terminal[:n].any() and mdp.terminal[n]
    _, Q = finite_horizon_vi(mdp)
    pi = greedy_policy(Q)
    want = expected_return(mdp, pi)
    rng = np.random.default_rng(0)
    totals = []
    for _ in range(1000):  # the env's own episodes under the same policy
        env.reset(seed=int(rng.integers(1 << 30)))
        total, t, done = 0.0, 0, False
        while not done:  # (the observation is a one-hot vector: read the state itself)
            _, rew, term, trunc, _ = env.step(int(pi[t, u.state].argmax()))
            total, t, done = total + rew, t + 1, term or trunc
        assert t == u.horizon
        totals.append(total)
    assert abs(np.mean(totals) - want) < 4 * np.std(totals) / np.sqrt(len(totals)) + 1e-9


def test_matrix_model_reward_forms_and_terminals():
    T = np.zeros((3, 2, 3))
    T[0, :, 1] = 1.0
    T[1, 0, 0] = T[1, 1, 2] = 1.0
    T[2, :, 2] = 1.0
    R2 = np.array([[1.0, 2.0], [3.0, 4.0], [5.0, 6.0]])
    mdp = matrix_model(T, R2, None, 4, terminal=np.array([False, False, True]))
    r = mdp.transition_rewards()
    assert r[1, 1, 2] == 4.0 and r[0, 1, 1] == 2.0  # paid for (s, a) left
    assert (r[2] == 0).all() and mdp.terminal[2] and mdp.start[0] == 1.0
    assert mdp.transitions[2, 0, mdp.sink] == 1.0
    with pytest.raises(ValueError, match="reward_matrix"):
        matrix_model(T, np.zeros((2, 2)), None, 4)


@needs_seals
def test_seals_terminal_states_and_horizon(tmp_path):
    """EarlyTerm's state 2 ends the episode; it has no horizon of its own: env.horizon gives one."""
    cfg = _cfg(tmp_path, "env=seals_cliffworld", "env.id=seals/EarlyTermPos-v0", "env.horizon=10")
    mdp = Context(cfg).task.mdp
    assert list(mdp.terminal) == [False, False, True, True] and mdp.horizon == 10
    cfg = _cfg(tmp_path, "env=seals_cliffworld", "env.horizon=5")
    assert Context(cfg).task.mdp.horizon == 5  # overrides the env's 9


def test_token_refusals_in_process(tmp_path):
    task = Context(_cfg(tmp_path, "env=taxi")).task
    for token in ("R", "s500", "1,2", "taxi"):
        with pytest.raises(ConfigError, match=r"accepts s<index> \(an env state, s0-s499\)"):
            task.states_matching(token)
    assert set(task.mdp.state_labels[i] for i in task.states_matching("s256")) >= {"s256"}
    lake = Context(_cfg(tmp_path, "env=frozen_lake")).task
    assert len(lake.states_matching("H")) == 4
    with pytest.raises(ConfigError, match="map character"):
        lake.states_matching("X")  # on the map's alphabet, not on the map


@needs_seals
def test_seals_tokens(tmp_path):
    cliff = Context(_cfg(tmp_path, "env=seals_cliffworld")).task
    assert list(cliff.states_matching("1,2")) == [9] and list(cliff.states_matching("s9")) == [9]
    with pytest.raises(ConfigError, match="outside the 4x7 map"):
        cliff.states_matching("4,0")
    with pytest.raises(ConfigError, match="neither map characters|row,col on the 4x7"):
        cliff.states_matching("C")


def _refused(proc, *needles: str) -> None:
    assert proc.returncode == 2, proc.stderr[-2000:]
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in proc.stderr, proc.stderr[-2000:]
    for needle in needles:
        assert needle in lines[0], lines[0]


def test_refusals_are_one_line_and_exit_2(tmp_path):
    run = [*METHOD, *SMALL]
    _refused(run_cli("run", "env=taxi", *run, "personas.sightseer.preferences.0.cells=['R']",
                     cwd=tmp_path), "'R' names no state of env=taxi", "s<index>")
    _refused(run_cli("run", "env=seals_cliffworld", *run, "env.id=mypkg.envs:Mine-v0",
                     cwd=tmp_path), "env.id=mypkg.envs:Mine-v0", "'module:' part")
    assert not (tmp_path / "outputs" / "train").exists()  # refused before any stage writes


@pytest.mark.parametrize("overrides, needles", [
    (["env=taxi", "personas.sightseer.preferences.0.cells=['s777']"], ["'s777'", "s0-s499"]),
    (["env=cliff_walking", "env.id=os:Mine-v0"], ["'module:' part"]),
    pytest.param(["env=seals_cliffworld", "env.id=seals/RiskyPath-v0"],
                 ["has no horizon", "env.horizon", "5 steps"], marks=needs_seals),
    (["env=seals_cliffworld", "env.id=CliffWalking-v1"], ["no transition_matrix"]),
    pytest.param(["env=seals_cliffworld", "env.id=seals/NoSuchEnv-v0"], ["cannot make it"],
                 marks=needs_seals),
])
def test_config_errors_are_one_line(overrides, needles, tmp_path):
    with pytest.raises(ConfigError) as err:
        pipeline.run(_cfg(tmp_path, *overrides))  # what `tiebreak run` calls
    msg = str(err.value)
    assert "\n" not in msg and all(n in msg for n in needles), msg
    assert not (tmp_path / "train").exists()


def test_seals_missing_says_how_to_install(tmp_path, monkeypatch):
    fake = tmp_path / "fake"
    (fake / "seals").mkdir(parents=True)
    (fake / "seals" / "__init__.py").write_text("raise ImportError('No module named seals')\n")
    monkeypatch.setenv("PYTHONPATH", str(fake))  # shadows the installed seals (a new process)
    _refused(run_cli("run", "env=seals_cliffworld", *METHOD, *SMALL, cwd=tmp_path, real=True),
             "pip install 'tiebreak[seals]'")


def test_deep_maxent_runs_through_on_a_tabular_task(tmp_path):
    """Deep IRL's config has no linear method's keys (tolerance, penalty): every stage that
    reads the IRL config must read only the keys its option has."""
    out = json.loads(run_cli("run", "irl=deep_maxent", "scale=smoke", "irl.iterations=5",
                             "relearn=filter", "rollout.n=200", "~personas.goal_only",
                             "~personas.bomb", "~personas.detour", "--json", cwd=tmp_path,
                             check=True).stdout)
    assert set(out["personas"]) == {"passage"}
    after = out["personas"]["passage"]["relearned"]  # some kept, some removed: filter refits
    assert 0 < after["kept_demos"] < after["total_demos"] and after["verdict"] is not None
    assert all(p["verdict"] in ("acceptable", "partial", "unacceptable", "uncertain")
               for p in out["personas"].values())
