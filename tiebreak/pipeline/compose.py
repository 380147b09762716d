"""Compose the Hydra config (with a user's ``--config-dir``) and validate it, for the CLI and
the Python API alike."""

from __future__ import annotations

import re
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from omegaconf import DictConfig

from tiebreak.errors import ConfigError
from tiebreak.options import type_options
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


MAX_YAML_BYTES = 1 << 20
"""Largest YAML file read from a user's config directory (a config is a few KiB)."""
MAX_YAML_DEPTH = 64
"""Deepest nesting of mappings and sequences in such a file."""
MAX_YAML_NODES = 100_000
"""Most nodes such a file may expand to, aliases counted as copies (as OmegaConf makes them)."""


def _check_yaml(directory: Path) -> None:
    """Every YAML file of a user's config directory is a small regular file that parses (Hydra
    skips broken ones it is not asked for, and a broken file shadowing a built-in one would go
    unnoticed), within size, depth and alias limits (an anchor bomb of a few hundred bytes
    expands to billions of nodes), and names no search path (Hydra imports ``pkg://``
    packages and reads ``file://`` folders no one checked)."""
    import os

    seen: set[str] = set()
    for top, dirs, files in os.walk(directory, followlinks=True):
        real = os.path.realpath(top)
        if real in seen:  # a symlinked folder loop
            dirs[:] = []
            continue
        seen.add(real)
        dirs.sort()
        for name in sorted(files):
            if name.endswith(".yaml"):
                f = Path(top) / name
                _check_yaml_file(f, str(f.relative_to(directory)))


def _check_yaml_file(f: Path, shown: str) -> None:
    import os
    import stat

    import yaml

    def refuse(why: str) -> ConfigError:
        return ConfigError(f"--config-dir: {shown} {why}")

    try:  # non-blocking: opening a FIFO must not wait for a writer
        fd = os.open(f, os.O_RDONLY | os.O_NONBLOCK | getattr(os, "O_NOCTTY", 0))
    except OSError as err:
        raise refuse(f"cannot be read ({err.strerror})") from err
    with os.fdopen(fd, "rb") as fh:
        st = os.fstat(fh.fileno())
        if not stat.S_ISREG(st.st_mode):  # a FIFO, a device (/dev/zero), a socket
            raise refuse("is not a regular file: a config is a file of text")
        if st.st_size > MAX_YAML_BYTES:
            raise refuse(f"is {st.st_size:,} bytes: a config file may have at most "
                         f"{MAX_YAML_BYTES:,}")
        data = fh.read(MAX_YAML_BYTES + 1)
    if len(data) > MAX_YAML_BYTES:  # grew while read
        raise refuse(f"has more than {MAX_YAML_BYTES:,} bytes")
    try:
        text = data.decode()
        _yaml_limits(text, refuse)
        node = yaml.safe_load(text)
    except (yaml.YAMLError, UnicodeDecodeError) as err:
        line = str(err).splitlines()[0] if str(err) else type(err).__name__
        raise refuse(f"is not valid YAML ({line})") from err
    _no_search_path(node, refuse)


def _yaml_limits(text: str, refuse: Any) -> None:
    """Depth and expanded size of a YAML text, from its events (iterative: no recursion) and
    its node graph (an alias is the anchored node again, counted once per use)."""
    import yaml

    depth = 0
    for event in yaml.parse(text, Loader=yaml.SafeLoader):
        if isinstance(event, yaml.CollectionStartEvent):
            depth += 1
            if depth > MAX_YAML_DEPTH:
                raise refuse(f"nests deeper than {MAX_YAML_DEPTH} levels")
        elif isinstance(event, yaml.CollectionEndEvent):
            depth -= 1
    known: dict[int, tuple[int, int]] = {}  # node -> (nodes, height) as expanded

    def expand(node: Any, at: int) -> tuple[int, int]:  # recursion stays within the depth limit
        if at > MAX_YAML_DEPTH:
            raise refuse(f"nests deeper than {MAX_YAML_DEPTH} levels through its aliases")
        if id(node) in known:
            n, h = known[id(node)]
            if n == 0:
                raise refuse("holds an alias inside its own anchor")
            if at + h > MAX_YAML_DEPTH:
                raise refuse(f"nests deeper than {MAX_YAML_DEPTH} levels through its aliases")
            return n, h
        known[id(node)] = (0, 0)
        if isinstance(node, yaml.MappingNode):
            kids = [x for kv in node.value for x in kv]
        elif isinstance(node, yaml.SequenceNode):
            kids = list(node.value)
        else:
            kids = []
        n, h = 1, 0
        for kid in kids:
            kn, kh = expand(kid, at + 1)
            n, h = n + kn, max(h, kh + 1)
            if n > MAX_YAML_NODES:
                raise refuse(f"expands to more than {MAX_YAML_NODES:,} nodes through its "
                             "aliases (&anchor/*alias): write the values out")
        known[id(node)] = (n, h)
        return n, h

    for doc in yaml.compose_all(text, Loader=yaml.SafeLoader):
        if doc is not None:
            expand(doc, 0)


