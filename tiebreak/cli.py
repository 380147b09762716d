"""Thin typer CLI: parses flags, composes the Hydra config, runs a stage, reports.

Every command takes Hydra overrides as trailing arguments (``tiebreak irl irl.lr=0.05``),
``--cfg`` prints the composed config, ``-m/--multirun`` sweeps with Hydra's own sweeper and
launchers (``hydra/launcher=joblib``, ``hydra/launcher=submitit_local``), and ``--json`` prints
the stage's result as JSON and nothing else on stdout.
"""

from __future__ import annotations

import contextlib
import copy
import functools
import json
import math
import os
import re
import sys
from pathlib import Path
from typing import Any

import typer

from tiebreak.errors import ConfigError, TiebreakError
from tiebreak.pipeline.compose import CONFIG_NAME, compose_with, hydra_app

_option_type = getattr(getattr(typer, "core", None), "TyperOption", None)


def _flag_without_type(self: Any, ctx: Any) -> str | None:
    """typer 0.29's help prints ``<bool>`` beside every flag, which takes no value: none."""
    return None if getattr(self, "is_flag", False) else _display_type(self, ctx)


if _option_type is not None and hasattr(_option_type, "display_type_rich"):
    _display_type = _option_type.display_type_rich
    _option_type.display_type_rich = _flag_without_type  # (older typer prints no type)

app = typer.Typer(add_completion=True, no_args_is_help=True, pretty_exceptions_enable=False,
                  help="Decide when a preference learned from demonstrations is safe to adopt.")

_STATE: dict[str, Any] = {"config_dir": None, "debug": False}

# C0 and C1 controls, DEL, and the invisible bidi/zero-width marks that reorder or hide text
_CONTROL = re.compile("[\x00-\x1f\x7f-\x9f\u200b-\u200f\u202a-\u202e\u2066-\u2069]")


def _clean(text: Any) -> str:
    """Data made safe for a terminal: control characters (ESC of an OSC/CSI sequence, line
    breaks, ...) shown as ``\\xNN`` escapes, so a record or a name cannot move the cursor,
    retitle the window or forge lines. Rich markup is never parsed in data (consoles that print
    data run with ``markup=False``)."""
    return _CONTROL.sub(lambda m: f"\\x{ord(m.group()):02x}" if ord(m.group()) < 256
                        else f"\\u{ord(m.group()):04x}", str(text))


