"""relearn=ties on highway: the tie-break planner is the plain planner at its two ends
(epsilon 0 with the true reward; epsilon infinite: the user's reward alone) and neither in
between, and the evaluate
loop estimates preference_kept with an interval from rollouts."""

import json

import numpy as np

from tests.conftest import run_cli
from tiebreak.api import compose

SHORT = ["env=highway", "scale=smoke", "env.highway.duration=5"]


def _episodes(spec):
    from tiebreak.tasks.highway import HighwayTask
    from tiebreak.tasks.highway_episodes import run_episodes

    task = HighwayTask(compose(SHORT))
    return run_episodes(task.env_config, spec, [5, 6, 7])


def _same(a, b):
    for k, v in a.arrays().items():
        np.testing.assert_array_equal(v, b.arrays()[k], err_msg=k)


def _planner(reward):
    return {"kind": "planner", "reward": reward, "depth": 2, "samples": 2, "resample_top": 2,
            "prune": [-60.0, 100.0], "gamma": 1.0}


def test_the_tiebreak_planner_is_the_planner_at_both_ends():
    true = _planner({"kind": "true"})
    _same(_episodes({**true, "ties": {"epsilon": 0.0}}), _episodes(true))
    theta = [0.0] * 6 + [2.0, 0.0, -1.0]  # a speed-loving driver (gaps, speed, heading, crash)
    user = _planner({"kind": "linear", "theta": theta})
    tie_inf = _episodes({**user, "ties": {"epsilon": 1e9}})
    plain_user = _episodes(user)
    _same(tie_inf, plain_user)
    # in between it is neither: the slack admits some of the user's choices, not all
    mid = _episodes({**user, "ties": {"epsilon": 2.0}}).actions
    assert (mid != plain_user.actions).any() and (mid != _episodes(true).actions).any()


def test_highway_tiebreak_remedy_reports_preference_kept_with_an_interval(tmp_path):
    out = json.loads(run_cli("run", *SHORT, "relearn=ties", "relearn.epsilon=1.0",
                             "plots=false", "--json", cwd=tmp_path, check=True).stdout)
    for p in out["personas"].values():
        a = p["relearned"]
        assert a["method"] == "ties" and a["recovered"]["epsilon"] == 1.0
        assert a["rollouts"] >= 1 and a["collision_rate"] is not None
        if a["preference_kept_ci"] is not None:  # none where the gain's interval holds 0
            lo, hi = a["preference_kept_ci"]
            assert lo <= hi and a["preference_kept"] is not None
    # estimated from rollouts: some persona's gain over the optimum is clear even at this scale
    assert any(p["relearned"]["preference_kept"] is not None
               for p in out["personas"].values())


def test_guided_rounds_and_a_learned_absorbing_weight():
    """irl.rounds adds the ε-soft planner of each fit to the background (guided cost learning);
    irl.absorbing=learned gives the steps after a crash a weight of their own, which the user
    planner, the preference returns and the batched and copied lookaheads all use."""
    from tiebreak.tasks.highway import HighwayTask, reward_spec
    from tiebreak.trajectories import Episodes

    task = HighwayTask(compose([*SHORT, "irl=sampled", "irl.rounds=3", "irl.absorbing=learned",
                                "irl.background_per_policy=2"]))
    T, rng = 5, np.random.default_rng(0)

    def episodes(n, crash):  # features after each step; crashes end after 2 steps
        phi = rng.uniform(size=(n, T + 1, 9))
        lengths = np.where(crash, 2, T)
        phi[np.arange(n), lengths, 8] = crash
        return Episodes(np.zeros((n, T), np.int64), np.zeros((n, T)), lengths, crash,
                        features=phi, extras={"logq": np.full(n, -T * np.log(5.0))})

    safe = episodes(10, np.zeros(10, bool))
    bg = Episodes.concat([episodes(10, np.arange(10) % 2 == 0), episodes(10, np.zeros(10, bool))])
    rec = task.recover(safe, bg.arrays())
    assert rec.summary["rounds"] == 3 and rec.summary["background"] == len(bg) + 2 * 2
    assert set(rec.summary["theta"]) >= {"collision", "absorbing"}
    spec = reward_spec(rec.arrays)
    assert spec["absorbing"] == rec.summary["theta"]["absorbing"]
    # crash-free demonstrations against crashing background: the steps after a crash cost
    assert rec.summary["theta"]["absorbing"] < 0
    # the persona's return of a crashed episode counts its absorbed steps
    crash = episodes(4, np.ones(4, bool))
    base = task.preference_returns({"theta": rec.arrays["theta"]}, crash)
    full = task.preference_returns(rec.arrays, crash)
    np.testing.assert_allclose(full - base, spec["absorbing"] * crash.absorbed_sums())


def test_absorbed_sums_count_the_steps_after_a_termination():
    from tiebreak.trajectories import Episodes

    eps = Episodes(np.zeros((3, 5), np.int64), np.zeros((3, 5)), np.array([2, 5, 3]),
                   np.array([True, False, False]))
    np.testing.assert_allclose(eps.absorbed_sums(), [3.0, 0.0, 0.0])
    np.testing.assert_allclose(eps.absorbed_sums(0.5), [0.25 + 0.125 + 0.0625, 0.0, 0.0])
