"""The result of a stage on the terminal: the rich verdict table of an evaluation (wide, or a
row per policy in 80 columns), a tie-break sweep's table, and a stage's one line."""

from __future__ import annotations

import sys
from typing import Any

from tiebreak.cli.text import _ascii, _clean_data, _console, _plain_output, _warn


def _report(stage: str, payload: dict[str, Any]) -> None:
    import io

    from rich import box
    from rich.console import Console
    from rich.table import Table as RichTable

    plain = _plain_output(sys.stdout)
    tty = sys.stdout.isatty()

    def Table(title: str = "") -> Any:  # noqa: N802  (rich's, with ASCII lines where needed)
        return RichTable(title=title, box=box.ASCII if plain else box.HEAVY_HEAD)

    buf = io.StringIO()  # rendered first, then written at once (ASCII-only locales, pipes)
    # the terminal's width, or COLUMNS when piped (rich's default 80 otherwise)
    console = _console(file=buf, width=Console().width, force_terminal=tty)
    try:
        _render(stage, _clean_data(payload), console, Table)
    finally:
        text = buf.getvalue()
        sys.stdout.write(_ascii(text) if plain else text)


def _render(stage: str, payload: dict[str, Any], console: Any, Table: Any) -> None:  # noqa: N803
    if stage == "report":
        console.print(f"report: {payload['report']}")
        return
    if stage == "cost-sweep":
        table = Table(title=f"tie-break sweep: {payload['persona']}")
        for col in ("δ", "verdict", "within", "interval", "lower bound"):
            table.add_column(col)
        for r in payload["rows"]:
            ci = r["within_ci"]
            table.add_row(f"{r['cost']:g}", r["verdict"], f"{r['within_fraction']:.3f}",
                          "–" if ci is None else f"[{ci[0]:.3f}, {ci[1]:.3f}]",
                          f"{r['lower']:.2f}")
        console.print(table)
        for k in ("critical_cost_acceptable", "critical_cost_unacceptable"):
            v = payload[k]
            console.print(f"{k}: {'never crossed' if v is None else f'{v:.3f}'}")
        console.print(f"artifacts: {payload['path']}")
        return
    if stage in ("evaluate", "run"):
        for w in payload.get("warnings", []):
            _warn(w)
        console.print(_verdict_table(payload, console, Table))
        console.print(f"artifacts: {payload['path']}", soft_wrap=True)
        if payload.get("plots"):
            console.print(f"figures: {payload['plots']}", soft_wrap=True)
        if payload.get("record"):
            console.print(f"record: {payload['record']}", soft_wrap=True)
    else:
        tag = "reused" if payload["reused"] else "computed"
        console.print(f"{stage}: {payload['artifact']} ({tag}) -> {payload['path']}",
                      soft_wrap=True)
        summary = payload["summary"]
        warn = summary.get("warning")
        if warn:
            _warn(warn)


