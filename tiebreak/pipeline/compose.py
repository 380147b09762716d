"""Compose the Hydra config (with a user's ``--config-dir``) and validate it, for the CLI and
the Python API alike."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

from omegaconf import DictConfig

from tiebreak.errors import ConfigError
from tiebreak.pipeline.context import validate

CONFIG_NAME = "config"


def hydra_app(config_dir: Path | None) -> Any:
    """Hydra's app over the built-in configs (and ``config_dir`` searched first)."""
    from hydra._internal.hydra import Hydra
    from hydra._internal.utils import create_config_search_path
    from hydra.core.config_search_path import SearchPathQuery
    from hydra.core.global_hydra import GlobalHydra

    from tiebreak.config import register

    register()
    search_path = create_config_search_path("pkg://tiebreak.conf")
    if config_dir is not None:
        d = Path(config_dir).resolve()
        if not d.is_dir():
            raise ConfigError(f"--config-dir {config_dir}: not a directory")
        search_path.prepend(provider="command-line", path=f"file://{d}",
                            anchor=SearchPathQuery(provider="schema"))
    GlobalHydra.instance().clear()
    return Hydra.create_main_hydra2(task_name="tiebreak", config_search_path=search_path)


def compose_with(app: Any, overrides: Sequence[str]) -> DictConfig:
    """The composed, validated config of these overrides."""
    from hydra.types import RunMode

    cfg = app.compose_config(CONFIG_NAME, list(overrides), run_mode=RunMode.RUN)
    validate(cfg)
    return cfg


def compose(overrides: Sequence[str] = (), config_dir: str | Path | None = None) -> DictConfig:
    """:func:`compose_with` on a fresh Hydra app (cleared afterwards)."""
    from hydra.core.global_hydra import GlobalHydra

    try:
        return compose_with(hydra_app(Path(config_dir) if config_dir else None), overrides)
    finally:
        GlobalHydra.instance().clear()
