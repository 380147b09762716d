"""The tie-break sweep (Tripathi 2023, §3.2): the whole pipeline for each cost δ of
``sweep.costs`` (``env.cost = δ``; every stage is cached, so repeated sweeps are cheap)."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
from omegaconf import DictConfig, OmegaConf

from tiebreak.errors import ConfigError
from tiebreak.evaluation.critical_costs import crossing
from tiebreak.progress import progress


def sweep(cfg: DictConfig, run: Callable[[DictConfig], Any]) -> dict[str, Any]:
    """The tracked persona's verdict per cost and the critical costs where it changes."""
    costs = [float(c) for c in cfg.sweep.costs]
    if not costs:
        raise ConfigError("sweep.costs is empty: give the costs to evaluate, e.g. "
                          "sweep.costs=[0,0.5,1]")
    persona = cfg.sweep.persona or next(iter(cfg.personas))
    if persona not in cfg.personas:
        raise ConfigError(f"sweep.persona={persona} is not a configured persona "
                          f"({', '.join(cfg.personas)})")
    def env_at(c: float) -> Any:
        job = OmegaConf.create(OmegaConf.to_container(cfg, resolve=False))
        job.env.cost = c
        env = OmegaConf.to_container(job.env, resolve=True)
        env.pop("cost")
        return env

    if env_at(0.0) == env_at(1.0):
        raise ConfigError(f"env={cfg.env.name} does not use env.cost (no legend entry "
                          "interpolates ${env.cost}): sweep a task that does, e.g. env=two_routes")
    rows = []
    with progress("tie-break sweep", len(costs)) as advance:
        for i, c in enumerate(costs):
            job = OmegaConf.create(OmegaConf.to_container(cfg, resolve=False))
            job.env.cost = c
            job.plots = False
            res = run(job).summary
            p = res["personas"][persona]
            rows.append({"cost": c, "verdict": p["verdict"], "within_fraction":
                         p["within_fraction"], "within_ci": p.get("within_ci"),
                         "relearned_verdict": p["relearned"]["verdict"],
                         "lower": res["bounds"]["lower"]})
            advance(i)
    order = np.argsort(costs)
    cs = np.array(costs)[order]
    fr = np.array([rows[i]["within_fraction"] for i in order])
    acc, unacc = float(cfg.risk.acceptable), float(cfg.risk.unacceptable)
    return {"persona": persona, "rows": [rows[i] for i in order],
            "critical_cost_acceptable": crossing(cs, fr, acc),
            "critical_cost_unacceptable": crossing(cs, fr, unacc + 1e-12),
            "thresholds": {"acceptable": acc, "unacceptable": unacc}}
