"""Hardening III, records and store side (docs/robustness.md): nothing written outside the store
or through a link in it, records that cannot lie, readers that cannot hang or crash, terminal
output that data cannot drive."""

import hashlib
import json
import os
import shutil
from pathlib import Path

import pytest
from omegaconf import OmegaConf

from tests.conftest import run_cli
from tiebreak.errors import ConfigError, TiebreakError
from tiebreak.pipeline import records
from tiebreak.store import ArtifactStore, Outputs, parse_json, parse_yaml, read_regular


@pytest.fixture(scope="module")
def store(tmp_path_factory) -> dict:
    """One small run: its artifact root, its record folder and its --json payload."""
    root = tmp_path_factory.mktemp("store") / "outputs"
    proc = run_cli("run", "scale=smoke", "plots=false", f"artifacts.root={root}", "--json",
                   cwd=root.parent, check=True)
    payload = json.loads(proc.stdout)
    return {"root": root, "record": root.parent / payload["record"], "payload": payload}


def _copy_record(store: dict, tmp_path: Path) -> tuple[Path, Path]:
    """A fresh root holding a copy of the module's record: (root, record folder)."""
    root = tmp_path / "outputs"
    rec = root / "runs" / "2000-01-01" / "00-00-00-run"
    shutil.copytree(store["record"], rec)
    return root, rec


def _resign(rec: Path, record: dict) -> None:
    """Write ``record`` as run.json with digests that match (a forger who knows the format)."""
    for name in records.LISTED:
        record["files"][name] = hashlib.sha256((rec / name).read_bytes()).hexdigest()
    record[records.SELF_HASH] = records._digest(record)
    (rec / records.RECORD).write_text(json.dumps(record))


def _one_line_error(proc, code: int, says: str) -> str:
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode == code, proc.stderr
    assert len(lines) == 1 and says in lines[0], lines
    assert "Traceback" not in proc.stderr
    return lines[0]


# ------------------------------------------------------------------ 2. nothing written outside


def test_a_symlinked_lock_file_is_refused_and_its_target_kept(tmp_path):
    victim = tmp_path / "victim.txt"
    victim.write_text("precious")
    store = ArtifactStore(tmp_path / "outputs")
    (tmp_path / "outputs" / ".locks").mkdir(parents=True)
    (tmp_path / "outputs" / ".locks" / "train-0123456789abcdef.lock").symlink_to(victim)
    with pytest.raises(TiebreakError, match="is a symbolic link"):
        with store.lock("train", "0123456789abcdef"):
            pass
    hard = tmp_path / "outputs" / ".locks" / "demos-0123456789abcdef.lock"
    os.link(victim, hard)
    with pytest.raises(TiebreakError, match="hard link"):
        with store.lock("demos", "0123456789abcdef"):
            pass
    assert victim.read_text() == "precious"


def test_a_stage_folder_linked_out_of_the_store_is_not_written(tmp_path):
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    (tmp_path / "outputs").mkdir()
    (tmp_path / "outputs" / "train").symlink_to(elsewhere)
    store = ArtifactStore(tmp_path / "outputs")
    with pytest.raises(TiebreakError, match="outside artifacts.root"):
        store.get_or_compute("train", {"a": 1}, {}, lambda: Outputs(summary={"x": 1}))
    assert list(elsewhere.iterdir()) == []


def _cfg(root: Path):
    return OmegaConf.create({"artifacts": {"root": str(root)}, "env": {"name": "grid"}})


def test_a_record_is_never_overwritten_and_never_written_through_a_link(tmp_path):
    root = tmp_path / "outputs"
    job = root / "sweeps" / "s" / "0"
    first = records.write_record(_cfg(root), "run", ["a=1"], [], None, job)
    before = (Path(first) / "run.json").read_text()
    with pytest.raises(TiebreakError, match="already holds a run record"):
        records.write_record(_cfg(root), "run", ["a=2"], [], None, job)
    assert (job / "run.json").read_text() == before
    assert records.load_record(job)["overrides"] == ["a=1"]
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    (root / "runs").symlink_to(elsewhere)
    with pytest.raises(TiebreakError, match="outside artifacts.root"):
        records.write_record(_cfg(root), "run", [], [], None)
    assert list(elsewhere.iterdir()) == []


SWEEP_OUT = [
    (["hydra.sweep.subdir=../../runs/2000-01-01/00-00-00-run"], "leaves hydra.sweep.dir"),
    (["hydra.sweep.subdir={elsewhere}"], "outside artifacts.root"),
    (["hydra.sweep.subdir=same"], "the same folder"),
    (["hydra.output_subdir={elsewhere}"], "hydra.output_subdir"),
    (["hydra/launcher=submitit_local", "hydra.launcher.submitit_folder={elsewhere}/%j"],
     "hydra.launcher.submitit_folder"),
    (["hydra.sweep.dir=${{artifacts.root}}/sweeps/old", "hydra.sweep.subdir=."],
     "already holds a run record"),
    (["hydra.output_subdir=../../../runs/2000-01-01/00-00-00-run/.hydra"],
     "leaves the job folder"),
]


