"""A self-contained HTML page of a run: config, bounds, verdicts with intervals, every plot
(embedded as base64 PNG), the tie-break sweep when present, and provenance."""

from __future__ import annotations

import base64
import html
import json
from typing import Any


def _table(headers: list[str], rows: list[list[Any]]) -> str:
    head = "".join(f"<th>{html.escape(str(h))}</th>" for h in headers)
    body = "".join("<tr>" + "".join(f"<td>{html.escape(_fmt(c))}</td>" for c in r) + "</tr>"
                   for r in rows)
    return (f'<div class="wide"><table><thead><tr>{head}</tr></thead><tbody>{body}</tbody>'
            "</table></div>")  # (a wide table scrolls inside the page, never past it)


def _listed_pngs(art: Any | None) -> list:
    """The PNG files an artifact's manifest lists (a file put there by hand is not shown)."""
    if art is None:
        return []
    listed = art.manifest.get("files", {})
    return [art.path / n for n in sorted(listed) if n.endswith(".png")]


def _fmt(x: Any) -> str:
    if x is None:
        return "–"
    if isinstance(x, float):
        return f"{x:.3f}"
    if isinstance(x, list) and len(x) == 2 and all(isinstance(v, float | None) for v in x):
        return "[" + ", ".join("–" if v is None else f"{v:.3f}" for v in x) + "]"
    return str(x)


def render(evaluate: Any, upstream: dict[str, Any], figures: Any | None, sweep: Any | None,
           config_yaml: str) -> str:
    """``evaluate``/``figures``/``sweep``: artifacts (``figures``, ``sweep`` may be None);
    ``upstream``: stage -> artifact (provenance)."""
    parts = [
        "<!doctype html><html><head><meta charset='utf-8'><title>tiebreak report</title>",
        "<style>body{font-family:sans-serif;max-width:1100px;margin:2em auto;padding:0 1em}"
        ".wide{overflow-x:auto;max-width:100%}"
        "table{border-collapse:collapse;margin:1em 0}td,th{border:1px solid #ccc;padding:4px 8px;"
        "font-size:13px}th{background:#f3f3f3}img{max-width:100%;margin:0.5em 0}"
        "pre{background:#f7f7f7;padding:1em;overflow:auto;font-size:12px}</style></head><body>",
        "<h1>tiebreak report</h1>",
    ]
    if evaluate is None:
        parts.append("<p>Only the tie-break sweep has run for this config: `tiebreak run` adds "
                     "the evaluation.</p>")
    else:
        parts += _evaluation(evaluate, figures)
    parts += _sweep_and_provenance(sweep, upstream, config_yaml)
    return "\n".join(parts)


CAPTIONS = {
    "returns": "{p}: true-return distributions of the optimal policy and the user policy, before "
               "and after filtering; the shaded band is the risk bounds",
    "reward": "{p}: the reward IRL recovered, per state. A cell with several states has one "
              "panel per state layer: on the grid the layer is what was already collected "
              "(layer 0 before any one-shot +1, layer k after the one-shot cells of the bits of "
              "k); on a toy-text task a layer is a shadow copy of a state reached with another "
              "reward (docs/tasks.md)",
    "visitation": "{p}: expected visits per episode of the user policy, before and after "
                  "filtering",
    "risk": "{p}: per-state risk, P(return out of bounds | state visited), user minus optimal",
    "irl_curves": "IRL: the objective and its gradient norm per optimiser step, every persona",
    "feature_means": "mean features per step of the optimal policy and of each persona's "
                     "demonstrations",
    "cost_sweep": "within-bounds fraction against the cost δ of the preferred route, with "
                      "the critical costs",
}


def caption(stem: str) -> str:
    """A sentence for a figure file's stem (``returns_detour`` -> what it shows)."""
    kind, _, persona = stem.partition("_")
    if stem in CAPTIONS:
        return CAPTIONS[stem]
    if kind in CAPTIONS:
        return CAPTIONS[kind].format(p=persona)
    return stem


