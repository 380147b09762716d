"""The compiled lookahead (tiebreak.envs.lookahead_kernel) against the planner's deep copies of the env
(highway-env's classes with tiebreak's highway_fastpaths code paths): same seeds, same returns."""

from __future__ import annotations

import numpy as np
import pytest

from tiebreak.envs import lookahead_kernel
from tiebreak.envs.highway import (
    REWARD_TERMS,
    features,
    features_batch,
    make_highway_env,
    raw_observables,
    true_reward_terms,
    true_terms_batch,
)
from tiebreak.learners.planner import LookaheadPlanner, TieBreakPlanner
from tiebreak.tasks.highway_episodes import reward_fn

PY = {"highway": {"compiled_sim": False}}  # env steps in highway-env's own loop (the reference)
KW = {"depth": 5, "samples": 2, "resample_top": 2, "prune": (-60.0, 100.0)}
THETA = [0.5, -0.2, 0.3, 0.1, -0.4, 0.2, 1.0, 0.5, -5.0]


def _rewards():
    rng = np.random.default_rng(0)
    net = {"w0": rng.normal(size=(4, 9)), "b0": rng.normal(size=4),
           "w1": rng.normal(size=(1, 4)), "b1": rng.normal(size=1)}
    return {"true": reward_fn({"kind": "true"}, {}),
            "linear": reward_fn({"kind": "linear", "theta": THETA}, {}),
            "absorbing": reward_fn({"kind": "linear", "theta": THETA, "absorbing": -2.0}, {}),
            "network": reward_fn({"kind": "network",
                                  "weights": {k: v.tolist() for k, v in net.items()}}, {}),
            "raw_network": reward_fn({"kind": "network", "inputs": "raw", "true": 0.5,
                                      "lane_change": -0.3, "weights": {
                                          **{k: v.tolist() for k, v in net.items()},
                                          "w0": rng.normal(size=(4, 11)).tolist()}}, {}),
            "kinematics_network": reward_fn({"kind": "network", "inputs": "kinematics",
                                             "true": 0.5, "weights": {
                                                 **{k: v.tolist() for k, v in net.items()},
                                                 "w0": rng.normal(size=(4, 23)).tolist()}}, {})}


def _states(env, seeds, steps, rng):
    """Env states along seeded episodes driven by random meta-actions (lane and speed
    changes exercise MOBIL's and the controller's branches)."""
    for seed in seeds:
        env.reset(seed=seed)
        for _t in range(steps):
            yield env
            _, _, term, trunc, _ = env.step(int(rng.integers(5)))
            if term or trunc:
                break


def test_a_block_of_normals_is_the_stream_drawn_two_at_a_time():
    a = np.random.default_rng(123).normal(size=40)
    g = np.random.default_rng(123)
    b = np.concatenate([g.normal(size=2) for _ in range(20)])
    assert np.array_equal(a, b)


DENSE = {"highway": {"vehicles_count": 40, "vehicles_density": 2.5, "compiled_sim": False}}
SPARSE = {"highway": {"vehicles_count": 3, "lanes_count": 2, "compiled_sim": False}}


@pytest.mark.parametrize(("kind", "cfg"), [("true", PY), ("linear", PY), ("network", PY),
                                           ("raw_network", PY), ("kinematics_network", DENSE),
                                           ("kinematics_network", SPARSE), ("absorbing", DENSE),
                                           ("true", DENSE)])
def test_batched_lookahead_scores_equal_the_deep_copies(kind, cfg):
    fn = _rewards()[kind]
    env = make_highway_env(cfg)
    rng = np.random.default_rng(2)
    n = 0
    for e in _states(env, [0, 11, 12, 13, 14], 8, rng):
        if n == 12:
            break
        a = LookaheadPlanner(fn, batched=False, seed=n, leaf_bonus=10.0, **KW)
        b = LookaheadPlanner(fn, batched=True, seed=n, leaf_bonus=10.0, **KW)
        assert lookahead_kernel.extract(e, KW["prune"], KW["depth"]) is not None
        sa, sb = a.scores(e), b.scores(e)
        assert np.array_equal(np.isfinite(sa), np.isfinite(sb))
        assert np.allclose(sa[np.isfinite(sa)], sb[np.isfinite(sb)], rtol=0, atol=1e-9)
        n += 1
    assert n >= 10


