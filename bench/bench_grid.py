"""Grid benchmarks, measured side by side in one run (targets from the grid issue, 2 cores).

    make bench        # or: python bench/bench_grid.py
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from rich.console import Console
from rich.table import Table

from tiebreak.demos.personas import Persona
from tiebreak.envs.grid import GridGameEnv
from tiebreak.envs.tabular_rollouts import sample_rollouts
from tiebreak.evaluation import stats
from tiebreak.evaluation.exact import return_distribution
from tiebreak.irl.maxent import maxent_irl_mdp
from tiebreak.learners.qlearning import q_learning
from tiebreak.mdp import finite_horizon_vi, greedy_policy


def best_of(fn, repeat: int = 5) -> float:
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def pipeline_wall() -> tuple[float, float]:
    with tempfile.TemporaryDirectory() as d:
        cmd = [sys.executable, "-m", "tiebreak.cli", "run", "env=grid"]
        t0 = time.perf_counter()
        subprocess.run(cmd, cwd=d, check=True, capture_output=True)
        cold = time.perf_counter() - t0
        t0 = time.perf_counter()
        subprocess.run(cmd, cwd=d, check=True, capture_output=True)
        return cold, time.perf_counter() - t0


def linear_vs_deep() -> Table:
    """The three grid personas under irl=maxent and irl=deep_maxent, measured in one run."""
    import json

    t = Table(title="linear vs deep MaxEnt IRL on the grid (default personas, seeds)")
    for col in ("IRL", "persona", "verdict", "within", "EVD", "after filter", "iterations",
                "IRL time", "passes", "ms/pass"):
        t.add_column(col)
    with tempfile.TemporaryDirectory() as d:
        for irl in ("maxent", "deep_maxent"):
            cmd = [sys.executable, "-m", "tiebreak.cli", "run", f"irl={irl}", "plots=false",
                   "--json"]
            out = json.loads(subprocess.run(cmd, cwd=d, check=True, capture_output=True,
                                            text=True).stdout)
            mf = next(p for p in Path(d, "outputs", "irl").glob("*/manifest.json")
                      if json.loads(p.read_text())["config"]["irl"]["name"] == irl)
            irl_summary = json.loads(mf.read_text())["summary"]
            for name, p in out["personas"].items():
                s = irl_summary[name]
                t.add_row(irl, name, p["verdict"], f"{p['within_fraction']:.2f}",
                          f"{p['evd']:.2f}", p["relearned"]["verdict"], str(s["iterations"]),
                          f"{s['irl_s'] * 1e3:.0f} ms", str(s["passes"]),
                          f"{s['ms_per_pass']:.3f}")
    return t


def python_loop_rollouts(env: GridGameEnv, pi: np.ndarray, n: int) -> None:
    """Baseline: one gymnasium step at a time."""
    for i in range(n):
        s, _ = env.reset(seed=i)
        for t in range(env.model.horizon):
            s, r, term, trunc, _ = env.step(int(pi[t, s].argmax()))
            if term or trunc:
                break


def main() -> None:
    env = GridGameEnv()
    m = env.tabular_model()
    _, Q = finite_horizon_vi(m, gamma=1.0)
    pi = greedy_policy(Q)
    demos = Persona("expert", 10.0, ()).demonstrate(m, m.rewards, 20, seed=0)
    maxent_irl_mdp(m, demos, 1.0, iterations=3)  # numba compile/cache load outside timings
    iters = 1000
    irl_numba = best_of(lambda: maxent_irl_mdp(m, demos, 1.0, iterations=iters)) / iters
    irl_numpy = best_of(lambda: maxent_irl_mdp(m, demos, 1.0, iterations=200, backend="numpy"),
                        3) / 200
    ro_vec = best_of(lambda: sample_rollouts(m, pi, 10_000, 0), 10)
    n_loop = 1000
    ro_loop = best_of(lambda: python_loop_rollouts(env, pi, n_loop), 2) * 10_000 / n_loop
    ql = best_of(lambda: q_learning(m, 4000, 0.25, 0.1, 1.0, 0), 2)
    exact = best_of(lambda: return_distribution(m, pi), 5)
    returns = sample_rollouts(m, pi, 10_000, 0).returns
    boot = best_of(lambda: stats.bootstrap(returns, returns, 5.0, 0.95, 1000, 0), 3)
    rng = np.random.default_rng(0)

    def naive_bootstrap() -> None:  # baseline: resample the 10,000 returns themselves
        idx = rng.integers(len(returns), size=(1000, len(returns)))
        np.percentile(returns[idx], 5, axis=1, method="inverted_cdf")

    boot_naive = best_of(naive_bootstrap, 2)
    cold, warm = pipeline_wall()

    t = Table(title=f"tiebreak grid benchmarks ({os.cpu_count()} cores)")
    for col in ("measure", "value", "baseline (same run)", "ratio", "target"):
        t.add_column(col)
    t.add_row("tiebreak run env=grid, wall (cold)", f"{cold:.2f} s",
              f"re-run, all reused: {warm:.2f} s", f"{cold / warm:.1f}x", "<= 10 s")
    t.add_row("MaxEnt IRL per iteration (5x5, H=30)", f"{irl_numba * 1e3:.3f} ms",
              f"numpy dense: {irl_numpy * 1e3:.3f} ms", f"{irl_numpy / irl_numba:.1f}x",
              "<= 0.1 ms")
    t.add_row("10,000 rollouts", f"{ro_vec:.4f} s",
              f"gymnasium step loop: {ro_loop:.2f} s", f"{ro_loop / ro_vec:.0f}x", "<= 0.02 s")
    t.add_row("rollouts per second", f"{10_000 / ro_vec:,.0f}", f"{10_000 / ro_loop:,.0f}", "",
              ">= 500,000")
    t.add_row("Q-learning, 4000 episodes", f"{ql:.2f} s", "", "", "")
    t.add_row("exact return distribution (5x5, H=30)", f"{exact:.4f} s", "", "", "<= 0.1 s")
    t.add_row("bootstrap, 1000 resamples of 10,000", f"{boot:.4f} s",
              f"index resampling: {boot_naive:.2f} s", f"{boot_naive / boot:.0f}x", "")
    console = Console(width=140)
    console.print(t)
    console.print(linear_vs_deep())


if __name__ == "__main__":
    main()
