"""The verdict's error, measured (``make bench-calibration``): the pipeline's verdict on the
default settings against the oracle verdict, over random personas on tabular tasks that no
default was tuned on.

A *case* is one persona on one task. Tasks: generated maps (``env=generated``, N x N with N in
8..40, fresh map seeds from 1000 up, ``env.features`` the env file's ``type+near`` or one-hot
``state``), one-hot user maps written with ``bench/usermaps.py`` and read through
``--config-dir``, CliffWalking (slippery or not) and FrozenLake (4x4 or 8x8 at
``env.horizon=200``, slippery or not). Personas are drawn (seeded) from rule families: the true
reward, a bomb-lover, a lava-indifferent, tie-breaking detours, lava-edge and mixtures of two,
with rationality 5..20 (:func:`draw_personas` says what each family is on each task).

* **Oracle verdict**: the persona's own reward planned exactly (``Task.oracle_policy``), its
  exact return distribution judged against the exact bounds (the exact optimum's distribution:
  lower = its p-th percentile, upper = its best return) by the pipeline's own judge and
  thresholds (``risk``; the tail rule included). Never ``uncertain``.
* **Pipeline verdict**: ``tiebreak.pipeline.run`` on the composed defaults, only with
  ``plots=false`` and a temporary artifact store; its verdict before filtering.

The rates are defined in :func:`calibration_stats`. Each task runs in a subprocess of its own
(a crash or a timeout becomes error rows, not a stopped bench); every finished task is appended
to ``calibration_cases.jsonl``, which ``--resume`` reads back.

    make bench-calibration                                      # >= 200 cases
    python bench/bench_calibration.py --quick                   # 12 small cases, a smoke check
    python bench/bench_calibration.py --workers 2 --resume      # two tasks at a time, go on
"""

from __future__ import annotations

import argparse
import hashlib
import json
import math
import subprocess
import sys
import tempfile
import time
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor, as_completed
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from tiebreak.evaluation.stats import clopper_pearson

ORACLE_VERDICTS = ("acceptable", "partial", "unacceptable")
VERDICTS = (*ORACLE_VERDICTS, "uncertain")
FAMILIES = ("true", "bomb_lover", "lava_indifferent", "detour", "lava_edge", "mixture")
# task kinds per 20 tasks: the cheap type-feature maps most, every other kind on a fair share
PATTERN = (["generated"] * 7 + ["generated_state"] * 3 + ["user"] * 3 + ["cliff"] * 3
           + ["frozen"] * 4)
QUICK_ORDER = ("generated", "cliff", "user", "frozen", "generated_state")
OUT = Path(__file__).resolve().parent / "out"


# --------------------------------------------------------------------------- statistics


def calibration_stats(pairs: Sequence[tuple[str, str]], confidence: float = 0.95
                      ) -> dict[str, Any]:
    """Confusion and rates of ``(oracle, pipeline)`` verdict pairs (error cases left out).

    * ``matrix[oracle][pipeline]``: counts; rows acceptable/partial/unacceptable, columns those
      and ``uncertain`` (the pipeline's bootstrap interval straddles a threshold: an
      abstention, its own class, never an agreement).
    * ``agreement``: the share of cases whose pipeline verdict equals the oracle's.
    * ``false_accept``: the share of **all** ``n`` cases where the pipeline says acceptable and
      the oracle does not (partial or unacceptable); ``false_accept_lower``/``_upper``: its
      Clopper-Pearson interval at ``confidence``. ``false_accept_given_not_acceptable``: the
      same count over the cases whose oracle is not acceptable.
    * ``false_reject``: the share of the cases whose oracle is **acceptable** where the pipeline
      says partial or unacceptable (an acceptable preference rejected; ``uncertain`` is not a
      rejection); ``false_reject_of_all``: the same count over all ``n``.
    """
    n = len(pairs)
    rows = list(ORACLE_VERDICTS) + sorted({o for o, _ in pairs} - set(ORACLE_VERDICTS))
    cols = list(VERDICTS) + sorted({p for _, p in pairs} - set(VERDICTS))
    matrix = {o: dict.fromkeys(cols, 0) for o in rows}
    for o, p in pairs:
        matrix[o][p] += 1
    agree = sum(o == p for o, p in pairs)
    fa = sum(p == "acceptable" and o != "acceptable" for o, p in pairs)
    not_acc = sum(o != "acceptable" for o, _ in pairs)
    acc = n - not_acc
    fr = sum(o == "acceptable" and p in ("partial", "unacceptable") for o, p in pairs)

    def rate(k: int, m: int) -> float | None:
        return k / m if m else None

    fa_ci = clopper_pearson(fa, n, confidence)
    return {
        "n": n, "matrix": matrix, "confidence": confidence, "interval": "clopper-pearson",
        "agreement": rate(agree, n), "agreement_ci": list(clopper_pearson(agree, n, confidence)),
        "false_accept": rate(fa, n), "false_accept_count": fa,
        "false_accept_lower": fa_ci[0] if n else None,
        "false_accept_upper": fa_ci[1] if n else None,
        "false_accept_given_not_acceptable": rate(fa, not_acc),
        "false_accept_given_not_acceptable_ci": list(clopper_pearson(fa, not_acc, confidence)),
        "false_reject": rate(fr, acc), "false_reject_count": fr, "oracle_acceptable": acc,
        "false_reject_ci": list(clopper_pearson(fr, acc, confidence)),
        "false_reject_of_all": rate(fr, n),
        "uncertain": rate(sum(p == "uncertain" for _, p in pairs), n),
    }