def test_tiebreak_planner_pair_scores_equal_the_deep_copies():
    fns = _rewards()
    env = make_highway_env(DENSE)
    rng = np.random.default_rng(3)
    for i, e in enumerate(_states(env, [5, 6], 5, rng)):
        assert lookahead_kernel.extract(e, KW["prune"], KW["depth"]) is not None
        a = TieBreakPlanner(fns["true"], fns["absorbing"], 1.0, true_bonus=10.0, batched=False,
                            seed=i, **KW)
        b = TieBreakPlanner(fns["true"], fns["absorbing"], 1.0, true_bonus=10.0, batched=True,
                            seed=i, **KW)
        for x, y in zip(a.pair_scores(e)[:2], b.pair_scores(e)[:2], strict=True):
            assert np.allclose(x, y, rtol=0, atol=1e-9)


def test_crashing_copies_equal_the_deep_copies():
    """Dense traffic and hard lane changes: copies crash, and the crash, its impact and what
    follows match the deep copies."""
    import copy

    env = make_highway_env({"highway": {"vehicles_count": 40, "vehicles_density": 2.5,
                                        "compiled_sim": False}})
    rng = np.random.default_rng(4)
    crashed = 0
    for e in _states(env, [1, 2, 3], 6, rng):
        state = lookahead_kernel.extract(e, (-60.0, 100.0), 5)
        first = np.array([0, 2, 3, 4, 1])
        seeds = rng.integers(2**63, size=len(first))
        m = lookahead_kernel.draws_per_copy(state, 6)
        noise = np.stack([np.random.default_rng(s).normal(size=m) for s in seeds])
        raw, done = lookahead_kernel.simulate(state, first, 3, 6, noise)  # FASTER after the first
        for c, a in enumerate(first):
            base = e.unwrapped
            vehicles = base.road.vehicles
            x = base.vehicle.position[0]
            base.road.vehicles = [v for v in vehicles
                                  if v is base.vehicle or -60 <= v.position[0] - x <= 100]
            try:
                sim = copy.deepcopy(base)
            finally:
                base.road.vehicles = vehicles
            sim.road.np_random = np.random.default_rng(seeds[c])
            act = int(a)
            for d in range(6):
                sim.time += 1
                sim._simulate(act)
                terms = true_reward_terms(sim, act, False)
                assert np.allclose(true_terms_batch(raw[c, d], np.array(act)),
                                   [terms[k] for k in REWARD_TERMS], atol=1e-9)
                assert np.allclose(features_batch(raw[c, d]), features(sim), atol=1e-9)
                assert np.allclose(raw[c, d], raw_observables(sim), atol=1e-9, equal_nan=True)
                act = 3
                if sim.vehicle.crashed:
                    break
            assert done[c] == d + 1
            crashed += int(sim.vehicle.crashed)
    assert crashed >= 3


@pytest.mark.parametrize("highway", [{}, {"lanes_count": 2, "vehicles_count": 3},
                                     {"vehicles_count": 40, "vehicles_density": 2.5}])
def test_the_kinematics_columns_are_highway_envs_observation(highway):
    """The raw observables' ``Kinematics`` columns (which the kernel matches to 1e-9 in the
    test above) are what highway-env's own pandas ``KinematicObservation`` returns on its
    default settings: sparse roads (padding rows), two lanes (the y range), dense traffic."""
    from highway_env.envs.common.observation import KinematicObservation

    env = make_highway_env({"highway": {**highway, "compiled_sim": False}})
    k = lookahead_kernel
    seen = 0
    for e in _states(env, [0, 3], 10, np.random.default_rng(5)):
        want = KinematicObservation(e.unwrapped).observe()  # float32
        got = raw_observables(e)[k.R_KIN:].reshape(k.KIN_VEHICLES, len(k.KIN_FEATURES))
        assert np.allclose(got, want, rtol=0, atol=1e-6)
        seen += int(want[:, 0].sum() < k.KIN_VEHICLES)
    assert highway.get("vehicles_count", 50) > 10 or seen  # the sparse road pads rows


