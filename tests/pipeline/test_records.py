"""Run records: every invocation leaves one; `runs`, `runs latest`, `compare`, load_runs."""

import json
from pathlib import Path

from tests.conftest import run_cli


def test_records_runs_latest_and_compare(tmp_path):
    base = ["scale=smoke", "plots=false"]
    one = json.loads(run_cli("run", *base, "--json", cwd=tmp_path, check=True).stdout)
    two = json.loads(run_cli("run", *base, "risk.percentile=10", "--json", cwd=tmp_path,
                             check=True).stdout)
    jobs = json.loads(run_cli("run", "-m", *base, "demos.seed=0,1", "--json", cwd=tmp_path,
                              check=True).stdout)
    records = [one["record"], two["record"], *(j["record"] for j in jobs)]
    for r in records:  # each points at existing artifacts; multirun jobs fill their folders
        rec = json.loads((tmp_path / r / "run.json").read_text())
        assert (tmp_path / r / ".hydra" / "config.yaml").is_file()
        assert (tmp_path / r / ".hydra" / "overrides.yaml").is_file()
        assert {a["id"].split("/")[0] for a in rec["artifacts"]} >= {"train", "demos", "irl",
                                                                     "rollout", "evaluate"}
        for a in rec["artifacts"]:
            assert (tmp_path / a["path"] / "manifest.json").is_file()
    assert all("sweeps" in j["record"] for j in jobs)
    listed = json.loads(run_cli("runs", "--json", cwd=tmp_path, check=True).stdout)
    assert len(listed) == 4 and listed[0]["time"] >= listed[-1]["time"]
    assert {r["path"] for r in listed} == set(records)
    assert listed[-1]["verdicts"]["bomb"]["verdict"] == "unacceptable"
    latest = run_cli("runs", "latest", cwd=tmp_path, check=True).stdout.strip()
    assert latest == listed[0]["path"]
    only = json.loads(run_cli("runs", "--where", "risk.percentile=10", "--json", cwd=tmp_path,
                              check=True).stdout)
    assert [r["path"] for r in only] == [two["record"]]
    assert json.loads(run_cli("runs", "--env", "highway", "--json", cwd=tmp_path,
                              check=True).stdout) == []
    cmp = json.loads(run_cli("compare", one["record"], two["record"], "--json", cwd=tmp_path,
                             check=True).stdout)
    assert cmp["differing"] == {"risk.percentile": [5.0, 10.0]}
    assert list(cmp["verdicts"]) == ["goal_only", "bomb", "detour", "passage"]
    text = run_cli("compare", one["record"], two["record"], cwd=tmp_path, check=True).stdout
    assert "risk.percentile" in text and "detour" in text
    import re  # the before value beside its own verdict, then the after verdict
    assert re.search(r"│ bomb +│ unacceptable \(0\.\d\d\) → acceptable", text), text
    bad = run_cli("compare", one["record"], str(tmp_path / "nope"), cwd=tmp_path)
    assert bad.returncode == 2 and "is not a tiebreak run record" in bad.stderr


def test_compare_collapses_a_group_where_most_keys_differ():
    """Runs of different envs differ in most env.* keys: one row counts them, env.name stays."""
    from tiebreak.cli import COLLAPSE_FROM, _collapsed

    a = {"config": {"env.name": "grid", "risk.percentile": 5.0,
                    **{f"env.k{i}": i for i in range(COLLAPSE_FROM + 3)}}}
    b = {"config": {"env.name": "taxi", "risk.percentile": 10.0}}
    keys = sorted(set(a["config"]))
    rows = dict(_collapsed(keys, [a, b]))
    assert rows["env.name"] == ['"grid"', '"taxi"'] and rows["risk.percentile"] == ["5.0", "10.0"]
    assert rows["env.*"][0].startswith(f"{COLLAPSE_FROM + 3} more keys differ")
    assert len(rows) == 3
    few = dict(_collapsed(["env.k0", "env.k1"], [a, b]))
    assert set(few) == {"env.k0", "env.k1"}


def test_compare_shows_the_before_value_beside_its_own_verdict():
    from tiebreak.cli import _verdict_cell

    cell = _verdict_cell({"verdict": "unacceptable", "within_fraction": 0.0,
                          "relearned": "acceptable"})
    assert cell == "unacceptable (0.00) → acceptable"
    assert _verdict_cell(None) == "–"


def test_load_runs_rows_and_frame(tmp_path):
    import pandas as pd

    from tiebreak.api import load_runs, runs_frame

    run_cli("run", "scale=smoke", "plots=false", cwd=tmp_path, check=True)
    rows = load_runs(tmp_path / "outputs")
    assert [r["persona"] for r in rows] == ["goal_only", "bomb", "detour", "passage"]
    assert Path(rows[0]["record"]).is_dir()
    frame = runs_frame(tmp_path / "outputs")
    assert isinstance(frame, pd.DataFrame) and len(frame) == 4
    assert set(frame.columns) >= {"time", "env", "persona", "verdict", "record"}


def test_tensorboard_scalars_for_irl_and_evaluate(tmp_path):
    import pytest

    pytest.importorskip("tensorboard")
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    run_cli("run", "scale=smoke", "plots=false", cwd=tmp_path, check=True)
    tb = tmp_path / "outputs" / "tensorboard"
    (irl,) = tb.glob("irl-*/detour")
    acc = EventAccumulator(str(irl))
    acc.Reload()
    assert set(acc.Tags()["scalars"]) == {"irl/objective", "irl/grad_norm"}
    steps = acc.Scalars("irl/grad_norm")
    import json

    (man,) = (tmp_path / "outputs" / "irl").glob("*/manifest.json")
    iterations = json.loads(man.read_text())["summary"]["detour"]["iterations"]
    # L-BFGS: the starting point, then one point per iteration (at most 60 at scale=smoke)
    assert 1 <= iterations <= 60 and len(steps) == iterations + 1
    assert steps[-1].step == iterations
    (ev,) = tb.glob("evaluate-*/detour")
    acc = EventAccumulator(str(ev))
    acc.Reload()
    assert {"evaluate/evd", "evaluate/within", "evaluate/evd_after"} <= set(acc.Tags()["scalars"])
    # a store written before tensorboard was installed: the series come with the next run,
    # from the reused artifacts, and a present series is left as it is
    import shutil

    shutil.rmtree(tb)
    run_cli("run", "scale=smoke", "plots=false", cwd=tmp_path, check=True)
    assert len(list(tb.glob("irl-*/*"))) == 4 and len(list(tb.glob("evaluate-*/*"))) == 4
    stamp = {p: p.stat().st_mtime_ns for p in tb.rglob("events.*")}
    run_cli("run", "scale=smoke", "plots=false", cwd=tmp_path, check=True)
    assert {p: p.stat().st_mtime_ns for p in tb.rglob("events.*")} == stamp


def test_tensorboard_series_written_by_many_at_once_land_whole(tmp_path):
    """Jobs of a sweep that share an artifact write its series at the same time: each write
    lands whole or yields to another, and none fails."""
    import pytest

    pytest.importorskip("tensorboard")
    from concurrent.futures import ThreadPoolExecutor

    from tiebreak.pipeline.tblog import write_scalars

    target = tmp_path / "tensorboard" / "irl-k" / "p"
    with ThreadPoolExecutor(8) as pool:
        done = list(pool.map(lambda _: write_scalars(target, {"a": [1.0, 2.0]}), range(16)))
    assert all(done) and len(list(target.glob("events.*"))) == 1
    assert [p.name for p in target.parent.iterdir()] == ["p"]  # no temporary folder left