def _clean_data(obj: Any) -> Any:
    """``_clean`` on every string (and key) of a payload or record, numbers kept."""
    if isinstance(obj, dict):
        return {_clean(k) if isinstance(k, str) else k: _clean_data(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_clean_data(v) for v in obj]
    return _clean(obj) if isinstance(obj, str) else obj


def _error(message: Any, code: int) -> typer.Exit:
    """Say ``error: message`` on stderr (one line, controls escaped); the Exit to raise."""
    typer.echo(f"error: {_clean(message)}", err=True)
    return typer.Exit(code)


def _console(**kw: Any) -> Any:
    """A rich console that prints data as it is (no markup parsed: `[/x]` in a name is text)."""
    from rich.console import Console

    return Console(markup=False, **kw)


def _warn(text: Any) -> None:
    from rich.text import Text

    _console(stderr=True, highlight=False).print(
        Text.assemble(("warning:", "yellow"), " ", _clean(text)))


@app.callback()
def _main(
    config_dir: Path = typer.Option(None, "--config-dir", "-cd",
                                    help="Extra config directory searched before the built-in "
                                         "one (your own env/personas YAML)."),
    debug: bool = typer.Option(False, "--debug", help="Show tracebacks."),
    version: bool = typer.Option(False, "--version", is_eager=True,
                                 callback=lambda v: _print_version(v),
                                 help="Print tiebreak's version and exit."),
) -> None:
    _STATE["config_dir"], _STATE["debug"] = config_dir, debug


def _print_version(asked: bool) -> None:
    if not asked:
        return
    from importlib.metadata import PackageNotFoundError, version

    try:
        v = version("tiebreak")
    except PackageNotFoundError:  # run from a source tree that was never installed
        v = "unknown (not installed)"
    sys.stdout.write(f"tiebreak {v}\n")
    raise typer.Exit(0)


# ----------------------------------------------------------------------------- hydra


def _job_overrides(overrides: list[str]) -> list[list[str]]:
    """Expand sweep overrides into one override list per job (Hydra's basic sweeper rules)."""
    from hydra._internal.core_plugins.basic_sweeper import BasicSweeper
    from hydra.core.override_parser.overrides_parser import OverridesParser

    parsed = OverridesParser.create().parse_overrides(overrides)
    return [job for batch in BasicSweeper.split_arguments(parsed, None) for job in batch]


def _one_line(ex: BaseException) -> str:
    """Hydra/OmegaConf errors condensed to one line."""
    lines = [ln.strip() for ln in str(ex).splitlines() if ln.strip()]
    msg = lines[0] if lines else type(ex).__name__
    if isinstance(ex, OSError) and ex.strerror:  # e.g. an override read as a config path
        msg = f"{ex.strerror}: {Path(str(ex.filename)).name[:60]}"
    if "Available options in" in str(ex):
        i = next(i for i, ln in enumerate(lines) if ln.startswith("Available options"))
        opts = [ln for ln in lines[i + 1:] if not ln.startswith("Config search path")]
        opts = opts[: next((k for k, o in enumerate(opts) if ":" in o or "/" in o), len(opts))]
        msg += f" (available: {', '.join(opts)})"
    cause = ex.__cause__ or ex.__context__
    if cause is not None and str(cause).strip() and str(cause).splitlines()[0] not in msg:
        extra = [ln.strip() for ln in str(cause).splitlines() if ln.strip()]
        key = next((ln for ln in extra if ln.startswith("full_key:")), "")
        msg = msg.rstrip(".") + f": {extra[0]}" + (f" ({key})" if key else "")
    if "token recognition error" in msg:
        msg += " (quote a value with special characters: key='~/x')"
    return msg


def _payload(stage: str, art: Any, cfg: Any) -> dict[str, Any]:
    if stage == "tiebreak-sweep":
        return {**art.summary, "artifact": art.id, "path": str(art.path)}
    if stage == "report":
        return {"stage": stage, "artifact": art.id, "report": str(art.path / "report.html"),
                "reused": art.reused, "summary": art.summary}
    if stage in ("evaluate", "run"):
        return {**art.summary, "artifact": art.id, "path": str(art.path),
                "plots": _plots_path(cfg) if cfg.plots else None}
    return {"stage": stage, "artifact": art.id, "path": str(art.path), "reused": art.reused,
            "summary": art.summary}


def _plots_path(cfg: Any) -> str | None:
    """The figures drawn from this config's evaluation, if any."""
    from tiebreak.pipeline import Context

    ctx = Context(cfg)
    art = ctx.store.find("plots", ctx.key("plots"))
    return None if art is None else str(art.path)


_PARENT: dict[str, int] = {}


def _die_with_parent() -> None:
    """A launcher's worker process (joblib, submitit_local) ends when the tiebreak process that
    started it is gone, instead of writing on for minutes: a daemon thread watches the parent
    pid."""
    import socket
    import threading
    import time

    main = int(os.environ.get("TIEBREAK_MAIN_PID", "0"))
    if _PARENT or not main or os.getpid() == main:
        return
    # a cluster job (Slurm passes the environment on) runs on another host: its pids are not ours
    if os.environ.get("TIEBREAK_MAIN_HOST") != socket.gethostname() or os.environ.get(
            "SLURM_JOB_ID"):
        return
    _PARENT["pid"] = main  # the tiebreak process, through any launcher's own processes

    def watch() -> None:
        while True:
            time.sleep(0.5)
            try:
                os.kill(main, 0)
            except ProcessLookupError:
                os._exit(1)
            except PermissionError:  # alive, another user's (a recycled pid): keep going
                pass

    threading.Thread(target=watch, name="tiebreak-parent-watch", daemon=True).start()


def _task(stage: str, cfg: Any) -> dict[str, Any]:
    """The Hydra task function of a multirun job (module level: picklable for launchers)."""
    _die_with_parent()
    from hydra.core.hydra_config import HydraConfig

    from tiebreak.pipeline import COMMANDS, validate
    from tiebreak.pipeline.context import take_touched

    take_touched()
    hc = HydraConfig.get() if HydraConfig.initialized() else None
    if hc is not None:  # a second guard: the folder Hydra made must be the store's
        from tiebreak.store import check_inside

        try:
            check_inside(cfg.artifacts.root, hc.runtime.output_dir, "the job folder")
        except TiebreakError as e:
            return {"error": str(e), "exit_code": e.exit_code,
                    "overrides": list(hc.overrides.task)}
    try:
        validate(cfg)
        payload = _payload(stage, COMMANDS[stage](cfg), cfg)
    except TiebreakError as e:
        payload = {"error": str(e), "exit_code": e.exit_code}
    except Exception as e:  # one failed job must not drop the finished jobs' results
        payload = {"error": f"internal error: {_one_line(e)}", "exit_code": 1}
    payload["overrides"] = list(hc.overrides.task) if hc else []
    if hc is not None:
        from tiebreak.pipeline.records import write_record

        try:  # the job's record is its Hydra job folder (no empty folders)
            payload["record"] = str(write_record(cfg, stage, payload["overrides"],
                                                 take_touched(), payload,
                                                 Path(hc.runtime.output_dir)))
        except OSError:
            pass
        except TiebreakError as e:  # an existing record is kept: the job says so
            payload.setdefault("error", str(e))
            payload.setdefault("exit_code", e.exit_code)
    return payload


# ----------------------------------------------------------------------------- reporting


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
    if stage == "tiebreak-sweep":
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
               for e in (p, p["after_filter"]) if e.get("verdict_reason") == "tail"]
    for n, t in flipped:  # the numbers behind a verdict the tail rule changed
        iv = t.get("excess_ci")
        caption += (f"\ntail: {n}'s shortfall {t['user']:.2f} vs optimal {t['optimal']:.2f}, "
                    f"excess {t['excess']:.2f}" + (f" [{iv[0]:.2f}, {iv[1]:.2f}]" if iv else "")
                    + f" >= {t['threshold']:.2f}: partial")

    for n, p in personas.items():  # the feature bounds behind a verdict they changed
        for e, who in ((p, n), (p["after_filter"], f"{n} after")):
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
        a = p["after_filter"]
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
        a, o = p["after_filter"], p.get("oracle")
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


