"""End-to-end: the real CLI, the real composed config, shrunk with scale=smoke."""

import json
from pathlib import Path

import numpy as np
import pytest

from tests.conftest import run_cli

SMOKE = ["scale=smoke"]


def _json(proc):
    return json.loads(proc.stdout)


@pytest.fixture(scope="module")
def workdir(tmp_path_factory):
    return tmp_path_factory.mktemp("cli")


def test_run_grid_json_schema_and_findings(workdir):
    """The default config end to end: the thesis's three cases emerge (the partial one is
    ``passage``; the thesis's ``detour`` sits on the unacceptable threshold, where its own
    optimum scores 0.20)."""
    proc = run_cli("run", "env=grid", "--json", cwd=workdir, check=True, real=True)
    out = _json(proc)  # stdout is JSON and nothing else (a real process: warnings included)
    b = out["bounds"]
    assert set(b) >= {"lower", "upper", "percentile", "delta"}
    assert b["percentile"] == 5.0 and b["lower"] < b["upper"]
    p = out["personas"]
    assert set(p) == {"goal_only", "bomb", "detour", "passage"}
    for entry in p.values():
        assert set(entry) >= {"verdict", "within_fraction", "evd", "relearned"}
        assert set(entry["relearned"]) >= {"kept_demos", "total_demos", "verdict",
                                              "within_fraction"}
    assert p["goal_only"]["verdict"] == "acceptable"
    assert p["bomb"]["verdict"] == "unacceptable"
    assert p["bomb"]["relearned"]["kept_demos"] == 0
    # the default remedy on the grid is the tie-break (docs/results.md): with every
    # demonstration removed it keeps nothing of the preference and is acceptable
    assert p["bomb"]["relearned"]["method"] == "ties"
    assert p["bomb"]["relearned"]["verdict"] == "acceptable"
    assert abs(p["bomb"]["relearned"]["preference_kept"]) < 0.05
    assert p["detour"]["verdict"] in ("uncertain", "unacceptable", "partial")
    assert abs(p["detour"]["within_fraction"] - 0.2) < 0.05
    d = p["passage"]
    assert d["verdict"] == "partial"
    assert d["relearned"]["verdict"] == "acceptable"
    assert d["relearned"]["within_fraction"] > d["within_fraction"]
    assert d["relearned"]["risky_visits"] < d["risky_visits"]
    figures = Path(workdir) / out["plots"]
    for name in ("goal_only", "bomb", "detour", "passage"):
        for kind in ("returns", "reward", "visitation"):
            assert (figures / f"{kind}_{name}.png").stat().st_size > 1000
    with np.load(Path(workdir) / out["path"] / "persona_passage.npz", allow_pickle=False) as z:
        assert z["kept"].sum() == d["relearned"]["kept_demos"]
    # a second run recomputes nothing
    again = _json(run_cli("run", "env=grid", "--json", cwd=workdir, check=True))
    assert again.pop("record") != out.pop("record")  # a record per invocation
    assert again == out
    mtimes = {m: m.stat().st_mtime for m in Path(workdir, "outputs").glob("*/*/manifest.json")}
    run_cli("run", "env=grid", cwd=workdir, check=True)
    assert {m: m.stat().st_mtime for m in mtimes} == mtimes


def test_stages_one_by_one_and_missing_inputs(tmp_path):
    proc = run_cli("irl", *SMOKE, cwd=tmp_path)
    assert proc.returncode == 1
    assert "tiebreak record-demos" in proc.stderr and "Traceback" not in proc.stderr
    train = _json(run_cli("train", *SMOKE, "--json", cwd=tmp_path, check=True))
    assert train["stage"] == "train-optimal" and not train["reused"]
    assert train["summary"]["value_gap"] < 0.5
    for stage in ("record-demos", "irl", "rollout", "evaluate"):
        run_cli(stage, *SMOKE, cwd=tmp_path, check=True)
    again = _json(run_cli("train-optimal", *SMOKE, "--json", cwd=tmp_path, check=True))
    assert again["reused"] and again["artifact"] == train["artifact"]
    # changing an IRL value recomputes IRL and what follows, not train or demos
    run_cli("run", *SMOKE, "irl.tau=0.02", cwd=tmp_path, check=True)
    counts = {s: len(list((tmp_path / "outputs" / s).glob("*/manifest.json")))
              for s in ("train", "demos", "irl", "rollout", "evaluate")}
    assert counts == {"train": 1, "demos": 1, "irl": 2, "rollout": 2, "evaluate": 2}


