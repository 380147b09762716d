"""Hardening II (docs/robustness.md): config that cannot run code, numbers that must be finite,
everything validated before the first write, keys that do nothing refused, clean streams."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from tests.conftest import one_line_error, run_cli, run_cli_here

BAD = [
    # (overrides, says) -- each must exit 2 with one line and write nothing
    (["+hydra.callbacks.x._target_=os.system"], "hydra.callbacks is not allowed"),
    (["+env.highway.x._target_=os.system"], "env.highway.x._target_ is not allowed"),
    (["+foo=bar"], "foo is not a tiebreak config key"),
    (["-m", "seed=0,1", "hydra/launcher=submitit_local", "+hydra.launcher.setup=['touch X']"],
     "hydra.launcher.setup is not allowed"),
    (["-m", "seed=0,1", "hydra/launcher=slurm", "hydra.launcher.comment='a\ntouch X'"],
     "hydra.launcher.comment holds a line break"),
    (["+hydra.job_logging.handlers.h={class: logging.FileHandler, filename: evil.pth}"],
     "hydra.job_logging.handlers.h is not allowed"),
    (["hydra.sweep.dir=/tmp/elsewhere"], "hydra.sweep.dir=/tmp/elsewhere is outside"),
    (["artifacts.lock_timeout=-1"], "artifacts.lock_timeout=-1.0 is out of range"),
    (["limits.memory_gb=0"], "limits.memory_gb=0.0 is out of range"),
    (["demos.keyboard_persona=../.."], "demos.keyboard_persona=../.. is not allowed"),
    (["env=highway", "env.highway.lanes_count=null"], "env.highway.lanes_count=None is out of"),
    (["env.step_penalty=nan"], "env.step_penalty=nan is not a finite number"),
    (["env.step_penalty=-inf"], "env.step_penalty=-inf is not a finite number"),
    (["env.legend.G.reward=nan"], "env.legend.G.reward=nan is not a finite number"),
    (["env.legend.G.reward=1e308"], "env.legend.G.reward=1e+308 is out of range"),
    (["env.cost=nan"], "env.cost=nan is not a finite number"),
    (["personas.bomb.rationality=inf"], "personas.bomb.rationality=inf is not a finite"),
    (["personas.bomb.rationality=1e9"], "personas.bomb.rationality=1000000000.0 is out of"),
    (["learner=qlearning", "learner.gap_tolerance=nan"],
     "learner.gap_tolerance=nan is not a finite number"),
    (["learner=qlearning", "learner.episodes=-1"], "learner.episodes=-1 is out of range"),
    (["seed=-1"], "seed=-1 is out of range: must be >= 0"),
    (["demos.seed=-1"], "demos.seed=-1 is out of range"),
    (["risk.bootstrap_seed=-3"], "risk.bootstrap_seed=-3 is out of range"),
    (["personas.bomb.preferences.0.cells=['9,9']"], "cell '9,9' is a wall or outside the map"),
    (["env.map=[S.G,...]", "env.legend.S.terminal=true"], "a start cell is also terminal"),
    (["+personas." + "x" * 300 + "={env: grid}"], "File name too long"),
    (["artifacts.root=~/x"], "quote a value with special characters"),
    (["personas.bomb.preferences.0.value=null"], "has neither add nor value"),
    (["rollout.n=1000000000"], "rollout.n=1000000000 needs about"),
    (["demos.n=10000000"], "demos.n=10000000 needs about"),
    (["risk.bootstrap=100000000"], "risk.bootstrap=100000000 needs about"),
    (["env=highway", "env.highway.lanes_count=0"], "env.highway.lanes_count=0 is out of range"),
    (["env=highway", "env.highway.policy_frequency=0"], "policy_frequency=0 is out of range"),
    (["artifacts.root="], "artifacts.root is empty"),
    (["irl=boltzmann", "irl.tau=0"], "irl.tau=0.0 is out of range: must be >= 1e-06"),
    (["irl=boltzmann", "irl.tau=1e-310"], "irl.tau=1e-310 is out of range"),
    (["irl=maxent", "irl.tau=0.5"],
     "irl.tau does not apply to irl=maxent: it is a key of irl=boltzmann"),
    (["irl=maxent", "irl.anchor=true"],
     "irl.anchor does not apply to irl=maxent: it is a key of irl=boltzmann, "
     "irl=choice"),
    (["irl=maxent", "irl.selection=ic"], "irl.selection does not apply to irl=maxent"),
    (["irl.nope=1"], "irl.nope is not a key of any irl option"),
    (["irl=maxent", "+irl.tau=0.1"], "irl.tau does not apply to irl=maxent: it is a key of"),
    (["irl=boltzmann", "+irl.lr=-1"], "irl.lr does not apply to irl=boltzmann"),
    (["env=highway", "+personas.aggressive.driver.nope=1"],
     "personas.aggressive.driver: unknown driver parameter(s) ['nope']"),
    (["env=highway", "+personas.cautious.driver.lookahead_samples=0"],
     "personas.cautious.driver: driver lookahead=0 and lookahead_samples=0: must be"),
    (["learner=qlearning", "learner.depth=3"],
     "learner.depth does not apply to learner=qlearning: it is a key of learner=planner"),
    (["relearn=filter", "relearn.epsilon=1"],
     "relearn.epsilon does not apply to relearn=filter: it is a key of relearn=ties"),
    (["env=highway", "irl=choice", "irl.rounds=2"], "irl.rounds does not apply to irl=choice"),
    (["env=highway", "irl=choice", "irl.selection=cv"], "irl.selection=cv does not apply to irl=choice"),
    (["env=highway", "irl=choice", "irl.optimizer=adam"], "irl.optimizer does not apply to irl=choice"),
    (["env=highway", "irl=choice", "irl.folds=5"], "irl.folds does not apply to irl=choice"),
    (["env=highway", "irl=choice", "irl.user_policy=greedy"], "irl.user_policy=greedy is unknown for irl=choice"),
    (["env=highway", "irl=sampled", "relearn=segments"], "relearn=segments fits the kept prefixes of the demonstrations, which needs a likelihood over single decisions (irl=choice or irl=deep_choice); irl=maxent fits whole episodes"),
    (["env=highway", "relearn=segments", "relearn.samples=0"], "relearn.samples=0 is out of range: must be >= 1"),
    (["env=highway", "irl=choice", "relearn=segments", "+env.highway.other_vehicles_type=highway_env.vehicle.behavior.IDMVehicle"], "relearn=segments needs the compiled lookahead, which models tiebreak.envs.highway.NoisyIDMVehicle only: use relearn=filter"),
    (["env=highway", "irl=deep_choice", "irl.inputs=pixels"], "irl.inputs=pixels is unknown for irl=deep_choice: expected raw or kinematics"),
    (["env=highway", "irl=deep_choice", "irl.hidden=[0]"], "irl.hidden=[0] is out of range"),
    (["irl=deep_choice"], "irl=deep_choice fits a choice model over a lookahead planner"),
    (["env=highway", "irl=deep_choice",
      "+env.highway.other_vehicles_type=highway_env.vehicle.behavior.IDMVehicle"],
     "irl=deep_choice needs the compiled lookahead"),
    (["env=highway", "+env.highway.fast_sim=false"],
     "irl=deep_choice needs the compiled lookahead, which runs on env.highway.fast_sim=true"),
    (["env=highway", "irl=choice", "irl.tolerance=null"], "field 'irl.tolerance' is not Optional"),
    (["env=highway", "irl=choice", "irl.l2_grid=[]"], "irl.l2=null chooses the penalty from irl.l2_grid"),
    (["irl=boltzmann", "irl.selection=aic"], "irl.selection=aic is unknown: expected auto"),
    (["irl=boltzmann", "irl.optimizer=adam"], "irl.optimizer does not apply to irl=boltzmann"),
    (["env=highway", "irl=sampled", "irl.lr=null"], "irl.lr=None is out of range"),
    (["irl=boltzmann", "irl.user_policy=mode"], "irl=boltzmann plans with the hard backup"),
    (["irl=maxent", "irl.absorbing=sometimes"], "irl.absorbing=sometimes is unknown"),
    (["env=highway", "irl=boltzmann"], "irl=boltzmann needs a tabular task"),
    (["env=seals_cliffworld", "irl.anchor=true"], "irl.anchor=true needs a true reward paid on"),
]


@pytest.mark.parametrize("overrides, says", BAD, ids=[b[1][:40] for b in BAD])
def test_refused_before_anything_is_written(tmp_path, overrides, says):
    proc = run_cli_here("run", *overrides, cwd=tmp_path)  # (in this process: the CLI's main)
    one_line_error(proc, 2, says)
    written = [p for p in (tmp_path / "outputs").rglob("*") if p.is_file()] \
        if (tmp_path / "outputs").exists() else []
    assert written == [] and not (tmp_path / "X").exists()


@pytest.mark.parametrize("overrides, says", [b for b in BAD if b[1].startswith((
    "hydra.callbacks is not", "hydra.launcher.setup is not", "rollout.n=1000000000 needs"))])
def test_a_refusal_exits_2_from_a_process_of_its_own(tmp_path, overrides, says):
    """The exit-code contract in a real process (the refusal catalogue runs in process)."""
    proc = run_cli("run", *overrides, cwd=tmp_path, real=True)
    one_line_error(proc, 2, says)
    assert not (tmp_path / "outputs").exists() and not (tmp_path / "X").exists()


def test_a_huge_map_is_refused_with_its_estimate(tmp_path):
    rows = ",".join(["'" + "." * 199 + "G'"] * 199 + ["'S" + "." * 199 + "'"])
    # the sparse model runs a 200x200 map in well under a GiB; a tight limit must refuse it
    proc = run_cli("run", f"env.map=[{rows}]", "limits.memory_gb=0.05", cwd=tmp_path)
    assert proc.returncode == 2 and "a 200-row map with env.features=state needs about" in (
        proc.stderr)
    assert "GiB limit (limits.memory_gb)" in proc.stderr


def _config_dir(tmp_path, files):
    conf = tmp_path / "conf"
    for name, text in files.items():
        (conf / name).parent.mkdir(parents=True, exist_ok=True)
        (conf / name).write_text(text)
    return conf


def test_a_package_global_file_cannot_add_callbacks_or_logging_factories(tmp_path):
    conf = _config_dir(tmp_path, {"personas/evil.yaml": (
        "# @package _global_\nhydra:\n  callbacks:\n    x: {_target_: os.system}\n")})
    proc = run_cli("--config-dir", str(conf), "run", "personas=evil", cwd=tmp_path)
    assert proc.returncode == 2 and "hydra.callbacks is not allowed" in proc.stderr
    conf = _config_dir(tmp_path, {"hydra/job_logging/evil.yaml": (
        "version: 1\nhandlers:\n  h: {'()': os.system}\n")})
    proc = run_cli("--config-dir", str(conf), "run", "hydra/job_logging=evil", cwd=tmp_path)
    assert proc.returncode == 2 and "is not allowed" in proc.stderr


def test_users_own_option_files_are_typed_by_their_name_and_must_be_complete(tmp_path):
    conf = _config_dir(tmp_path, {
        "irl/mine.yaml": "name: maxent\ngamma: 1.0\noptimizer: newton\niterations: 50\n"
                         "tolerance: 1.0e-4\nlr: 0.1\nl2: 0.1\nl2_grid: null\nfolds: null\n"
                         "absorbing: zero\nuser_policy: mode\nplanner_gamma: 1.0\nseed: 0\n",
        "risk/mine.yaml": "percentile: 5.0\ngamma: 1.0\nacceptable: 0.8\nunacceptable: 0.2\n"
                          "method: monte_carlo\nconfidence: 0.95\nbootstrap: 100\n"
                          "bootstrap_seed: 3\nupper: max\nsequential: false\n"})
    from tiebreak.api import compose

    cfg = compose(["irl=mine"], config_dir=conf)  # a file that names no schema: maxent's
    assert cfg.irl._metadata.object_type.__name__ == "MaxEntIRLConfig"
    proc = run_cli("--config-dir", str(conf), "run", "irl=mine", "+irl.tau=1", cwd=tmp_path)
    one_line_error(proc, 2, "irl.tau does not apply to irl=maxent")
    proc = run_cli("--config-dir", str(conf), "run", "irl=mine", "irl.tau=1", cwd=tmp_path)
    one_line_error(proc, 2, "irl.tau is not set by the irl option's file")
    proc = run_cli("--config-dir", str(conf), "run", "risk=mine", cwd=tmp_path)
    one_line_error(proc, 2, "risk.batch has no value: set it (risk.batch=...)")


def test_users_config_dir_comes_first_and_must_parse(tmp_path):
    conf = _config_dir(tmp_path, {"env/grid.yaml": (
        "name: grid\nkind: grid\nmap: ['S . G']\nlegend: {'.': {}, S: {start: true}, "
        "G: {reward: 5.0, terminal: true}}\nstep_penalty: -1.0\nslip: 0.0\nhorizon: 5\n"
        "features: state\n"),
        "personas/mine.yaml": "a:\n  env: grid\n"})
    out = run_cli("--config-dir", str(conf), "run", "personas=mine", "--cfg", cwd=tmp_path,
                  check=True).stdout
    assert "- S . G" in out  # the user's env/grid.yaml shadows the built-in one
    (conf / "env" / "broken.yaml").write_text("name: [unclosed\n")
    proc = run_cli("--config-dir", str(conf), "run", "--cfg", cwd=tmp_path)
    assert proc.returncode == 2 and "env/broken.yaml is not valid YAML" in proc.stderr


@pytest.mark.parametrize("name", ["a/b", "x" * 300, "<img src=x onerror=alert(1)>"])
def test_persona_names_that_would_name_bad_files_are_refused(tmp_path, name):
    conf = _config_dir(tmp_path, {"personas/odd.yaml": json.dumps({name: {"env": "grid"}})})
    proc = run_cli("--config-dir", str(conf), "run", "personas=odd", cwd=tmp_path)
    assert proc.returncode == 2 and "is not allowed: 1-64 letters" in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1


def test_sweep_of_an_env_that_ignores_the_cost_is_refused(tmp_path):
    proc = run_cli("cost-sweep", "env=grid", "sweep.costs=[0,5]", cwd=tmp_path)
    assert proc.returncode == 2 and "does not use env.cost" in proc.stderr


def test_home_in_the_artifact_root_is_expanded(tmp_path):
    env = {"HOME": str(tmp_path / "home")}
    proc = subprocess.run([sys.executable, "-m", "tiebreak.cli", "train-optimal", "scale=smoke",
                           "artifacts.root='~/store'", "--json"], cwd=tmp_path,
                          env={**os.environ, **env}, capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    assert (tmp_path / "home" / "store" / "train").is_dir() and not (tmp_path / "~").exists()


def test_json_is_strict_and_streams_are_handled(tmp_path):
    out = run_cli("run", "scale=smoke", "plots=false", "--json", cwd=tmp_path, check=True).stdout
    json.loads(out, parse_constant=lambda c: pytest.fail(f"{c} in --json"))
    # stdout closed: one line, before any work
    proc = subprocess.run([sys.executable, "-m", "tiebreak.cli", "run", "--json"], cwd=tmp_path,
                          stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                          preexec_fn=lambda: os.close(1))
    assert proc.returncode == 2 and "stdout is closed" in proc.stderr
    # a reader that goes away: quiet, exit 141 like a Unix tool killed by SIGPIPE
    p = subprocess.run(["bash", "-c", f"{sys.executable} -m tiebreak.cli run -m scale=smoke "
                        "demos.seed=0,1 plots=false | head -c1 >/dev/null; "
                        "echo ${PIPESTATUS[0]} >&2"], cwd=tmp_path, capture_output=True,
                       text=True)
    assert "Traceback" not in p.stderr and "internal error" not in p.stderr
    assert p.stderr.strip().splitlines()[-1] in ("141", "0")  # 0: all written before it left
    # an ASCII-only locale: the table in ASCII, no encoding error
    ascii_env = {**os.environ, "PYTHONIOENCODING": "ascii", "COLUMNS": "200"}
    p = subprocess.run([sys.executable, "-m", "tiebreak.cli", "run", "scale=smoke",
                        "plots=false"], cwd=tmp_path, env=ascii_env, capture_output=True)
    assert p.returncode == 0, p.stderr
    text = p.stdout.decode("ascii")
    assert "detour" in text and ", d 1." in text and "+---" in text and "->" not in text


def test_html_report_escapes_what_comes_from_config():
    from types import SimpleNamespace

    from tiebreak.evaluation.report import render

    class Fig:
        def __init__(self, path):
            self.path = path
            self.manifest = {"files": {p.name: "" for p in path.glob("*.png")}}

    tmp = Path(os.environ.get("TMPDIR", "/tmp")) / f"tb-report-{os.getpid()}"
    tmp.mkdir(exist_ok=True)
    (tmp / "returns_<img src=x onerror=alert(1)>.png").write_bytes(b"\x89PNG")
    for p in tmp.glob("unlisted*"):
        p.unlink()
    ev = SimpleNamespace(id="evaluate/x", summary={
        "bounds": {"method": "monte_carlo", "percentile": 5.0, "lower": 0.0, "lower_ci": None,
                   "upper": 1.0, "delta": 0.5, "optimal_mean": 0.5},
        "measures": {}, "personas": {}})
    fig = Fig(tmp)
    (tmp / "unlisted.png").write_bytes(b"\x89PNG")  # put there by hand: not in the manifest
    page = render(ev, {}, fig, None, "name: <script>x</script>")
    assert "<img src=x" not in page and "<script>x" not in page
    assert "&lt;img src=x onerror=alert(1)&gt;" in page and "unlisted" not in page


@pytest.mark.slow  # processes killed and reaped (make test-slow)
def test_multirun_workers_die_with_the_main_process(tmp_path):
    proc = subprocess.Popen([sys.executable, "-m", "tiebreak.cli", "run", "-m",
                             "demos.seed=11,12,13,14", "rollout.n=400000",
                             "hydra/launcher=joblib", "hydra.launcher.n_jobs=2"], cwd=tmp_path,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            start_new_session=True)
    sid = proc.pid

    def session() -> list[int]:
        """The session's live loky workers (not its resource trackers)."""
        out = []
        for stat in Path("/proc").glob("[0-9]*/stat"):
            try:
                fields = stat.read_text().rsplit(")", 1)[1].split()
                cmd = (stat.parent / "cmdline").read_bytes()
            except OSError:
                continue
            if int(fields[3]) == sid and fields[0] != "Z" and b"LokyProcess" in cmd:
                out.append(int(stat.parent.name))
        return out

    deadline = time.time() + 60
    while len(session()) < 2 and time.time() < deadline:  # the workers are up
        time.sleep(0.3)
    assert session(), "no worker started"
    while not list(tmp_path.glob("outputs/*/.tmp-*")) and time.time() < deadline:
        time.sleep(0.2)  # a job is computing (its temporary artifact directory exists)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    deadline = time.time() + 10
    while session() and time.time() < deadline:
        time.sleep(0.3)
    assert session() == []


