"""The tables of docs/benchmarks.md, written by the benchmarks that measure them.

Each table sits between ``<!-- bench:NAME -->`` and ``<!-- /bench:NAME -->`` and is replaced
whole, with one "measured on" line: the date, the command, the machine. Nothing outside the
markers is touched, so the prose around a table (what it shows, what still holds) stays the
docs' own; a benchmark that has not run keeps its last table.
"""

from __future__ import annotations

import datetime
import os
import platform
import re
import sys
from collections.abc import Sequence
from pathlib import Path

DOC = Path(__file__).resolve().parent.parent / "docs" / "benchmarks.md"


def machine() -> str:
    """The machine in words: CPUs this process may use, memory, and whether a GPU is visible."""
    try:
        cpus = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        cpus = os.cpu_count() or 1
    try:
        gib = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES") / 2**30
        mem = f", {gib:.0f} GiB"
    except (ValueError, OSError, AttributeError):
        mem = ""
    return f"{cpus} cores{mem}, {platform.machine()}, Python {platform.python_version()}"


def markdown(header: Sequence[str], rows: Sequence[Sequence[object]]) -> str:
    """A GitHub markdown table."""
    out = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    out += ["| " + " | ".join(str(c) for c in row) + " |" for row in rows]
    return "\n".join(out)


def update(name: str, table: str, command: str, note: str = "", doc: Path = DOC) -> None:
    """Replaces the block ``name`` of ``doc`` with ``table`` under its "measured on" line
    (``note``: what else a reader must know of the run, e.g. "the only job on the machine")."""
    text = doc.read_text()
    start, end = f"<!-- bench:{name} -->", f"<!-- /bench:{name} -->"
    if start not in text or end not in text:
        raise SystemExit(f"{doc.name}: no block {start} … {end} to write the table into")
    when = datetime.date.today().isoformat()
    measured = f"*Measured on {when} · `{command}` · {machine()}{' · ' + note if note else ''}*"
    body = f"{start}\n{measured}\n\n{table}\n{end}"
    text = re.sub(re.escape(start) + r".*?" + re.escape(end), lambda _: body, text,
                  flags=re.S)
    doc.write_text(text)
    print(f"{doc.name}: table '{name}' written", file=sys.stderr)
