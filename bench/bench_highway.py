"""Highway benchmark: simulator speed side by side (highway-env's code paths vs
tiebreak.envs.fastsim, planner with and without top-2 resampling), then the wall time of
`tiebreak run env=highway` and per-stage timings.

    make bench-highway                      # the default config (see README)
    python bench/bench_highway.py rollout.n=60 learner.eval_episodes=60   # a shorter run
    python bench/bench_highway.py --sim-only                              # speeds only
"""

from __future__ import annotations

import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from rich.console import Console
from rich.table import Table


def _env_steps_per_s(fast: bool, episodes: int = 8) -> float:
    from tiebreak.envs.highway import make_highway_env

    env = make_highway_env({"highway": {"fast_sim": fast}})
    n, t0 = 0, time.perf_counter()
    for ep in range(episodes):
        env.reset(seed=ep)
        for k in range(30):
            *_, term, trunc, _ = env.step(4 if k % 5 == 0 else 1)  # mostly IDLE: long episodes
            n += 1
            if term or trunc:
                break
    return n / (time.perf_counter() - t0)


def _planner_s_per_decision(fast: bool, top: int, decisions: int = 40, depth: int = 5) -> float:
    from tiebreak.envs.highway import make_highway_env
    from tiebreak.tasks.highway_runner import _Policy

    cfg = {"highway": {"fast_sim": fast}}
    env = make_highway_env(cfg)
    policy = _Policy({"kind": "planner", "reward": {"kind": "true"}, "samples": 2,
                      "resample_top": top, "depth": depth, "prune": [-60.0, 100.0],
                      "gamma": 1.0}, cfg)
    n, t, seed = 0, 0.0, 0
    while n < decisions:
        obs, _ = env.reset(seed=seed)
        policy.reset(seed)
        seed += 1
        for _ in range(30):
            t0 = time.perf_counter()
            a, _ = policy.act(env, obs)
            t += time.perf_counter() - t0
            obs, _, term, trunc, _ = env.step(a)
            n += 1
            if term or trunc or n >= decisions:
                break
    return t / n


def sim_speed() -> None:
    """One process, one core, same episodes: figures and ratios side by side."""
    table = Table(title="highway simulator speed (one core)")
    for col in ("measure", "highway-env code paths", "fastsim", "ratio"):
        table.add_column(col)
    slow, fast = _env_steps_per_s(False), _env_steps_per_s(True)
    table.add_row("env steps/s (1 Hz decisions, 5 frames each)", f"{slow:.0f}", f"{fast:.0f}",
                  f"{fast / slow:.1f}x")
    p0, p1 = _planner_s_per_decision(False, 0), _planner_s_per_decision(True, 0)
    table.add_row("planner (depth 5) s/decision, 2 samples to all actions", f"{p0:.3f}", f"{p1:.3f}",
                  f"{p0 / p1:.1f}x")
    p2 = _planner_s_per_decision(True, 2)
    table.add_row("planner (depth 5) s/decision, 2nd sample to the top 2 (default)", "", f"{p2:.3f}",
                  f"{p0 / p2:.1f}x vs stock, {p1 / p2:.1f}x vs all")
    Console(width=140).print(table)


def main(overrides: list[str]) -> None:
    sim_speed()
    if "--sim-only" in overrides:
        return
    with tempfile.TemporaryDirectory() as d:
        cmd = [sys.executable, "-m", "tiebreak.cli", "run", "env=highway", *overrides, "--json"]
        t0 = time.perf_counter()
        proc = subprocess.run(cmd, cwd=d, check=True, capture_output=True, text=True)
        wall = time.perf_counter() - t0
        out = json.loads(proc.stdout)
        table = Table(title=f"tiebreak run env=highway {' '.join(overrides)}: {wall / 60:.1f} min")
        table.add_column("stage")
        table.add_column("compute [s]")
        table.add_column("notes")
        for stage in ("train", "demos", "irl", "rollout", "evaluate"):
            for mf in Path(d, "outputs", stage).glob("*/manifest.json"):
                m = json.loads(mf.read_text())
                note = ""
                if stage == "train":
                    ev = m["summary"]["evaluation"]
                    note = (f"optimal: collision rate {ev['collision_rate']:.3f} over "
                            f"{ev['episodes']} episodes, {ev['seconds_per_decision'] * 1e3:.0f} "
                            "ms/decision (wall, all workers)")
                table.add_row(stage, f"{m['timings']['compute_s']:.0f}", note)
        Console(width=140).print(table)
        print(json.dumps({k: out[k] for k in ("bounds", "optimal", "personas")}, indent=1))


if __name__ == "__main__":
    main(sys.argv[1:])
