"""Hardening III, the config side (docs/robustness.md): config imports code only through
env.factory and env.kind, a small file cannot hang composition, no resolver reads the
environment, names are matched whole, and the remaining one-line errors."""

import os
import sys
import time

import pytest

from tests.cli.test_refusals import _config_dir
from tests.conftest import one_line_error, run_cli, run_cli_here

BAD = [
    # (overrides, says) -- each must exit 2 with one line before anything is written
    (["env=cliff_walking", "env.id=this:CliffWalking-v1", "--cfg"],
     "an id with a 'module:' part makes gymnasium import"),
    (["+hydra.job_logging.formatters.f.class=this.X"],
     "hydra.job_logging.formatters.f.class=this.X is not allowed"),
    (["-m", "seed=0,1", "+hydra.job_logging.formatters.f.class=this.X"],
     "hydra.job_logging.formatters.f.class=this.X is not allowed"),
    (["+hydra.hydra_logging.filters.f.class=this.X"], "filters.f.class=this.X is not allowed"),
    (["-m", "seed=0,1", "hydra.hydra_logging.handlers.console.stream=ext://this.s"],
     "stream=ext://this.s is not allowed: ext:// imports code"),
    (["+personas.bomb.params.x=ext://this.s"], "personas.bomb.params.x=ext://this.s is not"),
    (["hydra.searchpath=[pkg://this]", "--cfg"], "hydra.searchpath is not allowed"),
    (["+hydra.job.env_set.LD_PRELOAD=x.so"], "hydra.job.env_set is not allowed"),
    (["env=highway", "+env.highway.other_vehicles_type=this.X"],
     "env.highway.other_vehicles_type=this.X is not allowed"),
    (["env=highway", "scale=smoke", "env.highway.vehicles_count=10000000"],
     "env.highway.vehicles_count=10000000 is out of range: must be in [0, 200]"),
    (["env=highway", "env.highway.duration=100000"], "env.highway.duration=100000 is out of"),
    (["personas.bomb.description=${oc.env:HOME}", "--cfg"],
     "personas.bomb.description uses the resolver oc.env"),
    (["-m", "seed=0,1", "personas.bomb.description=${oc.env:HOME}"], "uses the resolver oc.env"),
    (["personas.bomb.description=${oc.decode:'1'}"], "uses the resolver oc.decode"),
    (["hydra.job.name=${oc.env:HOME}"], "hydra.job.name uses the resolver oc.env"),
    (["env=two_routes", "sweep.costs=[1.7e308,-1.7e308]"],
     "sweep.costs[0]=1.7e+308 is out of range: must be at most 1e+06 in magnitude"),
    (["env=highway", "env.reward.collision=-1e300"], "env.reward.collision=-1e+300 is out of"),
    (["scale=smoke", "env.map=[WWW]"], "map has no start cell"),
    (["scale=smoke", "personas.bomb.preferences.0.cells=['a,b,c']"],
     "cell 'a,b,c' is no cell: expected a map character or 'row,col'"),
    (["artifacts.root=~/x"], "\"artifacts.root='~/x'\" (a quoted ~ in artifacts.root is your"),
]


@pytest.mark.parametrize("overrides, says", BAD, ids=[b[1][:40] for b in BAD])
def test_refused_in_one_line_before_anything_runs(tmp_path, overrides, says):
    assert "this" not in sys.modules  # (else importing it again would print nothing)
    proc = run_cli_here("run", *overrides, cwd=tmp_path)  # (in this process: the CLI's main)
    one_line_error(proc, 2, says)
    assert "this" not in sys.modules  # `this` was never imported
    assert "Zen of Python" not in proc.stdout + proc.stderr
    assert not (tmp_path / "outputs").exists() and HOME_VALUE not in proc.stdout


HOME_VALUE = os.environ.get("HOME", "/nonexistent-home")


def test_highway_envs_own_vehicle_classes_are_allowed():
    from tiebreak.api import compose

    cfg = compose(["env=highway", "scale=smoke", "irl=choice",  # deep_choice: compiled only
                   "+env.highway.other_vehicles_type=highway_env.vehicle.behavior.IDMVehicle"])
    assert cfg.env.highway.other_vehicles_type.endswith("IDMVehicle")


def test_names_are_matched_whole(tmp_path):
    conf = _config_dir(tmp_path, {"personas/nl.yaml": '"a\\n": {env: grid}\n'})
    proc = run_cli("--config-dir", str(conf), "run", "personas=nl", cwd=tmp_path)
    assert proc.returncode == 2 and "persona name 'a\\n' is not allowed" in proc.stderr
    proc = run_cli("run", "demos.keyboard_persona='h\n'", "--cfg", cwd=tmp_path)
    assert proc.returncode == 2 and "demos.keyboard_persona" in proc.stderr


def _bomb(levels: int = 9) -> str:
    """A billion-laughs YAML of a few hundred bytes (9^levels strings once expanded)."""
    lines = ['a0: &a0 ["lol","lol","lol","lol","lol","lol","lol","lol","lol"]']
    lines += [f"a{i}: &a{i} [{','.join([f'*a{i - 1}'] * 9)}]" for i in range(1, levels)]
    return "\n".join(lines) + f"\nx:\n  env: grid\n  params: {{bomb: *a{levels - 1}}}\n"


