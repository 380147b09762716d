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
            assert p["after_filter"]["verdict"] == after, name