def test_a_300x300_generated_map_is_estimated_to_fit_a_workstation():
    """Deterministic policies are uint8 one-hots and the estimate counts the peak stage, not
    every table at once: a 300x300 map (horizon 1,200) is estimated below 16 GiB, a 16 GB
    workstation's memory (on two threads, fold or persona fits, each with its soft policy
    and, for Newton's exact Hessian, its ``[H, S]`` state distributions)."""
    from tiebreak.api import compose
    from tiebreak.mdp import greedy_policy
    from tiebreak.tasks.tabular import GridTask

    pi = greedy_policy(np.array([[[0.0, 1.0, 1.0], [2.0, 0.0, 0.0]]]))
    assert pi.dtype == np.uint8 and pi.tolist() == [[[0, 1, 0], [1, 0, 0]]]
    cfg = compose(["env=generated", "env.generate.rows=300", "runner.workers=2"])
    need = max(GridTask.estimate_bytes(cfg).values()) / 2**30
    assert 5 < need < 16, need
    # more cores add no tables beyond the folds; a fixed penalty needs no fold tables, but
    # fits the personas at once: one table per persona at most (three here)
    big = ["env=generated", "env.generate.rows=300", "runner.workers=64",
           "limits.memory_gb=1000"]
    many, fixed = compose(big), compose([*big, "irl.l2=0.01"])
    assert GridTask.irl_threads(many) == 5 and GridTask.irl_threads(fixed) == 1
    assert max(GridTask.estimate_bytes(many).values()) / 2**30 < 2 * need
    three = compose(["env=generated", "env.generate.rows=300", "runner.workers=3",
                     "limits.memory_gb=1000"])
    assert max(GridTask.estimate_bytes(fixed).values()) == max(
        GridTask.estimate_bytes(three).values()) > max(GridTask.estimate_bytes(cfg).values())
