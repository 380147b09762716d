"""Segment filtering against whole-demonstration filtering and the tie-break remedy: how much of
each persona's preference the re-learned policy keeps, its risk, and its verdict
(``make bench-segments``; docs/results.md, "Segment filtering").

The cases: the thesis grid's detour and passage, maps of a user's own (``bench/usermaps.py``,
seeds not looked at while building the method) with a lava-edge walker and a persona blind to
lava (safe for most of its route, risky where it crosses lava), and CliffWalking's edge walker.
Every case runs the default pipeline once per remedy on one store (train, demonstrations, IRL
and rollouts are shared; only the remedy differs). Writes ``bench/out/segments.json``.

    make bench-segments
    python bench/bench_segments.py --seeds 1,2,3 --size 15
    python bench/bench_segments.py --render     # the docs' table from the saved JSON
    python bench/bench_segments.py --highway    # highway's drivers, demo seeds 0 and 37
    python bench/bench_segments.py --highway irl.inputs=raw   # overrides of every run

``--highway`` runs highway's default pipeline instead (its three drivers; ``filter``, ``ties``
and ``segments``, ``bounded`` needing a model), on ``--seeds`` as demo seeds (default 0, 37),
and writes ``bench/out/segments_highway.json`` and the block ``segments_highway``.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import yaml

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "bench" / "out"
METHODS = ("filter", "ties", "bounded", "segments")
HIGHWAY_METHODS = ("filter", "ties", "segments")
LAVA_BLIND = {"env": "grid", "description": "blind to lava: a lava cell is a plain step to it",
              "rationality": 10.0, "preferences": [{"cells": ["L"], "value": -0.3}]}


def cases(conf: Path, seeds: list[int], size: int) -> list[tuple[str, list[str], str | None,
                                                                   list[str]]]:
    """``(label, overrides, config dir, personas reported)`` of every case."""
    sys.path.insert(0, str(ROOT / "bench"))
    from usermaps import write_user_map

    out: list[tuple[str, list[str], str | None, list[str]]] = [
        ("grid (thesis 5x5)", ["env=grid"], None, ["detour", "passage"])]
    for seed in seeds:
        name = write_user_map(conf, size, seed)
        personas = yaml.safe_load((conf / "personas" / "user.yaml").read_text())
        personas["lava_blind"] = LAVA_BLIND
        (conf / "personas" / "user.yaml").write_text(yaml.safe_dump(personas, sort_keys=False))
        out.append((f"user {size}x{size} s{seed}", [f"env={name}", "personas=user"], str(conf),
                    ["lava_edge", "lava_blind"]))
    out.append(("cliff_walking", ["env=cliff_walking"], None, ["edge"]))
    return out


def highway_cases(seeds: list[int]) -> list[tuple[str, list[str], str | None, list[str]]]:
    """Highway's default run on each demo seed, its three drivers reported."""
    return [(f"highway demo seed {s}", ["env=highway", f"demos.seed={s}"], None,
             ["crasher", "aggressive", "cautious"]) for s in seeds]


def run_case(overrides: list[str], config_dir: str | None, store: Path, method: str
             ) -> dict[str, Any]:
    from tiebreak import pipeline
    from tiebreak.api import compose

    cfg = compose([*overrides, f"artifacts.root={store}", "plots=false", f"relearn={method}"],
                  config_dir=config_dir)
    return pipeline.run(cfg).summary


def row(entry: dict[str, Any], method: str, failure: str = "failure_rate") -> dict[str, Any]:
    after = entry["relearned"]
    rec = after.get("recovered") or {}
    return {"method": method, "verdict_before": entry["verdict"],
            "within_before": entry["within_fraction"], "verdict": after["verdict"],
            "within": after["within_fraction"], "failure_rate": after.get(failure),
            "preference_kept": after.get("preference_kept"),
            "preference_kept_own": after.get("preference_kept_own"),
            "kept_demos": f"{after['kept_demos']}/{after['total_demos']}",
            "cut_demos": rec.get("cut_demos"), "steps_share": rec.get("steps_share"),
            "reference": rec.get("reference"), "within_reference": rec.get("within_reference"),
            "within_planned": rec.get("within_planned")}


def _f(x: Any, fmt: str = ".2f") -> str:
    return "-" if x is None else format(x, fmt)


HEADER = ("case", "persona", "before", "remedy", "after", "within", "failures",
          "preference kept", "kept (own reward)", "steps kept", "risk reference (exact)")


