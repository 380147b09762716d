"""Task kinds, registered by ``env.kind``.

Built-in kinds are imported lazily (``highway`` pulls in highway-env). A user's own kind plugs
in with :func:`register` or as ``env.kind=package.module:TaskClass``.
"""

from __future__ import annotations

import importlib

from tiebreak.errors import ConfigError
from tiebreak.tasks.base import Recovered, StateGroups, Task

__all__ = ["Recovered", "StateGroups", "Task", "register", "task_class", "kinds"]

_REGISTRY: dict[str, type[Task] | str] = {
    "grid": "tiebreak.tasks.tabular:GridTask",
    "factory": "tiebreak.tasks.tabular:FactoryTask",
    "toytext": "tiebreak.tasks.toytext:ToyTextTask",
    "tabular_model": "tiebreak.tasks.model:TabularModelTask",
    "highway": "tiebreak.tasks.highway:HighwayTask",
}


def register(kind: str, task: type[Task] | str) -> None:
    """Make ``env.kind=<kind>`` select ``task`` (a class or ``"module:Class"``)."""
    _REGISTRY[kind] = task


def kinds() -> list[str]:
    return sorted(_REGISTRY)


def _load(path: str, kind: str) -> type[Task]:
    module, _, attr = path.partition(":")
    try:
        cls = getattr(importlib.import_module(module), attr)
    except (ImportError, AttributeError, ValueError) as err:
        raise ConfigError(f"env.kind={kind}: cannot import the task {path} ({err})") from err
    if not (isinstance(cls, type) and issubclass(cls, Task)):
        raise ConfigError(f"env.kind={kind}: {path} is not a tiebreak.tasks.Task subclass")
    return cls


def task_class(kind: str) -> type[Task]:
    """The task class of an ``env.kind`` (a registered name or ``module:Class``)."""
    entry = _REGISTRY.get(kind)
    if entry is None:
        if ":" in kind:
            return _load(kind, kind)
        raise ConfigError(f"env.kind={kind} is unknown: expected one of {', '.join(kinds())} "
                          "or module:TaskClass")
    if isinstance(entry, str):
        entry = _REGISTRY[kind] = _load(entry, kind)
    return entry
