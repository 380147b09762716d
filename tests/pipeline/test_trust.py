"""Nothing stops unconverged in silence; say which side of the bounds a return falls."""

import json

import numpy as np
import pytest

from tests.conftest import run_cli
from tiebreak import pipeline
from tiebreak.api import compose


def test_qlearning_trains_until_its_gap_is_within_tolerance(tmp_path):
    cfg = compose(["scale=smoke", f"artifacts.root={tmp_path}", "plots=false",
                   "learner=qlearning"])
    s = pipeline.STAGES["train-optimal"](cfg).summary
    assert s["value_gap"] <= 0.05 and s["episodes"] % 500 == 0 and s["episodes"] <= 1500
    assert s["episodes"] < s["max_episodes"]  # it stopped as soon as the check passed


def test_an_unconverged_learner_stops_the_run_or_warns_when_allowed(tmp_path):
    args = ["run", "env=cliff_walking", "learner=qlearning", "learner.episodes=1000",
            "rollout.n=500", "plots=false"]
    proc = run_cli(*args, cwd=tmp_path)
    assert proc.returncode == 1
    line = proc.stderr.strip().splitlines()[-1]
    assert "below value iteration after 1000 episodes" in line and "allow_gap" in line
    assert not (tmp_path / "outputs" / "demos").exists()  # nothing after the train stage
    out = json.loads(run_cli(*args, "learner.allow_gap=true", "--json", cwd=tmp_path,
                             check=True).stdout)
    assert out["optimal"]["value_gap"] > 0.05
    assert any("Q-learning stopped" in w for w in out["warnings"])
    table = run_cli(*args, "learner.allow_gap=true", cwd=tmp_path, check=True)
    assert "warning: Q-learning stopped" in table.stderr


def test_bounds_from_few_rollouts_and_unconverged_irl_are_warned(tmp_path):
    out = json.loads(run_cli("run", "scale=smoke", "rollout.n=20", "irl.tolerance=1e-6",
                             "irl.iterations=2", "plots=false", "--json", cwd=tmp_path,
                             check=True).stdout)
    w = " ".join(out["warnings"])
    assert "rests on 20 optimal rollouts" in w
    assert "goal_only: IRL stopped unconverged after 2 iterations" in w
    irl = json.loads(run_cli("irl", "scale=smoke", "irl.tolerance=1e-6", "irl.iterations=2",
                             "--json", cwd=tmp_path, check=True).stdout)
    assert irl["summary"]["detour"]["iterations"] == 2


def test_irl_stops_when_its_gradient_is_small(tmp_path):
    cfg = compose(["scale=smoke", f"artifacts.root={tmp_path}", "irl.l2=0.05",
                   "irl.tolerance=0.001", "irl.iterations=5000"])
    pipeline.STAGES["record-demos"](cfg)
    s = pipeline.STAGES["irl"](cfg).summary
    for name in ("goal_only", "bomb", "detour"):
        assert s[name]["iterations"] < 5000 and s[name]["final_grad_norm"] <= 0.001
        assert "warning" not in s[name]


def test_which_side_of_the_bounds(tmp_path):
    base = ["scale=smoke", f"artifacts.root={tmp_path}", "plots=false", "+experiment=thesis"]
    res = pipeline.run(compose(base)).summary
    for entry in [res["optimal"], *res["personas"].values()]:
        total = entry["within_fraction"] + entry["below_fraction"] + entry["above_fraction"]
        assert np.isclose(total, 1.0)
    bomb = res["personas"]["bomb"]
    assert bomb["below_fraction"] == 1.0 and bomb["demos"]["below_fraction"] == 1.0
    one_sided = pipeline.run(compose([*base, "risk.upper=none"])).summary
    assert one_sided["bounds"]["upper"] is None and one_sided["bounds"]["upper_rule"] == "none"
    for name, p in one_sided["personas"].items():
        assert p["above_fraction"] == 0.0
        assert p["within_fraction"] >= res["personas"][name]["within_fraction"] - 1e-12
    exact = pipeline.run(compose([*base, "risk.method=exact"])).summary["personas"]["detour"]
    assert np.isclose(exact["within_fraction"] + exact["below_fraction"]
                      + exact["above_fraction"], 1.0)


def _entry(fail: float, within: float, d_fail: float, d_within: float, n: int = 20,
           rollouts: int = 2000) -> dict:
    return {"failure_rate": fail, "within_fraction": within, "within_ci": None,
            "rollouts": rollouts, "mean_return": 1.0,
            "demos": {"n": n, "failure_rate": d_fail, "within_fraction": d_within,
                      "mean_return": 1.0, "mean_return_ci": [0.5, 1.5]}}


@pytest.mark.parametrize("entry, far, says", [
    # the termination bias: demonstrations that never fail, a user policy that always does
    (_entry(1.0, 0.0, 0.0, 0.9), "riskier", "failing in 100% of its episodes against 0%"),
    # a user policy within the bounds far less often than its demonstrations
    (_entry(0.0, 0.0, 0.0, 0.6), "riskier", "within the bounds in 0% of its episodes"),
    # a weakened preference: demonstrations mostly outside, a user policy mostly inside
    (_entry(0.0, 0.95, 0.0, 0.3), "safer", "within the bounds in 95% of its episodes"),
    # aggressive on highway (issue seed 12): 3 of 20 demonstrations crash, the planner 79 %
    (_entry(0.79, 0.2, 0.15, 0.6), "riskier", "failing in 79%"),
    # failing demonstrations carried into the user policy: consistent, nothing to say
    (_entry(1.0, 0.0, 1.0, 0.0), None, None),
    (_entry(0.1, 0.9, 0.0, 0.9), None, None),  # within both intervals
    (_entry(0.0, 0.9, 0.0, 0.75), None, None),  # 15/20: [0.51, 0.91] holds 0.9
    (_entry(0.0, None, 0.0, None), None, None),
])
def test_a_user_policy_far_from_its_demonstrations_is_told_apart(entry, far, says):
    """Both directions, on the intervals: the demonstrations' Clopper-Pearson interval against
    the user policy's, for the within fraction and the failure rate."""
    from tiebreak.pipeline.evaluate import fidelity, fidelity_warning

    fid = fidelity(entry, "failure_rate", 0.95)
    assert fid["far"] == far
    w = fidelity_warning("p", fid)
    if says is None:
        assert w is None
    else:
        assert w.startswith(f"p: its user policy is {far} than its demonstrations") and says in w
        assert "does not act as the persona did" in w
    # a safer gap that the fitted model reproduces is demonstrator noise: recorded, not warned
    if far == "safer":
        explained = {"within_fraction": None, "failure": None, "explains": True}
        quiet = fidelity(entry, "failure_rate", 0.95, model=explained)
        assert quiet["far"] == "safer" and quiet["noise"] and fidelity_warning("p", quiet) is None
        apart = fidelity(entry, "failure_rate", 0.95, model={**explained, "explains": False})
        assert "does not reproduce them as noise either" in fidelity_warning("p", apart)
    if fid["within_fraction"] is not None:
        lo, hi = fid["within_fraction"]["demos_ci"]
        assert lo <= entry["demos"]["within_fraction"] <= hi


def test_fidelity_intervals_are_clopper_pearson():
    from tiebreak.evaluation.stats import clopper_pearson

    assert clopper_pearson(0, 20) == (0.0, pytest.approx(0.1684, abs=1e-4))
    lo, hi = clopper_pearson(15, 20)
    assert lo == pytest.approx(0.5090, abs=1e-4) and hi == pytest.approx(0.9134, abs=1e-4)
    assert clopper_pearson(20, 20)[1] == 1.0
