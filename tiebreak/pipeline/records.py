"""Run records: every invocation leaves a folder in Hydra's convention, so runs can be found,
listed and compared (``tiebreak runs``, ``tiebreak compare``, :func:`load_runs`).

A record is ``<artifacts.root>/runs/<YYYY-MM-DD>/<HH-MM-SS>-<command>[-N]/`` (a multirun job's
record is its Hydra job folder, ``<artifacts.root>/sweeps/<date>/<N>/``) holding
``.hydra/config.yaml`` (the composed config), ``.hydra/overrides.yaml``, ``command.txt`` and
``run.json``: time, command, stage, env, overrides, the artifacts it produced or reused (id,
path, reused) and, for evaluations, the verdict of every persona.

Records cannot lie, like artifacts: ``run.json`` lists the SHA-256 of the record's other files
(``files``) and carries ``record_sha256``, the SHA-256 of its own canonical JSON without that
field; a record is read only if it is a regular file of at most 8 MB with the expected types,
its digests match and its YAML has no aliases and modest depth. A damaged record is one line
(``runs`` lists the others, names the skipped one on stderr and exits 1). Records are written
inside ``artifacts.root`` only, through fresh temporary files, and never overwrite a record.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import math
import os
import sys
import tempfile
import time
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path
from typing import Any

from omegaconf import DictConfig, OmegaConf

from tiebreak.errors import ConfigError, TiebreakError
from tiebreak.store import (
    ArtifactStore,
    UnsafeFileError,
    canonical_json,
    check_inside,
    parse_json,
    parse_yaml,
    read_regular,
)

RECORD = "run.json"
SELF_HASH = "record_sha256"
CLAIM = ".record"
"""Created exclusively by the writer of a record folder before anything else in it."""
LISTED = (".hydra/config.yaml", ".hydra/overrides.yaml", "command.txt")
"""The files of a record besides run.json, each listed with its SHA-256 in ``files``."""
MAX_RECORD_BYTES = 8 << 20
"""The most bytes of a record's run.json or config.yaml that are read (a few kB each)."""


class DamagedRecordError(TiebreakError):
    """A run record that fails its checks (edited, truncated, or not a record's shape)."""


def _digest(record: dict[str, Any]) -> str:
    body = {k: v for k, v in record.items() if k != SELF_HASH}
    return hashlib.sha256(canonical_json(body).encode()).hexdigest()


def _put(directory: Path, name: str, text: str | bytes, replace: bool = True) -> str:
    """Write ``directory/name`` through a fresh temporary file (``O_EXCL``: never through a
    planted link) and rename it into place; with ``replace=False`` an existing file is never
    overwritten (a hard link, which fails if the name exists). Returns the SHA-256."""
    data = text.encode() if isinstance(text, str) else text
    fd, tmp = tempfile.mkstemp(prefix=f".{Path(name).name}.", suffix=".tmp",
                               dir=directory / Path(name).parent)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, 0o644)  # mkstemp makes it private; records are meant to be shared
        if replace:
            os.replace(tmp, directory / name)
        else:
            try:
                os.link(tmp, directory / name)
            except FileExistsError as e:
                raise TiebreakError(f"{directory} already holds a run record; it is kept and "
                                    "not overwritten (choose another hydra.sweep.dir)") from e
            except OSError:  # a filesystem without hard links: an exclusive create instead
                try:
                    fd2 = os.open(directory / name,
                                  os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_NOFOLLOW, 0o644)
                except FileExistsError as e:
                    raise TiebreakError(f"{directory} already holds a run record; it is kept "
                                        "and not overwritten (choose another hydra.sweep.dir)"
                                        ) from e
                with os.fdopen(fd2, "wb") as f:
                    f.write(data)
    finally:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
    return hashlib.sha256(data).hexdigest()


