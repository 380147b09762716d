"""Running a stage: composed, checked before any write, run here or as Hydra multirun jobs
(whose workers end with the tiebreak process), recorded, then reported or printed as JSON."""

from __future__ import annotations

import contextlib
import functools
import os
import sys
from pathlib import Path
from typing import Any

import typer

from tiebreak.cli.hydra_glue import (
    _check_job_folders,
    _compose,
    _job_overrides,
    _quoted,
    _resolved_overrides,
    _show,
)
from tiebreak.cli.render import _report
from tiebreak.cli.text import _broken_pipe, _clean, _dumps, _one_line, _plain_output
from tiebreak.errors import ConfigError, TiebreakError
from tiebreak.pipeline.compose import CONFIG_NAME, hydra_app


def _payload(stage: str, art: Any, cfg: Any) -> dict[str, Any]:
    if stage == "cost-sweep":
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


def _execute(stage: str, overrides: list[str], show_cfg: bool, multirun: bool,
             as_json: bool, resolve: bool = False, info: bool = False, *,
             config_dir: Path | None = None, debug: bool = False,
             export: tuple[str, str] = ("minari", "datasets")) -> None:
    """Run ``stage`` (``show_cfg``/``info``: print its config) and report. ``config_dir`` and
    ``debug``: the global options with the command's own; ``export``: export-demos'
    ``(--format, --out)``."""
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
            app = hydra_app(config_dir)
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

                res = export_demos(cfgs[0], export[1], export[0])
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
