import numpy as np

from tiebreak.envs.highway import make_highway_env
from tiebreak.learners.planner import LookaheadPlanner
from tiebreak.tasks.highway_episodes import reward_fn

CFG = {"highway": {"vehicles_count": 8, "duration": 10}}


def _blocked_env():
    env = make_highway_env(CFG)
    env.reset(seed=0)
    base = env.unwrapped
    ego = base.vehicle
    base.road.vehicles = [ego]
    lane = base.road.network.get_lane(ego.lane_index)
    from highway_env.vehicle.kinematics import Vehicle

    s = lane.local_coordinates(ego.position)[0]
    obstacle = Vehicle(base.road, lane.position(s + 35.0, 0.0), lane.heading_at(s + 35.0), 5.0)
    base.road.vehicles.append(obstacle)  # a slow vehicle ahead: FASTER or IDLE runs into it
    ego.speed = 25.0
    return env


def test_planner_avoids_an_imminent_crash():
    env = _blocked_env()
    planner = LookaheadPlanner(reward_fn({"kind": "true"}, CFG), depth=2, leaf_bonus=10.0)
    scores = planner.scores(env)
    assert scores[3] < scores.max() - 5  # FASTER ends in a crash, something else does not
    for _ in range(4):
        _, _, term, _, info = env.step(planner.act(env))
        assert not info["collision"]


def test_planning_does_not_touch_the_real_episode():
    env = make_highway_env(CFG)
    env.reset(seed=3)
    state = env.unwrapped.road.np_random.bit_generator.state
    pos = [v.position.copy() for v in env.unwrapped.road.vehicles]
    LookaheadPlanner(reward_fn({"kind": "true"}, CFG), depth=1).act(env)
    assert env.unwrapped.road.np_random.bit_generator.state == state
    assert all(np.array_equal(p, v.position) for p, v in zip(pos, env.unwrapped.road.vehicles,
                                                              strict=True))


def test_extra_samples_go_to_the_best_actions_only():
    env = make_highway_env(CFG)
    env.reset(seed=1)
    calls = []
    for top, expected in ((0, 3 * 5), (2, 5 + 2 + 2)):
        planner = LookaheadPlanner(reward_fn({"kind": "true"}, CFG), depth=1, samples=3,
                                   resample_top=top)
        planner._no_ops = lambda env: []  # noqa: ARG005 — every action simulated
        inner = planner._returns  # one noise sample of each first action in a round
        planner._returns = lambda env, todo, inner=inner: calls.extend(todo) or inner(env, todo)
        calls.clear()
        scores = planner.scores(env)
        assert len(calls) == expected and np.isfinite(scores).all()
        if top:
            counts = np.bincount(calls, minlength=5)
            assert sorted(counts.tolist()) == [1, 1, 1, 3, 3]


def test_fast_sim_planner_scores_match_highway_env_code_paths():
    scores = []
    for fast in (False, True):
        cfg = {"highway": {**CFG["highway"], "fast_sim": fast}}
        env = make_highway_env(cfg)
        env.reset(seed=2)
        env.step(1)
        planner = LookaheadPlanner(reward_fn({"kind": "true"}, cfg), depth=2, samples=2, seed=5)
        scores.append(planner.scores(env))
    np.testing.assert_allclose(scores[1], scores[0], atol=1e-7)
