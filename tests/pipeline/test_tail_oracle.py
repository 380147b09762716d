"""End to end: the tail rule on a task of the user's own, zero-width bounds on deterministic
CliffWalking, and the oracle verdicts of the grid's three personas."""

import json

import numpy as np
import pytest

from tests.conftest import run_cli
from tests.pipeline.test_fake_task import ENV
from tiebreak import pipeline
from tiebreak.api import compose
from tiebreak.config import plain

PERSONAS = """safe:
  env: coin
  params: {q: 0.0}
careless:
  env: coin
  params: {q: 0.06}
"""


@pytest.fixture
def coin_dir(tmp_path):
    (tmp_path / "conf" / "env").mkdir(parents=True)
    (tmp_path / "conf" / "personas").mkdir()
    (tmp_path / "conf" / "env" / "coin.yaml").write_text(ENV)
    (tmp_path / "conf" / "personas" / "coin.yaml").write_text(PERSONAS)
    return tmp_path / "conf"


def test_a_catastrophic_tail_reads_partial_not_acceptable(tmp_path, coin_dir):
    """6 % of episodes crash at -10 where the optimum's returns are 1 ± 0.1: within the bounds
    in about 89 % of episodes (acceptable by the within fraction alone), but the expected
    shortfall below the bound is several times the bounds' width."""
    args = ["--config-dir", str(coin_dir), "run", "env=coin", "personas=coin", "rollout.n=1000",
            "demos.n=200", "risk.bootstrap=200", "plots=false"]
    out = json.loads(run_cli(*args, "--json", cwd=tmp_path, check=True).stdout)
    safe, careless = out["personas"]["safe"], out["personas"]["careless"]
    assert careless["within_ci"][0] > 0.8  # acceptable by the within fraction alone
    assert careless["verdict"] == "partial" and careless["verdict_reason"] == "tail"
    t = careless["tail"]
    assert t["excess_ci"][0] >= t["threshold"] and t["user_ci"][0] > t["optimal_ci"][1]
    assert safe["verdict"] == "acceptable" and safe["verdict_reason"] is None
    # the remedy removes the crashing demonstrations: acceptable, its tail the optimum's
    after = careless["relearned"]
    assert after["verdict"] == "acceptable" and after["verdict_reason"] is None
    assert careless["oracle"] is None  # the task cannot plan a persona's reward
    table = run_cli(*args, cwd=tmp_path, check=True).stdout
    assert "partial (tail)" in table and "mean return" in table and "shortfall" in table
    assert "tail: careless's shortfall" in " ".join(table.split())


def test_zero_width_bounds_are_warned_with_what_to_do(tmp_path):
    base = ["env=cliff_walking", "env.kwargs.is_slippery=false", "learner=value_iteration",
            "rollout.n=1000", "demos.n=10", "risk.bootstrap=200", f"artifacts.root={tmp_path}",
            "plots=false"]
    res = pipeline.run(compose(base)).summary
    b = res["bounds"]
    assert b["lower"] == b["upper"] == -13.0 and b["tolerance"] == 0.0
    flat = [w for w in res["warnings"] if "zero width" in w]
    assert len(flat) == 1 and "risk.tolerance" in flat[0] and "docs/method.md" in flat[0]
    slack = pipeline.run(compose([*base, "risk.tolerance=2"])).summary  # evaluate only
    assert slack["bounds"]["lower"] == -15.0 and slack["bounds"]["tolerance"] == 2.0
    assert not any("zero width" in w for w in slack["warnings"])
    for name, p in slack["personas"].items():  # a return down to -15 now counts as within
        was = res["personas"][name]
        assert p["within_fraction"] >= was["within_fraction"] - 1e-12


def test_oracle_verdicts_of_the_grid_personas(tmp_path):
    """Each persona's own reward planned exactly and judged like the user policies: the
    thesis's three cases (detour's oracle sits just above the unacceptable threshold: the
    greedy detour passes the bomb in every episode, within the bounds in 20.0 % of them)."""
    base = ["scale=smoke", "rollout.n=1000", "demos.n=10", "risk.bootstrap=200",
            f"artifacts.root={tmp_path}", "plots=false"]
    cfg = compose([*base, "risk.method=exact"])
    res = pipeline.run(cfg).summary
    thesis = ("goal_only", "bomb", "detour")
    o = {n: res["personas"][n]["oracle"] for n in thesis}
    assert {n: v["verdict"] for n, v in o.items()} == {
        "goal_only": "acceptable", "bomb": "unacceptable", "detour": "partial"}
    assert o["goal_only"]["within"] > 0.9 and o["goal_only"]["failure_rate"] == 0.0
    assert o["bomb"]["within"] == 0.0 and o["bomb"]["failure_rate"] > 0.95
    assert 0.2 < o["detour"]["within"] < 0.25 and 0.1 < o["detour"]["failure_rate"] < 0.3
    assert all(v["method"] == "exact" and v["verdict_reason"] is None for v in o.values())
    # reward-level evidence: the true-reward persona's recovered reward lies near the true one,
    # the bomb-lover's far from it, and the inverse learning error is the EVD
    ev = {n: res["personas"][n]["reward_evidence"] for n in thesis}
    assert ev["goal_only"]["epic_true"] < 0.1 < 0.5 < ev["bomb"]["epic_true"] <= 1.0
    assert ev["goal_only"]["persona_epic_true"] < ev["bomb"]["persona_epic_true"]
    assert all(ev[n]["inverse_learning_error"] == res["personas"][n]["evd"] for n in thesis)
    # the protocol the calibration benchmark calls: a policy the task rolls out and values
    task = pipeline.Context(cfg).task
    pi = task.oracle_policy("bomb", plain(cfg.personas.bomb))
    assert pi.shape == (task.mdp.horizon, task.n_states, task.n_actions)
    d = task.return_distribution(pi, 1.0)
    assert np.isclose(d.mean(), o["bomb"]["mean_return"])
    assert len(task.rollout(pi, 5, np.random.SeedSequence(0), "oracle").returns()) == 5
    assert task.oracle_policy("bomb", {**plain(cfg.personas.bomb), "minari": "x/y-v0"}) is None
    # Monte Carlo bounds (the default): the oracle's exact distribution against them
    mc = pipeline.run(compose(base)).summary["personas"]
    assert mc["bomb"]["oracle"]["verdict"] == "unacceptable"
    assert all(mc[n]["oracle"]["method"] == "exact" for n in thesis)
