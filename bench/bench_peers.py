"""tiebreak's tabular MaxEnt IRL against a peer's on the same MDP and demonstrations, in one run.

    make bench-peers    # builds .venv-peers (imitation 1.0.1 and its pins) on first use

The peer is HumanCompatibleAI imitation's MCE IRL (``imitation.algorithms.mce_irl.MCEIRL``,
1.0.1). It pins gymnasium 0.29 and stable-baselines3 2.2, so it runs in its own virtual
environment, in a subprocess fed the MDP and the demonstrations as arrays
(``bench/peers/imitation_mce.py``). Every fit runs in a fresh process, so peak memory (the rise
of the resident set over the process's imports) compares like with like.

For each task: milliseconds per iteration (a fixed number of plain gradient iterations, and
each method's own stopping rule), peak memory, and the expected value difference under the true
reward of the policy planned for each recovered reward (exact, by tiebreak's backward
induction on the same model).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
from rich.console import Console
from rich.table import Table

HERE = Path(__file__).resolve().parent
TASKS = {  # name -> (overrides, persona): the true-reward persona of each task
    "grid 5x5, state features": (["env=grid"], "goal_only"),
    "generated 20x20, type features": (["env=generated", "env.generate.rows=20",
                                         "env.generate.cols=20"], "careful"),
}
FIXED = int(__import__("os").environ.get("TIEBREAK_PEERS_FIXED", "200"))  # plain iterations of the per-iteration timing


def task_arrays(overrides: list[str], persona: str, n_demos: int) -> tuple[object, object,
                                                                            dict]:
    """The task, its demonstrations and the arrays a peer needs."""
    from scipy.sparse import issparse

    from tiebreak.api import compose
    from tiebreak.pipeline import Context

    ctx = Context(compose([*overrides, f"demos.n={n_demos}"]))
    task = ctx.task
    mdp = task.mdp
    demos = task.demonstrate(persona, ctx.persona(persona), n_demos, ctx.seeds("demos", persona))
    phi = mdp.features.toarray() if issparse(mdp.features) else np.asarray(mdp.features)
    arrays = {"transitions": np.asarray(mdp.transitions.toarray() if hasattr(
                  mdp.transitions, "toarray") else mdp.transitions, float),
              "features": phi, "start": mdp.start, "horizon": np.array(mdp.horizon),
              "terminal": mdp.terminal, "sink": np.array(mdp.sink),
              "demo_states": demos.states, "demo_actions": demos.actions,
              "demo_lengths": demos.lengths, "gamma": np.array(float(ctx.cfg.irl.gamma))}
    return ctx, demos, arrays


def run_side(python: str, script: Path, arrays: dict, mode: str) -> dict:
    with tempfile.TemporaryDirectory() as d:
        inp, out = Path(d) / "in.npz", Path(d) / "out.json"
        np.savez(inp, **arrays)
        proc = subprocess.run([python, str(script), str(inp), str(out), mode, str(FIXED)],
                              capture_output=True, text=True, timeout=3600)
        if proc.returncode != 0:
            raise SystemExit(f"{script.name} ({mode}) failed:\n{proc.stderr[-3000:]}")
        return json.loads(out.read_text())


def evd(ctx: object, rewards: np.ndarray) -> float:
    """``J*(true) - J(greedy policy for the recovered reward)``, exact, on the task's model."""
    from tiebreak.mdp import expected_return, finite_horizon_vi, greedy_policy

    task = ctx.task
    g = float(ctx.cfg.risk.gamma)
    r = np.asarray(rewards, float) - float(rewards[task.mdp.sink])  # the sink pays 0
    pi = greedy_policy(finite_horizon_vi(task.mdp, r, 1.0)[1])
    return float(task.optimum[1] - expected_return(task.mdp, pi, gamma=g))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--peer-python", default=str(HERE.parent / ".venv-peers" / "bin" / "python"))
    ap.add_argument("--demos", type=int, default=20)
    args = ap.parse_args()
    if not Path(args.peer_python).exists():
        raise SystemExit(f"no peer environment at {args.peer_python}: run `make bench-peers`")
    console = Console(width=150)
    table = Table(title=f"tabular MaxEnt IRL: tiebreak vs imitation 1.0.1 MCE IRL "
                        f"({args.demos} demonstrations of the true-reward persona)")
    for col in ("task", "method", "iterations", "ms/iteration", "fit time", "peak memory",
                "EVD (true reward)", "ratio ms/it (imitation / tiebreak)"):
        table.add_column(col)
    sizes = []
    for name, (overrides, persona) in TASKS.items():
        ctx, demos, arrays = task_arrays(overrides, persona, args.demos)
        P = arrays["transitions"]
        sizes.append(f"{name.split(',')[0]}: {P.shape[0]} x {P.shape[1]}, H {int(arrays['horizon'])}")
        rows = {}
        for label, python, script, mode in (
                ("tiebreak, Adam", sys.executable, HERE / "peers" / "tiebreak_irl.py", "fixed"),
                ("imitation, Adam", args.peer_python, HERE / "peers" / "imitation_mce.py",
                 "fixed"),
                ("tiebreak, defaults", sys.executable, HERE / "peers" / "tiebreak_irl.py",
                 "default"),
                ("imitation, defaults", args.peer_python, HERE / "peers" / "imitation_mce.py",
                 "default")):
            res = run_side(python, script, arrays, mode)
            rows[label] = res
            res["evd"] = evd(ctx, np.asarray(res["rewards"]))
            console.print(f"{name} · {label}: {res['iterations']} iterations, "  # as it comes
                          f"{res['seconds']:.2f} s, peak {res['peak_mb']:.0f} MB, "
                          f"EVD {res['evd']:.3f}")
        fixed_ratio = (rows["imitation, Adam"]["ms_per_iteration"]
                       / rows["tiebreak, Adam"]["ms_per_iteration"])
        for label, res in rows.items():
            ms = res["ms_per_iteration"]
            its = str(res["iterations"]) + (f" ({res['passes']})" if "passes" in res else "")
            table.add_row(name, label, its, "–" if ms is None else f"{ms:.3f}",
                          f"{res['seconds']:.2f} s", f"{res['peak_mb']:.0f} MB",
                          f"{res['evd']:.3f}",
                          f"{fixed_ratio:.1f}x" if label == "imitation, Adam" else "",
                          end_section=label == "imitation, defaults")
    console.print(table)
    console.print("sizes (states x actions, horizon): " + "; ".join(sizes))
    console.print(f"Adam: {FIXED} plain gradient steps each (tiebreak lr 0.1, no penalty; "
                  "imitation lr 0.01, its default), timed per iteration. defaults: tiebreak's "
                  "Newton (<= 32 features) or L-BFGS to a gradient norm of 1e-4 with the L2 "
                  "penalty chosen by 5-fold held-out likelihood (iterations: the final fit's; "
                  "passes in brackets: all, the selection's included); imitation's Adam until its "
                  "occupancy gap is below 1e-3 or 1000 iterations. EVD: the greedy policy for "
                  "each recovered reward, exact, under the true reward. Peak memory: the "
                  "resident set's rise during the fit.")


if __name__ == "__main__":
    main()
