"""Compose the Hydra config (with a user's ``--config-dir``) and validate it, for the CLI and
the Python API alike."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

from omegaconf import DictConfig

from tiebreak.errors import ConfigError
from tiebreak.pipeline.context import validate
from tiebreak.pipeline.defaults import choices as resolve_choices
from tiebreak.pipeline.defaults import record

CONFIG_NAME = "config"


def hydra_app(config_dir: Path | None) -> Any:
    """Hydra's app over the built-in configs (and ``config_dir`` searched first)."""
    from hydra._internal.hydra import Hydra
    from hydra._internal.utils import create_config_search_path
    from hydra.core.global_hydra import GlobalHydra

    from tiebreak.config import register

    register()
    search_path = create_config_search_path("pkg://tiebreak.conf")
    if config_dir is not None:
        d = Path(config_dir).expanduser().resolve()
        if not d.is_dir():
            raise ConfigError(f"--config-dir {config_dir}: not a directory")
        _check_yaml(d)
        # first in the search path: the user's env/grid.yaml shadows the built-in one
        search_path.prepend(provider="command-line", path=f"file://{d}")
    GlobalHydra.instance().clear()
    return Hydra.create_main_hydra2(task_name="tiebreak", config_search_path=search_path)


def _check_yaml(directory: Path) -> None:
    """Every YAML file of a user's config directory parses (Hydra skips broken ones it is not
    asked for, and a broken file shadowing a built-in one would go unnoticed)."""
    import yaml

    for f in sorted(directory.rglob("*.yaml")):
        try:
            yaml.safe_load(f.read_text())
        except (yaml.YAMLError, UnicodeDecodeError) as err:
            line = str(err).splitlines()[0] if str(err) else type(err).__name__
            raise ConfigError(f"--config-dir: {f.relative_to(directory)} is not valid YAML "
                              f"({line})") from err


def _refuse_code(cfg: DictConfig) -> None:
    """A config can only configure: nothing in it may make Hydra or logging call a callable.
    The one documented way config names code is the task plug-in (``env.kind=module:Class``,
    ``env.factory=module:callable``)."""
    from omegaconf import OmegaConf

    hydra = cfg.get("hydra")
    if hydra is not None and hydra.get("callbacks"):
        raise ConfigError("hydra.callbacks is not allowed: a tiebreak config cannot run code "
                          "(the plug-ins are env.kind and env.factory)")

    def walk(node: Any, path: str) -> None:
        if isinstance(node, dict):
            for k, v in node.items():
                key = f"{path}.{k}" if path else str(k)
                if k in ("_target_", "()", "_partial_", "_call_"):
                    raise ConfigError(f"{key} is not allowed: a tiebreak config cannot run "
                                      "code (the plug-ins are env.kind and env.factory)")
                walk(v, key)
        elif isinstance(node, list):
            for i, v in enumerate(node):
                walk(v, f"{path}[{i}]")

    plain = OmegaConf.to_container(cfg, resolve=False)
    hydra_node = plain.pop("hydra", None) or {}
    walk(plain, "")
    for group in ("launcher", "sweeper"):  # Hydra's own plug-ins, selected by hydra/<group>=
        target = str((hydra_node.get(group) or {}).get("_target_", "hydra."))
        if not target.startswith(("hydra.", "hydra_plugins.")):
            raise ConfigError(f"hydra.{group}._target_={target} is not allowed: only Hydra's own "
                              f"{group}s (hydra/{group}=...)")
    def lines(node: Any, path: str) -> None:  # a newline in an #SBATCH value starts a command
        if isinstance(node, dict):
            for k, v in node.items():
                lines(k, path)
                lines(v, f"{path}.{k}")
        elif isinstance(node, list):
            for i, v in enumerate(node):
                lines(v, f"{path}[{i}]")
        elif isinstance(node, str) and ("\n" in node or "\r" in node):
            raise ConfigError(f"{path} holds a line break: a tiebreak config cannot run commands")

    lines(dict(hydra_node.get("launcher") or {}), "hydra.launcher")
    for key in ("setup", "srun_args", "additional_parameters"):  # run as shell commands
        if (hydra_node.get("launcher") or {}).get(key):  # submitit_slurm's empty defaults pass
            raise ConfigError(f"hydra.launcher.{key} is not allowed: a tiebreak config cannot "
                              "run commands")
    for group in ("job_logging", "hydra_logging"):
        node = hydra_node.get(group) or {}
        walk(dict(node), f"hydra.{group}")
        for name, handler in (node.get("handlers") or {}).items():
            if handler.get("class", "logging.StreamHandler") != "logging.StreamHandler" or \
                    "filename" in handler:
                raise ConfigError(f"hydra.{group}.handlers.{name} is not allowed: tiebreak logs "
                                  "to the terminal only (a handler could write any file)")
    root = Path(str(cfg.artifacts.root)).expanduser().resolve()
    sweep_dir = OmegaConf.select(cfg, "hydra.sweep.dir", throw_on_missing=False)
    if sweep_dir is not None and str(cfg.artifacts.root).strip():  # empty: validate says so
        try:
            resolved = Path(str(sweep_dir)).expanduser().resolve()
        except Exception:  # an interpolation Hydra resolves later (${now:...}): its prefix
            resolved = Path(str(OmegaConf.to_container(cfg.hydra.sweep)["dir"]).split("$")[0])
            resolved = resolved.expanduser().resolve()
        if root != resolved and root not in resolved.parents:
            raise ConfigError(f"hydra.sweep.dir={sweep_dir} is outside artifacts.root: multirun "
                              "records stay in the artifact store")


def compose_with(app: Any, overrides: Sequence[str]) -> DictConfig:
    """The composed, validated config of these overrides."""
    from hydra.types import RunMode

    cfg = app.compose_config(CONFIG_NAME, list(overrides), run_mode=RunMode.RUN)
    _refuse_code(cfg)
    found = resolve_choices(cfg)
    groups = [c.override for c in found if c.composed]
    if groups:  # the method's defaults for this task: composed again with them chosen
        cfg = app.compose_config(CONFIG_NAME, [*overrides, *groups], run_mode=RunMode.RUN)
        _refuse_code(cfg)
    if found:
        cfg.resolved = record(found)
    validate(cfg)
    import os

    cfg.artifacts.root = os.path.expanduser(str(cfg.artifacts.root))  # ~/x as a shell would
    return cfg


def compose(overrides: Sequence[str] = (), config_dir: str | Path | None = None) -> DictConfig:
    """:func:`compose_with` on a fresh Hydra app (cleared afterwards)."""
    from hydra.core.global_hydra import GlobalHydra

    try:
        return compose_with(hydra_app(Path(config_dir) if config_dir else None), overrides)
    finally:
        GlobalHydra.instance().clear()
