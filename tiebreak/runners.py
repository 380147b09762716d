"""Where a simulator task's episodes run (``runner=``): a local process pool (default) or Ray.

A runner maps a picklable function over chunks of work and returns the results in order. It
knows nothing of envs or policies: a task hands it ``fn(chunk)`` whose result depends only on
the chunk (episodes are a function of their policy spec and reset seed), so the same seeds give
the same episodes on every runner and any number of workers.

* ``runner=local``: ``multiprocessing`` with the fork start method, ``runner.workers``
  processes (null: the CPU count). The same count caps the threads of in-process work
  (:func:`threads`: MaxEnt IRL's cross-validation folds) on every runner.
* ``runner=ray``: Ray tasks (``pip install 'tiebreak[ray]'``). ``runner.address=null`` starts a
  local instance in this process (``runner.num_cpus`` CPUs), ``auto`` joins the cluster this
  machine belongs to (``ray start``), ``ray://host:10001`` a remote one through Ray Client.
"""

from __future__ import annotations

import contextlib
import multiprocessing as mp
import os
import threading
from collections.abc import Callable, Iterator, Mapping, Sequence
from typing import Any

from tiebreak.errors import ConfigError

DEFAULT: dict[str, Any] = {"name": "local", "workers": None, "chunk": 5}


def chunk_size(runner: Mapping[str, Any] | None) -> int:
    return int((runner or DEFAULT).get("chunk") or DEFAULT["chunk"])


def threads(runner: Mapping[str, Any] | None) -> int:
    """Threads for in-process parallel work (MaxEnt IRL's cross-validation folds):
    ``runner.workers``, or the CPU count."""
    return max(1, int((runner or DEFAULT).get("workers") or cpus()))


_blas = threading.Lock()
_blas_users = 0
_blas_limit: Any = None


@contextlib.contextmanager
def serial_blas() -> Iterator[None]:
    """BLAS on one thread while this block's own threads compute (nested and concurrent uses
    share one limit, lifted when the last one leaves). Otherwise every small BLAS call inside
    an optimiser step wakes BLAS's own thread pool, whose threads spin against ours for the
    same cores, and threaded fits run slower than one thread. Enter it in the thread that
    starts the others (the stage, the fold loop): OpenBLAS takes a limit set from the main
    thread for every thread, and one first set from a worker thread not at all."""
    global _blas_users, _blas_limit
    with _blas:
        if _blas_users == 0:
            from threadpoolctl import threadpool_limits

            # (covers the BLAS libraries loaded so far: numpy's and scipy's load on import)
            _blas_limit = threadpool_limits(1, user_api="blas")
        _blas_users += 1  # after the limit: a failure above leaves no holder counted
    try:
        yield
    finally:
        with _blas:
            _blas_users -= 1
            if _blas_users == 0:
                _blas_limit.restore_original_limits()
                _blas_limit = None


def cpus() -> int:
    """CPUs this process may run on (its affinity: a container's or ``taskset``'s limit)."""
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):  # not Linux
        return os.cpu_count() or 1


def run_chunks(fn: Callable[[Any], Any], chunks: Sequence[Any],
               runner: Mapping[str, Any] | None = None,
               progress: Callable[[Any], None] | None = None) -> list[Any]:
    """``[fn(c) for c in chunks]`` on the configured runner; ``progress(result)`` as each
    finishes (in order of completion on Ray, of submission locally)."""
    runner = dict(runner or DEFAULT)
    name = runner.get("name", "local")
    if name == "ray":
        return _ray(fn, chunks, runner, progress)
    if name != "local":
        raise ConfigError(f"runner={name} is unknown: expected local or ray")
    workers = min(int(runner.get("workers") or cpus()), len(chunks))
    if workers <= 1:
        out = []
        for c in chunks:
            out.append(fn(c))
            if progress is not None:
                progress(out[-1])
        return out
    out = []
    with mp.get_context("fork").Pool(workers) as pool:
        for r in pool.imap(fn, chunks):
            out.append(r)
            if progress is not None:
                progress(r)
    return out


def _ray(fn: Callable[[Any], Any], chunks: Sequence[Any], runner: Mapping[str, Any],
         progress: Callable[[Any], None] | None) -> list[Any]:
    try:
        import ray
    except ImportError as err:
        raise ConfigError("runner=ray needs Ray: pip install 'tiebreak[ray]'") from err
    if not ray.is_initialized():
        address = runner.get("address")
        kw: dict[str, Any] = {"include_dashboard": False, "log_to_driver": False,
                              "configure_logging": False}
        if address is None:  # a local instance owned by this process, even where a cluster
            address = "local"  # runs (None would join it, and refuse the memory setting)
            cpus = runner.get("num_cpus")
            kw.update(num_cpus=int(cpus) if cpus else None,
                      object_store_memory=int(float(runner.get("object_store_mb") or 256)
                                              * 2**20))
        try:
            ray.init(address=address, **kw)
        except (ConnectionError, RuntimeError, ValueError) as err:
            raise ConfigError(f"runner.address={address}: {str(err).splitlines()[0]}") from err
    remote = ray.remote(num_cpus=1)(fn)
    pending = {remote.remote(c): i for i, c in enumerate(chunks)}
    out: list[Any] = [None] * len(chunks)
    waiting = list(pending)
    while waiting:
        done, waiting = ray.wait(waiting, num_returns=1)
        for ref in done:
            out[pending[ref]] = r = ray.get(ref)
            if progress is not None:
                progress(r)
    return out
