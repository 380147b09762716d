"""Highway benchmark: simulator speed side by side (highway-env's code paths, the
tiebreak.envs.highway_fastpaths code paths and the compiled kernel of tiebreak.envs.lookahead_kernel; planner with
and without top-2 resampling), then the wall time of `tiebreak run env=highway` and per-stage
timings.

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

MODES = {  # highway config and planner batching of each code path
    "highway-env": ({"fast_sim": False, "compiled_sim": False}, False),
    "highway_fastpaths": ({"fast_sim": True, "compiled_sim": False}, False),
    "compiled": ({"fast_sim": True, "compiled_sim": True}, True),
}


def _env_steps_per_s(mode: str, episodes: int = 8) -> float:
    from tiebreak.envs.highway import make_highway_env

    env = make_highway_env({"highway": MODES[mode][0]})
    n, t0 = 0, time.perf_counter()
    for ep in range(episodes):
        env.reset(seed=ep)
        for k in range(30):
            *_, term, trunc, _ = env.step(4 if k % 5 == 0 else 1)  # mostly IDLE: long episodes
            n += 1
            if term or trunc:
                break
    return n / (time.perf_counter() - t0)


def _planner_s_per_decision(mode: str, top: int, decisions: int = 40, depth: int = 5) -> float:
    from tiebreak.envs.highway import make_highway_env
    from tiebreak.tasks.highway_episodes import _Policy

    cfg = {"highway": MODES[mode][0]}
    env = make_highway_env(cfg)
    policy = _Policy({"kind": "planner", "reward": {"kind": "true"}, "samples": 2,
                      "resample_top": top, "depth": depth, "prune": [-60.0, 100.0],
                      "gamma": 1.0}, cfg)
    policy.impl.batched = MODES[mode][1]
    policy.act(env, env.reset(seed=10_000)[0])  # compile once, outside the timing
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


def _episode_s(mode: str, episodes: int = 6) -> float:
    """Wall time of one default planner episode (decisions and env steps), one process."""
    import tiebreak.learners.planner as planner
    from tiebreak.tasks.highway_episodes import run_episodes

    spec = {"kind": "planner", "reward": {"kind": "true"}, "samples": 2, "resample_top": 2,
            "depth": 5, "prune": [-60.0, 100.0], "gamma": 1.0}
    cfg = {"highway": MODES[mode][0]}
    batch = planner.LookaheadPlanner._batch_returns
    if not MODES[mode][1]:
        planner.LookaheadPlanner._batch_returns = lambda *a, **k: None
    try:
        run_episodes(cfg, spec, [10_000])  # compile once
        t0 = time.perf_counter()
        run_episodes(cfg, spec, list(range(episodes)))
        return (time.perf_counter() - t0) / episodes
    finally:
        planner.LookaheadPlanner._batch_returns = batch


def sim_speed() -> None:
    """One process, one core, same episodes: figures and ratios side by side."""
    table = Table(title="highway simulator speed (one core)")
    for col in ("measure", *MODES, "compiled vs highway_fastpaths", "compiled vs highway-env"):
        table.add_column(col)

    def row(name: str, values: dict[str, float], fmt: str, higher_better: bool) -> None:
        r = [values["compiled"] / values[m] if higher_better else values[m] / values["compiled"]
             for m in ("highway_fastpaths", "highway-env")]
        table.add_row(name, *(format(values[m], fmt) for m in MODES), *(f"{x:.1f}x" for x in r))

    row("env steps/s (1 Hz decisions, 5 frames each)",
        {m: _env_steps_per_s(m) for m in MODES}, ".0f", True)
    row("planner (depth 5) s/decision, 2 samples to all actions",
        {m: _planner_s_per_decision(m, 0) for m in MODES}, ".4f", False)
    row("planner (depth 5) s/decision, 2nd sample to the top 2 (default)",
        {m: _planner_s_per_decision(m, 2) for m in MODES}, ".4f", False)
    row("default planner episode s (decisions + env steps)",
        {m: _episode_s(m) for m in MODES}, ".3f", False)
    Console(width=160).print(table)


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
