"""The noisy highway task: seeded noise, true-reward terms and features on hand-made scenes."""

import functools
import os
import pickle
import subprocess
import sys

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")

import gymnasium as gym  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402
from highway_env.vehicle.behavior import IDMVehicle  # noqa: E402
from highway_env.vehicle.kinematics import Vehicle  # noqa: E402

from tiebreak.envs.highway import (  # noqa: E402
    DEFAULT_CONFIG,
    FEATURE_NAMES,
    NoisyIDMVehicle,
    NoisyMDPVehicle,
    TrueRewardWrapper,
    features,
    make_highway_env,
    true_reward_terms,
)

NO_NOISE = {"accel_std": 0.0, "steering_std": 0.0}
W = DEFAULT_CONFIG["reward"]
F = {n: i for i, n in enumerate(FEATURE_NAMES)}


def _env(noise=None, **highway):
    return make_highway_env({"highway": {"vehicles_count": 5, **highway},
                             "noise": noise if noise is not None else {}})


def _ego_track(env, seed, actions=(1, 3, 0, 1, 2)):
    env.reset(seed=seed)
    out = []
    for a in actions:
        env.step(a)
        out.append(env.unwrapped.vehicle.position.copy())
    return np.array(out)


def _all_positions(env, seed, actions=(1, 3, 0, 1, 2)):
    env.reset(seed=seed)
    out = []
    for a in actions:
        env.step(a)
        out.append(np.array([v.position for v in env.unwrapped.road.vehicles]))
    return np.array(out)


@pytest.fixture
def bare():
    """Noise-free env with the ego alone in the middle lane (vehicles are placed by hand)."""
    env = make_highway_env({"highway": {"vehicles_count": 0, "initial_lane_id": 1},
                            "noise": NO_NOISE})
    env.reset(seed=0)
    return env


def _place(env, lane: int, dx: float, speed: float = 25.0, cls=Vehicle):
    """A vehicle ``dx`` [m] (centre to centre) ahead of the ego in absolute lane ``lane``."""
    road, ego = env.unwrapped.road, env.unwrapped.vehicle
    index = ("0", "1", lane)
    s = road.network.get_lane(index).local_coordinates(ego.position)[0]
    v = cls.make_on_lane(road, index, s + dx, speed)
    road.vehicles.append(v)
    return v


# ----------------------------------------------------------------------------- noise


def test_vehicle_classes_are_noisy():
    env = _env()
    env.reset(seed=0)
    u = env.unwrapped
    assert type(u.vehicle) is NoisyMDPVehicle and u.action_type.controlled_vehicle is u.vehicle
    others = [v for v in u.road.vehicles if v is not u.vehicle]
    assert len(others) == 5 and all(type(v) is NoisyIDMVehicle for v in others)
    assert isinstance(env.action_space, gym.spaces.Discrete) and env.action_space.n == 5


def test_same_seed_reproduces_and_noise_changes_trajectories():
    env = _env()
    a, b = _all_positions(env, 7), _all_positions(env, 7)
    np.testing.assert_array_equal(a, b)
    assert not np.allclose(_ego_track(env, 7), _ego_track(env, 8))
    quiet = _env(NO_NOISE)
    assert not np.allclose(_ego_track(env, 7), _ego_track(quiet, 7))
    louder = _env({"accel_std": 1.0, "steering_std": 0.02})
    assert not np.allclose(_ego_track(env, 7), _ego_track(louder, 7))


def test_ego_gets_noise_alone_on_the_road():
    quiet = _env(NO_NOISE, vehicles_count=0)
    acc = _env({"accel_std": 0.5, "steering_std": 0.0}, vehicles_count=0)
    steer = _env({"accel_std": 0.0, "steering_std": 0.01}, vehicles_count=0)
    q, a, s = (_ego_track(e, 1, (1, 1, 1)) for e in (quiet, acc, steer))
    assert np.abs(a[:, 0] - q[:, 0]).max() > 1e-3  # longitudinal: acceleration noise
    assert np.abs(s[:, 1] - q[:, 1]).max() > 1e-4  # lateral: steering noise


def test_zero_noise_equals_plain_highway_fast():
    hw = {k: v for k, v in DEFAULT_CONFIG["highway"].items()
          if k not in ("other_vehicles_type", "fast_sim")}
    plain = gym.make("highway-fast-v0").unwrapped
    plain.configure({**hw, "vehicles_count": 5})
    ours = _env(NO_NOISE, fast_sim=False)  # highway-env's own code paths: bit-identical
    np.testing.assert_array_equal(_all_positions(plain, 3), _all_positions(ours, 3))
    obs_p, _ = plain.reset(seed=4)
    obs_o, _ = ours.reset(seed=4)
    np.testing.assert_array_equal(obs_p, obs_o)
    fast = _env(NO_NOISE)  # highway_fastpaths: the same model up to rounding
    np.testing.assert_allclose(_all_positions(fast, 3), _all_positions(plain, 3), atol=1e-9)


