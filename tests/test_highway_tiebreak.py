"""relearn=tiebreak on highway: the tie-break planner is the plain planner at its two ends
(epsilon 0 with the true reward; epsilon infinite: the user's reward alone), and the evaluate
loop estimates preference_kept with an interval from rollouts."""

import json

import numpy as np

from tests.conftest import run_cli
from tiebreak.api import compose

SHORT = ["env=highway", "scale=smoke", "env.highway.duration=5"]


def _episodes(spec):
    from tiebreak.tasks.highway import HighwayTask
    from tiebreak.tasks.highway_runner import run_episodes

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
    _same(_episodes({**true, "tiebreak": {"epsilon": 0.0}}), _episodes(true))
    theta = [0.0] * 6 + [2.0, 0.0, -1.0]  # a speed-loving driver (gaps, speed, heading, crash)
    user = _planner({"kind": "linear", "theta": theta})
    tie_inf = _episodes({**user, "tiebreak": {"epsilon": 1e9}})
    _same(tie_inf, _episodes(user))


def test_highway_tiebreak_remedy_reports_preference_kept_with_an_interval(tmp_path):
    out = json.loads(run_cli("run", *SHORT, "relearn=tiebreak", "relearn.epsilon=1.0",
                             "plots=false", "--json", cwd=tmp_path, check=True).stdout)
    for p in out["personas"].values():
        a = p["after_filter"]
        assert a["method"] == "tiebreak" and a["recovered"]["epsilon"] == 1.0
        assert a["rollouts"] >= 1 and a["collision_rate"] is not None
        if a["preference_kept_ci"] is not None:  # none where the gain's interval holds 0
            lo, hi = a["preference_kept_ci"]
            assert lo <= hi and a["preference_kept"] is not None
    # estimated from rollouts: some persona's gain over the optimum is clear even at this scale
    assert any(p["after_filter"]["preference_kept"] is not None
               for p in out["personas"].values())