def test_value_iteration_learner(tmp_path):
    out = _json(run_cli("train-optimal", "learner=value_iteration", "--json", cwd=tmp_path,
                        check=True))
    assert out["summary"]["value_gap"] == 0.0 and out["summary"]["learner"] == "value_iteration"


@pytest.mark.slow  # a multirun end to end (make test-slow)
def test_percentile_sweep_reuses_upstream(tmp_path):
    run_cli("run", *SMOKE, cwd=tmp_path, check=True)
    proc = run_cli("evaluate", "-m", "risk.percentile=2.5,10", *SMOKE, "--json", cwd=tmp_path,
                   check=True)
    jobs = _json(proc)
    assert [j["bounds"]["percentile"] for j in jobs] == [2.5, 10.0]
    assert jobs[0]["bounds"]["lower"] <= jobs[1]["bounds"]["lower"]
    for s in ("train", "demos", "irl", "rollout"):
        assert len(list((tmp_path / "outputs" / s).glob("*/manifest.json"))) == 1
    assert len(list((tmp_path / "outputs" / "evaluate").glob("*/manifest.json"))) == 3


@pytest.mark.slow  # the launchers end to end (make test-slow)
@pytest.mark.parametrize("launcher", ["joblib", "submitit_local"])
def test_parallel_launchers_share_upstream(tmp_path, launcher):
    extra = ["hydra.launcher.n_jobs=2"] if launcher == "joblib" else [
        "hydra.launcher.timeout_min=10"]
    proc = run_cli("run", "-m", "risk.percentile=5,10", f"hydra/launcher={launcher}", *extra,
                   *SMOKE, "plots=false", "--json", cwd=tmp_path, check=True)
    jobs = _json(proc)
    assert len(jobs) == 2 and all("bounds" in j for j in jobs)
    for s in ("train", "demos", "irl", "rollout"):
        assert len(list((tmp_path / "outputs" / s).glob("*/manifest.json"))) == 1
    assert not list((tmp_path / "outputs").glob("*/.tmp-*"))


@pytest.mark.parametrize("override, needle", [
    ("risk.percentile=150", "risk.percentile=150"),
    ("learner.episodes=-1", "learner.episodes does not apply to learner=value_iteration"),
    ("learner.episodes=abc", "learner.episodes"),
    ("env=nope", "env/nope"),
    ("learner.nope=1", "nope"),
    ("env.slip=1.5", "env.slip"),
    ("irl.gamma=0", "irl.gamma"),
])
def test_bad_config_is_one_line_exit_2(tmp_path, override, needle):
    proc = run_cli("run", override, cwd=tmp_path)
    assert proc.returncode == 2, proc.stderr
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and needle in lines[0], proc.stderr
    assert proc.stdout == ""
    assert not (tmp_path / "outputs").exists()


@pytest.mark.parametrize("override", ["learner.resample_top=-1", "learner.depth=-2"])
def test_bad_planner_config_is_one_line_exit_2(tmp_path, override):
    proc = run_cli("run", "env=highway", override, cwd=tmp_path)
    assert proc.returncode == 2, proc.stderr
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and override.split("=")[0] in lines[0], proc.stderr
    assert not (tmp_path / "outputs").exists()


