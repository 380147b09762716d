"""Hydra glue: the built-in config groups, composition (every failure a one-line usage error),
``--cfg``/``--info``, a multirun's jobs and the folders they will write."""

from __future__ import annotations

import copy
import os
from pathlib import Path
from typing import Any

from tiebreak.cli.text import _one_line
from tiebreak.errors import ConfigError, TiebreakError
from tiebreak.pipeline.compose import RENAMED, compose_with


def _groups() -> dict[str, list[str]]:
    """The config groups and their options, read from the built-in conf package."""
    from importlib import resources

    root = resources.files("tiebreak.conf")
    out = {}
    for d in sorted(root.iterdir(), key=lambda p: p.name):
        if d.is_dir() and not d.name.startswith(("_", ".")) and d.name not in (
                "preset", "learner_preset", "irl_preset", "scale"):
            out[d.name] = sorted(f.name[:-5] for f in d.iterdir() if f.name.endswith(".yaml")
                                 and (d.name, f.name[:-5]) not in RENAMED)
    out["scale"] = ["full", "smoke"]
    return out


def _compose(app: Any, overrides: list[str]) -> Any:
    """Every composition failure is a usage error: one line, exit 2 (Hydra can raise
    OSError for an override that reads as a config path, grammar errors, ...)."""
    try:
        return compose_with(app, overrides)
    except (TiebreakError, ConfigError):
        raise
    except Exception as e:
        raise ConfigError(_one_line(e)) from e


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
    node = {"job": job, "hydra": {"hydra": hydra}, "all": {**job, "hydra": hydra}}[what]
    return OmegaConf.to_yaml(OmegaConf.create(node))


def _job_overrides(overrides: list[str]) -> list[list[str]]:
    """Expand sweep overrides into one override list per job (Hydra's basic sweeper rules)."""
    from hydra._internal.core_plugins.basic_sweeper import BasicSweeper
    from hydra.core.override_parser.overrides_parser import OverridesParser

    parsed = OverridesParser.create().parse_overrides(overrides)
    return [job for batch in BasicSweeper.split_arguments(parsed, None) for job in batch]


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