def _nest(kind: str) -> str:
    """Interpolations that double at every level: 2^40 characters or nodes, or a chain."""
    if kind == "strings":
        rows = ['n0: "xxxxxxxxxx"'] + [f'n{i}: "${{.n{i - 1}}}${{.n{i - 1}}}"' for i in range(1, 40)]
    elif kind == "nodes":
        rows = ["n0: [1, 2]"] + [f'n{i}: ["${{..n{i - 1}}}", "${{..n{i - 1}}}"]'
                                 for i in range(1, 40)]
    elif kind == "keys":  # the key of each interpolation is itself interpolated
        rows = ['k0: "n0"', 'n0: "xxxxxxxxxx"'] + [
            f'k{i}: "n{i}"\n    n{i}: "${{.${{.k{i - 1}}}}}${{.${{.k{i - 1}}}}}"'
            for i in range(1, 40)]
    else:
        rows = ["n0: 1"] + [f"n{i}: ${{.n{i - 1}}}" for i in range(1, 60)]
    return "x:\n  env: grid\n  params:\n" + "".join(f"    {r}\n" for r in rows)


@pytest.mark.parametrize("text, says", [
    (_bomb(), "expands to more than 100,000 nodes through its aliases"),
    ("x: " + "[" * 200 + "]" * 200 + "\n", "nests deeper than 64 levels"),
    ("a: &a [*a]\n", "holds an alias inside its own anchor"),
    (_nest("strings"), "resolves to more than 1,000,000 characters"),
    (_nest("nodes"), "resolves to more than 1,000,000 characters"),
    (_nest("chain"), "interpolations nest deeper than 32 levels"),
    (_nest("keys"), "nests an interpolation inside an interpolation"),
], ids=["anchor-bomb", "deep", "self-alias", "nested-strings", "nested-nodes", "chain",
        "nested-keys"])
def test_a_small_file_cannot_hang_composition(tmp_path, text, says):
    assert len(text.encode()) < 2000
    conf = _config_dir(tmp_path, {"personas/evil.yaml": text})
    t0 = time.monotonic()
    proc = run_cli("--config-dir", str(conf), "run", "personas=evil", "--cfg", cwd=tmp_path,
                   real=True)  # (a process of its own: a regression hangs or bloats it, not pytest)
    assert time.monotonic() - t0 < 30
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode == 2 and len(lines) == 1 and says in lines[0], lines


@pytest.mark.parametrize("make", ["fifo", "device", "big"])
def test_only_small_regular_files_are_read_from_a_config_dir(tmp_path, make):
    conf = _config_dir(tmp_path, {"personas/ok.yaml": "a: {env: grid}\n"})
    bad = conf / "env" / "odd.yaml"
    bad.parent.mkdir()
    if make == "fifo":
        os.mkfifo(bad)
    elif make == "device":
        bad.symlink_to("/dev/zero")
    else:
        bad.write_text("# padding\n" * 200_000)
    proc = run_cli("--config-dir", str(conf), "run", "--cfg", cwd=tmp_path, real=True)
    lines = proc.stderr.strip().splitlines()
    says = "is 2,000,000 bytes: a config file may have at most 1,048,576" if make == "big" else (
        "is not a regular file")
    assert proc.returncode == 2 and len(lines) == 1 and f"env/odd.yaml {says}" in lines[0], lines


def test_a_config_dir_cannot_name_a_search_path(tmp_path):
    conf = _config_dir(tmp_path, {"config.yaml": "hydra:\n  searchpath: [pkg://this]\n"})
    proc = run_cli("--config-dir", str(conf), "run", "--cfg", cwd=tmp_path)
    assert proc.returncode == 2 and "config.yaml sets a search path" in proc.stderr
    assert "Zen of Python" not in proc.stdout + proc.stderr


@pytest.mark.parametrize("factory, says", [
    ("builtins:dict", "returned a dict, not an env"),
    ("builtins:len", "returned an int, not an env"),
    ("os:sep", "is a str, not a callable"),
])
def test_a_factory_that_returns_no_env_is_named(tmp_path, factory, says):
    conf = _config_dir(tmp_path, {
        "env/mine.yaml": ("# @package _global_\nenv: {name: mine, kind: factory, factory: "
                          f'"{factory}", horizon: 5, features: state}}\n'),
        "personas/mine.yaml": "a: {env: mine}\n"})
    proc = run_cli("--config-dir", str(conf), "run", "env=mine", "personas=mine",
                   "learner=value_iteration", cwd=tmp_path)
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode == 2 and len(lines) == 1 and says in lines[0], lines
    assert not (tmp_path / "outputs").exists()


def test_a_map_whose_irl_would_take_hours_says_so_up_front(tmp_path):
    """A 200x200 map under scale=smoke: the estimate is given before anything runs (and not
    for the shipped grid)."""
    from tiebreak.api import compose
    from tiebreak.pipeline.context import Context

    big = Context(compose(["env=generated", "env.generate.rows=200", "scale=smoke",
                           f"artifacts.root={tmp_path}"])).task.cost_warning()
    assert big is not None and "an IRL pass covers" in big and " h on one core" in big
    assert "give irl.l2 to skip the penalty path" in big
    assert Context(compose([f"artifacts.root={tmp_path}"])).task.cost_warning() is None


def test_personas_written_for_another_map_name_the_persona_and_the_fix(tmp_path):
    """``env=<a map> `` with the default grid personas: the error names the persona, the env
    and what to do (it used to say only ``no cell of type '+' on the map``)."""
    from tiebreak.api import compose
    from tiebreak.errors import ConfigError
    from tiebreak.pipeline import Context

    task = Context(compose(["env=generated", "personas=grid",
                            f"artifacts.root={tmp_path}"])).task
    with pytest.raises(ConfigError) as err:
        task.preflight()
    msg = str(err.value)
    assert msg.startswith("personas.goal_only: no cell of type '+' on the map")
    assert "do not fit env=generated" in msg and "personas=<group>" in msg
    assert not any(tmp_path.iterdir())  # refused before anything is written
