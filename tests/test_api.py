from tiebreak import stages
from tiebreak.api import compose


def test_compose_and_run_in_process(tmp_path):
    cfg = compose(["scale=smoke", f"artifacts.root={tmp_path}", "plots=false",
                   "risk.percentile=10"])
    assert cfg.risk.percentile == 10.0 and cfg.demos.n == 10
    art = stages.run(cfg)
    res = art.summary
    assert res["bounds"]["percentile"] == 10.0
    assert set(res["personas"]) == {"goal_only", "bomb", "detour"}
    assert (art.path / "result.json").is_file()