def _no_search_path(node: Any, refuse: Any) -> None:
    stack = [node]
    while stack:
        n = stack.pop()
        if isinstance(n, dict):
            if "searchpath" in n:
                raise refuse("sets a search path: give config folders by --config-dir")
            stack.extend(n.values())
        elif isinstance(n, list):
            stack.extend(n)
        elif isinstance(n, str) and n.lstrip().startswith(("pkg://", "file://")):
            raise refuse(f"names a config source ({n[:60]}): give config folders by "
                         "--config-dir")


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
    _no_ext(plain, "")
    _no_ext(hydra_node, "hydra")
    for key, why in (("searchpath", "give config folders by --config-dir (Hydra imports "
                                    "pkg:// packages)"),
                     ("job.env_set", "a tiebreak config cannot set the environment of the "
                                     "processes it starts"),
                     ("sweeper.params", "give sweep values on the command line (-m key=a,b), "
                                        "where tiebreak checks every job")):
        if OmegaConf.select(OmegaConf.create(hydra_node), key, default=None):
            raise ConfigError(f"hydra.{key} is not allowed: {why}")
    for group in ("job_logging", "hydra_logging"):
        node = hydra_node.get(group) or {}
        walk(dict(node), f"hydra.{group}")
        for name, handler in (node.get("handlers") or {}).items():
            if handler.get("class", "logging.StreamHandler") != "logging.StreamHandler" or \
                    "filename" in handler:
                raise ConfigError(f"hydra.{group}.handlers.{name} is not allowed: tiebreak logs "
                                  "to the terminal only (a handler could write any file)")
        _logging_classes(dict(node), f"hydra.{group}")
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


_LOGGING_CLASSES = {"handlers": "logging.StreamHandler", "formatters": "logging.Formatter"}
"""The one class a logging config may name per section (logging imports any other)."""
_STREAMS = ("ext://sys.stdout", "ext://sys.stderr")
"""The ``ext://`` values allowed, as a logging handler's stream (Hydra's own defaults)."""


def _logging_classes(node: dict, path: str) -> None:
    """``class`` keys of a logging config (formatters, filters, handlers, at any depth) are
    imported by :func:`logging.config.dictConfig`: only the standard ones."""
    stack: list[tuple[Any, str, tuple[str, ...]]] = [(node, path, ())]
    while stack:
        n, at, keys = stack.pop()
        if isinstance(n, dict):
            for k, v in n.items():
                if k == "class":
                    allowed = _LOGGING_CLASSES.get(keys[0]) if len(keys) == 2 else None
                    if v != allowed:
                        raise ConfigError(f"{at}.class={v} is not allowed: a logging config "
                                          "cannot import code (handlers: logging."
                                          "StreamHandler, formatters: logging.Formatter)")
                stack.append((v, f"{at}.{k}", (*keys, str(k))))
        elif isinstance(n, list):
            stack.extend((v, f"{at}[{i}]", keys) for i, v in enumerate(n))


def _no_ext(node: Any, path: str) -> None:
    """``ext://`` values make logging import a module; only the two standard streams, as a
    logging handler's ``stream``."""
    stack: list[tuple[Any, str]] = [(node, path)]
    while stack:
        n, at = stack.pop()
        if isinstance(n, dict):
            stack.extend((v, f"{at}.{k}" if at else str(k)) for k, v in n.items())
        elif isinstance(n, list):
            stack.extend((v, f"{at}[{i}]") for i, v in enumerate(n))
        elif isinstance(n, str) and n.lstrip().startswith("ext://") and not (
                n in _STREAMS and at.startswith(("hydra.job_logging.handlers.",
                                                 "hydra.hydra_logging.handlers."))
                and at.endswith(".stream")):
            raise ConfigError(f"{at}={n[:60]} is not allowed: ext:// imports code (a logging "
                              "handler's stream may be ext://sys.stdout or ext://sys.stderr)")


