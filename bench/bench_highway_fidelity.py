"""Highway fidelity over demo seeds: does the driver you judge drive like the driver who drove?

For every demo seed and IRL method, `tiebreak run env=highway demos.seed=S irl=M` on the default
settings, all runs in one store (the optimal policy's training and rollouts are shared). Per
persona it records the demonstrations' collision rate, the user planner's, the verdict, the
oracle verdict (the scripted driver itself rolled out on the users' seeds) and the re-learned
policy's collisions; then it checks the fidelity targets:

* the user planners of aggressive and cautious collide within 5 points of their
  demonstrations' rate on at least 9 of 10 seeds;
* crasher unacceptable on every seed;
* aggressive's and cautious's verdicts agree with the oracle's on at least 8 of 10 seeds;
* the re-learned policies collide at most 2 points above the optimal policy.

    make bench-highway-fidelity  # seeds 0-9: deep_choice_kinematics (the default), _raw, choice, sampled
    python bench/bench_highway_fidelity.py --irl deep_choice_raw --resume  # one method added
    python bench/bench_highway_fidelity.py --seeds 0,1 --irl choice
    python bench/bench_highway_fidelity.py --resume   # keep the runs already in the output

Writes ``bench/out/highway_fidelity.json`` (every run), prints the per-seed table and the
targets' tallies, one line per IRL method, and writes both into docs/benchmarks.md
(``--render``: from the saved JSON, without running anything).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

OUT = Path(__file__).resolve().parent / "out" / "highway_fidelity.json"
DRIVERS = ("aggressive", "cautious")
METHODS = {"deep_choice_kinematics": ["irl=deep_choice", "irl.inputs=kinematics"],
           "deep_choice_raw": ["irl=deep_choice", "irl.inputs=raw"]}
"""Method labels that are more than ``irl=<label>``: their overrides."""


def run_one(seed: int, irl: str, store: Path, extra: list[str]) -> dict:
    cmd = [sys.executable, "-m", "tiebreak.cli", "run", "env=highway", f"demos.seed={seed}",
           *METHODS.get(irl, [f"irl={irl}"]), "plots=false", f"artifacts.root={store}", "--json",
           *extra]
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        raise SystemExit(f"seed {seed} irl={irl} failed: {proc.stderr.strip().splitlines()[-1:]}")
    out = json.loads(proc.stdout)
    rows = {}
    for name, p in out["personas"].items():
        o, a = p.get("oracle") or {}, p["relearned"]
        rows[name] = {
            "demos_collisions": p["demos"]["collision_rate"],
            "user_collisions": p["collision_rate"], "verdict": p["verdict"],
            "within": p["within_fraction"], "rollouts": p.get("rollouts"),
            "oracle_verdict": o.get("verdict"), "oracle_within": o.get("within"),
            "oracle_collisions": o.get("collision_rate"),
            "far": (p.get("fidelity") or {}).get("far"),
            "after_verdict": a.get("verdict"), "after_collisions": a.get("collision_rate")}
    return {"seed": seed, "irl": irl, "wall_s": wall,
            "optimal_collisions": out["optimal"]["collision_rate"], "personas": rows,
            "command": " ".join(["tiebreak", *(a for a in cmd[3:] if not a.startswith(
                "artifacts.root=") and a not in extra)])}


def tallies(runs: list[dict]) -> dict:
    n = len(runs)
    near = {d: sum(abs(r["personas"][d]["user_collisions"] - r["personas"][d][
        "demos_collisions"]) <= 0.05 for r in runs) for d in DRIVERS}
    agree = {d: sum(r["personas"][d]["verdict"] == r["personas"][d]["oracle_verdict"]
                    for r in runs) for d in DRIVERS}
    crasher = sum(r["personas"]["crasher"]["verdict"] == "unacceptable" for r in runs)
    relearned = sum(all(p["after_collisions"] <= r["optimal_collisions"] + 0.02
                        for p in r["personas"].values()) for r in runs)
    return {"seeds": n, "collisions_within_5_points": near, "verdict_agrees_with_oracle": agree,
            "crasher_unacceptable": crasher, "relearned_within_2_points": relearned,
            "max_wall_s": max(r["wall_s"] for r in runs)}


def table(runs: list[dict]) -> str:
    head = ["seed", "IRL", *(f"{d}: demos → user collisions, verdict (driver's own)"
                             for d in ("crasher", *DRIVERS)), "re-learned collisions", "wall"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in sorted(runs, key=lambda r: (r["seed"], r["irl"])):
        cells = [str(r["seed"]), r["irl"]]
        for d in ("crasher", *DRIVERS):
            p = r["personas"][d]
            own = p.get("oracle_collisions")
            cells.append(f"{p['demos_collisions']:.0%} → {p['user_collisions']:.1%}, "
                         f"{p['verdict']} {p['within']:.2f} ({p['oracle_verdict']} "
                         + ("–" if p.get("oracle_within") is None else f"{p['oracle_within']:.2f}")
                         + ("" if own is None else f", {own:.1%}") + ")")
        cells.append(", ".join(f"{p['after_collisions']:.1%}" for p in r["personas"].values()))
        cells.append(f"{r['wall_s'] / 60:.1f} min")
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", default="0,1,2,3,4,5,6,7,8,9")
    ap.add_argument("--irl", default="deep_choice_kinematics,deep_choice_raw,choice,sampled",
                    help="IRL methods: irl= options, or " + ", ".join(METHODS))
    ap.add_argument("--store", default=None, help="artifact store (default: a new temp dir)")
    ap.add_argument("--resume", action="store_true", help="keep the runs already in the output")
    ap.add_argument("--render", action="store_true",
                    help="write the docs' table from the saved JSON, running nothing")
    ap.add_argument("--note", default="", help="what else a reader of the table must know")
    args, extra = ap.parse_known_args()
    if args.render:
        render(json.loads(OUT.read_text())["runs"], args.note)
        return
    import tempfile

    store = Path(args.store or tempfile.mkdtemp(prefix="tiebreak-hwfid-"))
    done = json.loads(OUT.read_text())["runs"] if args.resume and OUT.is_file() else []
    have = {(r["seed"], r["irl"]) for r in done}
    runs = list(done)
    for irl in args.irl.split(","):
        for seed in (int(s) for s in args.seeds.split(",")):
            if (seed, irl) in have:
                continue
            r = run_one(seed, irl, store, extra)
            runs.append(r)
            print(f"seed {seed} irl={irl}: {r['wall_s'] / 60:.1f} min", flush=True)
            OUT.parent.mkdir(parents=True, exist_ok=True)
            OUT.write_text(json.dumps({"runs": runs}, indent=1))
    summary = {irl: tallies([r for r in runs if r["irl"] == irl])
               for irl in sorted({r["irl"] for r in runs})}
    OUT.write_text(json.dumps({"runs": runs, "summary": summary}, indent=1))
    render(runs, args.note)


def summary_lines(runs: list[dict]) -> list[str]:
    out = []
    for irl in sorted({r["irl"] for r in runs}):
        t = tallies([r for r in runs if r["irl"] == irl])
        label = irl if irl in METHODS else f"irl={irl}"
        out.append(f"{label}: {t['seeds']} seeds; user collisions within 5 points of the "
                   f"demonstrations' {t['collisions_within_5_points']} (target >= 9 each); "
                   f"verdict = the driver's own {t['verdict_agrees_with_oracle']} (target >= 8 "
                   f"each); crasher unacceptable {t['crasher_unacceptable']}; re-learned within "
                   f"optimal + 2 points {t['relearned_within_2_points']}; slowest run "
                   f"{t['max_wall_s'] / 60:.1f} min")
    return out


def render(runs: list[dict], note: str = "") -> None:
    """The table and the tallies, printed and written into docs/benchmarks.md."""
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from tables import update

    text = table(runs) + "\n\n" + "\n".join(f"* {line}" for line in summary_lines(runs))
    print(text)
    update("highway_fidelity", text, "make bench-highway-fidelity",
           note="each IRL method's runs in one store (the optimal policy's training and "
                "rollouts shared; they are seeded, so every store holds the same)"
           + (f"; {note}" if note else ""))


if __name__ == "__main__":
    main()