@pytest.mark.parametrize("overrides, says", SWEEP_OUT, ids=[s[1] for s in SWEEP_OUT])
def test_a_sweep_cannot_write_outside_the_store_or_over_a_record(store, tmp_path, overrides,
                                                                   says):
    root, rec = _copy_record(store, tmp_path)
    old = root / "sweeps" / "old"
    shutil.copytree(rec, old)
    kept = {p: p.read_bytes() for p in [*rec.rglob("*"), *old.rglob("*")] if p.is_file()}
    elsewhere = tmp_path / "elsewhere"
    args = [o.format(elsewhere=elsewhere) for o in overrides]
    jobs = "seed=0" if "sweeps/old" in args[0] else "seed=0,1"
    proc = run_cli("run", "-m", jobs, f"artifacts.root={root}", *args, cwd=tmp_path)
    _one_line_error(proc, 2, says)
    assert not elsewhere.exists()
    assert {p: p.read_bytes() for p in kept} == kept
    assert [p for p in (root / "sweeps").iterdir()] == [old]


# --------------------------------------------------- 4./5. records and manifests are verified


def test_an_edited_verdict_is_refused_and_the_others_listed(store, tmp_path):
    root, rec = _copy_record(store, tmp_path)
    good = root / "runs" / "2000-01-01" / "00-00-01-run"
    shutil.copytree(rec, good)
    record = json.loads((rec / "run.json").read_text())
    record["verdicts"]["bomb"]["verdict"] = "acceptable"
    (rec / "run.json").write_text(json.dumps(record))
    proc = run_cli("runs", "--root", str(root), "--json", cwd=tmp_path)
    line = _one_line_error(proc, 1, "does not match its record_sha256")
    assert str(rec) in line and "skipped" in line
    assert [r["path"] for r in json.loads(proc.stdout)] == [str(good)]
    cmp = run_cli("compare", str(good), str(rec), cwd=tmp_path)
    _one_line_error(cmp, 1, "does not match its record_sha256")


def test_an_edited_record_config_is_refused(store, tmp_path):
    _, rec = _copy_record(store, tmp_path)
    cfg = rec / ".hydra" / "config.yaml"
    cfg.write_text(cfg.read_text().replace("percentile: 5", "percentile: 10"))
    with pytest.raises(records.DamagedRecordError, match="config.yaml does not match"):
        records.load_record(rec)


DAMAGE = [
    ("a list", lambda r: [r], "holds a JSON list, not an object"),
    ("an int", lambda r: 7, "holds a JSON int"),
    ("a string verdict", lambda r: {**r, "verdicts": {"bomb": "acceptable"}},
     "verdict of `bomb` is a str, not an object"),
    ("a number verdict", lambda r: {**r, "verdicts": {"bomb": {"verdict": 3}}},
     "`bomb.verdict` is a int"),
    ("a huge within", lambda r: {**r, "verdicts": {"b": {"within_fraction": 10 ** 4000}}},
     "not a fraction"),
    ("a list of artifacts ids", lambda r: {**r, "artifacts": ["x"]}, "field `artifacts`"),
]


@pytest.mark.parametrize("name, damage, says", DAMAGE, ids=[d[0] for d in DAMAGE])
def test_a_record_of_the_wrong_shape_is_one_line(store, tmp_path, name, damage, says):
    _, rec = _copy_record(store, tmp_path)
    record = json.loads((rec / "run.json").read_text())
    doc = damage(record)
    if isinstance(doc, dict):  # signed anew: the shape check alone must catch it
        doc[records.SELF_HASH] = records._digest(doc)
    (rec / "run.json").write_text(json.dumps(doc))
    with pytest.raises(records.DamagedRecordError, match="run record .*" + says.replace(
            "`", ".").replace("(", ".")):
        records.load_record(rec)


@pytest.mark.parametrize("data, says", [
    (b"[" * 100_000 + b"]" * 100_000, "nested too deeply"),
    (b"[" * 100 + b"]" * 100, "nested more than 64 levels"),
    (b'{"a": ' + b"9" * 5001 + b"}", "not valid JSON"),
    (b'{"a": 1', "not valid JSON"),
    (b"\xff", "not UTF-8 text"),
])
def test_json_limits(data, says):
    with pytest.raises(ValueError, match=says):
        parse_json(data, "run.json")