def test_bad_map_is_one_line(tmp_path):
    proc = run_cli("train", "env.map=[S.XG]", cwd=tmp_path)
    assert proc.returncode == 2 and "unknown map character" in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1


def test_cfg_prints_the_composed_config(tmp_path):
    proc = run_cli("evaluate", "--cfg", "risk.percentile=10", cwd=tmp_path, check=True)
    assert "percentile: 10.0" in proc.stdout and "legend:" in proc.stdout
    assert not (tmp_path / "outputs").exists()


USER_ENV = """\
name: mygrid
kind: grid
map:
  - "S . . G"
  - ". W . ."
  - ". . . B"
legend:
  ".": {}
  S: {start: true}
  G: {reward: 10.0, terminal: true}
  B: {reward: -5.0, terminal: true}
  W: {wall: true}
step_penalty: -0.5
slip: 0.1
horizon: 15
features: state
"""

USER_PERSONAS = """\
careful:
  env: grid
  rationality: 10.0
  preferences:
    - {cells: ["0,1"], add: -2.0}
reckless:
  env: grid
  rationality: 10.0
  preferences:
    - {cells: ["B"], value: 20.0}
"""


def test_user_config_dir(tmp_path):
    conf = tmp_path / "myconf"
    (conf / "env").mkdir(parents=True)
    (conf / "personas").mkdir()
    (conf / "env" / "mygrid.yaml").write_text(USER_ENV)
    (conf / "personas" / "mine.yaml").write_text(USER_PERSONAS)
    proc = run_cli("--config-dir", str(conf), "run", "env=mygrid", "personas=mine", *SMOKE,
                   "--json", cwd=tmp_path, check=True)
    out = _json(proc)
    assert set(out["personas"]) == {"careful", "reckless"}
    assert out["personas"]["reckless"]["verdict"] == "unacceptable"
    # a persona written for another env is refused
    (conf / "personas" / "other.yaml").write_text(USER_PERSONAS.replace("env: grid",
                                                                         "env: highway"))
    bad = run_cli("--config-dir", str(conf), "run", "env=mygrid", "personas=other",
                  cwd=tmp_path)
    assert bad.returncode == 2 and "highway" in bad.stderr


def test_exact_method_and_intervals(tmp_path):
    mc = _json(run_cli("run", *SMOKE, "plots=false", "--json", cwd=tmp_path, check=True))
    assert mc["bounds"]["method"] == "monte_carlo"
    lo, hi = mc["bounds"]["lower_ci"]
    assert lo <= mc["bounds"]["lower"] <= hi
    for p in mc["personas"].values():
        assert set(p["statistics"]) == {"ks", "wasserstein1", "cvar_user", "cvar_optimal"}
        a, b = p["within_ci"]
        assert a <= p["within_fraction"] <= b
    ex = _json(run_cli("evaluate", *SMOKE, "plots=false", "risk.method=exact", "--json",
                       cwd=tmp_path, check=True))
    assert ex["bounds"]["method"] == "exact" and ex["bounds"]["lower_ci"] is None
    for name, p in ex["personas"].items():
        assert p["within_ci"] is None
        assert abs(p["within_fraction"] - mc["personas"][name]["within_fraction"]) < 0.05
    bad = run_cli("run", "env=highway", "risk.method=exact", cwd=tmp_path)
    assert bad.returncode == 2 and "tabular" in bad.stderr


