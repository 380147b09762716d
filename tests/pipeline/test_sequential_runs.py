"""Sequential rollouts through the pipeline: on the grid, on a task of a user's own, with the
verdicts of the fixed-n run where both settle, fewer rollouts, and persona independence."""

import json

import pytest

from tests.conftest import run_cli
from tests.pipeline.test_fake_task import config_dir  # noqa: F401  (a fixture)
from tiebreak import pipeline
from tiebreak.api import compose
from tiebreak.errors import ConfigError

SEQ = ["risk.sequential=true", "plots=false"]


def test_grid_sequential_verdicts_settle_with_fewer_rollouts(tmp_path):
    root = f"artifacts.root={tmp_path}"
    seq = pipeline.run(compose([*SEQ, root])).summary
    fixed = pipeline.run(compose(["plots=false", root])).summary
    assert seq["bounds"]["sequential"] and seq["bounds"]["lower_ci"][0] <= seq["bounds"]["lower"]
    for name, p in seq["personas"].items():
        f = fixed["personas"][name]
        pairs = ((p, f), (p["relearned"], f["relearned"]))
        if name == "detour":  # its own optimum scores 0.20, on the threshold: only the remedy
            pairs = pairs[1:]  # settles
        for a, b in pairs:
            assert a["verdict"] == b["verdict"]  # every grid verdict off the threshold settles
            assert 50 <= a["rollouts"] <= 1000 < b["rollouts"] == 10000
            lo, hi = a["within_ci"]
            assert lo <= a["within_fraction"] <= hi
    assert seq["personas"]["bomb"]["rollouts"] == 50  # within 0: one batch settles it


def test_sequential_runs_on_a_task_of_a_users_own(tmp_path, config_dir):  # noqa: F811
    args = ["--config-dir", str(config_dir), "run", "env=coin", "personas=coin",
            "rollout.n=2000", "demos.n=40", *SEQ, "--json"]
    out = json.loads(run_cli(*args, cwd=tmp_path, check=True).stdout)
    safe, reckless = out["personas"]["safe"], out["personas"]["reckless"]
    assert safe["verdict"] == "acceptable" and safe["rollouts"] < 2000
    assert reckless["verdict"] == "partial" and reckless["rollouts"] < 2000
    assert reckless["relearned"]["verdict"] == "acceptable"
    table = run_cli(*args[:-1], cwd=tmp_path, check=True).stdout
    assert "n=" in table  # rollouts used are shown beside each interval


def test_an_unsettled_verdict_at_the_cap_is_uncertain(tmp_path, config_dir):  # noqa: F811
    cfg = compose(["env=coin", "personas=coin", "rollout.n=2000", "demos.n=40", *SEQ,
                   "risk.max_rollouts=20", "risk.batch=10", f"artifacts.root={tmp_path}"],
                  config_dir)
    res = pipeline.run(cfg).summary
    reckless = res["personas"]["reckless"]  # within about 0.38 of 0.2 / 0.8: 20 cannot say
    assert reckless["verdict"] == "uncertain" and reckless["rollouts"] == 20


def test_too_few_optimal_rollouts_say_which_verdicts_cannot_settle(tmp_path, config_dir):  # noqa: F811
    cfg = compose(["env=coin", "personas=coin", "rollout.n=40", "demos.n=20", *SEQ,
                   f"artifacts.root={tmp_path}"], config_dir)
    res = pipeline.run(cfg).summary
    lo, hi = res["bounds"]["lower_ci"]
    assert lo is None and hi is not None  # 40 rollouts: 0.95^40 > 0.0125
    assert any("partial and unacceptable verdicts cannot settle" in w for w in res["warnings"])
    # an unsettled verdict is uncertain, never a side of the threshold it cannot clear
    assert res["personas"]["reckless"]["verdict"] in ("uncertain", "acceptable")


def test_sequential_results_do_not_depend_on_the_other_personas(tmp_path):
    root = f"artifacts.root={tmp_path}"
    full = pipeline.run(compose([*SEQ, root])).summary
    alone = pipeline.run(compose([*SEQ, root, "~personas.goal_only", "~personas.bomb"])).summary
    assert alone["personas"]["detour"] == full["personas"]["detour"]


@pytest.mark.parametrize("override, message", [
    ("risk.method=exact", "risk.sequential=true needs sampled returns"),
    ("risk.batch=0", "risk.batch=0 is out of range"),
    ("risk.max_rollouts=0", "risk.max_rollouts=0 is out of range")])
def test_bad_sequential_settings_are_one_line(override, message):
    with pytest.raises(ConfigError, match=message):
        pipeline.validate(compose(["risk.sequential=true", override]))
