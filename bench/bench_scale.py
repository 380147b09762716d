"""Scale of the tabular pipeline: wall time and peak memory of every stage against the size of
a generated grid, its horizon, the number of demonstrations and of rollouts, with the fitted
log-log slope of the total time against the number of states (``make bench-scale``).

``--targets`` times the default pipeline on the tasks of the defaults' speed targets (a 30x30
and a 100x100 one-hot user map read through ``--config-dir``, the generator's 60x60 on two
seeds, Taxi) beside ``irl=maxent`` in the same run, with every persona's verdict against its
oracle verdict (``ok``: they agree). A case that runs past ``--limit`` seconds is cut off.

Each configuration runs in a fresh process (peak memory is per process) on a fresh store.
"""

from __future__ import annotations

import json
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

CHILD = r"""
import json, resource, sys, time
from tiebreak.api import compose
from tiebreak.pipeline import stages
args = sys.argv[1:]
config_dir = args.pop(0)[len("--config-dir="):] if args and args[0].startswith("--config-dir=") else None
cfg = compose(args, config_dir=config_dir)
out = {}
for name, fn in (("train", stages.train_optimal), ("demos", stages.record_demos),
                 ("irl", stages.irl), ("rollout", stages.rollout), ("evaluate", stages.evaluate)):
    t0 = time.perf_counter()
    art = fn(cfg)
    out[name] = time.perf_counter() - t0
    if name == "irl":  # soft passes of every persona's MaxEnt IRL, selection included
        out["passes"] = sum(v.get("passes", 0) for v in art.manifest["summary"].values())
res = art.manifest["summary"]
out["peak_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
out["states"] = None
out["verdicts"] = {p: v["verdict"] for p, v in res["personas"].items()}
out["oracle"] = {p: (v.get("oracle") or {}).get("verdict") for p, v in res["personas"].items()}
from tiebreak.pipeline.context import Context
out["states"] = Context(cfg).task.n_states
print(json.dumps(out))
"""


def run(overrides: list[str], config_dir: str | None = None, env: str = "env=generated",
        limit: float | None = None) -> dict:
    with tempfile.TemporaryDirectory() as root:
        args = [env, f"artifacts.root={root}", "plots=false", *overrides]
        if config_dir:
            args.insert(0, f"--config-dir={config_dir}")
        try:
            p = subprocess.run([sys.executable, "-c", CHILD, *args], capture_output=True,
                               text=True, timeout=limit)
        except subprocess.TimeoutExpired:
            return {"error": f"cut off after {limit:.0f} s"}
        if p.returncode:
            return {"error": p.stderr.strip().splitlines()[-1] if p.stderr else "failed"}
        return json.loads(p.stdout.strip().splitlines()[-1])


def show(label: str, r: dict) -> None:
    if "error" in r:
        print(f"{label:<34} error: {r['error']}")
        return
    stages = ("train", "demos", "irl", "rollout", "evaluate")
    total = sum(r[s] for s in stages)
    cells = " ".join(f"{r[s]:7.2f}" for s in stages)
    verdicts = ", ".join(f"{k} {v}" for k, v in r["verdicts"].items())
    print(f"{label:<34} {r['states']:>7} {cells} {total:8.2f} {r['peak_mb']:8.0f} "
          f"{r.get('passes', 0):6d}  {verdicts}")


STAGES = ("train", "demos", "irl", "rollout", "evaluate")
TARGET_MB = {"100x100 one-hot, H=200": 2048}
"""Peak-memory targets (MB) beside the time targets."""


def targets(limit: float) -> None:
    """The defaults' speed targets: the default pipeline and ``irl=maxent`` side by side."""
    sys.path.insert(0, str(Path(__file__).parent))
    from usermaps import write_user_map

    print(f"{'target case':<30} {'irl':<9} {'target s':>8} {'total s':>8} {'irl s':>7} "
          f"{'peak MB':>8}  verdicts (oracle agrees: ok)")
    with tempfile.TemporaryDirectory() as conf:
        u30 = write_user_map(Path(conf), 30, 7)
        u100 = write_user_map(Path(conf), 100, 3, horizon=200)
        cases = [("30x30 one-hot user map", f"env={u30}", ["personas=user"], conf, 20),
                 ("generated 60x60, seed 5", "env=generated",
                  ["env.generate.rows=60", "env.generate.seed=5"], None, 30),
                 ("generated 60x60, seed 11", "env=generated",
                  ["env.generate.rows=60", "env.generate.seed=11"], None, 30),
                 ("100x100 one-hot, H=200", f"env={u100}", ["personas=user"], conf, 60),
                 ("Taxi-v4", "env=taxi", [], None, 60)]
        rows = []
        for label, env, ov, cdir, goal in cases:
            for irl in ("default", "maxent"):
                extra = [] if irl == "default" else ["irl=maxent"]
                r = run([*ov, *extra], config_dir=cdir, env=env, limit=limit)
                if "error" not in r:
                    r["total"] = sum(r[s] for s in STAGES)
                rows.append({"case": label, "irl": irl, "target_s": goal, **r})
                if "error" in r:
                    print(f"{label:<30} {irl:<9} {goal:>8} {r['error']}")
                    continue
                print(f"{label:<30} {irl:<9} {goal:>8} {r['total']:8.1f} {r['irl']:7.1f} "
                      f"{r['peak_mb']:8.0f}  {_verdicts(r)}", flush=True)
    out = Path(__file__).parent / "out"
    out.mkdir(exist_ok=True)
    (out / "targets.json").write_text(json.dumps({"limit": limit, "rows": rows}, indent=1))
    write_targets(rows, limit)


