"""Cross-validation's shared runner: tasks (one per fold) on threads, each with a planner of
its own, for every linear IRL that fits folds (MaxEnt's :func:`~tiebreak.irl.maxent.select_l2`,
Boltzmann-rational IRL's penalty walk)."""

from __future__ import annotations

import queue
import threading
from collections.abc import Callable, Sequence
from concurrent.futures import FIRST_EXCEPTION, ThreadPoolExecutor, wait
from typing import Any

from tiebreak.runners import serial_blas


class Abandoned(Exception):
    """A fold thread's work was abandoned because another fold failed or was interrupted."""


THREADS_FROM = 1 << 15
"""Fit folds on several threads only from this many ``(t, s, a)``: below it a pass is so short
that the optimiser's Python between passes (which holds the GIL) is most of a fold's time. The
fits run with BLAS on one thread (:func:`~tiebreak.runners.serial_blas`), without which even
long passes gain nothing from threads."""


def on_threads(plan: Any, tasks: Sequence[Callable[[Any], Any]], workers: int) -> list[Any]:
    """Runs every task (a function of a planner) on up to ``workers`` threads, each with its
    own copy of the planner's buffers (the passes release the GIL), and returns the results in
    task order. The first failure is raised at once: the running tasks stop at their next pass
    and queued ones never start. ``plan``: a :class:`~tiebreak.irl.soft_planner.SoftPlanner`
    or a Boltzmann model (``pi``, ``clone()``, ``stop``, ``passes``, ``hessians``)."""
    n = max(1, min(int(workers), len(tasks)))
    if plan.pi.size < THREADS_FROM:  # a pass too short to pay for the threads' hand-offs
        n = 1
    if n == 1:
        return [task(plan) for task in tasks]
    stop = threading.Event()
    free: queue.SimpleQueue[Any] = queue.SimpleQueue()
    clones = [plan.clone() for _ in range(n - 1)]
    for p in [plan, *clones]:
        p.stop = stop
        free.put(p)

    def run(task: Callable[[Any], Any]) -> Any:
        p = free.get()
        try:
            return task(p)
        finally:
            free.put(p)

    pool = ThreadPoolExecutor(n)
    with serial_blas():  # held until the abandoned tasks have been told to stop
        try:
            futures = [pool.submit(run, task) for task in tasks]
            done, _ = wait(futures, return_when=FIRST_EXCEPTION)
            for f in futures:  # the first error, whichever task, before waiting for the rest
                if f in done and f.exception() is not None:
                    raise f.exception()
            out = [f.result() for f in futures]
        except BaseException:
            # a failed task or Ctrl-C: the caller sees the error now, not after every task
            stop.set()
            pool.shutdown(wait=False, cancel_futures=True)
            raise
        pool.shutdown()
    plan.stop = None
    plan.passes += sum(c.passes for c in clones)
    plan.hessians += sum(c.hessians for c in clones)
    return out