def test_what_the_kernel_does_not_model_falls_back_to_copies():
    env = make_highway_env({"highway": {"fast_sim": False}})
    env.reset(seed=0)
    assert lookahead_kernel.extract(env, (-60.0, 100.0), 5) is None
    planner = LookaheadPlanner(_rewards()["true"], seed=0, **KW)
    assert np.isfinite(planner.scores(env)).any()
    # a reward without a batch form is scored on copies too
    plain = LookaheadPlanner(lambda env, a: 1.0, seed=0, **KW)
    fast = make_highway_env({})
    fast.reset(seed=0)
    assert np.isfinite(plain.scores(fast)).any()
    assert not hasattr(plain.reward_fn, "batch")


def _vehicle_state(env):
    return [(v.position.tolist(), float(v.heading), float(v.speed), float(v.target_speed),
             v.lane_index, v.target_lane_index, bool(v.crashed),
             None if v.impact is None else v.impact.tolist(), float(getattr(v, "timer", 0.0)),
             float(v.action["steering"]), float(v.action["acceleration"]),
             getattr(v, "speed_index", None)) for v in env.unwrapped.road.vehicles]


@pytest.mark.parametrize("density", [1.0, 2.5])
def test_compiled_env_steps_equal_highway_envs_loop(density, monkeypatch):
    """Whole episodes (random meta-actions, crashes in dense traffic): every vehicle's state,
    the observation, reward, info and the road's generator agree after every step."""
    hw = {"vehicles_count": 30, "vehicles_density": density}
    ref = make_highway_env({"highway": {**hw, "compiled_sim": False}})
    fast = make_highway_env({"highway": hw})
    rng = np.random.default_rng(5)
    crashes, compiled, steps = 0, [0, 0], 0
    advance = lookahead_kernel.advance

    def counted(env, action):
        done = advance(env, action)
        compiled[int(done)] += 1
        return done

    monkeypatch.setattr(lookahead_kernel, "advance", counted)
    for seed in range(4):
        oa, _ = ref.reset(seed=seed)
        ob, _ = fast.reset(seed=seed)
        for _t in range(30):
            a = int(rng.integers(5))
            oa, ra, ta, ua, ia = ref.step(a)
            ob, rb, tb, ub, ib = fast.step(a)
            steps += 1
            for va, vb in zip(_vehicle_state(ref), _vehicle_state(fast), strict=True):
                assert va[4:8] == vb[4:8] and va[11] == vb[11]
                np.testing.assert_allclose(np.array(va[0] + list(va[1:4]) + list(va[8:11])),
                                           np.array(vb[0] + list(vb[1:4]) + list(vb[8:11])),
                                           rtol=0, atol=1e-9)
            np.testing.assert_allclose(oa, ob, rtol=0, atol=1e-6)
            assert ra == pytest.approx(rb, abs=1e-9) and (ta, ua) == (tb, ub)
            assert ia["true_rewards"] == pytest.approx(ib["true_rewards"], abs=1e-9)
            assert (ref.unwrapped.road.np_random.bit_generator.state
                    == fast.unwrapped.road.np_random.bit_generator.state)
            assert ref.unwrapped.steps == fast.unwrapped.steps
            if ta or ua:
                crashes += int(ta)
                break
    if density > 2:
        assert crashes >= 1
    assert compiled == [0, steps]  # every step of the fast env was compiled
    # an action highway-env does not know is its own code's error
    fast.reset(seed=0)
    with pytest.raises(KeyError):
        fast.step(7)
