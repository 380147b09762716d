"""One tiebreak MaxEnt IRL fit on arrays from bench/bench_peers.py, in its own process.

    python tiebreak_irl.py in.npz out.json fixed|default ITERATIONS
"""

from __future__ import annotations

import json
import resource
import sys
import time

import numpy as np

from tiebreak.irl.maxent import maxent_irl


def main() -> None:
    inp, out, mode, fixed = sys.argv[1], sys.argv[2], sys.argv[3], int(sys.argv[4])
    z = dict(np.load(inp))
    if mode == "fixed":  # plain Adam steps, no penalty, no stopping rule
        kw = {"optimizer": "adam", "iterations": fixed, "lr": 0.1, "l2": 0.0, "tol": 0.0}
    else:  # the shipped defaults (conf/irl/maxent.yaml)
        kw = {"optimizer": "newton", "iterations": 1000, "l2": None,
              "l2_grid": (1.0, 0.1, 0.01, 0.001), "folds": 5, "tol": 1e-4}
    args = (z["transitions"], z["features"], z["start"], int(z["horizon"]), float(z["gamma"]),
            z["demo_states"], z["demo_actions"], z["demo_lengths"], z["terminal"])
    maxent_irl(*args, **{**kw, "iterations": 2, "l2": 0.0, "l2_grid": ()})  # compile / cache
    base = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss  # KiB, after imports and setup
    t0 = time.perf_counter()
    res = maxent_irl(*args, **kw)
    seconds = time.perf_counter() - t0
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    rewards = np.asarray(res.rewards, float)
    iterations = int(res.iterations)  # of the final fit (the penalty's search fits more)
    json.dump({"rewards": rewards.tolist(), "iterations": iterations, "passes": res.passes,
               "seconds": seconds,
               "ms_per_iteration": 1e3 * seconds / max(1, iterations) if mode == "fixed"
               else None,
               "peak_mb": (peak - base) / 1024}, open(out, "w"))


if __name__ == "__main__":
    main()
