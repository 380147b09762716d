"""A user's own tabular env plugs in through env.kind=factory and a --config-dir."""

import json

from tests.conftest import run_cli

ENV = """# @package _global_
env: {name: chain, kind: factory, factory: "tests.tasks.chain_env:make", horizon: 12,
      features: state}
"""
PERSONAS = """patient:
  env: chain
  rationality: 10.0
reckless:
  env: chain
  rationality: 10.0
  preferences:
    - {cells: [trap], value: 10.0}
"""


def test_factory_env_runs_end_to_end(tmp_path):
    conf = tmp_path / "conf"
    (conf / "env").mkdir(parents=True)
    (conf / "personas").mkdir()
    (conf / "env" / "chain.yaml").write_text(ENV)
    (conf / "personas" / "chain.yaml").write_text(PERSONAS)
    args = ["--config-dir", str(conf), "run", "env=chain", "personas=chain",
            "learner=value_iteration", "rollout.n=3000", "--json"]
    out = json.loads(run_cli(*args, cwd=tmp_path, check=True).stdout)
    p = out["personas"]
    assert p["patient"]["verdict"] == "acceptable"
    assert p["reckless"]["verdict"] == "unacceptable"
    assert p["reckless"]["failure_rate"] > 0.5 and out["optimal"]["failure_rate"] < 0.05
    assert out["value_method"] == "exact"
    bad = run_cli(*args[:-1], "personas.reckless.preferences.0.cells=[moon]", cwd=tmp_path)
    assert bad.returncode == 2 and "no state 'moon'" in bad.stderr
