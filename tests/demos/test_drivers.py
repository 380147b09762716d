import numpy as np

from tiebreak.tasks.highway_episodes import run_episodes

CFG = {"highway": {"duration": 15}}
CRASHER = {"target_speed": 33.0, "headway": 0.3, "min_gap": 2.0, "overtake_eagerness": 0.9,
           "side_gap_ahead": 8.0, "checks_behind": False, "impulsive": 0.1, "speeding": 0.5}
CAUTIOUS = {"target_speed": 22.0, "headway": 2.0, "min_gap": 12.0, "overtake_eagerness": 0.1,
            "side_gap_ahead": 40.0, "side_gap_behind": 25.0, "impulsive": 0.0}


def test_scripted_drivers_are_reproducible_and_distinct():
    a = run_episodes(CFG, {"kind": "scripted", "params": CRASHER}, [1, 2, 3])
    b = run_episodes(CFG, {"kind": "scripted", "params": CRASHER}, [1, 2, 3])
    assert np.array_equal(a.actions, b.actions) and np.array_equal(a.features, b.features)
    c = run_episodes(CFG, {"kind": "scripted", "params": CAUTIOUS}, [1, 2, 3])
    assert a.terminated.mean() > c.terminated.mean()
    assert a.features[..., 6].sum() / a.lengths.sum() > c.features[..., 6].sum() / c.lengths.sum()


def test_epsilon_soft_log_probabilities():
    b = run_episodes(CFG, {"kind": "scripted", "params": CAUTIOUS, "epsilon": 0.5}, [4])
    T = int(b.lengths[0])
    # every step has probability in [0.1, 0.6]
    assert T * np.log(0.1) - 1e-9 <= b.extras["logq"][0] <= T * np.log(0.6) + 1e-9
    r = run_episodes(CFG, {"kind": "random"}, [4])
    assert np.isclose(r.extras["logq"][0], -r.lengths[0] * np.log(5))


def test_a_driver_that_cannot_brake_further_escapes_a_closing_gap():
    from highway_env.vehicle.kinematics import Vehicle

    from tiebreak.demos.drivers import SLOWER, DriverParams, ScriptedDriver
    from tiebreak.envs.highway import make_highway_env

    env = make_highway_env({"highway": {"vehicles_count": 1, "duration": 10,
                                        "initial_lane_id": 1}})
    env.reset(seed=0)
    base = env.unwrapped
    ego = base.vehicle
    lane = base.road.network.get_lane(ego.lane_index)
    s = lane.local_coordinates(ego.position)[0]
    slow = Vehicle(base.road, lane.position(s + 20.0, 0.0), lane.heading_at(s + 20.0), 12.0)
    base.road.vehicles = [ego, slow]  # a jam ahead, both side lanes free
    ego.speed = ego.target_speed = 20.0  # highway-env's slowest target speed
    params = {"overtake_eagerness": 0.0, "impulsive": 0.0, "jitter": 0.0}
    driver = ScriptedDriver(DriverParams.from_config(params))
    driver.reset(0)
    assert driver.act(env) in (0, 2)  # a lane change, not SLOWER into the jam
    stuck = ScriptedDriver(DriverParams.from_config({**params, "escapes": False}))
    stuck.reset(0)
    assert stuck.act(env) == SLOWER
    # the same driver that looks ahead sees SLOWER run into the jam and changes lanes instead
    from tiebreak.tasks.highway_episodes import crash_lookahead

    look = crash_lookahead(5, 4)
    look.reseed(0)
    risk = -look.scores(env)
    assert risk[SLOWER] == 1.0 and min(risk[0], risk[2]) == 0.0
    looking = ScriptedDriver(DriverParams.from_config({**params, "escapes": False,
                                                       "lookahead": 5}),
                             lambda e: -look.scores(e))
    looking.reset(0)
    assert looking.act(env) in (0, 2)


def test_a_looking_driver_keeps_its_action_unless_another_is_safer():
    from tiebreak.demos.drivers import FASTER, IDLE, LANE_LEFT, SLOWER, ScriptedDriver

    looked = ScriptedDriver._looked
    inf = np.inf
    assert looked(np.array([0.5, 0.5, 0.5, 0.5, 0.5]), FASTER) == FASTER  # nothing safer
    assert looked(np.array([0.0, 0.0, 1.0, 1.0, 0.0]), FASTER) == IDLE  # IDLE first on ties
    assert looked(np.array([0.0, 1.0, 1.0, 1.0, 0.0]), FASTER) == SLOWER
    assert looked(np.array([0.0, 1.0, 1.0, 1.0, 1.0]), FASTER) == LANE_LEFT
    # a lane change off the road's edge (scored -inf by the planner: never simulated) is IDLE
    assert looked(np.array([inf, 0.0, 1.0, 1.0, 1.0]), LANE_LEFT) == LANE_LEFT
