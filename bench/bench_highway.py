"""Highway pipeline benchmark: wall time of `tiebreak run env=highway` and per-stage timings.

    make bench-highway                      # the default config (long: see README)
    python bench/bench_highway.py rollout.n=60 learner.eval_episodes=60   # a shorter run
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


def main(overrides: list[str]) -> None:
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