def _episode(env, seed):
    """Whole seeded episode (noise on, random actions): positions, speeds, obs, rewards."""
    obs, _ = env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    rows, done = [], False
    while not done:
        obs, r, term, trunc, info = env.step(int(rng.integers(5)))
        u = env.unwrapped
        rows.append(np.concatenate([np.ravel([v.position for v in u.road.vehicles]),
                                    [v.speed for v in u.road.vehicles],
                                    [v.crashed for v in u.road.vehicles],
                                    obs.ravel(), info["features"], [r]]))
        done = term or trunc
    return np.array(rows)


@pytest.mark.parametrize("seed", [0, 1, 2, 5])
def test_fast_sim_matches_highway_env_code_paths(seed):
    """tiebreak.envs.highway_fastpaths (float arithmetic, per-frame neighbour index, numpy observation)
    reproduces highway-env's dynamics, collisions and observations on noisy 20-vehicle
    episodes (crashes included) up to floating-point rounding."""
    slow = make_highway_env({"highway": {"fast_sim": False}})
    fast = make_highway_env({})
    assert type(fast.unwrapped.road).__name__ == "FastRoad"
    a, b = _episode(slow, seed), _episode(fast, seed)
    assert a.shape == b.shape
    np.testing.assert_allclose(b, a, atol=1e-7)


def test_fast_sim_falls_back_on_an_unverified_highway_env(monkeypatch, capsys):
    """On another highway-env minor version highway_fastpaths says so in one line and the env runs on
    highway-env's own code (on 1.10 and 1.11 highway_fastpaths would fail at the first step)."""
    from importlib import metadata

    from tiebreak.envs import highway_fastpaths

    real = metadata.version
    monkeypatch.setattr(metadata, "version",
                        lambda name: "1.11.0" if name == "highway-env" else real(name))
    highway_fastpaths.supported.cache_clear()
    try:
        env = make_highway_env({})
        env.reset(seed=0)
        env.step(1)
        assert type(env.unwrapped.road).__name__ != "FastRoad"
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and "highway-env 1.11.0" in err[0] and "own code" in err[0]
    finally:
        highway_fastpaths.supported.cache_clear()


# ----------------------------------------------------------------------------- config / API


def test_config_layering_and_validation():
    from omegaconf import OmegaConf

    env = make_highway_env(OmegaConf.create({"highway": {"vehicles_count": 2, "duration": 5},
                                             "noise": {"accel_std": 0.1}}))
    u = env.unwrapped
    assert u.config["vehicles_count"] == 2 and u.config["duration"] == 5
    assert u.config["lanes_count"] == 3 and u.config["policy_frequency"] == 1
    assert u.road.noise_std == (0.1, DEFAULT_CONFIG["noise"]["steering_std"])
    with pytest.raises(ValueError):
        make_highway_env({"nosie": {}})
    with pytest.raises(ValueError):
        make_highway_env({"reward": {"colision": -1.0}})
    with pytest.raises(ValueError):
        make_highway_env({"noise": {"accel_std": -1.0}})


def test_step_info_and_reward_sum():
    env = _env()
    _, info = env.reset(seed=0)
    assert info["features"].shape == (len(FEATURE_NAMES),) == (9,)
    for a in (1, 0, 3):
        _, r, *_, info = env.step(a)
        assert set(info["true_rewards"]) == {"speed", "distance", "lane_change", "collision",
                                             "completion"}
        assert r == pytest.approx(sum(info["true_rewards"].values()))
        assert isinstance(info["collision"], bool)
        phi = info["features"]
        assert phi.dtype == float and ((phi >= 0) & (phi <= 1)).all()