def _verdict_table(payload: dict[str, Any], console: Any, Table: Any) -> Any:  # noqa: N803
    """The verdict table of an evaluation: one row per persona where it fits the console,
    else rows of the user policy, its demonstrations, after filtering and of the oracle per
    persona, in 80 columns. Beside ``within``: the failure rate (the task's
    ``failure_measure``) and the mean true return, the optimal policy's in the caption;
    ``(tail)`` marks a verdict the tail rule made partial, ``far: safer`` / ``riskier`` a user
    policy far from its demonstrations (``(noise)``: a gap the fitted model explains)."""
    from rich import box
    from rich.measure import Measurement

    b = payload["bounds"]
    upper = "none" if b["upper"] is None else f"{b['upper']:.3f}"
    slack = f", tolerance {b['tolerance']:g}" if b.get("tolerance") else ""
    title = (f"tiebreak verdicts (p={b['percentile']:g}: lower {b['lower']:.3f}, upper {upper}, "
             f"δ {b['delta']:.3f}{slack})")
    measures = payload["measures"]
    key, label = next(iter(measures.items()))  # the task's first measure
    fm = payload.get("failure_measure")
    fail = fm if fm in measures and fm != key else None  # (shown once if it is the first)
    personas = payload["personas"]
    oracles = any(p.get("oracle") for p in personas.values())
    sequential = bool(b.get("sequential"))

    def fmt(x: float | None) -> str:
        return "–" if x is None else f"{x:.2f}"

    def ci(entry: dict[str, Any], narrow: bool) -> str:
        iv = entry.get("within_ci")
        if not iv:
            return ""
        used = f" n={entry['rollouts']}" if sequential and entry.get("rollouts") else ""
        return (f"\n[{iv[0]:.2f},{iv[1]:.2f}]{used}" if narrow
                else f" [{iv[0]:.2f}, {iv[1]:.2f}]{used}")

    def side(below: float | None, above: float | None, narrow: bool = False) -> str:
        return "–" if below is None else f"{below:.2f}{chr(10) if narrow else '/'}{above:.2f}"

    def verdict(entry: dict[str, Any] | None, narrow: bool = False) -> str:
        if not entry:
            return "–"
        why = entry.get("verdict_reason")
        if why not in ("tail", "feature"):
            return entry["verdict"]
        return entry["verdict"] + (f"\n({why})" if narrow else f" ({why})")

    def shortfall(entry: dict[str, Any]) -> str:
        return fmt((entry.get("tail") or {}).get("user"))

    def oracle(o: dict[str, Any] | None) -> str:
        return "–" if not o else f"{verdict(o)} {fmt(o['within'])}"

    def far(p: dict[str, Any]) -> str:  # the user policy against its demonstrations
        f = p.get("fidelity") or {}
        if not f.get("far"):
            return ""
        return f"far: {f['far']}" + (" (noise)" if f.get("noise") else "")

    def demos_within(p: dict[str, Any], narrow: bool) -> str:
        d, c = p.get("demos") or {}, ((p.get("fidelity") or {}).get("within_fraction") or {})
        iv = c.get("demos_ci")
        sep = "\n" if narrow else " "
        return fmt(d.get("within_fraction")) + (
            f"{sep}[{iv[0]:.2f},{iv[1]:.2f}]" if iv else "")

    o = payload["optimal"]
    caption = (f"optimal policy: mean return {o['mean_return']:.2f}, shortfall "
               f"{fmt(o.get('expected_shortfall'))}, "
               + ", ".join(f"{lab} {fmt(o.get(k))}" for k, lab in measures.items()))
    flipped = [(f"{n} after" if e is not p else n, e["tail"]) for n, p in personas.items()
               for e in (p, p["relearned"]) if e.get("verdict_reason") == "tail"]
    for n, t in flipped:  # the numbers behind a verdict the tail rule changed
        iv = t.get("excess_ci")
        caption += (f"\ntail: {n}'s shortfall {t['user']:.2f} vs optimal {t['optimal']:.2f}, "
                    f"excess {t['excess']:.2f}" + (f" [{iv[0]:.2f}, {iv[1]:.2f}]" if iv else "")
                    + f" >= {t['threshold']:.2f}: partial")

    for n, p in personas.items():  # the feature bounds behind a verdict they changed
        for e, who in ((p, n), (p["relearned"], f"{n} after")):
            if e.get("verdict_reason") == "feature":
                caption += f"\nfeature bounds: {who}: " + ", ".join(
                    f"{measures.get(b['measure'], b['measure'])} {fmt(b['value'])} "
                    f"[{b['ci'][0]:.2f}, {b['ci'][1]:.2f}] {'<=' if 'max' in b['bound'] else '>='}"
                    f" {b['threshold']:.2f}: {b['verdict']}" if b.get("ci") else
                    f"{b['measure']}: {b['verdict']}"
                    for b in e.get("feature_bounds") or [] if b["verdict"] != "acceptable")
    for n, p in personas.items():  # the task's other measures where they lie apart
        apart = [(measures.get(k, k), c) for k, c in ((p.get("fidelity") or {}).get(
            "measures") or {}).items() if isinstance(c, dict) and c.get("gap")]
        if apart:
            caption += f"\n{n}'s user policy against its demonstrations: " + ", ".join(
                f"{lab} {c['user']:.2f} vs {c['demos']:.2f} "
                f"[{c['demos_ci'][0]:.2f}, {c['demos_ci'][1]:.2f}]" for lab, c in apart)
    wide = Table(title=title)
    cols = ["persona", "verdict", "within", *([measures[fail]] if fail else []), "mean return",
            "shortfall", "below/above", "EVD", "demos: within", "kept demos", "after: verdict",
            "after: within", *(["oracle"] if oracles else []), label]
    for col in cols:
        wide.add_column(col, no_wrap=col in ("persona", "verdict", "after: verdict", "oracle"),
                        overflow="fold")
    for name, p in personas.items():
        a = p["relearned"]
        wide.add_row(name, verdict(p), fmt(p["within_fraction"]) + ci(p, False),
                     *([fmt(p.get(fail))] if fail else []), fmt(p.get("mean_return")),
                     shortfall(p), side(p.get("below_fraction"), p.get("above_fraction")),
                     fmt(p["evd"]), demos_within(p, False) + (f" {far(p)}" if far(p) else ""),
                     f"{a['kept_demos']}/{a['total_demos']}", verdict(a),
                     fmt(a["within_fraction"]) + ci(a, False),
                     *([oracle(p.get("oracle"))] if oracles else []),
                     f"{fmt(p[key])} → {fmt(a.get(key))}")
    wide.caption = caption
    unbounded = console.options.update(max_width=10_000)  # its natural width
    if Measurement.get(console, unbounded, wide).maximum <= console.width:
        return wide
    # narrow: a row per policy, columns kept to what an 80-column terminal holds (EVD and the
    # shortfall are in --json and the report; the caption names a verdict the tail changed)
    table = Table(title=title)
    table.box = box.SIMPLE_HEAD if not _plain_output(sys.stdout) else box.ASCII
    table.collapse_padding, table.pad_edge, table.show_edge = True, False, False
    cols = ["persona", "verdict", "within", "below\nabove", "mean\nreturn",
            *([measures[fail].replace(" ", "\n")] if fail else []), "kept",
            label.replace(" ", "\n")]
    for col in cols:
        table.add_column(col, no_wrap=col in ("persona", "verdict"), overflow="fold")
    for name, p in personas.items():
        a, o = p["relearned"], p.get("oracle")
        table.add_row(name, verdict(p, True), fmt(p["within_fraction"]) + ci(p, True),
                      side(p.get("below_fraction"), p.get("above_fraction"), True),
                      fmt(p.get("mean_return")), *([fmt(p.get(fail))] if fail else []),
                      f"{a['kept_demos']}/{a['total_demos']}", fmt(p[key]))
        d = p.get("demos") or {}
        table.add_row("  ↳ demos", far(p).replace(" (", "\n("), demos_within(p, True),
                      side(d.get("below_fraction"), d.get("above_fraction"), True),
                      fmt(d.get("mean_return")), *([fmt(d.get(fail))] if fail else []), "",
                      fmt(d.get(key)))
        table.add_row("  ↳ after", verdict(a, True), fmt(a["within_fraction"]) + ci(a, True),
                      side(a.get("below_fraction"), a.get("above_fraction"), True),
                      fmt(a.get("mean_return")), *([fmt(a.get(fail))] if fail else []), "",
                      fmt(a.get(key)), end_section=not o)
        if o:
            table.add_row("  ↳ oracle", verdict(o, True), fmt(o["within"]),
                          side(o.get("below"), o.get("above"), True),
                          fmt(o.get("mean_return")),
                          *([fmt(o.get(fail))] if fail else []), "", fmt(o.get(key)),
                          end_section=True)
    table.caption = caption
    return table
