"""The choice model over a planner's candidates (tiebreak/irl/choice.py): exact derivatives,
recovery of known weights, and the planner's score being linear in the candidate features."""

import numpy as np
import pytest

from tiebreak.irl.choice import _flatten, _hessian, _objective, choice_irl


def _synthetic(theta, M=4000, A=5, seed=0):
    rng = np.random.default_rng(seed)
    phi = rng.normal(size=(M, A, len(theta)))
    phi[rng.random((M, A)) < 0.15] = np.nan  # candidates the planner does not simulate
    phi[:, 1] = np.where(np.isnan(phi[:, 1]), 0.0, phi[:, 1])  # IDLE is always one
    u = np.where(np.isnan(phi[..., 0]), -np.inf, np.nan_to_num(phi) @ theta)
    p = np.exp(u - u.max(1, keepdims=True))
    p /= p.sum(1, keepdims=True)
    chosen = np.array([rng.choice(A, p=q) for q in p])
    return phi, chosen


def test_gradient_and_hessian_are_exact():
    phi, chosen = _synthetic(np.array([1.0, -0.5, 0.3]), M=300)
    X, avail, c = _flatten(phi, chosen)
    theta, l2, n = np.array([0.2, -0.1, 0.4]), np.array([0.0, 0.1, 0.1]), 30
    _v, g, p = _objective(theta, X, avail, c, n, l2)
    h = 1e-6
    fd = [(_objective(theta + h * e, X, avail, c, n, l2)[0]
           - _objective(theta - h * e, X, avail, c, n, l2)[0]) / (2 * h) for e in np.eye(3)]
    np.testing.assert_allclose(g, fd, rtol=1e-6, atol=1e-8)
    H = _hessian(X, p, n)
    fdh = np.stack([(_objective(theta + h * e, X, avail, c, n, np.zeros(3))[1]
                     - _objective(theta - h * e, X, avail, c, n, np.zeros(3))[1]) / (2 * h)
                    for e in np.eye(3)])
    np.testing.assert_allclose(H, fdh, rtol=1e-5, atol=1e-7)


def test_known_weights_are_recovered_and_the_anchor_is_not_shrunk():
    true = np.array([2.0, -1.0, 0.5])
    phi, chosen = _synthetic(true)
    res = choice_irl(phi, chosen.reshape(40, 100), 40, np.array([True, False, False]),
                     [10.0, 1.0, 0.1, 0.01])
    np.testing.assert_allclose(res.theta, true, atol=0.15)
    assert res.decisions == 4000 and 0.3 < res.accuracy < 1.0
    assert res.l2 < 10.0 and set(res.scores) <= {10.0, 1.0, 0.1, 0.01}
    strong = choice_irl(phi, chosen, 40, np.array([True, False, False]), [], l2=1e4)
    assert abs(strong.theta[0]) > 1.0 and np.abs(strong.theta[1:]).max() < 0.05


def test_a_demonstrated_action_that_is_no_candidate_is_refused():
    phi, chosen = _synthetic(np.array([1.0]), M=10)
    phi[0, chosen[0]] = np.nan
    with pytest.raises(ValueError, match="not among the planner's candidates"):
        choice_irl(phi, chosen, 1, np.array([False]), [1.0])


def _planner_scores(spec, cfg, fns, env, seed):
    """The plain planner's scores for reward ``spec`` and the planner that records every
    candidate's columns, both on the same noise (``seed``)."""
    from tiebreak.learners.planner import LookaheadPlanner
    from tiebreak.tasks.highway_episodes import leaf_bonus, reward_fn

    plain = LookaheadPlanner(reward_fn(spec, cfg), depth=3, samples=1,
                             leaf_bonus=leaf_bonus(spec, cfg), seed=seed)
    return plain.scores(env), LookaheadPlanner(fns[0], depth=3, samples=1, seed=seed)


def test_the_planners_score_is_linear_in_the_candidate_features():
    """The user planner of weights ``w`` scores each first action ``w · Phi(a)`` on the same
    noise sample: the choice model fits the choices that planner makes."""
    from tiebreak.envs.highway import make_highway_env
    from tiebreak.tasks.highway_episodes import _choice_fns

    cfg = {"highway": {"vehicles_count": 12, "duration": 12}}
    env = make_highway_env(cfg)
    env.reset(seed=3)
    fns, bonuses = _choice_fns(cfg)
    w = np.array([0.7, 0.1, -0.2, 0.3, 0.0, -0.1, 0.2, 0.5, 0.05, -1.5, -0.8])
    spec = {"kind": "linear", "theta": w[1:-1].tolist(), "true": w[0], "lane_change": w[-1]}
    for t in range(4):
        scores, cand = _planner_scores(spec, cfg, fns, env, t)
        phi = cand.candidate_returns(env, fns, bonuses)
        ok = np.isfinite(scores)
        np.testing.assert_array_equal(ok, np.isfinite(phi[:, 0]))
        np.testing.assert_allclose(phi[ok] @ w, scores[ok], rtol=1e-9, atol=1e-9)
        env.step(int(np.argmax(scores)))