BOMB = "a: &a [x, x, x, x, x, x, x, x, x]\n" + "".join(
    f"{chr(98 + i)}: &{chr(98 + i)} [{', '.join(['*' + chr(97 + i)] * 9)}]\n" for i in range(8))


def test_yaml_limits():
    with pytest.raises(ValueError, match="more than 0 YAML aliases"):
        parse_yaml(BOMB, "config.yaml")
    with pytest.raises(ValueError, match="more than 1000000 values"):  # even where allowed
        parse_yaml(BOMB, "config.yaml", max_aliases=1000)
    with pytest.raises(ValueError, match="nested too deeply|more than 64"):
        parse_yaml("[" * 20_000 + "]" * 20_000, "config.yaml")
    with pytest.raises(ValueError, match="not valid YAML"):
        parse_yaml("a: [1", "--where")
    assert parse_yaml("a: {b: [1, 2]}", "x") == {"a": {"b": [1, 2]}}


def test_a_bomb_as_a_signed_records_config_is_one_line(store, tmp_path):
    _, rec = _copy_record(store, tmp_path)
    (rec / ".hydra" / "config.yaml").write_text(BOMB)
    _resign(rec, json.loads((rec / "run.json").read_text()))
    with pytest.raises(records.DamagedRecordError, match="YAML aliases"):
        records.load_record(rec)


def test_only_regular_files_are_read(store, tmp_path):
    _, rec = _copy_record(store, tmp_path)
    (rec / "run.json").unlink()
    os.mkfifo(rec / "run.json")  # would block a plain open() for ever
    with pytest.raises(records.DamagedRecordError, match="not a regular file"):
        records.load_record(rec)
    (rec / "run.json").unlink()
    (rec / "run.json").symlink_to("/dev/zero")  # would fill memory
    with pytest.raises(records.DamagedRecordError, match="symbolic link"):
        records.load_record(rec)
    big = tmp_path / "big.json"
    with open(big, "wb") as f:
        f.truncate(100 << 20)
    with pytest.raises(TiebreakError, match="over the"):
        read_regular(big)


def test_a_sweep_folder_that_holds_a_sweep_is_kept(store, tmp_path):
    root, _ = _copy_record(store, tmp_path)
    old = root / "sweeps" / "old"
    old.mkdir(parents=True)
    (old / "multirun.yaml").write_text("kept: true\n")
    proc = run_cli("run", "-m", "seed=0,1", f"artifacts.root={root}",
                   "hydra.sweep.dir=${artifacts.root}/sweeps/old",
                   "hydra.sweep.subdir=x${hydra.job.num}", cwd=tmp_path)
    _one_line_error(proc, 2, "already holds a sweep, which is kept")
    assert [p.name for p in old.iterdir()] == ["multirun.yaml"]


def _whole_store(store: dict, tmp_path: Path) -> Path:
    """A copy of the module's whole artifact root (artifacts and record): the record's evaluate
    artifact is there to vouch for its verdicts."""
    root = tmp_path / "outputs"
    shutil.copytree(store["root"], root)
    return root / store["record"].relative_to(store["root"])


def test_a_re_hashed_edit_is_caught_by_the_evaluate_artifact(store, tmp_path):
    """The digest has no secret: an edited verdict with recomputed digests passes it, but not
    the evaluate artifact the record names, verified like a reuse."""
    rec = _whole_store(store, tmp_path)
    assert records.load_record(rec)["verdicts"]  # intact: read
    record = json.loads((rec / "run.json").read_text())
    record["verdicts"]["bomb"]["verdict"] = "acceptable"
    _resign(rec, record)
    with pytest.raises(records.DamagedRecordError, match="differs from its evaluate/"):
        records.load_record(rec)


def test_a_record_from_before_digests_is_read_where_its_artifact_vouches(store, tmp_path):
    rec = _whole_store(store, tmp_path)
    record = json.loads((rec / "run.json").read_text())
    for key in (records.SELF_HASH, "files"):
        del record[key]
    (rec / "run.json").write_text(json.dumps(record))
    assert records.load_record(rec)["verdicts"] == record["verdicts"]
    record["verdicts"]["bomb"]["within_fraction"] = 0.5
    (rec / "run.json").write_text(json.dumps(record))
    with pytest.raises(records.DamagedRecordError, match="differs from its evaluate/"):
        records.load_record(rec)


def test_a_record_without_a_digest_is_named(store, tmp_path):
    _, rec = _copy_record(store, tmp_path)
    record = json.loads((rec / "run.json").read_text())
    del record[records.SELF_HASH]
    (rec / "run.json").write_text(json.dumps(record))
    with pytest.raises(records.DamagedRecordError, match="has no record_sha256"):
        records.load_record(rec)


