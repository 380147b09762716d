"""The method's defaults are resolved from the task (tiebreak/pipeline/defaults.py), never from
an env file, and a user's own task gets the same ones."""

from pathlib import Path

import pytest
import yaml
from omegaconf import OmegaConf

from tests.conftest import run_cli
from tiebreak.api import compose

CONF = Path(__file__).resolve().parents[2] / "conf"


@pytest.mark.parametrize("env", ["grid", "two_routes", "generated", "cliff_walking",
                                 "frozen_lake"])
def test_a_tabular_task_plans_exactly_with_boltzmann_irl_and_the_tie_break(env):
    cfg = compose([f"env={env}"])
    assert (cfg.learner.name, cfg.irl.name, cfg.relearn.name) == (
        "value_iteration", "boltzmann", "ties")
    assert cfg.irl.anchor is None and cfg.relearn.epsilon is None  # the task applies them
    assert set(cfg.resolved) == {"learner", "irl", "relearn", "relearn.epsilon"}
    assert cfg.resolved["learner"].startswith("value_iteration: the task's model is known")


def test_highway_resolves_the_planner_choice_irl_and_its_own_slack():
    from tiebreak.pipeline import Context

    cfg = compose(["env=highway", "scale=smoke"])
    assert (cfg.learner.name, cfg.irl.name, cfg.relearn.name) == ("planner", "deep_choice",
                                                                   "ties")
    assert cfg.irl.hidden == [32] and "anchor" not in cfg.irl
    assert cfg.learner.depth == 2  # the learner's smoke preset follows the resolved learner
    assert cfg.resolved["irl"].startswith("deep_choice: no model, a lookahead planner")
    dqn = compose(["env=highway", "scale=smoke", "learner=dqn"])  # no planner: no candidates
    assert dqn.irl.name == "maxent" and dqn.resolved["irl"].startswith("sampled:")
    assert cfg.resolved["relearn.epsilon"].startswith("1:")
    assert Context(cfg).task.relearn_epsilon == 1.0


def test_a_chosen_group_is_never_changed():
    cfg = compose(["learner=qlearning", "irl=maxent", "relearn=filter"])
    assert (cfg.learner.name, cfg.irl.name, cfg.relearn.name) == ("qlearning", "maxent",
                                                                   "filter")
    assert dict(cfg.resolved) == {}
    cfg = compose(["irl.l2=0.1", "learner.gamma=0.9"])  # a key of an auto group: kept
    assert cfg.irl.name == "boltzmann" and cfg.irl.l2 == 0.1 and cfg.learner.gamma == 0.9


def test_the_thesis_experiment_resolves_the_thesis_choices():
    cfg = compose(["+experiment=thesis"])
    assert (cfg.profile, cfg.learner.name, cfg.irl.name, cfg.relearn.name) == (
        "thesis", "qlearning", "maxent", "filter")
    hw = compose(["+experiment=thesis", "env=highway", "scale=smoke"])
    assert (hw.learner.name, hw.irl.name, hw.relearn.name) == ("planner", "maxent", "filter")
    assert hw.irl.lr == 0.05 and hw.resolved["irl"].startswith("sampled: thesis:")
    bad = run_cli("run", "env=grid", "irl=choice", cwd=Path.cwd())
    assert bad.returncode == 2 and "irl=boltzmann is its exact counterpart" in bad.stderr


def test_no_built_in_env_file_sets_a_method_option():
    for f in sorted((CONF / "env").glob("*.yaml")):
        node = yaml.safe_load(f.read_text())
        assert not {"learner", "irl", "relearn", "risk"} & set(node), f.name
        for entry in node.get("defaults", []):
            group = next(iter(entry)) if isinstance(entry, dict) else str(entry)
            assert not any(g in group for g in ("learner", "irl", "relearn", "risk")), f.name


def test_a_users_own_map_gets_the_same_defaults(tmp_path):
    (tmp_path / "env").mkdir()
    (tmp_path / "env" / "mine.yaml").write_text(
        "# @package _global_\nenv:\n  name: mine\n  kind: grid\n"
        "  map: ['S . . G', '. W . .', '. . . B']\n"
        "  legend: {'.': {}, S: {start: true}, G: {reward: 10.0, terminal: true},\n"
        "           B: {reward: -5.0, terminal: true}, W: {wall: true}}\n"
        "  step_penalty: -0.5\n  slip: 0.1\n  horizon: 15\n  features: state\n")
    cfg = compose(["env=mine", "personas.goal_only.env=mine", "personas.bomb.env=mine",
                   "personas.detour.env=mine", "personas.passage.env=mine"],
                  config_dir=tmp_path)
    assert (cfg.learner.name, cfg.irl.name, cfg.relearn.name) == (
        "value_iteration", "boltzmann", "ties")


def test_info_says_what_was_resolved_and_a_mixed_sweep_is_refused(tmp_path):
    out = run_cli("run", "--info", cwd=tmp_path, check=True).stdout
    assert "Resolved defaults" in out and "irl: boltzmann: the task's model is known" in out
    bad = run_cli("run", "-m", "env=grid,highway", "scale=smoke", cwd=tmp_path)
    assert bad.returncode == 2 and "defaults differ" in bad.stderr
    assert len(bad.stderr.strip().splitlines()) == 1 and "Traceback" not in bad.stderr


def test_a_remedy_on_maxent_weights_resolves_maxent_and_highway_refuses_exact_irl(tmp_path):
    cfg = compose(["relearn=prior"])
    assert cfg.irl.name == "maxent" and cfg.resolved["irl"].startswith("maxent: relearn=prior")
    bad = run_cli("run", "env=highway", "irl=maxent", cwd=tmp_path)
    assert bad.returncode == 2 and "irl=deep_choice" in bad.stderr
    assert len(bad.stderr.strip().splitlines()) == 1


def test_former_option_names_compose_the_new_ones_with_a_notice(capsys):
    from tiebreak.cli.hydra_glue import _groups
    from tiebreak.pipeline import compose as composing

    composing._NOTICED.clear()
    old = compose(["env=tiebreak", "relearn=tiebreak", "scale=smoke"])
    new = compose(["env=two_routes", "relearn=ties", "scale=smoke"])
    assert (old.env.name, old.relearn.name) == ("two_routes", "ties")
    assert OmegaConf.to_container(old.env) == OmegaConf.to_container(new.env)
    assert list(old.personas) == list(new.personas) == ["prefers_b"]
    err = capsys.readouterr().err
    assert "env=tiebreak is now env=two_routes" in err and "relearn=tiebreak is now relearn=ties" in err
    groups = _groups()
    assert "tiebreak" not in groups["env"] and "tiebreak" not in groups["relearn"]
    assert "two_routes" in groups["env"] and "ties" in groups["relearn"]