def _evaluation(evaluate: Any, figures: Any | None) -> list[str]:
    res = evaluate.summary
    b = res["bounds"]
    parts = [
        f"<p>Evaluation artifact <code>{html.escape(evaluate.id)}</code>.</p>",
        *(f"<p class='warning'><b>warning:</b> {html.escape(w)}</p>"
          for w in res.get("warnings", [])),
        "<h2>Risk bounds</h2>",
        _table(["method", "percentile", "tolerance", "lower", "lower interval", "upper", "δ",
                "optimal mean", "optimal shortfall"],
               [[b.get("method"), b["percentile"], b.get("tolerance", 0.0), b["lower"],
                 b.get("lower_ci"), b["upper"], b["delta"], b["optimal_mean"],
                 res.get("optimal", {}).get("expected_shortfall")]]),
        "<h2>Verdicts</h2>",
    ]
    rows = []
    measures = res.get("measures", {})
    for name, p in res["personas"].items():
        a = p["relearned"]
        rows.append([name, p["verdict"], p.get("verdict_reason"), p.get("rollouts"),
                     p["within_fraction"], p.get("within_ci"),
                     p.get("below_fraction"), p.get("above_fraction"), p.get("mean_return"),
                     p["evd"], *(p.get(k) for k in measures),
                     f"{a['kept_demos']}/{a['total_demos']}", a["verdict"],
                     a.get("verdict_reason"), a.get("rollouts"),
                     a["within_fraction"], a.get("within_ci"), a.get("below_fraction"),
                     a.get("above_fraction"), a.get("mean_return"), a.get("method"),
                     a.get("preference_kept"), a.get("preference_kept_ci"),
                     *(a.get(k) for k in measures)])
    parts.append(_table(["persona", "verdict", "reason", "rollouts", "within", "interval",
                         "below", "above", "mean return", "EVD", *measures.values(),
                         "kept demos", "after: verdict", "after: reason", "after: rollouts",
                         "after: within", "after: interval", "after: below", "after: above",
                         "after: mean return", "re-learning", "preference kept",
                         "preference kept interval",
                         *(f"after: {m}" for m in measures.values())], rows))
    parts += _tail_and_oracle(res)
    stat_rows = [[n, *(p["statistics"][k] for k in ("ks", "wasserstein1", "cvar_user",
                                                     "cvar_optimal"))]
                 for n, p in res["personas"].items() if "statistics" in p]
    if stat_rows:
        parts += ["<h3>User vs optimal return distributions</h3>",
                  _table(["persona", "KS", "Wasserstein-1", f"CVaR{b['percentile']:g}% user",
                          f"CVaR{b['percentile']:g}% optimal"], stat_rows)]
    parts.append("<h2>Figures</h2>")
    for png in _listed_pngs(figures):
        data = base64.b64encode(png.read_bytes()).decode()
        name = html.escape(png.stem, quote=True)  # file names carry persona names
        parts.append(f"<figure><img alt='{name}' data-name='{name}' "
                     f"src='data:image/png;base64,{data}'><figcaption>{html.escape(caption(png.stem))}</figcaption>"
                     "</figure>")
    return parts


def _tail_and_oracle(res: dict[str, Any]) -> list[str]:
    """The tail rule's numbers per policy (docs/method.md, "The tail rule") and the oracle
    verdicts of personas whose reward is known."""
    parts: list[str] = []
    tail_rows = [[name, which, e.get("verdict"), e.get("verdict_reason"), t["user"],
                  t.get("user_ci"), t["optimal"], t.get("optimal_ci"), t["excess"],
                  t.get("excess_ci"), t["threshold"], "yes" if t["heavy"] else "no"]
                 for name, p in res["personas"].items()
                 for which, e in (("user", p), ("re-learned", p["relearned"]))
                 for t in [e.get("tail")] if t]
    if tail_rows:
        parts += ["<h3>Tail: expected shortfall below the lower bound</h3>",
                  "<p>ES = E[max(lower − R, 0)] per episode. An acceptable verdict becomes "
                  "partial (reason <i>tail</i>) where the interval of the excess over the "
                  "optimal policy's ES lies at or above the threshold, (1 − risk.acceptable) "
                  "× the bounds' width.</p>",
                  _table(["persona", "policy", "verdict", "reason", "ES", "ES interval",
                          "optimal ES", "optimal ES interval", "excess", "excess interval",
                          "threshold", "heavy"], tail_rows)]
    fm = res.get("failure_measure")
    oracle_rows = [[name, o["verdict"], o.get("verdict_reason"), o["within"], o.get("below"),
                    o.get("above"), o.get("mean_return"), o.get("failure_rate"),
                    o.get("expected_shortfall"), o.get("method"), p["verdict"]]
                   for name, p in res["personas"].items() for o in [p.get("oracle")] if o]
    if oracle_rows:
        parts += ["<h3>Oracle verdicts</h3>",
                  "<p>The persona's own reward planned exactly and judged like the user "
                  "policies (the same bounds, thresholds and tail rule) on its exact return "
                  "distribution: the verdict its demonstrations should lead to.</p>",
                  _table(["persona", "oracle verdict", "reason", "within", "below", "above",
                          "mean return", res.get("measures", {}).get(fm, "failures"), "ES",
                          "method", "user verdict"], oracle_rows)]
    parts += _fidelity(res)
    parts += _evidence(res)
    return parts