def write_record(cfg: DictConfig, stage: str, overrides: Sequence[str],
                 artifacts: Iterable[dict[str, Any]], payload: dict[str, Any] | None,
                 directory: Path | None = None) -> Path:
    """Write the record of one invocation (or one multirun job into ``directory``). Every path
    lies inside ``artifacts.root``, and an existing record is never overwritten."""
    root = Path(os.path.expanduser(str(cfg.artifacts.root)))
    if directory is None:
        base = root / "runs" / time.strftime("%Y-%m-%d")
        check_inside(root, base, "the run records folder")  # e.g. runs/ a link elsewhere
        base.mkdir(parents=True, exist_ok=True)
        stem = f"{time.strftime('%H-%M-%S')}-{stage}"
        directory, k = base / stem, 1
        while True:
            try:
                directory.mkdir()
                break
            except FileExistsError:
                k += 1
                directory = base / f"{stem}-{k}"
    check_inside(root, directory, "the run record folder")
    if os.path.lexists(directory / RECORD):
        raise TiebreakError(f"{directory} already holds a run record; it is kept and not "
                            "overwritten (choose another hydra.sweep.dir)")
    directory.mkdir(parents=True, exist_ok=True)
    try:  # the folder is claimed before any file of it is written: two writers never mix
        os.close(os.open(directory / CLAIM, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_NOFOLLOW,
                         0o644))
    except FileExistsError as e:
        raise TiebreakError(f"{directory} is another invocation's run record folder; it is kept "
                            "(choose another hydra.sweep.dir)") from e
    hydra_dir = directory / ".hydra"
    if hydra_dir.is_symlink():
        raise TiebreakError(f"{hydra_dir} is a symbolic link: the record is not written")
    hydra_dir.mkdir(parents=True, exist_ok=True)
    composed = {k: v for k, v in cfg.items() if k != "hydra"}
    command = " ".join(["tiebreak", *sys.argv[1:]])
    files = {
        ".hydra/config.yaml": _put(directory, ".hydra/config.yaml",
                                   OmegaConf.to_yaml(composed, resolve=True)),
        ".hydra/overrides.yaml": _put(directory, ".hydra/overrides.yaml",
                                      OmegaConf.to_yaml(OmegaConf.create(list(overrides)))),
        "command.txt": _put(directory, "command.txt", command + "\n"),
    }
    verdicts = {}
    if payload and isinstance(payload.get("personas"), dict):
        verdicts = {n: {"verdict": p.get("verdict"),
                        "relearned": (p.get("relearned") or {}).get("verdict"),
                        "within_fraction": p.get("within_fraction")}
                    for n, p in payload["personas"].items()}
    record = {"time": time.strftime("%Y-%m-%dT%H:%M:%S%z"), "command": command,
              "stage": stage, "env": str(cfg.env.name), "overrides": list(overrides),
              "artifacts": list(artifacts), "verdicts": verdicts,
              "error": (payload or {}).get("error"), "files": files}
    record = json.loads(json.dumps(record))  # the digest of what is read back
    record[SELF_HASH] = _digest(record)
    _put(directory, RECORD, json.dumps(record, indent=2), replace=False)  # last: means done
    here = Path.cwd().resolve()
    absolute = directory.resolve()
    return absolute.relative_to(here) if here in absolute.parents else absolute


def _flat(node: Any, prefix: str = "") -> dict[str, Any]:
    if isinstance(node, dict):
        out: dict[str, Any] = {}
        for k, v in node.items():
            out.update(_flat(v, f"{prefix}.{k}" if prefix else str(k)))
        return out
    return {prefix: _plain(node)}


def _plain(v: Any) -> Any:
    """A config value as JSON has it (YAML also gives dates, bytes, sets)."""
    if v is None or isinstance(v, bool | str):
        return v
    if isinstance(v, int | float):
        return v if not isinstance(v, float) or math.isfinite(v) else str(v)
    if isinstance(v, list | tuple):
        return [_plain(x) for x in v]
    if isinstance(v, dict):
        return {str(k): _plain(x) for k, x in v.items()}
    return str(v)


def _is_number(v: Any) -> bool:
    if isinstance(v, bool) or not isinstance(v, int | float):
        return False
    return isinstance(v, int) or math.isfinite(v)  # (a huge int cannot become a float)


