"""Docs that cannot drift: every output block in README.md and docs/*.md marked
``<!-- checked: tiebreak <args> -->`` is re-run, and the verdicts and within fractions its rows
show must be what the command gives now (to the two decimals printed)."""

import json
import re
from pathlib import Path

import pytest

from tests.conftest import run_cli

ROOT = Path(__file__).resolve().parents[1]
MARK = re.compile(r"<!-- checked: tiebreak (?P<args>[^>]*?) -->\s*```[^\n]*\n(?P<block>.*?)```",
                  re.S)
VERDICTS = {"acceptable", "partial", "unacceptable", "uncertain"}


def _checked_blocks():
    for f in [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]:
        for m in MARK.finditer(f.read_text()):
            yield pytest.param(m["args"].split(), m["block"], id=f"{f.name}:{m['args']}")


def _rows(block):
    """(persona, verdict, within, after verdict) of each table row of a verdict table."""
    for line in block.splitlines():
        t = line.split()
        if len(t) > 3 and t[1] in VERDICTS and re.fullmatch(r"-?\d+\.\d\d", t[2]):
            kept = next((i for i, x in enumerate(t) if re.fullmatch(r"\d+/\d+", x)), None)
            yield t[0], t[1], float(t[2]), None if kept is None else t[kept + 1]


def test_some_block_is_checked():
    assert list(_checked_blocks())


@pytest.mark.parametrize("args, block", list(_checked_blocks()))
def test_a_documented_output_is_what_the_command_prints(tmp_path, args, block):
    out = json.loads(run_cli(*args, "--json", cwd=tmp_path, check=True).stdout)
    rows = list(_rows(block))
    assert rows, "a checked block shows no verdict rows"
    for name, verdict, within, after in rows:
        p = out["personas"][name]
        assert p["verdict"] == verdict, name
        assert abs(p["within_fraction"] - within) <= 0.005 + 1e-9, name
        if after is not None:
            assert p["relearned"]["verdict"] == after, name


def _slug(heading: str) -> str:
    """GitHub's anchor of a heading: lower case, punctuation dropped, spaces to hyphens."""
    return re.sub(r"[^\w\- ]", "", heading.strip().lower()).replace(" ", "-")


def test_every_link_to_a_section_finds_its_heading():
    """A link ``file.md#anchor`` in README.md or docs/*.md names a heading of that file (the
    tool's warnings and the docs point at sections by name: a renamed one must not orphan
    them)."""
    files = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
    anchors = {}
    for f in files:
        text = re.sub(r"```.*?```", "", f.read_text(), flags=re.S)
        anchors[f.resolve()] = {_slug(m[2]) for m in re.finditer(r"^(#+)\s+(.*)$", text, re.M)}
    missing = []
    for f in files:
        for m in re.finditer(r"\]\(([^)#\s]*)#([^)]+)\)", f.read_text()):
            target = (f.parent / m[1]).resolve() if m[1] else f.resolve()
            if target in anchors and m[2] not in anchors[target]:
                missing.append(f"{f.name} → {target.name}#{m[2]}")
    assert missing == []


CITED = ("Zero-width bounds", "Too few distinct returns", "Fidelity")
"""The sections of docs/method.md that the run's warnings send a user to."""


def test_the_sections_the_warnings_name_exist():
    """A warning ends with "see docs/method.md, 'Section'": that section is a heading there,
    and each cited name is one the warnings' source really cites."""
    headings = {m[1].strip() for m in re.finditer(r"^#+\s+(.*)$",
                                                  (ROOT / "docs" / "method.md").read_text(),
                                                  re.M)}
    source = (ROOT / "tiebreak" / "pipeline" / "evaluate.py").read_text()
    joined = re.sub(r"\"\s*\n\s*f?\"", "", source)  # adjacent string literals, joined
    for name in CITED:
        assert name in headings, name
        assert f"docs/method.md, '{name}'" in joined, name