def cells(r: dict[str, Any]) -> list[str]:
    """One row of the table: the verdicts, the re-learned policy's sampled within fraction
    and failure rate, the preference it keeps (under the recovered reward, and under the
    persona's own), the evidence segment filtering kept, and
    for the bounded planners the reference they met with their exact in-bounds probability."""
    ref = ("-" if r.get("reference") is None else
           f"{r['reference']} {_f(r['within_reference'], '.3f')} "
           f"(planned {_f(r['within_planned'], '.3f')})")
    remedy = f"**{r['method']}**" if r["method"] == "segments" else r["method"]
    return [r["case"], r["persona"], f"{r['verdict_before']} {_f(r['within_before'])}", remedy,
            r["verdict"], _f(r["within"]), _f(r["failure_rate"]), _f(r["preference_kept"]),
            _f(r.get("preference_kept_own")), _f(r["steps_share"], ".0%"), ref]


def render(out: dict[str, Any], note: str = "") -> str:
    """The table, printed and written into docs/benchmarks.md (block ``segments``, or
    ``segments_highway``)."""
    sys.path.insert(0, str(ROOT / "bench"))
    from tables import markdown, update

    order = {m: i for i, m in enumerate(METHODS)}
    rows = sorted(out["rows"], key=lambda r: (r["case"], r["persona"], order[r["method"]]))
    text = markdown(HEADER, [cells(r) for r in rows])
    print(text)
    if out.get("highway"):
        update("segments_highway", text, " ".join(["python bench/bench_segments.py --highway",
                                                  *out.get("overrides", [])]),
               note=f"demo seeds {', '.join(map(str, out['seeds']))}; failures are collisions"
               + (f"; {note}" if note else ""))
    else:
        update("segments", text, "make bench-segments",
               note=f"user maps {out['size']}x{out['size']} of seeds "
                    f"{', '.join(map(str, out['seeds']))}" + (f"; {note}" if note else ""))
    return text


def main(argv: list[str] | None = None) -> dict[str, Any]:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", default=None,
                    help="user-map seeds (default 1,2,3), or highway demo seeds (0,37)")
    ap.add_argument("--highway", action="store_true", help="highway's drivers instead")
    ap.add_argument("--size", type=int, default=15, help="user-map side (default 15)")
    ap.add_argument("--out", type=Path, default=OUT)
    ap.add_argument("--render", action="store_true",
                    help="write the docs' table from the saved JSON, running nothing")
    ap.add_argument("--note", default="", help="what else a reader of the table must know")
    args, extra = ap.parse_known_args(argv)  # the rest: overrides of every case's run
    name = "segments_highway.json" if args.highway else "segments.json"
    if args.render:
        saved = json.loads((args.out / name).read_text())
        render(saved, args.note or saved.get("note", ""))
        return saved
    sys.path.insert(0, str(ROOT))
    seeds = [int(s) for s in (args.seeds or ("0,37" if args.highway else "1,2,3")).split(",")
             if s]
    methods = HIGHWAY_METHODS if args.highway else METHODS
    results: list[dict[str, Any]] = []
    t0 = time.perf_counter()
    print("| case | persona | remedy | before | after | within after | failures after | "
          "preference kept | demos kept | demos with a step dropped (steps kept) |\n"
          "|---|---|---|---|---|---|---|---|---|---|", flush=True)
    args.out.mkdir(parents=True, exist_ok=True)

    def save() -> dict[str, Any]:  # after every remedy, so a stopped run keeps what it measured
        out = {"rows": results, "seconds": time.perf_counter() - t0, "seeds": seeds,
               "size": args.size, "highway": args.highway, "overrides": extra,
               "note": args.note}
        (args.out / name).write_text(json.dumps(out, indent=1))
        return out

    with tempfile.TemporaryDirectory() as tmp:
        conf = Path(tmp) / "conf"
        chosen = highway_cases(seeds) if args.highway else cases(conf, seeds, args.size)
        for label, ov, cdir, personas in chosen:
            store = Path(tmp) / "".join(c if c.isalnum() else "_" for c in label)
            for method in methods:
                summary = run_case([*ov, *extra], cdir, store, method)
                failure = summary.get("failure_measure") or "failure_rate"
                for persona in personas:
                    r = {"case": label, "persona": persona,
                         **row(summary["personas"][persona], method, failure)}
                    results.append(r)
                    print(f"| {label} | {persona} | {method} | {r['verdict_before']} "
                          f"{_f(r['within_before'])} | {r['verdict']} | {_f(r['within'])} | "
                          f"{_f(r['failure_rate'])} | {_f(r['preference_kept'])} | "
                          f"{r['kept_demos']} | {_f(r['cut_demos'], 'd')} "
                          f"({_f(r['steps_share'], '.0%')}) |", flush=True)
                save()
    out = save()
    render(out, args.note)
    return out


if __name__ == "__main__":
    main()