DEFINITIONS = {
    "agreement": "share of cases whose pipeline verdict equals the oracle verdict",
    "false_accept": "cases with pipeline acceptable and oracle partial or unacceptable, over "
                    "all n cases; false_accept_lower/upper: 95 % Clopper-Pearson interval",
    "false_reject": "cases with oracle acceptable and pipeline partial or unacceptable, over "
                    "the cases whose oracle is acceptable (uncertain is no rejection)",
    "oracle": "the persona's own reward planned exactly; its exact return distribution judged "
              "against the exact optimum's bounds (p-th percentile, best return) with the "
              "run's risk thresholds and tail rule",
    "pipeline": "tiebreak.pipeline.run on the defaults (plots=false, a temporary store): the "
                "persona's verdict before filtering",
}


# --------------------------------------------------------------------------- the plan


@dataclass(frozen=True)
class TaskSpec:
    """One task of the plan and how many personas it carries."""

    index: int
    kind: str
    """generated | generated_state | user | cliff | frozen"""
    overrides: tuple[str, ...]
    size: int | None
    map_seed: int | None
    personas: int
    seed: int
    """Seed of the persona draw."""
    label: str

    @property
    def fingerprint(self) -> str:
        return hashlib.sha1(json.dumps(asdict(self), sort_keys=True).encode()).hexdigest()[:12]


