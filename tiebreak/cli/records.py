"""The run records' commands: ``runs`` (list, filter, the latest), ``compare`` (verdicts side
by side with the differing config keys) and ``show`` (an artifact's checked manifest)."""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

import typer

from tiebreak.cli.text import _clean, _clean_data, _console, _dumps, _error
from tiebreak.errors import ConfigError, TiebreakError


def runs(
    which: str = typer.Argument(None, help="'latest': print the latest record's path."),
    root: Path = typer.Option(Path("outputs"), "--root", help="Artifact root."),
    env: str = typer.Option(None, "--env", help="Only runs of this env."),
    persona: str = typer.Option(None, "--persona", help="Only runs judging this persona."),
    where: list[str] = typer.Option(None, "--where", help="Only runs whose config has "
                                    "key=value (repeatable), e.g. risk.percentile=5."),
    limit: int = typer.Option(20, "-n", help="At most this many runs."),
    as_json: bool = typer.Option(False, "--json", help="Print the records as JSON."),
) -> None:
    """List recent runs, newest first: time, command, env, verdict per persona, record. A
    damaged record (edited, truncated, not a record's shape) is skipped with one line on
    stderr naming it; the others are listed and the exit status is 1."""
    from tiebreak.pipeline.records import find_records, select

    if which not in (None, "latest"):
        raise _error(f"runs {which}: expected nothing or 'latest'", 2)
    if limit < 0:
        raise _error(f"-n {limit}: the number of runs to list must be >= 0", 2)
    skipped: list[str] = []

    def damaged(path: Path, err: TiebreakError) -> None:
        skipped.append(str(err))
        typer.echo(f"error: skipped {_clean(err)}", err=True)

    try:
        records = select(find_records(root, damaged), env, persona, where or [])
    except TiebreakError as e:
        raise _error(e, e.exit_code) from None
    code = 1 if skipped else 0
    if which == "latest":
        if not records:
            raise _error(f"no run records under {root}", 1)
        typer.echo(_clean(records[0]["path"]))
        raise typer.Exit(code)
    records = records[:limit]
    if as_json:
        typer.echo(_dumps([{k: v for k, v in r.items() if k != "config"} for r in records]))
        raise typer.Exit(code)
    from rich.table import Table

    table = Table(title=f"tiebreak runs under {_clean(root)} (newest first)")
    for col in ("time", "command", "env", "verdicts", "record"):
        table.add_column(col, overflow="fold")
    for r in _clean_data(records):
        verdicts = ", ".join(f"{n}: {v['verdict']}" for n, v in r["verdicts"].items())
        table.add_row(r["time"].replace("T", " ")[:19], r["command"].removeprefix("tiebreak "),
                      r["env"], verdicts or (f"error: {r['error']}" if r.get("error") else "–"),
                      r["path"])
    _console(width=None if sys.stdout.isatty() else 160).print(table)
    raise typer.Exit(code)