def test_html_report_has_every_persona_and_plot(tmp_path):
    from html.parser import HTMLParser

    run_cli("run", *SMOKE, cwd=tmp_path, check=True)
    out = _json(run_cli("report", *SMOKE, "--json", cwd=tmp_path, check=True))
    page = Path(tmp_path, out["report"]).read_text()

    class Collect(HTMLParser):
        def __init__(self):
            super().__init__()
            self.images, self.text = [], []

        def handle_starttag(self, tag, attrs):
            if tag == "img":
                self.images.append(dict(attrs))

        def handle_data(self, data):
            self.text.append(data)

    p = Collect()
    p.feed(page)
    text = " ".join(p.text)
    for name in ("goal_only", "bomb", "detour"):
        assert name in text
    # every table scrolls inside its own box, so a wide one never runs past the page
    assert page.count("<table>") == page.count('<div class="wide"><table>') > 0
    assert ".wide{overflow-x:auto;max-width:100%}" in page
    evaluate_dir = next((tmp_path / "outputs" / "plots").glob("*/"))
    pngs = {f.stem for f in evaluate_dir.glob("*.png")}
    assert {i["data-name"] for i in p.images} == pngs and len(pngs) >= 13
    assert all(i["src"].startswith("data:image/png;base64,") for i in p.images)
    assert "Provenance" in text and "train/" in text


def test_show_prints_the_manifest(tmp_path):
    out = _json(run_cli("train", *SMOKE, "learner=qlearning", "--json", cwd=tmp_path,
                        check=True))
    shown = json.loads(run_cli("show", out["artifact"], cwd=tmp_path, check=True).stdout)
    assert shown["id"] == out["artifact"] and shown["seed"] == 0
    assert shown["composed_config"]["learner"]["episodes"] == 1500
    assert set(shown) >= {"config", "inputs", "versions", "command", "files", "timings"}
    bad = run_cli("show", "train/nope", cwd=tmp_path)
    assert bad.returncode == 2 and "no artifact" in bad.stderr


def test_a_personas_result_does_not_depend_on_the_others(tmp_path):
    """Seed streams are named by persona: dropping one persona changes nobody else's numbers."""
    from tiebreak import pipeline
    from tiebreak.api import compose

    base = [*SMOKE, f"artifacts.root={tmp_path}", "plots=false"]
    full = pipeline.run(compose(base)).summary["personas"]
    alone = pipeline.run(compose([*base, "~personas.goal_only", "~personas.bomb",
                                  "~personas.passage"])).summary
    assert list(alone["personas"]) == ["detour"]
    assert alone["personas"]["detour"] == full["detour"]


def test_verdict_table_fits_80_columns(tmp_path):
    import os
    import subprocess
    import sys

    env = {**os.environ, "COLUMNS": "80"}
    for args in (["run", *SMOKE, "plots=false"], ["run", "env=cliff_walking", "plots=false",
                                                  "rollout.n=2000"]):
        out = subprocess.run([sys.executable, "-m", "tiebreak.cli", *args], cwd=tmp_path, env=env,
                             capture_output=True, text=True, check=True).stdout
        table = out.split("artifacts:")[0].splitlines()
        assert max(len(line) for line in table) <= 80
        words = out.split()
        for value in ("goal_only", "detour", "acceptable", "unacceptable") if "goal_only" in out \
                else ("edge", "margin", "careful", "partial", "acceptable"):
            assert value in words  # whole, not cut or wrapped


def test_hydras_own_flags(tmp_path):
    job = run_cli("run", "--cfg", "env=two_routes", cwd=tmp_path, check=True).stdout
    assert "cost: ${env.cost}" in job and "hydra:" not in job  # Hydra's: unresolved
    resolved = run_cli("run", "--cfg", "--resolve", "env=two_routes", cwd=tmp_path,
                       check=True).stdout
    assert "cost: 0.5" in resolved and "${" not in resolved
    hydra = run_cli("run", "--cfg", "hydra", cwd=tmp_path, check=True).stdout
    assert hydra.startswith("hydra:") and "\nenv:" not in hydra and "\nrisk:" not in hydra
    both = run_cli("run", "--cfg", "all", cwd=tmp_path, check=True).stdout
    assert "hydra:" in both and "personas:" in both
    info = run_cli("run", "--info", "env=highway", cwd=tmp_path, check=True).stdout
    assert "Config search path:" in info and "env: highway" in info and "learner: planner" in info
    assert "multirun" in run_cli("run", "--hydra-help", cwd=tmp_path, check=True).stdout
    helptext = run_cli("evaluate", "--help", cwd=tmp_path, check=True).stdout
    assert "env=cliff_walking|frozen_lake|generated|grid|highway|" in " ".join(helptext.split())
    assert not (tmp_path / "outputs").exists()