RESOLVERS = ("oc.select", "oc.dict.keys", "oc.dict.values", "oc.deprecated")
"""Resolvers a config may use: they read other keys only. The environment (``oc.env``), the
system, and resolvers that parse a string into new interpolations at resolve time
(``oc.decode``, ``oc.create``: what they resolve cannot be checked before) are refused."""
HYDRA_RESOLVERS = ("now", "hydra", "python_version")
"""Hydra's own, in its ``hydra`` node only (``${now:...}`` names the sweep folder)."""
MAX_INTERPOLATION_DEPTH = 32
"""Longest chain of interpolations (a key naming a key naming a key ...)."""
MAX_RESOLVED_SIZE = 1_000_000
"""Most characters and nodes the config may resolve to (nested interpolations double it per
level)."""

_INTERP = re.compile(r"\$\{\s*([^${}:\s]+)\s*\}")
_RESOLVER = re.compile(r"\$\{\s*([^${}:,\s]+)\s*:\s*([^${},\s]*)")


def _nested(text: str) -> bool:
    """Whether an interpolation opens inside another (``${${a}}``, ``${oc.select:${a}}``)."""
    depth, i = 0, 0
    while i < len(text):
        if text.startswith("\\${", i):  # an escaped interpolation is text
            i += 3
        elif text.startswith("${", i):
            if depth:
                return True
            depth, i = depth + 1, i + 2
        elif text[i] == "}" and depth:
            depth, i = depth - 1, i + 1
        else:
            i += 1
    return False


def check_interpolations(cfg: DictConfig) -> None:
    """Before anything resolves: only the allowed resolvers, and interpolation chains within
    :data:`MAX_INTERPOLATION_DEPTH` that resolve to at most :data:`MAX_RESOLVED_SIZE` (a nest
    of a few hundred bytes would otherwise resolve for ever)."""
    from omegaconf import OmegaConf

    plain = OmegaConf.to_container(cfg, resolve=False)
    memo: dict[tuple[str, ...], tuple[int, int]] = {}
    busy: set[tuple[str, ...]] = set()

    def lookup(keys: tuple[str, ...]) -> Any:
        n: Any = plain
        for k in keys:
            if isinstance(n, dict) and k in n:
                n = n[k]
            elif isinstance(n, list) and k.isdigit() and int(k) < len(n):
                n = n[int(k)]
            else:
                return None
        return n

    def target(ref: str, at: tuple[str, ...]) -> tuple[str, ...]:
        ref = ref.replace("[", ".").replace("]", "")
        dots = len(ref) - len(ref.lstrip("."))
        parts = tuple(p for p in ref[dots:].split(".") if p)
        return (*at[:len(at) - dots + 1], *parts) if dots else parts  # ".x": a sibling

    def cost(keys: tuple[str, ...]) -> tuple[int, int]:  # (resolved size, chain depth)
        if keys in memo:
            return memo[keys]
        if keys in busy:
            raise ConfigError(f"{'.'.join(keys)} interpolates itself (an interpolation loop)")
        if len(busy) > 8 * MAX_INTERPOLATION_DEPTH:  # keys and interpolations, nested
            raise ConfigError(f"{'.'.join(keys)[:80]}: the config nests too deeply")
        busy.add(keys)
        node, size, depth = lookup(keys), 1, 0
        if isinstance(node, dict | list):
            kids = node.keys() if isinstance(node, dict) else range(len(node))
            for k in kids:
                s, d = cost((*keys, str(k)))
                size, depth = size + s, max(depth, d)
        elif isinstance(node, str) and "${" in node:
            where = ".".join(keys)
            if _nested(node):  # its key or argument is only known once resolved: uncountable
                raise ConfigError(f"{where} nests an interpolation inside an interpolation "
                                  "(its key or a resolver's argument): write the key out")
            for name, _arg in _RESOLVER.findall(node):
                hydra_own = keys[:1] == ("hydra",) and name in HYDRA_RESOLVERS
                if name not in RESOLVERS and not hydra_own:
                    raise ConfigError(f"{where} uses the resolver {name}: a tiebreak config "
                                      "reads nothing of the environment or the system and "
                                      "builds no interpolations as it resolves (allowed: "
                                      f"{', '.join(RESOLVERS)})")
            refs = _INTERP.findall(node) + [
                a for n, a in _RESOLVER.findall(node) if n in RESOLVERS and a]
            size = len(node)
            for ref in refs:
                s, d = cost(target(ref, keys[:-1]))
                size, depth = size + s, max(depth, d + 1)
        elif isinstance(node, str):
            size = len(node)
        busy.discard(keys)
        if size > MAX_RESOLVED_SIZE:
            raise ConfigError(f"{'.'.join(keys)} resolves to more than {MAX_RESOLVED_SIZE:,} "
                              "characters through nested interpolations")
        if depth > MAX_INTERPOLATION_DEPTH:
            raise ConfigError(f"{'.'.join(keys)}: interpolations nest deeper than "
                              f"{MAX_INTERPOLATION_DEPTH} levels")
        memo[keys] = (size, depth)
        return memo[keys]

    hydra = plain.get("hydra") if isinstance(plain, dict) else None
    # the job's keys first, Hydra's copy of the command line last: errors name the real key
    order = [(k,) for k in plain if k != "hydra"] + [
        ("hydra", k) for k in (hydra or {}) if k != "overrides"] + (
        [("hydra", "overrides")] if hydra and "overrides" in hydra else [])
    for keys in order:
        cost(keys)


