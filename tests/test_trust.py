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


@pytest.mark.parametrize("entry, says", [
    ({"failure_rate": 1.0, "within_fraction": 0.0,
      "demos": {"failure_rate": 0.0, "within_fraction": 0.9}}, "fails in 100% of its episodes"),
    ({"failure_rate": 0.0, "within_fraction": 0.0,
      "demos": {"failure_rate": 0.0, "within_fraction": 0.6}}, "within the bounds in 0% of"),
    ({"failure_rate": 1.0, "within_fraction": 0.0,  # demonstrations that fail: a preference
      "demos": {"failure_rate": 0.4, "within_fraction": 0.2}}, None),
    ({"failure_rate": 0.0, "within_fraction": 0.2,  # demonstrations mostly outside already
      "demos": {"failure_rate": 0.0, "within_fraction": 0.35}}, None),
    ({"failure_rate": 0.1, "within_fraction": 0.9,
      "demos": {"failure_rate": 0.0, "within_fraction": 0.9}}, None),
    ({"failure_rate": 1.0, "within_fraction": 0.0,  # failing demonstrations, within 65 %
      "demos": {"failure_rate": 0.3, "within_fraction": 0.65}}, None),
    ({"failure_rate": 0.0, "within_fraction": None,
      "demos": {"failure_rate": 0.0, "within_fraction": None}}, None),
])
def test_a_user_policy_far_from_its_demonstrations_is_warned_about(entry, says):
    from tiebreak.pipeline.evaluate import fidelity_warning

    w = fidelity_warning("p", entry, "failure_rate")
    assert (w is None) if says is None else (w.startswith("p: its user policy") and says in w)
    if says is None and entry["demos"]["failure_rate"] <= 0.05:  # (no failure measure: the
        assert fidelity_warning("p", entry, None) is None  # within fractions alone)