def _fidelity(res: dict[str, Any]) -> list[str]:
    """Each user policy beside its own demonstrations (docs/method.md, "Fidelity")."""
    def rate(c: dict[str, Any] | None, side: str) -> Any:
        return None if c is None else c[side]

    rows = []
    for name, p in res["personas"].items():
        f = p.get("fidelity")
        if not f:
            continue
        w, fail, m = f.get("within_fraction"), f.get("failure"), f.get("model") or {}
        rows.append([name, rate(w, "demos"), rate(w, "demos_ci"), rate(w, "user"),
                     rate(w, "user_ci"), rate(fail, "demos"), rate(fail, "demos_ci"),
                     rate(fail, "user"), f["mean_return"]["demos"],
                     f["mean_return"].get("demos_ci"), f["mean_return"]["user"],
                     rate(m.get("within_fraction"), "user") if m else None,
                     None if not m else ("yes" if m.get("explains") else "no"),
                     f.get("far") or "–", "yes" if f.get("noise") else "no"])
    if not rows:
        return []
    fm = res.get("failure_measure")
    failures = res.get("measures", {}).get(fm, "failures")
    return ["<h3>Fidelity: each user policy against its demonstrations</h3>",
            "<p>The demonstrations' rates with their Clopper–Pearson intervals beside the user "
            "policy's; <i>far</i> where the intervals lie apart (<i>safer</i>: the user policy "
            "is within the bounds more often or fails less often). The fitted model's own "
            "stochastic policy, rolled out, tells demonstrator noise (<i>noise</i>: it "
            "reproduces the demonstrations' rates) from a recovered reward that misses part of "
            "the preference.</p>",
            _table(["persona", "demos within", "interval", "user within", "interval",
                    f"demos {failures}", "interval", f"user {failures}", "demos mean return",
                    "interval", "user mean return", "model within", "model explains", "far",
                    "noise"], rows)] + _measure_rows(res)


def _evidence(res: dict[str, Any]) -> list[str]:
    """Reward-level evidence beside the return verdict (docs/method.md, "Reward-level
    evidence")."""
    rows = [[name, e.get("epic_true"), e.get("epic_persona"), e.get("persona_epic_true"),
             e.get("inverse_learning_error")]
            for name, p in res["personas"].items() if (e := p.get("reward_evidence"))]
    if not rows:
        return []
    return ["<h3>Reward-level evidence</h3>",
            "<p>EPIC distances (0: the same reward up to scale and shaping, 1: opposite) of the "
            "recovered reward to the true one and to the persona's own, and of the persona's "
            "own to the true one; the inverse learning error is the true value lost by the "
            "policy optimal for the recovered reward (EVD).</p>",
            _table(["persona", "EPIC(recovered, true)", "EPIC(recovered, persona's own)",
                    "EPIC(persona's own, true)", "inverse learning error"], rows)]


def _measure_rows(res: dict[str, Any]) -> list[str]:
    """The task's other measures (highway: lane changes, speed, headway), demonstrations
    against user policy with their t-intervals."""
    labels = res.get("measures", {})
    rows = [[name, labels.get(k, k), c.get("demos"), c.get("demos_ci"), c.get("user"),
             c.get("user_ci"), c.get("gap") or "–"]
            for name, p in res["personas"].items()
            for k, c in ((p.get("fidelity") or {}).get("measures") or {}).items()
            if isinstance(c, dict)]
    if not rows:
        return []
    return ["<p>The task's other measures, per episode, with Student-t intervals of their "
            "means (<i>gap</i>: the user policy's interval lies above or below the "
            "demonstrations').</p>",
            _table(["persona", "measure", "demos", "interval", "user", "interval", "gap"], rows)]


def _sweep_and_provenance(sweep: Any | None, upstream: dict[str, Any], config_yaml: str
                          ) -> list[str]:
    parts: list[str] = []
    if sweep is not None:
        s = sweep.summary
        parts += ["<h2>Tie-break sweep</h2>",
                  f"<p>Persona <b>{html.escape(s['persona'])}</b>: critical cost (acceptable) "
                  f"{_fmt(s['critical_cost_acceptable'])}, (unacceptable) "
                  f"{_fmt(s['critical_cost_unacceptable'])}.</p>",
                  _table(["δ", "verdict", "within", "interval"],
                         [[r["cost"], r["verdict"], r["within_fraction"], r["within_ci"]]
                          for r in s["rows"]])]
        for png in _listed_pngs(sweep):
            data = base64.b64encode(png.read_bytes()).decode()
            name = html.escape(png.stem, quote=True)
            parts.append(f"<figure><img alt='{name}' data-name='{name}' "
                         f"src='data:image/png;base64,{data}'><figcaption>"
                         f"{html.escape(caption(png.stem))}</figcaption></figure>")
    parts += ["<h2>Provenance</h2>",
              _table(["stage", "artifact", "seed", "created", "versions"],
                     [[stage, a.id, a.manifest.get("seed"), a.manifest.get("created"),
                       json.dumps(a.manifest.get("versions", {}))]
                      for stage, a in upstream.items()]),
              "<h2>Config</h2>", f"<pre>{html.escape(config_yaml)}</pre>", "</body></html>"]
    return parts

