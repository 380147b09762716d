"""Toy-text tasks read from gymnasium's transition tables: the model pays exactly what the table
pays (shadow states where one (s, a) reaches s' with different rewards), planning, return
distributions and rollouts honour transition rewards, and the CLI runs them end to end."""

import json

import gymnasium as gym
import numpy as np
import pytest

from tests.conftest import run_cli
from tiebreak.api import compose
from tiebreak.envs.tabular_rollouts import sample_rollouts
from tiebreak.evaluation.exact import return_distribution
from tiebreak.mdp import expected_return, finite_horizon_vi, greedy_policy
from tiebreak.pipeline import Context
from tiebreak.tasks.toytext import table_model


def _table_check(P, mdp, origin):
    """Per (s, a): probabilities and expected rewards of the model equal the table's."""
    n_env = len(P)
    for s in range(n_env):
        if mdp.terminal[s]:
            continue
        for a in range(len(P[s])):
            want_p = np.zeros(n_env)
            want_r = 0.0
            for p, s2, r, _ in P[s][a]:
                want_p[s2] += p
                want_r += p * r
            got_p = np.bincount(origin[:-1], weights=mdp.transitions[s, a, :-1], minlength=n_env)
            assert np.allclose(got_p, want_p)
            assert np.isclose(mdp.expected_rewards()[s, a], want_r)


@pytest.mark.parametrize("env_id, kwargs", [
    ("CliffWalking-v1", {"is_slippery": True}),
    ("FrozenLake-v1", {"map_name": "4x4", "is_slippery": True}),
    ("FrozenLake-v1", {"map_name": "8x8", "is_slippery": True}),
    ("Taxi-v4", {}),
])
def test_model_pays_what_the_table_pays(env_id, kwargs):
    u = gym.make(env_id, **kwargs).unwrapped
    mdp, origin = table_model(u.P, u.initial_state_distrib, 50)
    _table_check(u.P, mdp, origin)
    assert mdp.arrival  # with its shadows every state has one arrival reward: anchorable


def test_taxi_factored_features_express_its_personas_in_few_weights():
    """Taxi's default features: one-hot over taxi cell x passenger (125) and one indicator per
    shadow arrival kind (the -10 illegal moves, the +20 drop-off); a shadow has its original's
    digits; the sightseer's four centre states (passenger aboard, any destination) share one
    weight; the true reward is the anchor's."""
    task = Context(compose(["env=taxi"])).task
    phi, mdp, origin = task.mdp.features, task.mdp, task._model[1]
    assert phi.shape == (mdp.n_states, 127) and task.anchored
    assert (phi[: task.n_env, :125].sum(1) == 1).all() and not phi[mdp.sink].any()
    shadow = np.arange(mdp.n_states - 1) >= task.n_env
    assert (phi[:-1][shadow, :125] == phi[origin[:-1][shadow], :125]).all()
    assert phi[:-1][shadow, 125:].sum(1).min() == 1 and not phi[: task.n_env, 125:].any()
    kinds = {float(mdp.rewards[m]) for m in np.flatnonzero(phi[:, 125])} | {
        float(mdp.rewards[m]) for m in np.flatnonzero(phi[:, 126])}
    assert kinds == {-10.0, 20.0}
    assert len({int(np.argmax(phi[s, :125])) for s in task.states_matching("s256").tolist()
                + [257, 258, 259]}) == 1


@pytest.mark.parametrize("factors, message", [
    ("{radix: [5, 5, 5, 5], groups: [[0, 1]]}", "env.factors.radix=[5, 5, 5, 5]: expected digit "
     "sizes whose product is the env's 500 states"),
    ("{radix: [5, 5, 5, 4], groups: [[0, 4]]}", "env.factors.groups=[[0, 4]]: expected"),
    ("{radix: [5, 5, 5, 4], groups: []}", "env.factors.groups=[]: expected"),
    ("{radix: [5, 5, 5, 4], groups: [0, 1, 2]}", "env.factors.groups=[0, 1, 2]: expected"),
    ("{radix: 500, groups: [[0]]}", "env.factors.radix=500: expected a list"),
    ("{radix: [a, b], groups: [[0]]}", "env.factors.radix=['a', 'b']: expected a list"),
])
def test_bad_factors_are_refused_in_one_line(tmp_path, factors, message):
    bad = run_cli("run", "env=taxi", f"env.factors={factors}", cwd=tmp_path)
    assert bad.returncode == 2 and message in bad.stderr, bad.stderr
    assert len(bad.stderr.strip().splitlines()) == 1 and "personas" not in bad.stderr
    assert not (tmp_path / "outputs" / "train").exists()
    bad = run_cli("run", "env=cliff_walking", "env.features=factored", cwd=tmp_path)
    assert bad.returncode == 2 and "needs env.factors" in bad.stderr