def test_demonstrations_replay_and_a_foreign_episode_is_refused():
    from tiebreak.tasks.highway_episodes import candidate_features, run_episodes

    cfg = {"highway": {"vehicles_count": 10, "duration": 8}}
    eps = run_episodes(cfg, {"kind": "scripted", "params": {"impulsive": 0.2}}, [5, 6])
    planner = {"depth": 2, "gamma": 1.0, "prune": [-60.0, 100.0], "samples": 1}
    out = candidate_features(cfg, planner, eps.extras["seeds"], eps.actions, eps.lengths,
                             eps.features)
    made = out["chosen"] >= 0
    assert made.sum() == eps.lengths.sum() and out["phi"].shape[-1] == 11
    assert np.isfinite(out["phi"][made][:, 1]).all()  # IDLE is always a candidate
    wrong = eps.features.copy()
    wrong[1, 3] += 0.5
    with pytest.raises(ValueError, match="does not replay"):
        candidate_features(cfg, planner, eps.extras["seeds"], eps.actions, eps.lengths, wrong)


def test_the_task_refuses_demonstrations_it_cannot_replay():
    from tiebreak.api import compose
    from tiebreak.errors import ConfigError
    from tiebreak.tasks.highway import HighwayTask
    from tiebreak.tasks.highway_episodes import run_episodes
    from tiebreak.trajectories import Episodes

    task = HighwayTask(compose(["env=highway", "scale=smoke", "irl=choice",
                                "env.highway.duration=4"]))
    eps = run_episodes(task.env_config, {"kind": "scripted", "params": {}}, [3])
    bare = Episodes(eps.actions, eps.rewards, eps.lengths, eps.terminated,
                    features=eps.features)
    with pytest.raises(ConfigError, match="carry none.*irl=sampled"):
        task.recover(bare, {})
    moved = Episodes(eps.actions, eps.rewards, eps.lengths, eps.terminated,
                     features=eps.features + 0.5, extras=dict(eps.extras))
    with pytest.raises(ConfigError, match="does not replay"):
        task.recover(moved, {})
    rec = task.recover(eps, {})
    assert set(rec.arrays) >= {"theta", "true", "lane_change", "loss"}
    assert rec.summary["decisions"] == int(eps.lengths[0])


def test_the_user_policy_is_the_fitted_model_or_its_planner():
    """``irl.user_policy=planner`` (the default) judges the argmax planner for the fitted reward
    and rolls the fitted choice model out beside it; ``model`` judges the model, which samples
    the softmax of the planner's scores. The tie-break remedy plans with the recovered reward
    either way."""
    from tiebreak.api import compose
    from tiebreak.tasks.highway import HighwayTask
    from tiebreak.tasks.highway_relearn import relearn_ties

    rec = {"theta": np.zeros(9), "true": np.ones(1), "lane_change": -np.ones(1)}
    model = HighwayTask(compose(["env=highway", "scale=smoke", "irl.user_policy=model"]))
    planner = HighwayTask(compose(["env=highway", "scale=smoke"]))
    assert model.user_policy(rec) == {**planner.user_policy(rec), "rationality": 1.0,
                                      "resample_top": 0}  # every candidate on every sample
    assert model.model_policy(rec) is None
    assert planner.model_policy(rec) == model.user_policy(rec)
    assert planner.user_policy(rec)["reward"]["lane_change"] == -1.0
    for task in (model, planner):
        spec, _ = relearn_ties(task, task.cfg.relearn, rec, None, {}, None)
        assert "rationality" not in spec and spec["ties"]["epsilon"] > 0


@pytest.mark.parametrize(("inputs", "width"), [("raw", 11), ("kinematics", 23)])
def test_the_network_planners_score_is_the_deep_choice_models_score(inputs, width):
    """``irl=deep_choice``: the planner of a network reward (plus the true reward and the
    lane-change indicator) scores each first action ``theta · Phi(a) + sum w · g(x)`` over the
    lookahead steps :meth:`candidate_steps` returns, on the same noise sample."""
    from tiebreak.envs.highway import make_highway_env, observation_inputs
    from tiebreak.irl.sampled import mlp_reward
    from tiebreak.tasks.highway_episodes import (
        DEEP_CHOICE_COLUMNS,
        _choice_fns,
    )

    cfg = {"highway": {"vehicles_count": 12, "duration": 12}}
    env = make_highway_env(cfg)
    env.reset(seed=4)
    rng = np.random.default_rng(0)
    net = {"w0": rng.normal(size=(6, width)), "b0": rng.normal(size=6),
           "w1": rng.normal(size=(1, 6)), "b1": rng.normal(size=1)}
    spec = {"kind": "network", "inputs": inputs, "true": 0.8, "lane_change": -1.2,
            "weights": {k: v.tolist() for k, v in net.items()}}
    fns, bonuses = _choice_fns(cfg, DEEP_CHOICE_COLUMNS)
    for t in range(4):
        scores, cand = _planner_scores(spec, cfg, fns, env, t)
        got = cand.candidate_steps(env, fns, bonuses)
        ok = np.isfinite(scores)
        np.testing.assert_array_equal(ok, np.isfinite(got["phi"][:, 0]))
        g = mlp_reward(net, observation_inputs(got["raw"][ok], inputs=inputs))  # [A, S, D]
        model = got["phi"][ok] @ [0.8, -1.2] + (got["weight"][ok] * g).sum((-1, -2))
        np.testing.assert_allclose(model, scores[ok], rtol=1e-9, atol=1e-9)
        env.step(int(np.argmax(scores)))