def test_picklable_and_buildable_in_a_subprocess():
    cfg = {"highway": {"vehicles_count": 3}}
    env = make_highway_env(cfg)
    clone = pickle.loads(pickle.dumps(env))
    assert isinstance(clone, TrueRewardWrapper)
    pickle.loads(pickle.dumps(functools.partial(make_highway_env, cfg)))
    here = _ego_track(env, 5, (1, 3))
    code = ("import numpy as np; from tiebreak.envs.highway import make_highway_env as m\n"
            f"e = m({cfg!r}); e.reset(seed=5); e.step(1); e.step(3)\n"
            "print(repr(e.unwrapped.vehicle.position.tolist()))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=60, check=True)
    np.testing.assert_array_equal(here[-1], np.array(eval(out.stdout)))


# ----------------------------------------------------------------------------- reward terms


def test_distance_penalty_for_a_close_vehicle_ahead(bare):
    ego = bare.unwrapped.vehicle
    assert true_reward_terms(bare, 1, False)["distance"] == 0.0  # free lane
    _place(bare, 1, 15.0)  # bumper gap 10 m
    safe = W["safe_distance"] + W["safe_time_gap"] * ego.speed
    assert true_reward_terms(bare, 1, False)["distance"] == pytest.approx(1 - 10.0 / safe)
    _, _, _, _, info = bare.step(1)
    assert info["true_rewards"]["distance"] < 0  # still too close after a step
    assert not info["collision"]


def test_vehicle_in_other_lane_is_no_distance_penalty(bare):
    _place(bare, 0, 15.0)
    assert true_reward_terms(bare, 1, False)["distance"] == 0.0


def test_lane_change_term(bare):
    _, _, _, _, info = bare.step(1)
    assert info["true_rewards"]["lane_change"] == 0.0
    _, _, _, _, info = bare.step(0)
    assert info["true_rewards"]["lane_change"] == pytest.approx(W["lane_change"])
    assert bare.unwrapped.vehicle.lane_index[2] == 0
    _, _, _, _, info = bare.step(2)
    assert info["true_rewards"]["lane_change"] == pytest.approx(W["lane_change"])


def test_crash_gives_collision_term_and_flag(bare):
    _place(bare, 1, 12.0, speed=0.0)  # stopped car right ahead
    _, r, terminated, _, info = bare.step(1)
    assert terminated and info["collision"]
    assert info["true_rewards"]["collision"] == pytest.approx(W["collision"])
    assert info["true_rewards"]["completion"] == 0.0
    assert info["features"][F["collision"]] == 1.0
    assert r == pytest.approx(sum(info["true_rewards"].values()))


def test_completion_only_at_a_collision_free_time_out():
    env = make_highway_env({"highway": {"vehicles_count": 0, "initial_lane_id": 1,
                                        "duration": 2}, "noise": NO_NOISE})
    env.reset(seed=0)
    _, _, term, trunc, info = env.step(1)
    assert not (term or trunc) and info["true_rewards"]["completion"] == 0.0
    _, _, term, trunc, info = env.step(1)
    assert trunc and not term
    assert info["true_rewards"]["completion"] == pytest.approx(W["completion"]) == 10.0
    # a crash on the last step: time-out, but no completion bonus
    env.reset(seed=0, options={"config": {"duration": 1}})
    _place(env, 1, 12.0, speed=0.0)
    _, _, term, trunc, info = env.step(1)
    assert term and trunc and info["collision"]
    assert info["true_rewards"]["completion"] == 0.0


def test_speed_term_in_unit_interval():
    env = make_highway_env({"highway": {"vehicles_count": 0}, "noise": NO_NOISE})
    env.reset(seed=0)
    ego = env.unwrapped.vehicle
    for v, want in ((15.0, 0.0), (20.0, 0.0), (25.0, 0.5), (30.0, 1.0), (35.0, 1.0)):
        ego.speed = v
        assert true_reward_terms(env, 1, False)["speed"] == pytest.approx(want)


# ----------------------------------------------------------------------------- features


def test_features_empty_road(bare):
    phi = features(bare)
    assert phi.shape == (9,) and len(set(FEATURE_NAMES)) == 9
    assert np.all(phi[:6] == 1.0)  # free road in every lane
    assert phi[F["speed"]] == 1.0 and phi[F["heading"]] == 1.0 and phi[F["collision"]] == 0.0


def test_gap_feature_monotone_in_the_gap(bare):
    v = _place(bare, 1, 25.0)  # bumper gap 20 m
    max_gap = DEFAULT_CONFIG["features"]["max_gap"]
    phi = features(bare)
    assert phi[F["gap_front_lane1"]] == pytest.approx(20.0 / max_gap) and 20.0 < max_gap
    others = [i for n, i in F.items() if n.startswith("gap") and n != "gap_front_lane1"]
    assert np.all(phi[others] == 1.0)
    vals = []
    for dx in (8.0, 15.0, 25.0, 50.0, 90.0, 200.0):
        v.position = v.lane.position(bare.unwrapped.vehicle.position[0] + dx, 0)
        vals.append(features(bare)[F["gap_front_lane1"]])
    assert np.all(np.diff(vals[:-1]) > 0) and vals[-1] == 1.0


def test_gap_features_of_all_lanes(bare):
    _place(bare, 2, -30.0)  # behind, right lane
    _place(bare, 0, 40.0)  # ahead, left lane
    phi = features(bare)
    assert phi[F["gap_rear_lane2"]] == pytest.approx(25.0 / 100.0)
    assert phi[F["gap_front_lane0"]] == pytest.approx(35.0 / 100.0)
    assert phi[F["gap_front_lane2"]] == phi[F["gap_rear_lane0"]] == 1.0
    # from the left lane, lane 2 is not adjacent but keeps its gaps
    env = make_highway_env({"highway": {"vehicles_count": 0, "initial_lane_id": 0},
                            "noise": NO_NOISE})
    env.reset(seed=0)
    _place(env, 2, -30.0, cls=IDMVehicle)
    assert features(env)[F["gap_rear_lane2"]] == pytest.approx(0.25)


def test_speed_and_heading_features(bare):
    ego = bare.unwrapped.vehicle
    p = DEFAULT_CONFIG["features"]
    lo, hi = p["speed_range"]
    for v, want in ((lo, 1.0), (hi, 1.0), (lo - p["speed_decay"] / 2, 0.5), (0.0, 0.0),
                    (hi + p["speed_decay"], 0.0)):
        ego.speed = v
        assert features(bare)[F["speed"]] == pytest.approx(want)
    ego.speed = lo
    ego.heading = p["max_heading"] / 2
    assert features(bare)[F["heading"]] == pytest.approx(0.5)
    ego.heading = -1.0
    assert features(bare)[F["heading"]] == 0.0