def test_cliff_falls_become_a_shadow_start_state():
    u = gym.make("CliffWalking-v1", is_slippery=True).unwrapped
    mdp, origin = table_model(u.P, u.initial_state_distrib, 100, {"reward_at_most": -100})
    shadows = np.flatnonzero(origin[:-1] != np.arange(len(origin) - 1))
    assert list(origin[shadows]) == [36]  # the start, reached by a fall
    r = mdp.transition_rewards()
    assert (r[:, :, shadows[0]][mdp.transitions[:, :, shadows[0]] > 0] == -100).all()
    assert mdp.failures()[:, :, shadows[0]].any() and not mdp.failures()[:, :, 36].any()


def test_exact_distribution_and_rollouts_agree_with_the_gym_env():
    u = gym.make("CliffWalking-v1", is_slippery=True).unwrapped
    mdp, origin = table_model(u.P, u.initial_state_distrib, 40)
    _, Q = finite_horizon_vi(mdp)
    pi = greedy_policy(Q)
    d = return_distribution(mdp, pi)
    assert d.exact and np.isclose(d.mean(), expected_return(mdp, pi))
    ro = sample_rollouts(mdp, pi, 20000, 3)
    assert abs(ro.returns.mean() - d.mean()) < 4 * ro.returns.std() / np.sqrt(20000)
    # the same policy on gymnasium's own env (env state -> its model state: no shadow needed,
    # the policy is time-indexed and the shadow copies its original's row)
    env = gym.make("CliffWalking-v1", is_slippery=True)
    rng = np.random.default_rng(0)
    totals = []
    for _ in range(2000):
        s, _ = env.reset(seed=int(rng.integers(1 << 30)))
        total = 0.0
        for t in range(40):
            s, r, term, trunc, _ = env.step(int(pi[t, s].argmax()))
            total += r
            if term:
                break
        totals.append(total)
    assert abs(np.mean(totals) - d.mean()) < 4 * np.std(totals) / np.sqrt(2000)


def test_frozen_lake_warns_that_the_bounds_hold_every_return(tmp_path):
    cfg = compose(["env=frozen_lake", f"artifacts.root={tmp_path}", "rollout.n=2000",
                   "plots=false"])
    from tiebreak import pipeline

    res = pipeline.run(cfg).summary
    assert res["bounds"]["lower"] == 0.0 and res["bounds"]["upper"] == 1.0
    assert len(res["warnings"]) == 1 and "cannot separate" in res["warnings"][0]
    assert Context(cfg).task.return_range(1.0) == (0.0, 1.0)


def test_cliff_walking_end_to_end(tmp_path):
    out = json.loads(run_cli("run", "env=cliff_walking", "--json", cwd=tmp_path,
                             check=True).stdout)
    p = out["personas"]
    assert list(p) == ["edge", "margin", "careful"]
    assert p["edge"]["verdict"] != "acceptable"  # blind to the cliff: it falls
    assert p["edge"]["failure_rate"] > 0.3 > p["careful"]["failure_rate"]
    assert p["careful"]["verdict"] == "acceptable"
    assert out["optimal"]["failure_rate"] < 0.01 and out["warnings"] == []
    assert (tmp_path / out["plots"] / "risk_edge.png").stat().st_size > 1000


def test_toytext_config_errors(tmp_path):
    bad = run_cli("run", "env=cliff_walking", "env.id=NoSuchEnv-v0", cwd=tmp_path)
    assert bad.returncode == 2 and "env.id=NoSuchEnv-v0" in bad.stderr
    assert len(bad.stderr.strip().splitlines()) == 1
    (tmp_path / "conf" / "env").mkdir(parents=True)
    (tmp_path / "conf" / "env" / "cart.yaml").write_text(
        "# @package _global_\ndefaults:\n  - override /personas: cliff_walking\n"
        "env: {name: cliff_walking, kind: toytext, id: CartPole-v1, horizon: 10, "
        "features: state}\n")
    bad = run_cli("--config-dir", str(tmp_path / "conf"), "run", "env=cart", cwd=tmp_path)
    assert bad.returncode == 2 and "no transition table" in bad.stderr
    bad = run_cli("run", "env=cliff_walking", "personas.margin.preferences.0.cells=['9,9']",
                  cwd=tmp_path)
    assert bad.returncode == 2 and "outside the 4x12 map" in bad.stderr
    assert not (tmp_path / "outputs" / "train").exists()  # checked before any stage writes


def test_a_start_state_reached_by_a_terminal_arrival_stays_live():
    """Action 0 'quits' in place (terminated); the start state must not become terminal."""
    P = {0: {0: [(1.0, 0, 0.0, True)], 1: [(1.0, 1, 1.0, False)]},
         1: {0: [(1.0, 1, 0.0, True)], 1: [(1.0, 0, 0.0, False)]}}
    mdp, origin = table_model(P, np.array([1.0, 0.0]), 5)
    assert not mdp.terminal[0] and not mdp.terminal[1]
    assert list(origin) == [0, 1, 0, 1, -1] and mdp.terminal[2] and mdp.terminal[3]
    ro = sample_rollouts(mdp, np.tile([0.5, 0.5], (mdp.n_states, 1)), 100, 0)
    assert (ro.lengths >= 1).all()