def test_deep_choice_fits_the_choices_of_a_network_planner():
    """Choices sampled from the softmax of a known network reward's scores: the fitted network
    choice model explains them better than the true-reward chooser it starts from."""
    from tiebreak.irl.choice_deep import deep_choice_irl

    rng = np.random.default_rng(1)
    M, A, S, D, F = 400, 4, 1, 3, 5
    x = rng.uniform(size=(M, A, S, D, F))
    w = np.ones((M, A, S, D))
    phi = rng.normal(size=(M, A, 2))
    g = 3.0 * x[..., 0] - 2.0 * x[..., 1] ** 2  # the preference: a reward of the inputs
    score = phi @ [1.0, 0.5] + (w * g).sum((-1, -2))
    p = np.exp(score - score.max(1, keepdims=True))
    chosen = np.array([rng.choice(A, p=q / q.sum()) for q in p])
    res = deep_choice_irl(phi[None], x[None], w[None], chosen[None], 1, (8,), 300, 0.05, 0.0)
    start = deep_choice_irl(phi[None], x[None], w[None], chosen[None], 1, (8,), 1, 1e-9, 0.0)
    assert res.decisions == M and res.loss[-1] < 0.8 * start.loss[0]
    assert res.accuracy > 0.5 and abs(res.theta[1] - 0.5) < 0.3
    with pytest.raises(ValueError, match="not among the planner's candidates"):
        bad = phi.copy()
        bad[0, chosen[0]] = np.nan
        deep_choice_irl(bad[None], x[None], w[None], chosen[None], 1, (8,), 1)


@pytest.mark.parametrize("inputs", ["raw", "kinematics"])
def test_deep_choice_through_the_task(inputs):
    """``irl=deep_choice`` on the task: the replay in chunks on the runner keeps every
    candidate's steps, the fit saves a network of raw observables (or of the Kinematics
    observation) beside the true reward's and the lane change's weights, and the user policy
    plans with it."""
    from tiebreak.api import compose
    from tiebreak.tasks.highway import HighwayTask
    from tiebreak.tasks.highway_episodes import candidate_features_parallel, run_episodes

    task = HighwayTask(compose(["env=highway", "scale=smoke", "irl=deep_choice",
                                "irl.iterations=20", "env.highway.duration=4",
                                f"irl.inputs={inputs}"]))
    eps = run_episodes(task.env_config, {"kind": "scripted", "params": {"impulsive": 0.3}},
                       [3, 4, 5])
    planner = task.planner_spec({"kind": "true"})
    whole = candidate_features_parallel(task.env_config, planner, eps.extras["seeds"],
                                        eps.actions, eps.lengths, eps.features, steps=True)
    parts = candidate_features_parallel(task.env_config, planner, eps.extras["seeds"],
                                        eps.actions, eps.lengths, eps.features,
                                        {"name": "local", "chunk": 2, "workers": 2}, steps=True)
    assert set(whole) == {"phi", "chosen", "raw", "weight"}
    for k in whole:
        np.testing.assert_array_equal(whole[k], parts[k])
    assert whole["raw"].shape[:3] == whole["phi"].shape[:3] and whole["phi"].shape[-1] == 2
    rec = task.recover(eps, {})
    assert {"net_w0", "net_b1", "true", "lane_change", "raw_inputs"} <= set(rec.arrays)
    assert rec.arrays["net_w0"].shape[1] == {"raw": 11, "kinematics": 23}[inputs]
    assert rec.summary["decisions"] == int(eps.lengths.sum())
    spec = task.user_policy(rec.arrays)
    assert spec["reward"]["kind"] == "network" and spec["reward"]["inputs"] == inputs
    pref = task.preference_returns(rec.arrays, eps)  # the network of each step's raw observables
    assert pref.shape == (3,) and np.isfinite(pref).all()
    del eps.extras["raw"]  # a recording that kept none (a keyboard session)
    assert task.preference_returns(rec.arrays, eps) is None
    assert task.model_policy(rec.arrays)["rationality"] == 1.0
    out = run_episodes(task.env_config, spec, [7])
    assert out.lengths[0] >= 1
