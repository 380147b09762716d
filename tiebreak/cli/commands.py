"""The typer app: its global options, the stage commands (Hydra overrides as trailing
arguments), record-keyboard, export-demos and the run records' commands; ``main``, which keeps
every usage error to one line."""

from __future__ import annotations

import functools
import os
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import typer

from tiebreak.cli.execute import _execute
from tiebreak.cli.hydra_glue import _groups
from tiebreak.cli.records import compare, runs, show
from tiebreak.cli.text import _clean

_option_type = getattr(getattr(typer, "core", None), "TyperOption", None)


def _flag_without_type(self: Any, ctx: Any) -> str | None:
    """typer 0.29's help prints ``<bool>`` beside every flag, which takes no value: none."""
    return None if getattr(self, "is_flag", False) else _display_type(self, ctx)


if _option_type is not None and hasattr(_option_type, "display_type_rich"):
    _display_type = _option_type.display_type_rich
    _option_type.display_type_rich = _flag_without_type  # (older typer prints no type)

app = typer.Typer(add_completion=True, no_args_is_help=True, pretty_exceptions_enable=False,
                  help="Decide when a preference learned from demonstrations is safe to adopt.")


@dataclass(frozen=True)
class _Globals:
    """The global options, kept by the callback in ``ctx.obj`` for the command it runs."""

    config_dir: Path | None = None
    debug: bool = False


def _options(ctx: typer.Context, config_dir: Path | None,
             debug: bool = False) -> tuple[Path | None, bool]:
    """``(config_dir, debug)``: a command's own ``--config-dir`` wins over the global one, and
    ``--debug`` anywhere counts."""
    top = ctx.obj if isinstance(ctx.obj, _Globals) else _Globals()
    return (top.config_dir if config_dir is None else config_dir), (top.debug or debug)


@app.callback()
def _main(
    ctx: typer.Context,
    config_dir: Path = typer.Option(None, "--config-dir", "-cd",
                                    help="Extra config directory searched before the built-in "
                                         "one (your own env/personas YAML)."),
    debug: bool = typer.Option(False, "--debug", help="Show tracebacks."),
    version: bool = typer.Option(False, "--version", is_eager=True,
                                 callback=lambda v: _print_version(v),
                                 help="Print tiebreak's version and exit."),
) -> None:
    ctx.obj = _Globals(config_dir, debug)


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
        ctx: typer.Context,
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
        config_dir, debug = _options(ctx, config_dir, debug)
        _execute(stage, overrides, what, multirun, as_json, resolve, info,
                 config_dir=config_dir, debug=debug)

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
    ("cost-sweep", "Sweep env.cost (δ) and report where the verdict changes (thesis 3.2)."),
    ("report", "Write a self-contained HTML report of the evaluation (and sweep) of a config."),
]:
    app.command(_name, context_settings=_CTX)(_make_command(_name, _doc))


@app.command("record-keyboard", context_settings=_CTX)
def record_keyboard_command(
    ctx: typer.Context,
    overrides: list[str] = typer.Argument(None, help="Hydra overrides, e.g. env=highway"),
    as_json: bool = typer.Option(False, "--json", help="Print the result as JSON only."),
    config_dir: Path = typer.Option(None, "--config-dir", "-cd", help="Extra config directory."),
    debug: bool = typer.Option(False, "--debug", help="Show tracebacks."),
) -> None:
    """Drive yourself with the arrow keys (tasks with a recorder, env=highway); each finished
    episode is saved at once, for a persona's `recorded` directory."""
    _reject_flags(list(overrides or []), ("--json", "--config-dir", "--debug", "--help"))
    config_dir, debug = _options(ctx, config_dir, debug)
    _execute("record-keyboard", list(overrides or []), False, False, as_json,
             config_dir=config_dir, debug=debug)


app.command("train", context_settings=_CTX, hidden=True)(
    _make_command("train-optimal", "Alias of train-optimal."))
_cost_sweep = _make_command("cost-sweep", "Former name of cost-sweep.")


@functools.wraps(_cost_sweep)
def _former_cost_sweep(*args: Any, **kwargs: Any) -> None:
    print("tiebreak: tiebreak-sweep is now cost-sweep (the old name still works)", file=sys.stderr)
    _cost_sweep(*args, **kwargs)


app.command("tiebreak-sweep", context_settings=_CTX, hidden=True)(_former_cost_sweep)


@app.command("export-demos", context_settings={"allow_extra_args": True,
                                              "ignore_unknown_options": True})
def export_demos_command(
    ctx: typer.Context,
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
    config_dir, debug = _options(ctx, config_dir)
    _execute("export-demos", list(overrides or []), False, False, as_json,
             config_dir=config_dir, debug=debug, export=(fmt, str(out)))


app.command("runs")(runs)
app.command("compare")(compare)
app.command("show")(show)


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
