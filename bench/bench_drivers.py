"""The scripted highway drivers over many seeds: collisions, return, lane changes and speed of
each driver as configured, without its lookahead and without its jam escape, side by side.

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
    rows = []
    for name, p in personas.items():
        base = dict(p.get("driver") or {})
        variants = [("as configured", base)]
        if int(base.get("lookahead", 0)) > 0:
            variants.append(("no lookahead", {**base, "lookahead": 0}))
        if base.get("escapes", True):
            variants.append(("no lookahead, no escape" if int(base.get("lookahead", 0)) > 0
                             else "no escape", {**base, "lookahead": 0, "escapes": False}))
        for label, params in variants:
            spec = {"kind": "scripted", "params": params}
            e = run_parallel(env_cfg, spec, seeds, {"name": "local", "chunk": 10})
            mask = e.step_mask()
            speed = e.extras["kinematics"][..., 0][mask].mean()
            lanes = (np.isin(e.actions, (0, 2)) & mask).sum(1).mean()
            rows.append([name, label, f"{e.terminated.mean():.1%}",
                         f"{e.rewards.sum(1).mean():.2f}", f"{lanes:.2f}", f"{speed:.1f}"])
            print(" | ".join(rows[-1]), flush=True)
    sys.path.insert(0, str(ROOT / "bench"))
    from tables import markdown, update

    table = markdown(["driver", "variant", "collisions", "mean return", "lane changes",
                      "speed (m/s)"], rows)
    print(table)
    update(f"drivers_{args.first_seed}", table,
           f"python bench/bench_drivers.py --episodes {args.episodes} --first-seed "
           f"{args.first_seed}", note=f"seeds {seeds[0]}-{seeds[-1]}")


if __name__ == "__main__":
    main()