def _shape_problem(r: Any, legacy: bool = False) -> str | None:
    """What is wrong with the shape of a parsed run.json, or None (``legacy``: a record from
    before records carried a digest, which lists no files)."""
    if not isinstance(r, dict):
        return f"{RECORD} holds a JSON {type(r).__name__}, not an object"

    def bad(field: str, want: str) -> str:
        got = "missing" if field not in r else f"a {type(r[field]).__name__}"
        return f"{RECORD} field `{field}` is {got}, not {want}"

    for name in ("time", "command", "stage", "env", *(() if legacy else (SELF_HASH,))):
        if not isinstance(r.get(name), str) or len(r[name]) > 100_000:
            return bad(name, "a string")
    if r.get("error") is not None and not isinstance(r["error"], str):
        return bad("error", "a string or null")
    if not (isinstance(r.get("overrides"), list)
            and all(isinstance(o, str) for o in r["overrides"])):
        return bad("overrides", "a list of strings")
    arts = r.get("artifacts")
    if not (isinstance(arts, list) and all(
            isinstance(a, dict) and isinstance(a.get("id"), str) and isinstance(a.get("path"), str)
            and isinstance(a.get("reused"), bool) for a in arts)):
        return bad("artifacts", "a list of {id, path, reused}")
    verdicts = r.get("verdicts")
    if not isinstance(verdicts, dict):
        return bad("verdicts", "an object")
    for name, v in verdicts.items():
        if not isinstance(v, dict):
            return f"{RECORD} verdict of `{name}` is a {type(v).__name__}, not an object"
        for k in ("verdict", "relearned", "after_filter"):
            if v.get(k) is not None and not (isinstance(v[k], str) and len(v[k]) <= 64):
                return f"{RECORD} `{name}.{k}` is a {type(v[k]).__name__}, not a verdict"
        w = v.get("within_fraction")
        if w is not None and not (_is_number(w) and 0 <= w <= 1):
            return f"{RECORD} `{name}.within_fraction` is not a fraction in [0, 1]"
    files = r.get("files")
    if legacy and files is None:
        return None
    if not (isinstance(files, dict) and set(files) == set(LISTED)
            and all(isinstance(d, str) for d in files.values())):
        return bad("files", f"an object of the SHA-256 of {', '.join(LISTED)}")
    return None


def _damaged(p: Path, problem: str) -> DamagedRecordError:
    return DamagedRecordError(" ".join(f"run record {p}: {problem}; delete that folder (or "
                                       "re-run its command)".splitlines()))


def _read(p: Path, name: str) -> bytes:
    try:
        return read_regular(p / name, MAX_RECORD_BYTES)
    except UnsafeFileError as e:
        raise _damaged(p, str(e)) from e
    except OSError as e:
        raise _damaged(p, f"cannot read {name} ({e.strerror or e})") from e


def _relearned(v: dict[str, Any]) -> Any:
    """The re-learned entry of a verdict or persona, under its key in either layout."""
    return v.get("relearned", v.get("after_filter"))


def _verdicts_match_store(p: Path, record: dict[str, Any]) -> bool:
    """Whether the record's verdicts were checked against the evaluate artifact it names, in
    the store the record lies in (``<root>/runs/<date>/<name>/`` or
    ``<root>/sweeps/<date>/<N>/``); a ``DamagedRecordError`` where they differ or the
    artifact is damaged; False where there is no such artifact to check against."""
    evaluates = [a["id"] for a in record["artifacts"] if a["id"].startswith("evaluate/")]
    if not evaluates or len(p.parents) < 3:
        return False
    stage, _, key = evaluates[-1].partition("/")
    try:
        art = ArtifactStore(p.parents[2]).find(stage, key)
    except TiebreakError as e:
        raise _damaged(p, f"its {evaluates[-1]}: {e}") from e
    except OSError:
        return False
    if art is None:
        return False
    personas = art.summary.get("personas") or {}
    for name, v in record["verdicts"].items():
        e = personas.get(name)
        w, known = v.get("within_fraction"), (e or {}).get("within_fraction")
        if not isinstance(e, dict) or v.get("verdict") != e.get("verdict") or (
                _relearned(v) != (_relearned(e) or {}).get("verdict")) or (
                (w is None) != (known is None)) or (
                w is not None and abs(float(w) - float(known)) > 1e-12):
            raise _damaged(p, f"the verdict of `{name}` in {RECORD} differs from its "
                              f"{evaluates[-1]} (edited)")
    return True


