from tiebreak import pipeline as stages
from tiebreak.api import compose


def test_compose_and_run_in_process(tmp_path):
    cfg = compose(["scale=smoke", f"artifacts.root={tmp_path}", "plots=false",
                   "risk.percentile=10"])
    assert cfg.risk.percentile == 10.0 and cfg.demos.n == 10
    art = stages.run(cfg)
    res = art.summary
    assert res["bounds"]["percentile"] == 10.0
    assert set(res["personas"]) == {"goal_only", "bomb", "detour", "passage"}
    assert (art.path / "result.json").is_file()


def test_env_defaults_reach_the_composed_config():
    """env=highway's own defaults win over config.yaml's (a preset follows _self_), and the
    command line wins over both."""
    from tiebreak.api import compose

    hw = compose(["env=highway"])
    assert hw.rollout.n == 1000 and hw.learner.name == "planner" and hw.learner.depth == 5
    assert hw.irl.name == "deep_choice" and "crasher" in hw.personas
    assert compose(["env=highway", "scale=smoke"]).rollout.n == 12
    assert compose(["env=highway", "rollout.n=77"]).rollout.n == 77
    assert compose([]).rollout.n == 10_000