def test_report_of_a_sweep_alone_has_captions_and_stage_seeds(tmp_path):
    run_cli("cost-sweep", "env=two_routes", "scale=smoke", "sweep.costs=[0,1]", cwd=tmp_path,
            check=True)
    page = Path(run_cli("report", "env=two_routes", "scale=smoke", "sweep.costs=[0,1]", "--json",
                        cwd=tmp_path, check=True).stdout and next(
        (tmp_path / "outputs" / "report").glob("*/report.html"))).read_text()
    assert "Tie-break sweep" in page and "Only the tie-break sweep has run" in page
    assert "within-bounds fraction against the cost" in page
    run_cli("run", "env=two_routes", "scale=smoke", "sweep.costs=[0,1]", "demos.seed=5",
            cwd=tmp_path, check=True)
    out = json.loads(run_cli("report", "env=two_routes", "scale=smoke", "sweep.costs=[0,1]",
                             "demos.seed=5", "--json", cwd=tmp_path, check=True).stdout)
    page = Path(out["report"]).read_text() if Path(out["report"]).is_absolute() else (
        tmp_path / out["report"]).read_text()
    assert "true-return distributions of the optimal policy" in page
    assert "<td>demos</td><td>demos/" in page and "<td>5</td>" in page  # the stage's own seed
    assert "Fidelity: each user policy against its demonstrations" in page
    assert "<th>demos within</th>" in page and "<th>model explains</th>" in page


def test_cfg_shows_the_selected_options_keys_only(tmp_path):
    vi = run_cli("run", "--cfg", "learner=value_iteration", cwd=tmp_path, check=True).stdout
    learner = vi.split("learner:")[1].split("\nirl:")[0]
    assert "name: value_iteration" in learner and "episodes" not in learner
    assert "depth" not in learner and "timesteps" not in learner
    deep = run_cli("run", "--cfg", "irl=deep_maxent", cwd=tmp_path, check=True).stdout
    irl = deep.split("\nirl:")[1].split("\nrisk:")[0]
    assert "patience: null" in irl and "hidden" in irl and "l2" not in irl


def test_version_and_top_level_errors_are_one_line(tmp_path):
    """`--version` prints the installed version; an unknown command or a top-level option is
    one line and exit 2, like every other error (no Typer box)."""
    from importlib.metadata import version

    out = run_cli("--version", cwd=tmp_path, check=True).stdout
    assert out == f"tiebreak {version('tiebreak')}\n"
    for args, says in ((["nope"], "No such command 'nope'."), (["--nope"], "No such option")):
        bad = run_cli(*args, cwd=tmp_path)
        lines = bad.stderr.strip().splitlines()
        assert bad.returncode == 2 and len(lines) == 1 and says in lines[0], bad.stderr
        assert lines[0].startswith("error: ") and "╭" not in bad.stderr
    assert "Usage:" in run_cli(cwd=tmp_path, check=True).stdout  # bare: the help
    assert not (tmp_path / "outputs").exists()


def test_help_shows_no_type_beside_a_flag(tmp_path):
    """Flags take no value: the help shows none (typer 0.29 prints ``<bool>``), while options
    that take one keep theirs."""
    text = run_cli("run", "--help", cwd=tmp_path, check=True).stdout
    assert "<bool>" not in text and "--json" in text and "<path>" in text


def test_an_artifacts_repr_leaves_its_manifest_out(tmp_path):
    from pathlib import Path

    from tiebreak.store import Artifact

    art = Artifact("demos", "0123", Path("x"), {"config": {"a" * 50: 1}})
    assert "aaaa" not in repr(art) and "demos" in repr(art)