def test_show_makes_the_reuse_checks(store, tmp_path):
    (evaluate,) = (store["root"] / "evaluate").iterdir()
    shown = run_cli("show", f"evaluate/{evaluate.name}", "--root", str(store["root"]),
                    cwd=tmp_path, check=True)
    assert json.loads(shown.stdout)["id"] == f"evaluate/{evaluate.name}"
    root = tmp_path / "outputs"
    edited = root / "evaluate" / evaluate.name
    shutil.copytree(evaluate, edited)
    (edited / "result.json").write_text((edited / "result.json").read_text().replace(
        "unacceptable", "acceptable"))
    _one_line_error(run_cli("show", str(edited), cwd=tmp_path), 1,
                    "result.json does not match its manifest hash")
    other = root / "evaluate" / "0123456789abcdef"
    shutil.copytree(evaluate, other)
    _one_line_error(run_cli("show", "evaluate/0123456789abcdef", "--root", str(root),
                            cwd=tmp_path), 1, "moved or copied from another key")
    _one_line_error(run_cli("show", "../../etc", cwd=tmp_path), 2, "expected an artifact id")


# ---------------------------------------------------------------------- 7./8. terminal, flags


EVIL = "\x1b]0;owned\x07[/x][bold]\x1b[2J\u202e"


def test_records_cannot_drive_the_terminal(store, tmp_path):
    root, rec = _copy_record(store, tmp_path)
    record = json.loads((rec / "run.json").read_text())
    record["command"] += " " + EVIL
    record["env"] = "[/x]"
    record["verdicts"][EVIL] = {"verdict": EVIL, "relearned": "[/]", "within_fraction": 0.5}
    _resign(rec, record)
    second = root / "runs" / "2000-01-01" / "00-00-01-run"
    shutil.copytree(rec, second)
    listed = run_cli("runs", "--root", str(root), cwd=tmp_path, check=True)
    compared = run_cli("compare", str(rec), str(second), cwd=tmp_path, check=True)
    for out in (listed.stdout, compared.stdout):
        assert "\x1b" not in out and "\x07" not in out and "\u202e" not in out
        assert "\\x1b" in out and "\\u202e" in out  # shown, escaped
    assert "[/x]" in listed.stdout


def test_a_name_with_markup_cannot_break_the_report(store, capsys):
    from tiebreak import cli

    payload = json.loads(json.dumps(store["payload"]))
    payload["personas"] = {EVIL: next(iter(payload["personas"].values()))}
    payload["warnings"] = [f"env=[/x] {EVIL}"]
    payload["path"] = "/tmp/[/x]"
    cli._report("run", payload)
    out, err = capsys.readouterr()
    assert "warning: env=[/x] \\x1b]0;owned\\x07[/x][bold]" in err
    assert "\x1b" not in out + err and "/tmp/[/x]" in out


@pytest.mark.parametrize("args, says", [
    (["-n", "-1"], "-n -1: the number of runs to list must be >= 0"),
    (["--where", "a=[1"], "--where a=[1: the value is not valid YAML"),
    (["--where", "a"], "expected key=value"),
])
def test_runs_flags_are_one_line(tmp_path, args, says):
    _one_line_error(run_cli("runs", *args, cwd=tmp_path), 2, says)


def test_config_values_read_back_are_json(store, tmp_path):
    """YAML's dates and other non-JSON scalars in a (signed) config cannot crash compare."""
    _, rec = _copy_record(store, tmp_path)
    cfg = rec / ".hydra" / "config.yaml"
    cfg.write_text(cfg.read_text() + "when: 2024-01-01\n")
    _resign(rec, json.loads((rec / "run.json").read_text()))
    assert records.load_record(rec)["config"]["when"] == "2024-01-01"
    with pytest.raises(ConfigError, match="not a tiebreak run record"):
        records.load_record(tmp_path)


def test_a_second_writer_of_a_record_folder_leaves_the_first_intact(tmp_path):
    """The folder is claimed before any of its files is written: a second writer given the
    same folder (one hydra.sweep.dir for two invocations) is refused and changes nothing."""
    root = tmp_path / "outputs"
    job = root / "sweeps" / "s" / "0"
    job.mkdir(parents=True)
    records.write_record(_cfg(root), "run", ["seed=0"], [], None, directory=job)
    kept = {p: p.read_bytes() for p in job.rglob("*") if p.is_file()}
    (job / records.RECORD).unlink()  # even before the first has finished its run.json
    with pytest.raises(TiebreakError, match="another invocation's run record folder"):
        records.write_record(_cfg(root), "run", ["seed=1"], [], None, directory=job)
    assert {p: p.read_bytes() for p in kept if p.exists()} == {
        p: b for p, b in kept.items() if p.name != records.RECORD}
