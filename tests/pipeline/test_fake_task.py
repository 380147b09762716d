"""The whole pipeline on a task without any env, plugged in by ``env.kind=module:Class`` and a
user's ``--config-dir``: stages, keys, the evaluate loop, plots and the CLI table are generic."""

import json

import pytest

from tests.conftest import run_cli
from tiebreak import pipeline
from tiebreak.api import compose

ENV = """# @package _global_
env:
  name: coin
  kind: tests.pipeline.coin:CoinTask
"""
PERSONAS = """safe:
  env: coin
  params: {q: 0.0}
reckless:
  env: coin
  params: {q: 0.6}
"""


@pytest.fixture
def config_dir(tmp_path):
    (tmp_path / "conf" / "env").mkdir(parents=True)
    (tmp_path / "conf" / "personas").mkdir()
    (tmp_path / "conf" / "env" / "coin.yaml").write_text(ENV)
    (tmp_path / "conf" / "personas" / "coin.yaml").write_text(PERSONAS)
    return tmp_path / "conf"


def test_pipeline_runs_on_a_task_without_env(tmp_path, config_dir):
    cfg = compose(["env=coin", "personas=coin", f"artifacts.root={tmp_path / 'out'}",
                   "rollout.n=2000", "demos.n=40", "risk.bootstrap=200"], config_dir)
    res = pipeline.run(cfg).summary
    b = res["bounds"]
    assert b["lower"] == pytest.approx(1.0 - 0.1 * 1.645, abs=0.03)  # 5th pct of 1 + N(0, .1)
    assert res["measures"] == {"crash_rate": "crashes"}
    safe, reckless = res["personas"]["safe"], res["personas"]["reckless"]
    assert safe["verdict"] == "acceptable" and safe["crash_rate"] == 0.0
    assert reckless["verdict"] in ("partial", "unacceptable")
    assert reckless["within_fraction"] == pytest.approx(0.4 * 0.95, abs=0.05)
    # the remedy: crashing demonstrations are outside the bounds; the rest re-learn q = 0
    after = reckless["relearned"]
    assert after["kept_demos"] < 40 and after["crash_rate"] == 0.0
    assert after["verdict"] == "acceptable"
    assert reckless["evd"] == pytest.approx(0.6 * 11, abs=0.6)
    assert res["value_method"] == "monte_carlo" and res["warnings"] == []
    ev = pipeline.Context(cfg).require("evaluate")
    saved = ev.arrays("persona_reckless")
    crashed = saved["true_returns"] < 0
    assert crashed.any() and not saved["kept"][crashed].any()  # every crash is removed
    figures = pipeline.Context(cfg).require("plots")
    assert (figures.path / "returns_reckless.png").stat().st_size > 1000


def test_cli_table_uses_the_tasks_measures(tmp_path, config_dir):
    args = ["--config-dir", str(config_dir), "run", "env=coin", "personas=coin",
            "rollout.n=500", "demos.n=20", "plots=false"]
    table = run_cli(*args, cwd=tmp_path, check=True).stdout
    assert "crashes" in table and "reckless" in table
    out = json.loads(run_cli(*args, "--json", cwd=tmp_path, check=True).stdout)
    assert list(out["personas"]) == ["safe", "reckless"]  # config order, also when reused


def test_a_failing_multirun_job_keeps_the_others_results(tmp_path, config_dir):
    args = ["--config-dir", str(config_dir), "run", "-m", "env=coin", "personas=coin",
            "rollout.n=300", "demos.n=20,13", "plots=false", "--json"]
    proc = run_cli(*args, cwd=tmp_path)
    assert proc.returncode == 1
    jobs = json.loads(proc.stdout)
    assert len(jobs) == 2 and "personas" in jobs[0]
    assert "unlucky number of demonstrations" in jobs[1]["error"]
    assert proc.stderr.strip().splitlines()[-1].startswith("error: internal error: unlucky")


def test_unknown_task_kind_is_one_line(tmp_path):
    proc = run_cli("run", "env.kind=nope", cwd=tmp_path)
    assert proc.returncode == 2 and "env.kind=nope is unknown" in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1
    proc = run_cli("run", "env.kind=tests.pipeline.coin:Missing", cwd=tmp_path)
    assert proc.returncode == 2 and "cannot import the task" in proc.stderr
