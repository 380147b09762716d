"""What a tabular task will cost before it runs: the memory its largest stage holds, the
threads that may share it, and a warning when the IRL stage is estimated to take long."""

from __future__ import annotations

from typing import Any

from tiebreak.runners import threads
from tiebreak.tasks.tabular_irl import TABULAR_IRL, TabularIRL

NS_PER_STEP = 15.0
"""Nanoseconds per ``(t, s, a)`` of one IRL pass (backward and adjoint sweeps): the scale of
:func:`cost_warning`'s estimate (its figures: docs/results.md)."""
PASSES = (200, 2000)
"""The range of passes a persona's penalty path takes (docs/results.md)."""
LONG_IRL_S = 1800.0
"""Estimated IRL time past which a run says so before it starts."""
RELEARN_BYTES = 24.0
"""Bytes per ``(t, s, a)`` a persona's re-learning holds at its peak (``relearn=ties``: the
true reward's ``Q`` and the recovered reward's backward induction, with their masks)."""
THREADED_TABLES = float(2**30)
"""Personas are judged on threads only while each one's re-learning tables stay within this
(1 GiB; a 300x300 map's are about 9 GiB, and two at once would not fit a 24 GB machine)."""


def _method(cfg: Any) -> TabularIRL:
    """The method of ``irl.name``; one without folds or threads where the name is not a
    tabular method (refused by the task's own check, whichever runs first)."""
    return TABULAR_IRL.get(str(cfg.irl.name), _NO_METHOD)


def _fits_optimal(cfg: Any) -> int:
    """1 where ``relearn.name``'s method fits the optimal policy's rollouts too, else 0."""
    from tiebreak.tasks.tabular_relearn import TABULAR_RELEARNERS

    r = TABULAR_RELEARNERS.get(str(cfg.relearn.name))
    return int(r is not None and r.fits_optimal)


def _not_fitted(*_: Any) -> Any:
    raise AssertionError("no tabular IRL method")


_NO_METHOD = TabularIRL(_not_fitted, linear=False)


def irl_threads(cfg: Any) -> int:
    """Threads fitting linear IRL's cross-validation folds at once (each holds a float
    ``[H, S, A]`` policy table): ``min(runner.workers, irl.folds)`` when the penalty is chosen
    by held-out likelihood, else 1."""
    ic = cfg.irl
    if not _method(cfg).heldout or ic.get("l2") is not None or (
            not ic.get("l2_grid") or int(ic.get("folds") or 0) < 2):
        return 1
    return min(threads(cfg.get("runner")), int(ic.folds))


def evaluate_threads(cfg: Any, hsa: float, plan_bytes: float = 0.0) -> int:
    """Personas the evaluate loop judges at once: ``runner.workers`` (at most one per
    persona), while each one's re-learning tables (:data:`RELEARN_BYTES` per ``(t, s, a)`` of
    ``hsa``, or ``plan_bytes``, a bounded plan's working set, where larger) stay within
    :data:`THREADED_TABLES`; one persona at a time above."""
    n = min(threads(cfg.get("runner")), max(1, len(cfg.personas)))
    return n if max(RELEARN_BYTES * hsa, plan_bytes) <= THREADED_TABLES else 1


def map_bytes(cfg: Any, H: int) -> float | None:
    """Peak bytes of a grid map's run (``env.map`` or ``env.generate``; None for other
    tabular envs): the sparse model (3 successors), the features, and the IRL and policy
    tables over the horizon ``H``."""
    gen = cfg.env.get("generate")
    rows = [r.split() if " " in r.strip() else list(r.strip()) for r in cfg.env.map or []]
    if gen:  # a generated map: every cell but the walls
        cells = int(gen.rows) * int(gen.cols if gen.cols is not None else gen.rows)
        S = int(cells * (1 - float(gen.wall))) + 1
    elif rows:
        chars = [c for r in rows for c in r]
        legend = cfg.env.legend or {}
        walls = sum(1 for c in chars if c in legend and legend[c].wall)
        once_cells = sum(1 for c in chars if c in legend and legend[c].once)
        S = (len(chars) - walls) * 2 ** min(once_cells, 8) + 1
    else:
        return None
    A = 4
    kinds = str(cfg.env.features).split("+")
    F = sum(2 if k in ("state", "cell") else 16 for k in kinds)  # one-hots are sparse
    hsa = float(H) * S * A
    # bytes per (t, s, a) at the peak stage: one float soft policy per thread fitting IRL
    # folds, or two backward inductions' Q at once (relearn=ties) with their masks and the
    # greedy policy's temporaries; the uint8 one-hot policies (optimal, each persona's user and
    # re-learned) are all kept
    fits = max(irl_threads(cfg), min(threads(cfg.get("runner")), len(
        cfg.personas)) if _method(cfg).thread_per_fit is not None else 1)  # folds, or personas
    judged = evaluate_threads(cfg, hsa)  # personas re-learned at once
    transient = hsa * max(8.0 * fits + 8.0, RELEARN_BYTES * judged)
    kept = hsa * (1 + 2 * len(cfg.personas)) + 2 * 8.0 * H * S
    transient += 8.0 * H * S * fits  # Newton's Hessian: D_t per thread
    return 3 * 16.0 * S * A * 3 + 8.0 * S * F + transient + kept


def cost_warning(cfg: Any, mdp: Any) -> str | None:
    """A line when the IRL stage is estimated to take more than :data:`LONG_IRL_S`: a pass
    (backward and adjoint sweeps) covers ``H x S x A`` ``(t, s, a)`` at about
    :data:`NS_PER_STEP` each, and a persona's penalty path takes :data:`PASSES` passes on the
    maps measured (each IRL summary's ``passes``: docs/results.md, "Boltzmann-rational IRL on
    large maps"). None for IRL that has
    no such path (a given ``irl.l2``, deep IRL)."""
    ic = cfg.irl
    if not _method(cfg).heldout or ic.get("l2") is not None:
        return None
    work = float(mdp.horizon) * mdp.n_states * mdp.n_actions
    per_pass = work * NS_PER_STEP * 1e-9
    n = len(cfg.personas) + _fits_optimal(cfg)
    lo, hi = (per_pass * k * n for k in PASSES)
    if hi < LONG_IRL_S:
        return None

    def span(x: float) -> str:
        return f"{x / 60:.0f} min" if x < 5400 else f"{x / 3600:.1f} h"

    return (f"env={cfg.env.name}: an IRL pass covers {work:,.0f} (t, s, a) "
            f"(horizon {mdp.horizon} x {mdp.n_states:,} states x {mdp.n_actions} actions, "
            f"about {per_pass:.1f} s), and {n} fit(s) of {PASSES[0]}-{PASSES[1]:,} passes "
            f"put the irl stage at about {span(lo)} to {span(hi)} on one core; shrink the "
            "map or env.horizon, or give irl.l2 to skip the penalty path")