def load_record(path: str | Path) -> dict[str, Any]:
    """One record (a record folder or its ``run.json``) with its config, flattened. It must
    parse with the expected types and sizes, match its ``record_sha256`` and list the SHA-256
    of its other files: a ``DamagedRecordError`` line otherwise (a ``ConfigError`` where the
    folder holds no record at all)."""
    p = Path(path)
    p = p.parent if p.name == RECORD else p
    if not os.path.lexists(p / RECORD):
        raise ConfigError(f"{p} is not a tiebreak run record (no {RECORD})")
    raw = _read(p, RECORD)
    try:
        record = parse_json(raw, RECORD)
    except ValueError as e:
        raise _damaged(p, str(e)) from e
    legacy = isinstance(record, dict) and SELF_HASH not in record
    problem = _shape_problem(record, legacy)
    if problem is not None:
        raise _damaged(p, problem)
    if not legacy and _digest(record) != record[SELF_HASH]:
        raise _damaged(p, f"{RECORD} does not match its {SELF_HASH} (edited or corrupted)")
    # the verdicts are the evaluate artifact's, verified like a reuse: a digest has no secret,
    # so a record whose hash was recomputed after an edit is caught here
    if not _verdicts_match_store(p, record) and legacy:
        raise _damaged(p, f"{RECORD} has no {SELF_HASH} (written before records carried a "
                          "digest) and its evaluate artifact is not in the store to vouch for "
                          "its verdicts")
    texts = {}
    for name in LISTED:
        data = _read(p, name)
        if not legacy and hashlib.sha256(data).hexdigest() != record["files"][name]:
            raise _damaged(p, f"{name} does not match the SHA-256 in {RECORD} (edited)")
        texts[name] = data
    try:
        config = parse_yaml(texts[".hydra/config.yaml"].decode("utf-8"),
                            ".hydra/config.yaml") or {}
    except (ValueError, UnicodeDecodeError) as e:
        raise _damaged(p, str(e)) from e
    if not isinstance(config, dict):
        raise _damaged(p, ".hydra/config.yaml is not a mapping")
    for v in (record.get("verdicts") or {}).values():  # a record of evaluate layout 1
        if "after_filter" in v and "relearned" not in v:
            v["relearned"] = v.pop("after_filter")
    return {**record, "path": str(p), "config": _flat(config)}


def _warn_skipped(path: Path, err: TiebreakError) -> None:
    print(f"tiebreak: skipped {err}", file=sys.stderr)


def find_records(root: str | Path,
                 on_damaged: Callable[[Path, TiebreakError], None] | None = _warn_skipped
                 ) -> list[dict[str, Any]]:
    """Every record under an artifact root, newest first. A damaged record is left out and
    passed to ``on_damaged`` (by default: one line on stderr)."""
    root = Path(os.path.expanduser(str(root)))
    files = [*root.glob(f"runs/*/*/{RECORD}"), *root.glob(f"sweeps/*/*/{RECORD}")]
    records = []
    for f in files:
        try:
            records.append(load_record(f))
        except TiebreakError as err:
            if on_damaged is not None:
                on_damaged(f.parent, err)
    return sorted(records, key=lambda r: (r["time"], r["path"]), reverse=True)


def select(records: list[dict[str, Any]], env: str | None = None, persona: str | None = None,
           where: Sequence[str] = ()) -> list[dict[str, Any]]:
    """Records of an env, with a persona, and whose config has ``key=value`` for each
    ``where`` (values compared as YAML scalars)."""
    conditions = []
    for w in where:
        key, sep, value = w.partition("=")
        if not sep:
            raise ConfigError(f"--where {w}: expected key=value, e.g. risk.percentile=5")
        try:
            conditions.append((key, _plain(parse_yaml(value, f"--where {w}: the value"))))
        except ValueError as e:
            raise ConfigError(f"{e}; quote it as a YAML string, e.g. --where \"{key}='...'\""
                              ) from e
    out = []
    for r in records:
        if env and r.get("env") != env:
            continue
        if persona and persona not in r.get("verdicts", {}):
            continue
        if any(r["config"].get(k) != v for k, v in conditions):
            continue
        out.append(r)
    return out


def differing_keys(records: list[dict[str, Any]]) -> list[str]:
    """Config keys whose values differ between records."""
    keys = sorted(set().union(*(r["config"] for r in records)))
    return [k for k in keys if len({json.dumps(r["config"].get(k), sort_keys=True, default=str)
                                    for r in records}) > 1]


def load_runs(root: str | Path = "outputs") -> list[dict[str, Any]]:
    """Every evaluation under ``root`` as plain rows, one per run x persona: time, command,
    env, persona, verdict, verdict after filtering, within fraction, record path."""
    rows = []
    for r in find_records(root):
        for name, v in r.get("verdicts", {}).items():
            rows.append({"time": r["time"], "command": r["command"], "env": r["env"],
                         "persona": name, "verdict": v["verdict"],
                         "relearned": v["relearned"],
                         "within_fraction": v["within_fraction"], "record": r["path"]})
    return rows