def compare(
    records: list[str] = typer.Argument(..., help="Two or more run records (paths, or "
                                        "'latest')."),
    root: Path = typer.Option(Path("outputs"), "--root", help="Artifact root (for 'latest')."),
    as_json: bool = typer.Option(False, "--json", help="Print the comparison as JSON."),
) -> None:
    """The verdict tables of several runs side by side, with the config keys that differ."""
    from tiebreak.pipeline.records import differing_keys, find_records, load_record

    if len(records) < 2:
        raise _error("compare needs at least two run records", 2)
    try:
        latest = find_records(root, lambda _, err: typer.echo(f"error: skipped {_clean(err)}",
                                                              err=True)
                              ) if "latest" in records else []
        if "latest" in records and not latest:
            raise ConfigError(f"no run records under {root}")
        recs = [latest[0] if r == "latest" else load_record(r) for r in records]
    except TiebreakError as e:  # a named record that is damaged: one line, nothing compared
        raise _error(e, e.exit_code) from None
    keys = differing_keys(recs)
    personas = list(dict.fromkeys(n for r in recs for n in r.get("verdicts", {})))
    if as_json:
        typer.echo(_dumps({"records": [r["path"] for r in recs],
                           "differing": {k: [r["config"].get(k) for r in recs] for k in keys},
                           "verdicts": {n: [r.get("verdicts", {}).get(n) for r in recs]
                                        for n in personas}}))
        return
    from rich.table import Table

    recs = _clean_data(recs)
    keys = [_clean(k) for k in keys]
    personas = [_clean(n) for n in personas]
    table = Table(title="tiebreak compare",
                  caption="verdict (within) → verdict after the remedy")
    table.add_column("")
    for i, _ in enumerate(recs):
        table.add_column(f"run {chr(65 + i)}", overflow="fold")
    for n in personas:
        table.add_row(n, *(_verdict_cell(r.get("verdicts", {}).get(n)) for r in recs))
    table.add_section()
    for k, values in _collapsed(keys, recs):
        table.add_row(k, *values)
    console = _console(width=None if sys.stdout.isatty() else 160)
    console.print(table)
    for i, r in enumerate(recs):
        console.print(f"run {chr(65 + i)}: {r['path']}")


def _verdict_cell(v: dict[str, Any] | None) -> str:
    """``compare``'s cell of one persona in one run: ``verdict (within) → verdict after``."""
    if v is None:
        return "–"
    within = "" if v.get("within_fraction") is None else f" ({v['within_fraction']:.2f})"
    return f"{v['verdict']}{within} → {v['relearned']}"


COLLAPSE_FROM = 8
"""``compare`` shows a config group's differing keys one by one up to this many; above, one
row says how many differ (runs of different envs differ in most ``env.*`` keys)."""


def _collapsed(keys: list[str], recs: list[dict[str, Any]]) -> list[tuple[str, list[str]]]:
    """``compare``'s config rows: every differing key, or for a group with more than
    :data:`COLLAPSE_FROM` of them its ``name`` (where it differs) and one row counting the
    rest."""
    groups: dict[str, list[str]] = {}
    for k in keys:
        groups.setdefault(k.split(".")[0], []).append(k)
    rows = []
    for group, ks in groups.items():
        shown = ks if len(ks) <= COLLAPSE_FROM else [k for k in ks if k == f"{group}.name"]
        rows += [(k, [json.dumps(r["config"].get(k), default=str) for r in recs])
                 for k in shown]
        if len(shown) < len(ks):
            rows.append((f"{group}.*", [f"{len(ks) - len(shown)} more keys differ "
                                        "(--json lists them)"] * len(recs)))
    return rows


def show(artifact: str = typer.Argument(..., help="An artifact id (stage/key) or directory."),
         root: Path = typer.Option(Path("outputs"), "--root", help="Artifact root.")) -> None:
    """Print an artifact's manifest (config, inputs, versions, seed, timings), after the checks
    a reuse makes: its manifest's self-hash, stage, key and config hash, and every listed
    file's SHA-256."""
    from tiebreak.store import ArtifactStore

    path = Path(artifact)
    if not path.is_dir():
        parts = artifact.strip("/").split("/")
        if len(parts) != 2 or any(p in ("", ".", "..") for p in parts):
            raise _error(f"{artifact}: expected an artifact id stage/key or its directory", 2)
        path = root / artifact
    path = path.resolve() if path.is_dir() else path
    if not (path / "manifest.json").is_file():
        raise _error(f"no artifact at {path} (expected {path / 'manifest.json'})", 2)
    try:
        art = ArtifactStore(path.parent.parent).find(path.parent.name, path.name)
    except TiebreakError as e:
        raise _error(e, e.exit_code) from None
    if art is None:
        raise _error(f"no artifact at {path}", 2)
    typer.echo(json.dumps(art.manifest, indent=2))