def _verdicts(r: dict) -> str:
    return ", ".join(f"{k} {v}{' ok' if r['oracle'].get(k) == v else ''}"
                     for k, v in r["verdicts"].items())


def write_targets(rows: list[dict], limit: float) -> None:
    """The targets table of docs/benchmarks.md (bench/tables.py): each case's default run
    beside its ``irl=maxent`` run of the same bench, and the ratio of their times."""
    sys.path.insert(0, str(Path(__file__).parent))
    from tables import markdown, update

    table = []
    for d, m in zip(rows[::2], rows[1::2], strict=True):
        def cell(r: dict) -> str:
            return r["error"] if "error" in r else (
                f"{r['total']:.1f} s (IRL {r['irl']:.1f} s), {r['peak_mb']:,.0f} MB")

        ratio = f"{d['total'] / m['total']:.2f}" if "error" not in d and "error" not in m \
            else "–"
        mb = TARGET_MB.get(d["case"])
        met = "error" not in d and d["total"] <= d["target_s"] and all(
            d["oracle"].get(k) == v for k, v in d["verdicts"].items()) and (
            mb is None or d["peak_mb"] <= mb)
        goal = f"≤ {d['target_s']} s" + (f", ≤ {mb / 1024:g} GB" if mb else "")
        table.append([d["case"], goal, cell(d),
                      "–" if "error" in d else _verdicts(d), cell(m),
                      "–" if "error" in m else _verdicts(m), ratio, "yes" if met else "**no**"])
    update("targets", markdown(["case", "target", "default", "verdicts (ok: the oracle's)",
                                "`irl=maxent`", "verdicts", "default / maxent", "met"], table),
           f"bench/bench_scale.py --targets --limit={limit:g}",
           "each case in a fresh process, one at a time")


def main() -> None:
    if "--targets" in sys.argv:
        limit = 600.0
        for a in sys.argv:
            if a.startswith("--limit="):
                limit = float(a.split("=", 1)[1])
        if "--render" in sys.argv:  # docs/benchmarks.md's table from the saved run
            saved = json.loads((Path(__file__).parent / "out" / "targets.json").read_text())
            write_targets(saved["rows"], float(saved["limit"]))
            return
        targets(limit)
        return
    sizes = [int(x) for x in (sys.argv[1:] or ["10", "20", "40", "60", "100"])]
    head = (f"{'config':<34} {'states':>7}   train   demos     irl rollout  evaluate  total s  "
            "peak MB passes")
    print(head)
    fit = []
    for n in sizes:
        h = min(4 * n, 200)
        r = run([f"env.generate.rows={n}", f"env.horizon={h}"])
        show(f"{n}x{n}, H={h}", r)
        if "error" not in r:
            fit.append((r["states"], sum(r[s] for s in ("train", "demos", "irl", "rollout",
                                                          "evaluate"))))
    if len(fit) >= 2:
        s, t = np.log(np.array(fit)).T
        print(f"log-log slope of total time against states: {np.polyfit(s, t, 1)[0]:.2f}")
    if 100 in sizes:  # the IRL folds' threads and Newton's method, beside the default row
        big = ["env.generate.rows=100", "env.horizon=200"]
        show("100x100, H=200, runner.workers=1", run([*big, "runner.workers=1"]))
        show("100x100, H=200, irl.optimizer=lbfgs", run([*big, "irl.optimizer=lbfgs"]))
    base = ["env.generate.rows=40", "env.horizon=160"]
    for h in (80, 320):
        show(f"40x40, H={h}", run(["env.generate.rows=40", f"env.horizon={h}"]))
    for n_demo in (5, 80):
        show(f"40x40, demos.n={n_demo}", run([*base, f"demos.n={n_demo}"]))
    for n_roll in (1000, 40000):
        show(f"40x40, rollout.n={n_roll}", run([*base, f"rollout.n={n_roll}"]))


if __name__ == "__main__":
    main()