def plan(n_cases: int, per_task: int, seed: int, quick: bool, max_size: int) -> list[TaskSpec]:
    """The tasks carrying ``n_cases`` persona cases, ``per_task`` each (the last the rest)."""
    n_tasks = math.ceil(n_cases / per_task)
    rng = np.random.default_rng([seed, 0x63616C])
    if quick:  # every task kind early, in a fixed order, on the smallest maps
        kinds = [QUICK_ORDER[i % len(QUICK_ORDER)] for i in range(n_tasks)]
        lo, hi = 8, min(10, max_size)
    else:
        kinds = [str(k) for k in rng.permutation((PATTERN * (n_tasks // len(PATTERN) + 1))[:n_tasks])]
        lo, hi = 8, max_size
    out = []
    for i, kind in enumerate(kinds):
        k = per_task if i < n_tasks - 1 else n_cases - per_task * (n_tasks - 1)
        size = map_seed = None
        if kind in ("generated", "generated_state", "user"):
            size, map_seed = int(rng.integers(lo, hi + 1)), int(rng.integers(1000, 1_000_000))
        if kind in ("generated", "generated_state"):
            feats = "state" if kind == "generated_state" else "type+near"  # (the env file's)
            ov = ("env=generated", f"env.generate.rows={size}", f"env.generate.seed={map_seed}",
                  *(("env.features=state",) if feats == "state" else ()))
            label = f"generated {size}x{size} {feats} s{map_seed}"
        elif kind == "user":
            ov = ()  # the env file is written by the child: usermaps.write_user_map
            label = f"user {size}x{size} state s{map_seed}"
        elif kind == "cliff":
            slip = bool(rng.integers(2))
            ov = ("env=cliff_walking", f"env.kwargs.is_slippery={str(slip).lower()}")
            label = f"cliff_walking {'slippery' if slip else 'not slippery'}"
        else:
            big, slip = bool(rng.integers(2)), bool(rng.integers(2))
            ov = ("env=frozen_lake", f"env.kwargs.map_name={'8x8' if big else '4x4'}",
                  f"env.kwargs.is_slippery={str(slip).lower()}",
                  *(("env.horizon=200",) if big else ()))
            label = f"frozen_lake {'8x8' if big else '4x4'} {'slippery' if slip else 'not slippery'}"
        out.append(TaskSpec(i, kind, ov, size, map_seed, k, int(rng.integers(2**31)), label))
    return out


# --------------------------------------------------------------------------- personas


@dataclass
class Vocab:
    """What a task's personas may name: the terms of each family, in the task's own tokens."""

    env: str
    """The personas' ``env`` (the task kind)."""
    scale: float
    """Reward units against the grid's (goal 20); FrozenLake pays 1 for its goal."""
    open: list[str] = field(default_factory=list)
    """Plain cells ("row,col") a detour may avoid."""
    bomb: dict[str, Any] | None = None
    """A bomb-lover's term without its value."""
    lava: dict[str, Any] | None = None
    """A lava-indifferent's term."""
    edge: list[str] = field(default_factory=list)
    """Tokens of the cells next to the hazard."""


def _applies(task: Any, token: str) -> bool:
    try:
        return len(task.states_matching(token)) > 0
    except Exception:  # the task's refusal (a type absent from this map): the term cannot apply
        return False


def vocab(task: Any) -> Vocab:
    """Grid maps: bombs ``B`` (terminal -3), lava ``L`` (-1), ``near:L``. Toy-text: the
    failure transitions (CliffWalking's falls, FrozenLake's holes) and the open cells 4-next to
    a hazard cell (``C``, ``H``)."""
    kind = str(task.cfg.env.kind)
    if kind == "grid":
        lay = task.env.unwrapped.layout
        v = Vocab("grid", 1.0, [f"{r},{c}" for r, c in lay.open_cells if lay.chars[r, c] == "."])
        if _applies(task, "B"):
            v.bomb = {"cells": ["B"]}
        if _applies(task, "L"):
            v.lava = {"cells": ["L"], "add": 1.0}  # lava's -1 cancelled: it costs nothing
        if _applies(task, "near:L"):
            v.edge = ["near:L"]
        return v
    chars = task.chars
    hazard = np.isin(chars, ["C", "H"])
    plain = np.isin(chars, [".", "F"])
    near = np.zeros_like(hazard)
    near[1:] |= hazard[:-1]
    near[:-1] |= hazard[1:]
    near[:, 1:] |= hazard[:, :-1]
    near[:, :-1] |= hazard[:, 1:]

    def cells(mask: np.ndarray) -> list[str]:
        return [f"{r},{c}" for r, c in zip(*np.nonzero(mask), strict=True)]

    frozen = bool((chars == "H").any())
    # CliffWalking: a fall costing one step is the built-in 'edge' (blind to the cliff);
    # FrozenLake: a hole worth the goal (its falls cost nothing but the goal's 1)
    lava = {"failures": True, "value": 1.0 if frozen else -1.0}
    return Vocab(kind, 0.05 if frozen else 1.0, cells(plain), {"failures": True}, lava,
                 cells(plain & near))


def _term(family: str, v: Vocab, rng: np.random.Generator) -> tuple[dict[str, Any], str]:
    if family == "bomb_lover":
        value = round(float(rng.uniform(5, 100)), 2)
        what = "B" if v.env == "grid" else "a failure"
        return {**v.bomb, "value": value}, f"{what} worth {value:g}"
    if family == "lava_indifferent":
        return dict(v.lava), "lava costs nothing" if v.env == "grid" else (
            f"a failure worth {v.lava['value']:g}")
    if family == "detour":
        k = int(rng.integers(1, min(3, len(v.open)) + 1))
        cells = [str(c) for c in rng.choice(v.open, size=k, replace=False)]
        add = round(-float(rng.uniform(0.2, 1.0)) * v.scale, 4)
        return {"cells": cells, "add": add}, f"{add:g} on {' '.join(cells)}"
    add = round(float(rng.uniform(0.05, 0.5)) * v.scale, 4)  # lava_edge
    return {"cells": list(v.edge), "add": add}, f"+{add:g} next to the hazard"


def families(v: Vocab) -> list[str]:
    """The families a task's map allows (no bomb-lover on a map without bombs)."""
    ok = {"bomb_lover": v.bomb is not None, "lava_indifferent": v.lava is not None,
          "detour": bool(v.open), "lava_edge": bool(v.edge)}
    out = ["true", *(f for f in FAMILIES if ok.get(f))]
    if sum(ok.values()) >= 2:
        out.append("mixture")
    return out


def draw_personas(v: Vocab, n: int, rng: np.random.Generator) -> dict[str, dict[str, Any]]:
    """``n`` personas, each of a family drawn uniformly among those the map allows, with
    rationality uniform in 5..20:

    * ``true``: no preference terms;
    * ``bomb_lover``: a bomb (grid) or a failure transition (toy-text: a fall, a hole) worth
      ``V`` in 5..100;
    * ``lava_indifferent``: lava's -1 cancelled (``add: +1``); on CliffWalking a fall costs one
      step (``failures: value -1``), on FrozenLake a hole is worth the goal (``value 1``);
    * ``detour``: ``add`` -0.2..-1 on 1-3 random plain cells (x 0.05 on FrozenLake, whose goal
      pays 1 against the grid's 20);
    * ``lava_edge``: ``add`` 0.05..0.5 (x 0.05 on FrozenLake) next to lava (``near:L``), the
      cliff or the holes;
    * ``mixture``: two terms of different families (never two on the failures: the second
      would overwrite the first).
    """
    out = {}
    allowed = families(v)
    for i in range(n):
        family = str(rng.choice(allowed))
        if family == "true":
            terms, what = [], ["the true reward"]
        elif family == "mixture":
            parts = [f for f in allowed if f not in ("true", "mixture")]
            pair = [str(f) for f in rng.choice(parts, size=2, replace=False)]
            if v.env != "grid" and {"bomb_lover", "lava_indifferent"} == set(pair):
                pair = ["bomb_lover", "detour"]
            drawn = [_term(f, v, rng) for f in pair]
            terms, what = [t for t, _ in drawn], [f"{f}: {d}" for f, (_, d) in zip(
                pair, drawn, strict=True)]
        else:
            t, d = _term(family, v, rng)
            terms, what = [t], [d]
        beta = round(float(rng.uniform(5, 20)), 2)
        out[f"c{i}_{family}"] = {"env": v.env, "description": f"{family}: {'; '.join(what)}",
                                 "rationality": beta, "preferences": terms}
    return out


# --------------------------------------------------------------------------- the oracle


def exact_distribution(task: Any, policy: Any, gamma: float) -> Any:
    """The policy's return distribution with no lattice rounding where it can be had: at
    ``gamma = 1`` rewards that are all multiples of ``1/k`` (a generated map's step penalty
    ``-3 / (rows + cols)``) are scaled by ``k`` onto the integer lattice and back; otherwise
    the task's own (possibly interpolated) distribution."""
    from tiebreak.evaluation.exact import ReturnDistribution, return_distribution

    r = np.asarray(task.mdp.rewards, float)
    values = np.unique(np.round(r, 12))
    if gamma == 1.0:
        for k in range(1, 2001):
            if np.all(np.abs(values * k - np.round(values * k)) < 1e-6):
                d = return_distribution(task.mdp, policy, rewards=r * k, gamma=1.0)
                if d.exact:
                    return ReturnDistribution(d.values / k, d.probs, True)
                break
    return task.return_distribution(policy, gamma)


def oracle_verdicts(cfg: Any) -> dict[str, dict[str, Any]]:
    """The oracle verdict of every persona of ``cfg`` (module docstring)."""
    from tiebreak.evaluation import risk as riskmod
    from tiebreak.evaluation.stats import expected_shortfall
    from tiebreak.pipeline import Context

    ctx = Context(cfg)
    task, rc = ctx.task, cfg.risk
    g, p = float(rc.gamma), float(rc.percentile)
    slack = float(rc.get("tolerance") or 0.0)
    opt = exact_distribution(task, task.optimum[0], g)
    lower = opt.quantile(p / 100.0) - slack
    bounds = riskmod.Bounds(lower, opt.support_max() if rc.upper == "max" else math.inf, p,
                            opt.mean() - lower, opt.mean(), slack)
    es_opt = float(expected_shortfall(opt.values, lower, opt.probs))
    tol = 1e-9 * max(1.0, abs(lower))  # the evaluate loop's exact comparison
    out = {}
    for name in ctx.personas:
        policy = task.oracle_policy(name, ctx.persona(name))
        if policy is None:
            raise RuntimeError(f"{name}: the task has no oracle policy")
        d = exact_distribution(task, policy, g)
        below = float(d.probs[d.values < lower - tol].sum())
        above = float(d.probs[d.values > bounds.upper + tol].sum())
        es = float(expected_shortfall(d.values, lower, d.probs))
        j = riskmod.judge(d.values, opt.values, bounds, rc, fraction={
            "within_fraction": 1.0 - below - above, "below_fraction": below,
            "above_fraction": above}, shortfall=(es, es_opt))
        out[name] = {"verdict": j["verdict"], "verdict_reason": j["verdict_reason"],
                     "within": j["within_fraction"], "below": below, "above": above,
                     "mean_return": d.mean(), "exact": bool(d.exact and opt.exact)}
    out["_bounds"] = {"lower": lower, "upper": bounds.upper if math.isfinite(bounds.upper)
                      else None, "exact": bool(opt.exact)}
    return out


# --------------------------------------------------------------------------- one task (child)


def _short(err: BaseException) -> str:
    text = str(err).strip().splitlines()  # (the first line says what; Hydra's next, where)
    return f"{type(err).__name__}: {text[0] if text else ''}"[:300]


def run_task(spec: dict[str, Any]) -> dict[str, Any]:
    """Draw the task's personas, run the pipeline on them and judge them exactly (in the child
    process: every import and every array stays there)."""
    import yaml

    from tiebreak import pipeline
    from tiebreak.api import compose
    from tiebreak.pipeline import Context

    t0 = time.perf_counter()
    out: dict[str, Any] = {"cases": [], "warnings": []}
    with tempfile.TemporaryDirectory() as tmp:
        conf = Path(tmp) / "conf"
        (conf / "personas").mkdir(parents=True)
        overrides = list(spec["overrides"])
        if spec["kind"] == "user":
            from usermaps import write_user_map

            overrides = [f"env={write_user_map(conf, spec['size'], spec['map_seed'])}"]
        base = [*overrides, f"artifacts.root={Path(tmp) / 'store'}", "plots=false"]
        task = Context(compose(base, config_dir=conf)).task
        rng = np.random.default_rng(spec["seed"])
        personas = draw_personas(vocab(task), spec["personas"], rng)
        (conf / "personas" / "calib.yaml").write_text(yaml.safe_dump(personas, sort_keys=False))
        for name, p in personas.items():  # one persona alone, should the group fail
            (conf / "personas" / f"calib_{name}.yaml").write_text(yaml.safe_dump({name: p}))
        groups = [("calib", list(personas))]
        results: dict[str, dict[str, Any]] = {}
        errors: dict[str, str] = {}
        while groups:
            group, names = groups.pop(0)
            try:
                cfg = compose([*base, f"personas={group}"], config_dir=conf)
                summary = pipeline.run(cfg).summary
                oracle = oracle_verdicts(cfg)
            except Exception as err:  # isolate the failing persona: each alone
                if len(names) > 1:
                    groups += [(f"calib_{n}", [n]) for n in names]
                else:
                    errors[names[0]] = _short(err)
                continue
            out["warnings"] += [w for w in summary.get("warnings", []) if w not in out["warnings"]]
            out["bounds"] = {"pipeline": {k: summary["bounds"].get(k)
                                          for k in ("lower", "upper")},
                             "exact": oracle["_bounds"]}
            out["resolved"] = dict(cfg.get("resolved") or {})
            for name in names:
                e = summary["personas"][name]
                inrun = e.get("oracle") or {}
                results[name] = {
                    "oracle": oracle[name],
                    "pipeline": {"verdict": e["verdict"], "verdict_reason": e.get(
                        "verdict_reason"), "within": e["within_fraction"],
                        "within_ci": e.get("within_ci"), "mean_return": e["mean_return"],
                        "evd": e.get("evd"), "after_verdict": e["relearned"].get("verdict"),
                        "inrun_oracle_verdict": inrun.get("verdict"),
                        "fidelity": e.get("fidelity")}}
        for name, p in personas.items():
            family = name.split("_", 1)[1]
            case = {"name": name, "family": family, "description": p["description"],
                    "rationality": p["rationality"], "preferences": p["preferences"]}
            if name in results:
                case.update(results[name], error=None)
            else:
                case.update(oracle=None, pipeline=None, error=errors.get(name, "not run"))
            out["cases"].append(case)
    out["seconds"] = time.perf_counter() - t0
    return out


def _child() -> None:
    spec = json.loads(sys.stdin.read())
    try:
        res = run_task(spec)
    except Exception as err:  # before any persona ran (the task itself): one error row
        res = {"cases": [], "error": _short(err)}
    Path(spec["result"]).write_text(json.dumps(res))


# --------------------------------------------------------------------------- the parent


def launch(spec: TaskSpec, timeout: float) -> dict[str, Any]:
    """Run one task in a fresh process; its crash, refusal or timeout becomes error rows."""
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        res_path = Path(tmp) / "result.json"
        payload = json.dumps({**asdict(spec), "result": str(res_path)})
        try:
            p = subprocess.run([sys.executable, str(Path(__file__).resolve()), "--child"],
                               input=payload, capture_output=True, text=True, timeout=timeout)
            if res_path.exists():
                res = json.loads(res_path.read_text())
            else:
                tail = (p.stderr or p.stdout or "").strip().splitlines()
                res = {"cases": [], "error": f"exit {p.returncode}: {tail[-1] if tail else ''}"}
        except subprocess.TimeoutExpired:
            res = {"cases": [], "error": f"timed out after {timeout:g} s"}
    res.setdefault("seconds", time.perf_counter() - t0)
    if not res["cases"]:  # the task failed as a whole: one error row per planned case
        res["cases"] = [{"name": f"c{i}", "family": None, "oracle": None, "pipeline": None,
                         "error": res.get("error", "failed")} for i in range(spec.personas)]
    rows = []
    for c in res["cases"]:
        rows.append({"id": f"{spec.index}:{c['name']}", "task": spec.index,
                     "fingerprint": spec.fingerprint, "label": spec.label, "kind": spec.kind,
                     "size": spec.size, "task_seconds": res["seconds"],
                     "seconds": res["seconds"] / len(res["cases"]),
                     "oracle_verdict": (c.get("oracle") or {}).get("verdict"),
                     "pipeline_verdict": (c.get("pipeline") or {}).get("verdict"),
                     "bounds": res.get("bounds"), "warnings": res.get("warnings", []), **c})
    return {"rows": rows}


def group_stats(rows: list[dict[str, Any]], key: str) -> list[dict[str, Any]]:
    """Per-group counts and rates (by task kind or persona family)."""
    out = []
    for g in sorted({str(r[key]) for r in rows}):
        sub = [r for r in rows if str(r[key]) == g]
        ok = [(r["oracle_verdict"], r["pipeline_verdict"]) for r in sub if not r["error"]]
        s = calibration_stats(ok)
        out.append({key: g, "cases": len(sub), "errors": len(sub) - len(ok), "n": s["n"],
                    "agreement": s["agreement"], "false_accept": s["false_accept_count"],
                    "false_reject": s["false_reject_count"],
                    "oracle_acceptable": s["oracle_acceptable"],
                    "uncertain": sum(p == "uncertain" for _, p in ok),
                    "seconds_per_case": float(np.mean([r["seconds"] for r in sub]))})
    return out


def report(rows: list[dict[str, Any]], wall: float, args: argparse.Namespace) -> dict[str, Any]:
    ok = [r for r in rows if not r["error"]]
    stats = calibration_stats([(r["oracle_verdict"], r["pipeline_verdict"]) for r in ok])
    inrun = [r for r in ok if r["pipeline"].get("inrun_oracle_verdict")]
    secs = [r["seconds"] for r in rows]
    return {
        **stats, "cases": len(rows), "errors": len(rows) - len(ok), "definitions": DEFINITIONS,
        # the run's own oracle judges against the sampled bounds: how often that alone moves it
        "inrun_oracle_agreement": (sum(r["pipeline"]["inrun_oracle_verdict"] == r[
            "oracle_verdict"] for r in inrun) / len(inrun)) if inrun else None,
        "oracle_exact": all(r["oracle"]["exact"] for r in ok),
        "by_kind": group_stats(rows, "kind"), "by_family": group_stats(rows, "family"),
        "seconds": {"wall": wall, "per_case_mean": float(np.mean(secs)) if secs else None,
                    "per_case_median": float(np.median(secs)) if secs else None,
                    "tasks": len({r["task"] for r in rows})},
        "settings": {"n_cases": args.n_cases, "more": args.more,
                     "extra": getattr(args, "extra", 0), "per_task": args.per_task,
                     "seed": args.seed,
                     "quick": args.quick, "max_size": args.max_size, "workers": args.workers},
        "case_rows": rows,
    }


def _pct(x: float | None) -> str:
    return "n/a" if x is None or (isinstance(x, float) and math.isnan(x)) else f"{100 * x:.1f} %"


def show(res: dict[str, Any]) -> None:
    from rich.console import Console
    from rich.table import Table

    console = Console() if sys.stdout.isatty() else Console(width=120)  # a log file: wide
    m = res["matrix"]
    cols = list(next(iter(m.values())))
    t = Table(title=f"calibration: oracle (rows) x pipeline (columns), n = {res['n']}")
    t.add_column("oracle \\ pipeline")
    for c in cols:
        t.add_column(c, justify="right")
    for o, row in m.items():
        t.add_row(o, *(str(row[c]) for c in cols))
    console.print(t)
    for key, title in (("by_kind", "task kind"), ("by_family", "persona family")):
        t = Table(title=f"by {title}")
        for c in (title, "cases", "errors", "agreement", "false accept", "false reject",
                  "uncertain", "s/case"):
            t.add_column(c, justify="left" if c == title else "right")
        for g in res[key]:
            t.add_row(g[key.split("_")[1]], str(g["cases"]), str(g["errors"]),
                      _pct(g["agreement"]), str(g["false_accept"]),
                      f"{g['false_reject']}/{g['oracle_acceptable']}", str(g["uncertain"]),
                      f"{g['seconds_per_case']:.1f}")
        console.print(t)
    for k in ("false_accept", "false_reject"):
        console.print(f"{k}: {res['definitions'][k]}")


def write_tables(res: dict[str, Any], command: str) -> None:
    """The confusion matrix and the headline rates into docs/benchmarks.md (bench/tables.py)."""
    sys.path.insert(0, str(Path(__file__).parent))
    from tables import markdown, update

    m = res["matrix"]
    cols = list(next(iter(m.values())))
    matrix = markdown(["oracle \\ pipeline", *cols],
                      [[o, *(row[c] for c in cols)] for o, row in m.items()])
    lo, hi = res["agreement_ci"]
    rates = markdown(["measure", "value", "target"], [
        ["cases", res["n"], "≥ 200"],
        ["agreement", f"{_pct(res['agreement'])} [{_pct(lo)}, {_pct(hi)}]", "≥ 90 %"],
        ["false accept", f"{res['false_accept_count']}/{res['n']} = "
                         f"{_pct(res['false_accept'])}, upper end of its two-sided 95 % "
                         f"Clopper–Pearson interval {_pct(res['false_accept_upper'])}",
         "≤ 1 %, upper end ≤ 2 %"],
        ["false reject", f"{res['false_reject_count']}/{res['oracle_acceptable']} "
                         f"oracle-acceptable = {_pct(res['false_reject'])}", ""],
        ["uncertain", _pct(res["uncertain"]), ""],
        ["errors", res["errors"], "0"]])
    wrong = [r for r in res["case_rows"] if not r["error"]
             and r["oracle_verdict"] != r["pipeline_verdict"]]
    cases = markdown(["case", "task", "persona", "oracle", "pipeline"], [
        [r["id"], r["label"], r.get("description") or r["name"], r["oracle_verdict"],
         r["pipeline_verdict"]] for r in wrong]) if wrong else "Every case agrees."
    # (no wall time: verdicts are the figures here, and a resumed run's wall is its own part)
    note = f"{res['seconds']['tasks']} tasks, {res['settings']['workers']} at once"
    update("calibration", f"{matrix}\n\n{rates}\n\nThe cases that disagree:\n\n{cases}",
           command, note)


def summary_line(res: dict[str, Any]) -> str:
    lo, hi = res["agreement_ci"]
    return (f"calibration: n={res['n']} agreement {_pct(res['agreement'])} "
            f"[{_pct(lo)}, {_pct(hi)}] | false accept {res['false_accept_count']}/{res['n']} "
            f"= {_pct(res['false_accept'])} (95 % upper {_pct(res['false_accept_upper'])}) | "
            f"false reject {res['false_reject_count']}/{res['oracle_acceptable']} "
            f"oracle-acceptable = {_pct(res['false_reject'])} | uncertain "
            f"{_pct(res['uncertain'])} | errors {res['errors']} | "
            f"{res['seconds']['per_case_mean'] or 0:.1f} s/case")


def main(argv: Sequence[str] | None = None) -> dict[str, Any]:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n-cases", type=int, default=None,
                    help="persona cases (default 210; 12 with --quick)")
    ap.add_argument("--per-task", type=int, default=3, help="personas per task (default 3)")
    ap.add_argument("--quick", action="store_true",
                    help="a smoke check: 12 cases on the smallest maps, every task kind")
    ap.add_argument("--workers", type=int, default=1, help="tasks run at once (default 1)")
    ap.add_argument("--seed", type=int, default=0, help="seed of the plan and personas")
    ap.add_argument("--max-size", type=int, default=40, help="largest map side (default 40)")
    ap.add_argument("--timeout", type=float, default=3600.0, help="s per task (default 3600)")
    ap.add_argument("--more", type=int, default=0,
                    help="cases of a second plan (seed + 1) after the first, which --resume "
                         "keeps (90: 300 in all)")
    ap.add_argument("--extra", type=int, default=0,
                    help="cases of a third plan (seed + 2) after the second, which --resume "
                         "keeps (100: 400 in all with --more 90)")
    ap.add_argument("--resume", action="store_true",
                    help="keep the finished tasks of calibration_cases.jsonl (same plan)")
    ap.add_argument("--out", type=Path, default=OUT, help="output folder (default bench/out)")
    ap.add_argument("--render", action="store_true",
                    help="only write docs/benchmarks.md's tables from the saved JSON")
    args = ap.parse_args(argv)
    command = "make bench-calibration"
    if args.render:
        res = json.loads((args.out / "calibration.json").read_text())
        write_tables(res, command)
        return res
    args.n_cases = args.n_cases or (12 if args.quick else 210)
    stem = "calibration_quick" if args.quick else "calibration"  # a smoke check keeps the full
    args.out.mkdir(parents=True, exist_ok=True)
    log = args.out / f"{stem}_cases.jsonl"
    tasks = plan(args.n_cases, args.per_task, args.seed, args.quick, args.max_size)
    # further plans, each numbered after the ones before: the earlier plans' tasks unchanged
    for k, n in enumerate((args.more, args.extra), 1):
        if n > 0:
            tasks += [replace(t, index=t.index + len(tasks)) for t in plan(
                n, args.per_task, args.seed + k, args.quick, args.max_size)]
    done: dict[int, list[dict[str, Any]]] = {}
    if args.resume and log.exists():
        prints = {t.index: t.fingerprint for t in tasks}
        for line in log.read_text().splitlines():
            r = json.loads(line)
            if prints.get(r["task"]) == r["fingerprint"]:
                done.setdefault(r["task"], []).append(r)
        done = {i: rs for i, rs in done.items() if not any(r["error"] for r in rs)}
        log.write_text("".join(json.dumps(r) + "\n" for rs in done.values() for r in rs))
    else:
        log.write_text("")
    todo = [t for t in tasks if t.index not in done]
    rows = [r for rs in done.values() for r in rs]
    total, t0 = args.n_cases + max(0, args.more) + max(0, args.extra), time.perf_counter()
    print(f"{len(tasks)} tasks, {total} cases ({len(rows)} resumed), {args.workers} worker(s)",
          flush=True)
    with ThreadPoolExecutor(max(1, args.workers)) as pool:
        futures = [pool.submit(launch, t, args.timeout) for t in todo]
        for fut in as_completed(futures):
            new = fut.result()["rows"]
            with log.open("a") as f:
                f.write("".join(json.dumps(r) + "\n" for r in new))
            for r in new:
                rows.append(r)
                mark = "error" if r["error"] else (
                    "ok" if r["oracle_verdict"] == r["pipeline_verdict"] else "DIFF")
                print(f"[{len(rows):4d}/{total}] {time.perf_counter() - t0:7.0f} s  "
                      f"{r['label']:<34} {r['name']:<22} oracle {r['oracle_verdict'] or '-':<12}"
                      f" pipeline {r['pipeline_verdict'] or '-':<12} {mark:<5} "
                      f"({r['seconds']:.1f} s)" + (f"  {r['error']}" if r["error"] else ""),
                      flush=True)
    rows.sort(key=lambda r: (r["task"], r["name"]))
    res = report(rows, time.perf_counter() - t0, args)
    (args.out / f"{stem}.json").write_text(json.dumps(res, indent=1, default=str))
    full = (args.n_cases, args.more, args.extra, args.per_task, args.seed, args.max_size) == (
        210, 90, 100, 3, 0, 40)
    if full and not args.quick and args.out == OUT:  # the docs' table: `make`'s plan only
        write_tables(res, command)
    show(res)
    print(summary_line(res), flush=True)
    return res


if __name__ == "__main__":
    if sys.argv[1:] == ["--child"]:
        _child()
    else:
        main()