def runs_frame(root: str | Path = "outputs") -> Any:
    """:func:`load_runs` as a pandas DataFrame (pandas is optional)."""
    try:
        import pandas as pd
    except ImportError as err:
        raise ConfigError("runs_frame needs pandas (pip install pandas); load_runs gives the "
                          "same rows as dicts") from err
    return pd.DataFrame(load_runs(root), columns=["time", "command", "env", "persona", "verdict",
                                                  "relearned", "within_fraction", "record"])


def write_sweep_summary(results: Sequence[dict[str, Any]],
                        thresholds: tuple[float, float] | None = None) -> Path | None:
    """After a multirun: ``summary.csv`` and ``summary.md`` (one row per job x persona: the
    job's overrides, verdict and within fraction before and after the remedy) in the sweep's
    folder, and ``within_vs_percentile.png`` when the jobs differ in ``risk.percentile``
    (with the ``(acceptable, unacceptable)`` thresholds drawn where given). Returns the folder
    (None when no job left a record)."""
    import csv

    records = [Path(r["record"]) for r in results if r.get("record")]
    if not records:
        return None
    folder = records[0].parent
    rows = []
    for r in results:
        if "error" in r:  # a failed job keeps its row
            rows.append({"job": Path(r["record"]).name if r.get("record") else "",
                         "overrides": " ".join(r.get("overrides", [])), "persona": "",
                         "verdict": "error", "within": None, "percentile": None,
                         "method": None, "after_verdict": r["error"], "after_within": None})
        for name, p in (r.get("personas") or {}).items():
            after = p.get("relearned") or {}
            rows.append({"job": Path(r["record"]).name if r.get("record") else "",
                         "overrides": " ".join(r.get("overrides", [])), "persona": name,
                         "verdict": p.get("verdict"), "within": p.get("within_fraction"),
                         "percentile": (r.get("bounds") or {}).get("percentile"),
                         "method": after.get("method"), "after_verdict": after.get("verdict"),
                         "after_within": after.get("within_fraction")})
    if not rows:
        return None
    import io

    buf = io.StringIO(newline="")
    w = csv.DictWriter(buf, fieldnames=list(rows[0]))
    w.writeheader()
    w.writerows(rows)
    _put(folder, "summary.csv", buf.getvalue())

    def cell(v: Any) -> str:
        text = f"{v:.2f}" if isinstance(v, float) else ("–" if v is None else str(v))
        return text.replace("|", "\\|")

    cols = list(rows[0])
    lines = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    lines += ["| " + " | ".join(cell(row[c]) for c in cols) + " |" for row in rows]
    _put(folder, "summary.md", "\n".join(lines) + "\n")
    if len({row["percentile"] for row in rows if row["percentile"] is not None}) > 1:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(figsize=(6, 4))
        for name in dict.fromkeys(row["persona"] for row in rows if row["persona"]):
            pts: dict[float, list[float]] = {}
            for row in rows:
                if row["persona"] == name and row["within"] is not None and row[
                        "percentile"] is not None:
                    pts.setdefault(float(row["percentile"]), []).append(float(row["within"]))
            xs = sorted(pts)
            ax.plot(xs, [sum(pts[x]) / len(pts[x]) for x in xs], marker="o", label=name)
            ax.fill_between(xs, [min(pts[x]) for x in xs], [max(pts[x]) for x in xs], alpha=0.2)
        for level, label, ls in zip(thresholds or (), ("acceptable", "unacceptable"),
                                    ("--", ":"), strict=False):
            ax.axhline(level, color="0.4", ls=ls, lw=0.8)
            ax.text(1.0, level, f" {label}", transform=ax.get_yaxis_transform(),
                    va="center", fontsize=7, color="0.3")
        ax.set_xlabel("percentile p of the lower bound")
        ax.set_ylabel("within fraction\n(mean; band: min to max over the other keys)")
        ax.set_ylim(-0.02, 1.02)
        ax.legend(fontsize=8)
        png = io.BytesIO()
        fig.savefig(png, format="png", dpi=100, bbox_inches="tight")
        plt.close(fig)
        _put(folder, "within_vs_percentile.png", png.getvalue())
    return folder
