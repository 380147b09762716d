"""The scripted highway drivers over many seeds: collisions, return, lane changes and speed of
each driver as configured and with the jam escape turned off, side by side.

    make bench-drivers                         # 300 episodes per driver and variant
    python bench/bench_drivers.py --episodes 100 --first-seed 1000
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import yaml

ROOT = Path(__file__).resolve().parents[1]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=300)
    ap.add_argument("--first-seed", type=int, default=0)
    args = ap.parse_args()
    sys.path.insert(0, str(ROOT))
    from tiebreak.tasks.highway_episodes import run_parallel

    env = yaml.safe_load((ROOT / "conf" / "env" / "highway.yaml").read_text())["env"]
    env_cfg = {k: env[k] for k in ("highway", "noise", "reward", "features")}
    personas = yaml.safe_load((ROOT / "conf" / "personas" / "highway.yaml").read_text())
    seeds = list(range(args.first_seed, args.first_seed + args.episodes))
    print("| driver | escape | collisions | mean return | lane changes | speed (m/s) |\n"
          "|---|---|---|---|---|---|")
    for name, p in personas.items():
        base = dict(p.get("driver") or {})
        for escape in (True, False) if base.get("escapes", True) else (False,):
            spec = {"kind": "scripted", "params": {**base, "escapes": escape}}
            e = run_parallel(env_cfg, spec, seeds, {"name": "local", "chunk": 10})
            mask = e.step_mask()
            speed = e.extras["kinematics"][..., 0][mask].mean()
            lanes = (np.isin(e.actions, (0, 2)) & mask).sum(1).mean()
            print(f"| {name} | {'yes' if escape else 'no'} | {e.terminated.mean():.1%} | "
                  f"{e.rewards.sum(1).mean():.2f} | {lanes:.2f} | {speed:.1f} |", flush=True)


if __name__ == "__main__":
    main()