def _compose(app: Any, overrides: list[str]) -> Any:
    """Every composition failure is a usage error: one line, exit 2 (Hydra can raise
    OSError for an override that reads as a config path, grammar errors, ...)."""
    try:
        return compose_with(app, overrides)
    except (TiebreakError, ConfigError):
        raise
    except Exception as e:
        raise ConfigError(_one_line(e)) from e


def _finite_json(obj: Any) -> Any:
    """NaN and infinities as null: ``--json`` is strict JSON."""
    if isinstance(obj, dict):
        return {k: _finite_json(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_finite_json(v) for v in obj]
    if hasattr(obj, "item") and callable(obj.item):  # numpy scalars
        obj = obj.item()
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


def _dumps(obj: Any) -> str:
    return json.dumps(_finite_json(obj), indent=2, default=float, allow_nan=False)


_SYMBOLS = {"δ": "d", "→": ">", "–": "-", "↳": ">"}  # one character each: tables keep their widths


def _plain_output(stream: Any) -> bool:
    """The stream cannot encode tiebreak's symbols (an ASCII-only locale)."""
    try:
        "".join(_SYMBOLS).encode(getattr(stream, "encoding", None) or "ascii")
        return False
    except (UnicodeEncodeError, LookupError):
        return True


def _ascii(text: str) -> str:
    for k, v in _SYMBOLS.items():
        text = text.replace(k, v)
    return text


def _broken_pipe() -> None:
    """Exit quietly when the reader went away (``| head -n1``), as Unix tools do."""
    devnull = os.open(os.devnull, os.O_WRONLY)
    os.dup2(devnull, sys.stdout.fileno())
    raise typer.Exit(141)


def _groups() -> dict[str, list[str]]:
    """The config groups and their options, read from the built-in conf package."""
    from importlib import resources

    root = resources.files("tiebreak.conf")
    out = {}
    for d in sorted(root.iterdir(), key=lambda p: p.name):
        if d.is_dir() and not d.name.startswith(("_", ".")) and d.name not in (
                "preset", "learner_preset", "irl_preset", "scale"):
            out[d.name] = sorted(f.name[:-5] for f in d.iterdir() if f.name.endswith(".yaml"))
    out["scale"] = ["full", "smoke"]
    return out


def _resolved_overrides(cfgs: list[Any]) -> list[str]:
    """The resolved defaults of a sweep's jobs as overrides for Hydra's own composition of
    every job (which knows no task); a sweep whose jobs resolve differently is refused."""
    seen = {tuple(f"{k}={str(v).split(': ')[0]}" for k, v in (c.get("resolved") or {}).items()
                  if "." not in k) for c in cfgs}  # (groups; a key's default the task applies)
    if len(seen) > 1:
        a, b = sorted(seen)[:2]
        raise ConfigError(f"this sweep spans tasks whose defaults differ ({' '.join(a) or 'none'} "
                          f"against {' '.join(b) or 'none'}): name those groups, or sweep each "
                          "task on its own")
    return list(seen.pop()) if seen else []


def _show(cfgs: list[Any], what: str, resolve: bool, app: Any, overrides: list[str]) -> str:
    """``--cfg job|hydra|all`` (Hydra's: interpolations kept unless ``--resolve``) and
    ``--info``."""
    from omegaconf import OmegaConf

    cfg = cfgs[0]
    if what == "info":
        choices = OmegaConf.to_container(cfg.hydra.runtime.choices) if "hydra" in cfg else {}
        lines = ["Config search path:"]
        lines += [f"  {p.provider}: {p.path}" for p in app.config_loader.get_sources()]
        lines += ["Defaults (group: option):"]
        lines += [f"  {g}: {o}" for g, o in choices.items() if not str(g).startswith("hydra")]
        from tiebreak.pipeline.defaults import resolved_lines

        lines += resolved_lines(cfg)
        lines += [f"Overrides: {' '.join(overrides) or '(none)'}"]
        return "\n".join(lines) + "\n"
    job = OmegaConf.to_container(OmegaConf.masked_copy(cfg, [k for k in cfg if k != "hydra"]),
                                 resolve=resolve)
    hydra = OmegaConf.to_container(cfg.hydra) if "hydra" in cfg else None  # Hydra's: unresolved
    choices = OmegaConf.to_container(cfg.hydra.runtime.choices) if "hydra" in cfg else {}
    for group in ("learner", "irl"):  # the selected option's keys, not every option's
        own = _option_keys(group, str(choices.get(group, "")))
        if own is not None:
            job[group] = {k: v for k, v in job[group].items() if v is not None or k in own}
    node = {"job": job, "hydra": {"hydra": hydra}, "all": {**job, "hydra": hydra}}[what]
    return OmegaConf.to_yaml(OmegaConf.create(node))


def _option_keys(group: str, option: str) -> set[str] | None:
    """Keys a built-in group option's file sets (None for a user's own option)."""
    from importlib import resources

    import yaml

    f = resources.files("tiebreak.conf") / group / f"{option}.yaml"
    try:
        return set((yaml.safe_load(f.read_text()) or {}).keys())
    except (OSError, yaml.YAMLError):
        return None


def _check_job_folders(cfgs: list[Any]) -> str:
    """Where a multirun will write, resolved per job as Hydra resolves it (job folder
    ``hydra.sweep.dir/hydra.sweep.subdir``, ``hydra.output_subdir`` in it, submitit's
    ``hydra.launcher.submitit_folder``), before Hydra writes anything: inside
    ``artifacts.root``, each job folder inside the sweep folder, its own, and without a run
    record already (an earlier record is never overwritten). ``hydra.run.dir`` is not checked:
    tiebreak composes single runs itself, and Hydra writes nothing there.

    Returns ``hydra.sweep.dir`` resolved, to hand to Hydra as an override: its ``${now:...}``
    would otherwise be resolved again later, possibly at another second, and name a folder that
    was not checked."""
    from hydra.core.hydra_config import HydraConfig
    from omegaconf import OmegaConf, open_dict

    from tiebreak.pipeline.records import RECORD
    from tiebreak.store import check_inside

    def inside(root: str, path: str, what: str) -> Path:
        try:
            return check_inside(root, path, what)
        except TiebreakError as e:  # a config value: a usage error
            raise ConfigError(str(e)) from e

    seen: dict[Path, int] = {}
    frozen: str | None = None
    for num, cfg in enumerate(cfgs):
        c = copy.deepcopy(cfg)
        try:
            with open_dict(c):
                c.hydra.job.num = num
                c.hydra.job.id = f"{OmegaConf.select(c, 'hydra.job.name', default='job')}_{num}"
                if frozen is not None:
                    c.hydra.sweep.dir = frozen
            HydraConfig.instance().set_config(c.copy())  # (it makes its config read-only)
            frozen = str(c.hydra.sweep.dir)
            root = str(c.artifacts.root)
            sweep_dir = str(c.hydra.sweep.dir)
            subdir = str(c.hydra.sweep.subdir)
            output_subdir = OmegaConf.select(c, "hydra.output_subdir")
            submitit = OmegaConf.select(c, "hydra.launcher.submitit_folder")
        except Exception as e:  # an interpolation that cannot be resolved here
            raise ConfigError(f"hydra.sweep: cannot resolve where job {num} writes "
                              f"({_one_line(e)})") from e
        sweep = inside(root, sweep_dir, "hydra.sweep.dir")
        job = inside(root, os.path.join(sweep_dir, subdir),
                           f"hydra.sweep.subdir={subdir}: the job folder")
        if job != sweep and sweep not in job.parents:
            raise ConfigError(f"hydra.sweep.subdir={subdir} leaves hydra.sweep.dir ({job} is "
                              f"not inside {sweep}): a job's folder is its sweep's")
        if job in seen:
            raise ConfigError(f"hydra.sweep.subdir={subdir} gives jobs {seen[job]} and {num} "
                              f"the same folder {job}: make it differ per job, e.g. "
                              "${hydra.job.num}")
        seen[job] = num
        if os.path.lexists(job / RECORD):
            raise ConfigError(f"the job folder {job} already holds a run record, which is kept: "
                              "choose another hydra.sweep.dir or hydra.sweep.subdir")
        if output_subdir is not None:  # Hydra's own files of the job: in the job's folder
            out = inside(root, os.path.join(job, str(output_subdir)), "hydra.output_subdir")
            if out != job and job not in out.parents:
                raise ConfigError(f"hydra.output_subdir={output_subdir} leaves the job folder "
                                  f"({out} is not inside {job}): Hydra would write over "
                                  "another folder's files")
        if num == 0 and any(os.path.lexists(sweep / f) for f in (
                "multirun.yaml", "summary.csv", "summary.md")):
            raise ConfigError(f"hydra.sweep.dir={sweep} already holds a sweep, which is kept: "
                              "choose another hydra.sweep.dir")
        if submitit is not None:  # %j and friends are filled in by submitit, below its folder
            inside(root, str(submitit).split("%")[0] or ".",
                         "hydra.launcher.submitit_folder")
    return str(frozen)


def _quoted(value: str) -> str:
    """A value as a quoted Hydra override value (backslashes and quotes escaped)."""
    return "'" + value.replace("\\", "\\\\").replace("'", "\\'") + "'"


def _execute(stage: str, overrides: list[str], show_cfg: bool, multirun: bool,
             as_json: bool, resolve: bool = False, info: bool = False) -> None:
    debug = _STATE["debug"]
    if sys.stdout is None or sys.stdout.closed:
        typer.echo("error: stdout is closed: redirect it to a file or /dev/null instead",
                   err=True)
        raise typer.Exit(2)
    for stream in (sys.stdout, sys.stderr):  # an ASCII-only locale: never fail on a symbol
        if _plain_output(stream) and hasattr(stream, "reconfigure"):
            stream.reconfigure(errors="replace")
    real_stdout = sys.stdout
    code = 0
    try:
        with contextlib.redirect_stdout(sys.stderr):
            app = hydra_app(_STATE["config_dir"])
            jobs = _job_overrides(overrides) if multirun else [overrides]
            cfgs = [_compose(app, job) for job in jobs]  # fail fast on any bad job config
            if show_cfg or info:
                real_stdout.write(_show(cfgs, "info" if info else str(show_cfg), resolve, app,
                                        overrides))
                return
            from tiebreak.pipeline import Context

            for c in cfgs:  # what only the task and the data can check, before any write
                Context(c).preflight(demos=stage != "train-optimal")
            if stage == "export-demos":
                if multirun:
                    raise ConfigError("export-demos writes one set of datasets; drop -m")
                from tiebreak.pipeline.stages import export_demos

                res = export_demos(cfgs[0], _STATE["export"][1], _STATE["export"][0])
                text = _dumps(res) if as_json else (
                    f"wrote {len(res['datasets'])} Minari dataset(s) under {res['root']}; use "
                    f"them with {' '.join(res['use_with'])}")
                real_stdout.write(text + "\n")
                return
            if stage == "record-keyboard":
                if multirun:
                    raise ConfigError("record-keyboard records one session; drop -m/--multirun")
                from tiebreak.pipeline.stages import record_keyboard

                res = record_keyboard(cfgs[0])
                text = _dumps(res) if as_json else (
                    f"saved {res['n_saved']} episode(s) to {res['directory']}; use them with "
                    f"\"{res['use_with']}\"")
                real_stdout.write(text + "\n")
                return
            if multirun:
                sweep_dir = _check_job_folders(cfgs)
                rets = app.multirun(CONFIG_NAME, functools.partial(_task, stage),
                                    [*overrides, *_resolved_overrides(cfgs),
                                     f"hydra.sweep.dir={_quoted(sweep_dir)}"])
                results = [r.return_value for batch in rets for r in batch]
                if stage in ("run", "evaluate"):  # the verdict of every cell, in one table
                    from tiebreak.pipeline.records import write_sweep_summary

                    with contextlib.suppress(OSError):
                        risk = cfgs[0].risk  # (a sweep over the thresholds: the first's)
                        folder = write_sweep_summary(
                            results, (float(risk.acceptable), float(risk.unacceptable)))
                        if folder is not None and not as_json:
                            typer.echo(f"sweep summary: {folder / 'summary.md'}", err=True)
            else:
                from tiebreak.pipeline import COMMANDS
                from tiebreak.pipeline.context import take_touched
                from tiebreak.pipeline.records import write_record

                take_touched()
                try:
                    results = [_payload(stage, COMMANDS[stage](cfgs[0]), cfgs[0])]
                except TiebreakError as e:  # the record says it failed, then the error line
                    with contextlib.suppress(OSError, TiebreakError):
                        write_record(cfgs[0], stage, overrides, take_touched(),
                                     {"error": str(e)})
                    raise
                with contextlib.suppress(OSError):  # a read-only store still gives results
                    results[0]["record"] = str(write_record(cfgs[0], stage, overrides,
                                                            take_touched(), results[0]))
        errors = [r for r in results if "error" in r]
        if as_json:
            real_stdout.write(_dumps(results if multirun else results[0]) + "\n")
            real_stdout.flush()
        else:
            for r in results:
                if "error" not in r:
                    if multirun:
                        typer.echo(_clean(f"job {' '.join(r.get('overrides', []))}:"))
                    _report(stage, r)
            real_stdout.flush()
        for r in errors:
            typer.echo(f"error: {_clean(r['error'])}", err=True)
            code = max(code, r["exit_code"])
    except BrokenPipeError:
        _broken_pipe()
    except KeyboardInterrupt:
        typer.echo("interrupted: finished artifacts are kept; re-run to resume", err=True)
        code = 130
    except (TiebreakError, ConfigError) as e:
        if debug:
            raise
        typer.echo(f"error: {_clean(e)}", err=True)
        code = e.exit_code
    except Exception as e:  # Hydra/OmegaConf composition errors and anything unexpected
        if debug:
            raise
        from hydra.errors import HydraException
        from omegaconf.errors import OmegaConfBaseException

        usage = isinstance(e, HydraException | OmegaConfBaseException)
        prefix = "error" if usage else "internal error"
        hint = "" if usage else " (re-run with --debug for the traceback)"
        typer.echo(_clean(f"{prefix}: {_one_line(e)}{hint}"), err=True)
        code = 2 if usage else 1
    finally:
        from hydra.core.global_hydra import GlobalHydra

        GlobalHydra.instance().clear()
    if code:
        raise typer.Exit(code)


_CTX = {"allow_extra_args": True, "ignore_unknown_options": True}


def _reject_flags(overrides: list[str], known: tuple[str, ...]) -> None:
    """An option among the overrides is not a Hydra override: typer's usual error, with a
    suggestion."""
    flags = [o for o in overrides if o.startswith("-")]
    if flags:
        import difflib

        flag = flags[0].split("=")[0]
        near = difflib.get_close_matches(flag, known, n=1)
        hint = f" Did you mean {near[0]}?" if near else ""
        typer.echo(_clean(f"error: No such option: {flag}.{hint}"), err=True)
        raise typer.Exit(2)
_FLAGS = ("--cfg", "--multirun", "--json", "--config-dir", "--debug", "--help", "--resolve",
          "--info", "--hydra-help")
HYDRA_HELP = """tiebreak composes its config with Hydra (https://hydra.cc).
  group=option          select a config group option, e.g. env=highway learner=value_iteration
  key=value             override a key, e.g. risk.percentile=10 env.slip=0.1
  +key=value, ~key      add a key of a free-form node (e.g. a persona), delete one
  key='~/x'             quote values with special characters
  -m a=1,2 b=x,y        multirun: one job per combination (hydra/launcher=joblib runs them
                        in parallel, hydra.launcher.n_jobs=2; hydra/launcher=submitit_local)
  --config-dir DIR      your own env/ personas/ ... folders, searched before the built-in ones
  --cfg [job|hydra|all] print the composed config (--resolve: interpolations resolved)
  --info                the search path and the option chosen in every group"""


def _make_command(stage: str, doc: str):
    def command(
        overrides: list[str] = typer.Argument(None, help="Hydra overrides, e.g. risk.percentile=10"),
        cfg: bool = typer.Option(False, "--cfg", help="Print the composed config and exit "
                                 "(Hydra's: `--cfg job` (default), `--cfg hydra`, `--cfg all`)."),
        resolve: bool = typer.Option(False, "--resolve", help="With --cfg: resolve "
                                     "interpolations."),
        info: bool = typer.Option(False, "--info", help="Print the config search path and the "
                                  "selected options of every group, then exit."),
        hydra_help: bool = typer.Option(False, "--hydra-help", help="How Hydra overrides and "
                                        "sweeps work here, then exit."),
        multirun: bool = typer.Option(False, "-m", "--multirun", help="Hydra multirun sweep."),
        as_json: bool = typer.Option(False, "--json", help="Print the result as JSON only."),
        config_dir: Path = typer.Option(None, "--config-dir", "-cd",
                                        help="Extra config directory (same as the global one)."),
        debug: bool = typer.Option(False, "--debug", help="Show tracebacks."),
    ) -> None:
        overrides = list(overrides or [])
        what: str | bool = False
        if cfg:
            what = "job"
            if overrides and overrides[0] in ("job", "hydra", "all"):
                what = overrides.pop(0)
        if hydra_help:
            typer.echo(HYDRA_HELP)
            return
        _reject_flags(overrides, _FLAGS)
        if config_dir is not None:
            _STATE["config_dir"] = config_dir
        _STATE["debug"] = _STATE["debug"] or debug
        _execute(stage, overrides, what, multirun, as_json, resolve, info)

    groups = "; ".join(f"{g}={'|'.join(o)}" for g, o in _groups().items())
    command.__doc__ = (f"{doc}\n\nConfig groups (select with group=option): {groups}. Any key "
                       "can be overridden (key=value); `--cfg` shows them.")
    return command


for _name, _doc in [
    ("train-optimal", "1. Learn the optimal policy for the true reward (also: train)."),
    ("record-demos", "2. Record demonstrations of every persona."),
    ("irl", "3. Recover each persona's reward by IRL, and its user policy."),
    ("rollout", "4. Roll out the optimal and the user policies; true-reward returns."),
    ("evaluate", "5. Risk bounds, verdicts, demonstration filtering, re-learning, plots."),
    ("run", "All stages in order, reusing what is already computed."),
    ("tiebreak-sweep", "Sweep env.cost (δ) and report where the verdict changes (thesis 3.2)."),
    ("report", "Write a self-contained HTML report of the evaluation (and sweep) of a config."),
]:
    app.command(_name, context_settings=_CTX)(_make_command(_name, _doc))


@app.command("record-keyboard", context_settings=_CTX)
def record_keyboard_command(
    overrides: list[str] = typer.Argument(None, help="Hydra overrides, e.g. env=highway"),
    as_json: bool = typer.Option(False, "--json", help="Print the result as JSON only."),
    config_dir: Path = typer.Option(None, "--config-dir", "-cd", help="Extra config directory."),
    debug: bool = typer.Option(False, "--debug", help="Show tracebacks."),
) -> None:
    """Drive yourself with the arrow keys (tasks with a recorder, env=highway); each finished
    episode is saved at once, for a persona's `recorded` directory."""
    _reject_flags(list(overrides or []), ("--json", "--config-dir", "--debug", "--help"))
    if config_dir is not None:
        _STATE["config_dir"] = config_dir
    _STATE["debug"] = _STATE["debug"] or debug
    _execute("record-keyboard", list(overrides or []), False, False, as_json)
app.command("train", context_settings=_CTX, hidden=True)(
    _make_command("train-optimal", "Alias of train-optimal."))


@app.command("export-demos", context_settings={"allow_extra_args": True,
                                              "ignore_unknown_options": True})
def export_demos_command(
    overrides: list[str] = typer.Argument(None, help="Hydra overrides, e.g. env=cliff_walking"),
    fmt: str = typer.Option("minari", "--format", help="Dataset format: minari."),
    out: Path = typer.Option(Path("datasets"), "--out", help="Directory of the datasets "
                             "(MINARI_DATASETS_PATH layout)."),
    as_json: bool = typer.Option(False, "--json", help="Print the result as JSON only."),
    config_dir: Path = typer.Option(None, "--config-dir", "-cd", help="Extra config directory."),
) -> None:
    """Every persona's demonstrations as a Minari dataset (tiebreak/<env>/<persona>-v0);
    read them back with personas.<name>.minari=<id> demos.minari_root=<out>."""
    _reject_flags(list(overrides or []), ("--format", "--out", "--json", "--config-dir",
                                          "--help"))
    if config_dir is not None:
        _STATE["config_dir"] = config_dir
    _STATE["export"] = (fmt, str(out))
    _execute("export-demos", list(overrides or []), False, False, as_json)


@app.command("runs")
def runs(
    which: str = typer.Argument(None, help="'latest': print the latest record's path."),
    root: Path = typer.Option(Path("outputs"), "--root", help="Artifact root."),
    env: str = typer.Option(None, "--env", help="Only runs of this env."),
    persona: str = typer.Option(None, "--persona", help="Only runs judging this persona."),
    where: list[str] = typer.Option(None, "--where", help="Only runs whose config has "
                                    "key=value (repeatable), e.g. risk.percentile=5."),
    limit: int = typer.Option(20, "-n", help="At most this many runs."),
    as_json: bool = typer.Option(False, "--json", help="Print the records as JSON."),
) -> None:
    """List recent runs, newest first: time, command, env, verdict per persona, record. A
    damaged record (edited, truncated, not a record's shape) is skipped with one line on
    stderr naming it; the others are listed and the exit status is 1."""
    from tiebreak.pipeline.records import find_records, select

    if which not in (None, "latest"):
        raise _error(f"runs {which}: expected nothing or 'latest'", 2)
    if limit < 0:
        raise _error(f"-n {limit}: the number of runs to list must be >= 0", 2)
    skipped: list[str] = []

    def damaged(path: Path, err: TiebreakError) -> None:
        skipped.append(str(err))
        typer.echo(f"error: skipped {_clean(err)}", err=True)

    try:
        records = select(find_records(root, damaged), env, persona, where or [])
    except TiebreakError as e:
        raise _error(e, e.exit_code) from None
    code = 1 if skipped else 0
    if which == "latest":
        if not records:
            raise _error(f"no run records under {root}", 1)
        typer.echo(_clean(records[0]["path"]))
        raise typer.Exit(code)
    records = records[:limit]
    if as_json:
        typer.echo(_dumps([{k: v for k, v in r.items() if k != "config"} for r in records]))
        raise typer.Exit(code)
    from rich.table import Table

    table = Table(title=f"tiebreak runs under {_clean(root)} (newest first)")
    for col in ("time", "command", "env", "verdicts", "record"):
        table.add_column(col, overflow="fold")
    for r in _clean_data(records):
        verdicts = ", ".join(f"{n}: {v['verdict']}" for n, v in r["verdicts"].items())
        table.add_row(r["time"].replace("T", " ")[:19], r["command"].removeprefix("tiebreak "),
                      r["env"], verdicts or (f"error: {r['error']}" if r.get("error") else "–"),
                      r["path"])
    _console(width=None if sys.stdout.isatty() else 160).print(table)
    raise typer.Exit(code)


@app.command("compare")
def compare(
    records: list[str] = typer.Argument(..., help="Two or more run records (paths, or "
                                        "'latest')."),
    root: Path = typer.Option(Path("outputs"), "--root", help="Artifact root (for 'latest')."),
    as_json: bool = typer.Option(False, "--json", help="Print the comparison as JSON."),
) -> None:
    """The verdict tables of several runs side by side, with the config keys that differ."""
    from tiebreak.pipeline.records import differing_keys, find_records, load_record

    if len(records) < 2:
        raise _error("compare needs at least two run records", 2)
    try:
        latest = find_records(root, lambda _, err: typer.echo(f"error: skipped {_clean(err)}",
                                                              err=True)
                              ) if "latest" in records else []
        if "latest" in records and not latest:
            raise ConfigError(f"no run records under {root}")
        recs = [latest[0] if r == "latest" else load_record(r) for r in records]
    except TiebreakError as e:  # a named record that is damaged: one line, nothing compared
        raise _error(e, e.exit_code) from None
    keys = differing_keys(recs)
    personas = list(dict.fromkeys(n for r in recs for n in r.get("verdicts", {})))
    if as_json:
        typer.echo(_dumps({"records": [r["path"] for r in recs],
                           "differing": {k: [r["config"].get(k) for r in recs] for k in keys},
                           "verdicts": {n: [r.get("verdicts", {}).get(n) for r in recs]
                                        for n in personas}}))
        return
    from rich.table import Table

    recs = _clean_data(recs)
    keys = [_clean(k) for k in keys]
    personas = [_clean(n) for n in personas]
    table = Table(title="tiebreak compare",
                  caption="verdict (within) → verdict after the remedy")
    table.add_column("")
    for i, _ in enumerate(recs):
        table.add_column(f"run {chr(65 + i)}", overflow="fold")
    for n in personas:
        table.add_row(n, *(_verdict_cell(r.get("verdicts", {}).get(n)) for r in recs))
    table.add_section()
    for k, values in _collapsed(keys, recs):
        table.add_row(k, *values)
    console = _console(width=None if sys.stdout.isatty() else 160)
    console.print(table)
    for i, r in enumerate(recs):
        console.print(f"run {chr(65 + i)}: {r['path']}")


def _verdict_cell(v: dict[str, Any] | None) -> str:
    """``compare``'s cell of one persona in one run: ``verdict (within) → verdict after``."""
    if v is None:
        return "–"
    within = "" if v.get("within_fraction") is None else f" ({v['within_fraction']:.2f})"
    return f"{v['verdict']}{within} → {v['after_filter']}"


COLLAPSE_FROM = 8
"""``compare`` shows a config group's differing keys one by one up to this many; above, one
row says how many differ (runs of different envs differ in most ``env.*`` keys)."""


def _collapsed(keys: list[str], recs: list[dict[str, Any]]) -> list[tuple[str, list[str]]]:
    """``compare``'s config rows: every differing key, or for a group with more than
    :data:`COLLAPSE_FROM` of them its ``name`` (where it differs) and one row counting the
    rest."""
    groups: dict[str, list[str]] = {}
    for k in keys:
        groups.setdefault(k.split(".")[0], []).append(k)
    rows = []
    for group, ks in groups.items():
        shown = ks if len(ks) <= COLLAPSE_FROM else [k for k in ks if k == f"{group}.name"]
        rows += [(k, [json.dumps(r["config"].get(k), default=str) for r in recs])
                 for k in shown]
        if len(shown) < len(ks):
            rows.append((f"{group}.*", [f"{len(ks) - len(shown)} more keys differ "
                                        "(--json lists them)"] * len(recs)))
    return rows


@app.command("show")
def show(artifact: str = typer.Argument(..., help="An artifact id (stage/key) or directory."),
         root: Path = typer.Option(Path("outputs"), "--root", help="Artifact root.")) -> None:
    """Print an artifact's manifest (config, inputs, versions, seed, timings), after the checks
    a reuse makes: its manifest's self-hash, stage, key and config hash, and every listed
    file's SHA-256."""
    from tiebreak.store import ArtifactStore

    path = Path(artifact)
    if not path.is_dir():
        parts = artifact.strip("/").split("/")
        if len(parts) != 2 or any(p in ("", ".", "..") for p in parts):
            raise _error(f"{artifact}: expected an artifact id stage/key or its directory", 2)
        path = root / artifact
    path = path.resolve() if path.is_dir() else path
    if not (path / "manifest.json").is_file():
        raise _error(f"no artifact at {path} (expected {path / 'manifest.json'})", 2)
    try:
        art = ArtifactStore(path.parent.parent).find(path.parent.name, path.name)
    except TiebreakError as e:
        raise _error(e, e.exit_code) from None
    if art is None:
        raise _error(f"no artifact at {path}", 2)
    typer.echo(json.dumps(art.manifest, indent=2))


def main() -> None:
    os.environ.setdefault("HYDRA_FULL_ERROR", "0")
    import socket

    os.environ["TIEBREAK_MAIN_PID"] = str(os.getpid())  # launchers' workers watch it
    os.environ["TIEBREAK_MAIN_HOST"] = socket.gethostname()  # ... on this host only
    try:
        code = app(standalone_mode=False)
    except typer.Abort:  # Ctrl-C at a prompt
        sys.stderr.write("error: aborted\n")
        sys.exit(130)
    except typer.TyperException as e:  # an unknown command or option: one line too
        if type(e).__name__ == "NoArgsIsHelpError":  # a bare `tiebreak`: its help
            e.show()  # type: ignore[attr-defined]
            sys.exit(0)
        ctx = getattr(e, "ctx", None)
        where = ctx.command_path if ctx is not None else "tiebreak"
        message = " ".join(e.format_message().split())  # type: ignore[attr-defined]
        sys.stderr.write(f"error: {message} (see '{where} --help')\n")
        sys.exit(int(getattr(e, "exit_code", 2)))
    sys.exit(code if isinstance(code, int) else 0)


if __name__ == "__main__":
    main()
