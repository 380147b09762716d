"""Progress on stderr, shared by every stage and task: a rich bar in a terminal, plain lines
at most every :data:`PLAIN_EVERY` seconds where stderr is a pipe or a file (a log, CI)."""

from __future__ import annotations

import sys
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager

PLAIN_EVERY = 5.0
"""Seconds between plain progress lines; work shorter than this prints none."""


def _plain(line: str) -> None:
    print(f"tiebreak: {line}", file=sys.stderr, flush=True)


@contextmanager
def progress(description: str, total: int) -> Iterator[Callable[[int], None]]:
    """Yields ``advance(i)`` (item ``i`` done). In a terminal a transient rich bar (cheap:
    it redraws ~10 Hz); otherwise a plain line ``description: i/total (s)`` at most every
    :data:`PLAIN_EVERY` seconds, the first after that long."""
    if not sys.stderr.isatty():
        t0 = time.monotonic()
        due = [t0 + PLAIN_EVERY]

        def advance(i: int) -> None:
            now = time.monotonic()
            if now >= due[0]:
                _plain(f"{description}: {i + 1}/{total} ({now - t0:.0f} s)")
                due[0] = now + PLAIN_EVERY

        yield advance
        return
    from rich.console import Console
    from rich.progress import BarColumn, Progress, TextColumn, TimeRemainingColumn

    bar = Progress(TextColumn("{task.description}"), BarColumn(),
                   TextColumn("{task.completed}/{task.total}"), TimeRemainingColumn(),
                   console=Console(stderr=True), transient=True)
    task = bar.add_task(description, total=total)
    with bar:
        yield lambda i: bar.update(task, completed=i + 1)


@contextmanager
def stage(name: str) -> Iterator[None]:
    """Where stderr is not a terminal: ``<name> running`` once the stage has run
    :data:`PLAIN_EVERY` seconds, and ``<name> done in s`` when it finishes if it ran that long
    (a terminal has the bars; short stages print nothing, so a quick run's stderr stays empty).
    A stage that fails prints no ``done``: its error is the last line."""
    if sys.stderr.isatty():
        yield
        return
    t0 = time.monotonic()
    timer = threading.Timer(PLAIN_EVERY, _plain, (f"{name} running",))
    timer.daemon = True
    timer.start()
    try:
        yield
    finally:
        timer.cancel()
        timer.join()  # a "running" line being printed lands before anything that follows
    took = time.monotonic() - t0
    if took >= PLAIN_EVERY:
        _plain(f"{name} done in {took:.1f} s")
