from __future__ import annotations

import contextlib
import io
import os
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
os.environ.setdefault("MPLBACKEND", "Agg")


@pytest.fixture(scope="session")
def grid_env():
    from tiebreak.envs.grid import GridGameEnv

    return GridGameEnv()


@pytest.fixture(scope="session")
def grid_mdp(grid_env):
    return grid_env.tabular_model()


def tiny_mdp(seed: int = 0, S: int = 5, A: int = 3, H: int = 6, F: int | None = None):
    """A random MDP with one terminal state and a sink (for exactness checks)."""
    from tiebreak.mdp import TabularMDP

    rng = np.random.default_rng(seed)
    P = rng.dirichlet(np.ones(S), size=(S, A))
    term = np.zeros(S, bool)
    term[[S - 2, S - 1]] = True  # S-2 terminal, S-1 sink
    P[term] = 0.0
    P[term, :, S - 1] = 1.0
    R = rng.normal(size=S)
    R[S - 1] = 0.0
    start = np.zeros(S)
    start[0] = 1.0
    phi = np.eye(S)[:, : S - 1] if F is None else rng.normal(size=(S, F)) * (np.arange(S) < S - 1)[:, None]
    return TabularMDP(P, R, term, start, H, phi, S - 1)


def run_cli(*args: str, cwd: Path, check: bool = False, real: bool = False
            ) -> subprocess.CompletedProcess | Ran:
    """``tiebreak *args`` from ``cwd``: in this process (:func:`run_cli_here`), or in a fresh
    interpreter where ``real`` (a test of what only a real process shows: its exit status
    to the shell, its signals, its own ``sys.modules``) or where ``TIEBREAK_TESTS_REAL=1``
    runs every command so. ``check``: a non-zero exit fails the test with its stderr."""
    if real or os.environ.get("TIEBREAK_TESTS_REAL") == "1":
        root = str(Path(__file__).resolve().parent.parent)  # a user task module (tests.pipeline)
        env = {**os.environ, "COLUMNS": "200",
               "PYTHONPATH": os.pathsep.join(filter(None, [root, os.environ.get("PYTHONPATH")]))}
        proc: subprocess.CompletedProcess | Ran = subprocess.run(
            [sys.executable, "-m", "tiebreak.cli", *args], cwd=cwd, env=env,
            capture_output=True, text=True, timeout=600)
    else:
        proc = run_cli_here(*args, cwd=cwd)
    if check and proc.returncode != 0:
        raise AssertionError(f"tiebreak {' '.join(args)} failed ({proc.returncode}):\n"
                             f"{proc.stderr[-3000:]}")
    return proc


@pytest.fixture(autouse=True)
def _slow_tests_run_real_processes(request, monkeypatch):
    """The slow end-to-end tests (``make test-slow``) run every command in a fresh interpreter,
    as a user's shell does; the default suite runs them in process (:func:`run_cli`)."""
    if request.node.get_closest_marker("slow"):
        monkeypatch.setenv("TIEBREAK_TESTS_REAL", "1")


@dataclass
class Ran:
    """What a command run in this process printed and the code it exited with (the fields of
    :class:`subprocess.CompletedProcess` the tests read)."""

    returncode: int
    stdout: str
    stderr: str


def run_cli_here(*args: str, cwd: Path) -> Ran:
    """``tiebreak *args`` run in this process through the CLI's own ``main`` (its exit code, its
    stdout and stderr captured), from ``cwd``: a refusal case without a fresh interpreter.
    The exit-code contract of a real process is kept by the subprocess tests (:func:`run_cli`)."""
    from tiebreak.cli import main

    out, err = io.StringIO(), io.StringIO()
    saved = os.getcwd(), list(sys.argv), dict(os.environ)
    os.environ["COLUMNS"] = "200"
    os.chdir(cwd)
    sys.argv = ["tiebreak", *args]
    code = 0
    try:
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            try:
                main()
            except SystemExit as e:
                code = e.code if isinstance(e.code, int) else (0 if e.code is None else 1)
    finally:
        os.chdir(saved[0])
        sys.argv = saved[1]
        os.environ.clear()
        os.environ.update(saved[2])
    return Ran(code, out.getvalue(), err.getvalue())


def one_line_error(proc, code: int = 2, says: str | None = None) -> str:
    """The one stderr line of a refused command (exit ``code``, no traceback), holding
    ``says`` where given."""
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode == code, proc.stderr
    assert len(lines) == 1 and "Traceback" not in proc.stderr, lines
    assert says is None or says in lines[0], lines
    return lines[0]
