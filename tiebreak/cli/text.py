"""Output hygiene: data made safe for a terminal, one-line errors, strict JSON, ASCII-only
locales and a reader that went away."""

from __future__ import annotations

import json
import math
import os
import re
import sys
from pathlib import Path
from typing import Any

import typer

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