RENAMED = {("env", "tiebreak"): "two_routes", ("relearn", "tiebreak"): "ties",
           ("personas", "tiebreak"): "two_routes"}
"""Former group options -> their names now; the old files compose the new ones (a notice on
stderr says so) and are left out of the listings."""
_NOTICED: set[str] = set()


def _notice_renamed(overrides: Sequence[str]) -> None:
    for o in overrides:
        group, _, value = o.lstrip("+").partition("=")
        new = RENAMED.get((group.strip(), value.strip()))
        if new is not None and o not in _NOTICED:
            _NOTICED.add(o)
            print(f"tiebreak: {group}={value} is now {group}={new} (the old name still works)",
                  file=sys.stderr)


def _check_overrides(overrides: Sequence[str]) -> None:
    """What Hydra acts on while it composes, refused before: a search path (``pkg://``
    imports a package) and an unquoted ``~`` (the override grammar's lexer stops at it)."""
    for o in overrides:
        key, eq, value = o.partition("=")
        if key.lstrip("+~").strip() == "hydra.searchpath" or value.lstrip(" [").startswith(
                "pkg://"):
            raise ConfigError(f"{key.lstrip('+~')} is not allowed: give config folders by "
                              "--config-dir (Hydra imports pkg:// packages)")
        if eq and value.startswith("~"):
            raise ConfigError(f"{o}: an unquoted value cannot start with '~'; quote a value "
                              f"with special characters: \"{key}='{value}'\" (a quoted ~ in "
                              "artifacts.root is your home)")


_NOT_IN_OPTION = re.compile(r"Key '(\w+)' not in '(\w+)'")
_NOT_IN_STRUCT = re.compile(r"Key '(\w+)' is not in struct\s+full_key: (\w+)\.\w+")


def _options_schema_refusal(err: Exception) -> ConfigError | None:
    """Hydra's "Key 'tau' not in 'MaxEntIRLConfig'" as the line a user can act on: the key
    does not apply to the chosen option, and which options have it."""
    from tiebreak.options import OPTION_SCHEMAS, not_a_key, schema_named

    text = f"{err} {err.__cause__}"
    m = _NOT_IN_STRUCT.search(text)
    if m is not None and m.group(2) in OPTION_SCHEMAS:  # a user's option file, untyped
        group, key = m.group(2), m.group(1)
        return ConfigError(f"{group}.{key} is not set by the {group} option's file: add it "
                           f"there, or append it with +{group}.{key}=... where the option's "
                           "schema has it")
    m = _NOT_IN_OPTION.search(text)
    if m is None:
        return None
    key, name = m.groups()
    found = schema_named(name)
    return None if found is None else not_a_key(found[0], key, found[1])


def _compose_config(app: Any, overrides: list[str]) -> DictConfig:
    from hydra.errors import ConfigCompositionException
    from hydra.types import RunMode

    try:
        return app.compose_config(CONFIG_NAME, overrides, run_mode=RunMode.RUN)
    except ConfigCompositionException as e:
        refusal = _options_schema_refusal(e)
        if refusal is None:
            raise
        raise refusal from e


def compose_with(app: Any, overrides: Sequence[str]) -> DictConfig:
    """The composed, validated config of these overrides."""
    _check_overrides(overrides)
    _notice_renamed(overrides)
    cfg = _compose_config(app, list(overrides))
    check_interpolations(cfg)
    _refuse_code(cfg)
    found = resolve_choices(cfg)
    groups = [c.override for c in found if c.composed]
    if groups:  # the method's defaults for this task: composed again with them chosen
        cfg = _compose_config(app, [*overrides, *groups])
        check_interpolations(cfg)
        _refuse_code(cfg)
    if found:
        cfg.resolved = record(found)
    type_options(cfg)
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
