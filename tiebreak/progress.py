"""A rich progress bar on stderr, shared by every stage and task."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from contextlib import contextmanager


@contextmanager
def progress(description: str, total: int) -> Iterator[Callable[[int], None]]:
    """Yields ``advance(i)`` (cheap: rich redraws ~10 Hz); transient, so nothing stays. Off
    when stderr is not a terminal (a pipe or a file gets no bar and no blank lines)."""
    import sys

    if not sys.stderr.isatty():
        yield lambda i: None
        return
    from rich.console import Console
    from rich.progress import BarColumn, Progress, TextColumn, TimeRemainingColumn

    bar = Progress(TextColumn("{task.description}"), BarColumn(),
                   TextColumn("{task.completed}/{task.total}"), TimeRemainingColumn(),
                   console=Console(stderr=True), transient=True)
    task = bar.add_task(description, total=total)
    with bar:
        yield lambda i: bar.update(task, completed=i + 1)
