"""Run records: every invocation leaves a folder in Hydra's convention, so runs can be found,
listed and compared (``tiebreak runs``, ``tiebreak compare``, :func:`load_runs`).

A record is ``<artifacts.root>/runs/<YYYY-MM-DD>/<HH-MM-SS>-<command>[-N]/`` (a multirun job's
record is its Hydra job folder, ``<artifacts.root>/sweeps/<date>/<N>/``) holding
``.hydra/config.yaml`` (the composed config), ``.hydra/overrides.yaml``, ``command.txt`` and
``run.json``: time, command, stage, env, overrides, the artifacts it produced or reused (id,
path, reused) and, for evaluations, the verdict of every persona.
"""

from __future__ import annotations

import json
import os
import sys
import time
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

from omegaconf import DictConfig, OmegaConf

from tiebreak.errors import ConfigError

RECORD = "run.json"


def _atomic(path: Path, text: str) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


def write_record(cfg: DictConfig, stage: str, overrides: Sequence[str],
                 artifacts: Iterable[dict[str, Any]], payload: dict[str, Any] | None,
                 directory: Path | None = None) -> Path:
    """Write the record of one invocation (or one multirun job into ``directory``)."""
    if directory is None:
        base = Path(os.path.expanduser(str(cfg.artifacts.root))) / "runs" / time.strftime(
            "%Y-%m-%d")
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
    (directory / ".hydra").mkdir(parents=True, exist_ok=True)
    composed = {k: v for k, v in cfg.items() if k != "hydra"}
    _atomic(directory / ".hydra" / "config.yaml", OmegaConf.to_yaml(composed, resolve=True))
    _atomic(directory / ".hydra" / "overrides.yaml",
            OmegaConf.to_yaml(OmegaConf.create(list(overrides))))
    command = " ".join(["tiebreak", *sys.argv[1:]])
    _atomic(directory / "command.txt", command + "\n")
    verdicts = {}
    if payload and isinstance(payload.get("personas"), dict):
        verdicts = {n: {"verdict": p.get("verdict"),
                        "after_filter": (p.get("after_filter") or {}).get("verdict"),
                        "within_fraction": p.get("within_fraction")}
                    for n, p in payload["personas"].items()}
    record = {"time": time.strftime("%Y-%m-%dT%H:%M:%S%z"), "command": command,
              "stage": stage, "env": str(cfg.env.name), "overrides": list(overrides),
              "artifacts": list(artifacts), "verdicts": verdicts,
              "error": (payload or {}).get("error")}
    _atomic(directory / RECORD, json.dumps(record, indent=2))
    here = Path.cwd().resolve()
    absolute = directory.resolve()
    return absolute.relative_to(here) if here in absolute.parents else absolute


def _flat(node: Any, prefix: str = "") -> dict[str, Any]:
    if isinstance(node, dict):
        out: dict[str, Any] = {}
        for k, v in node.items():
            out.update(_flat(v, f"{prefix}.{k}" if prefix else str(k)))
        return out
    return {prefix: node}


def load_record(path: str | Path) -> dict[str, Any]:
    """One record (a record folder or its ``run.json``) with its config, flattened."""
    import yaml

    p = Path(path)
    p = p.parent if p.name == RECORD else p
    try:
        record = json.loads((p / RECORD).read_text())
        config = yaml.safe_load((p / ".hydra" / "config.yaml").read_text()) or {}
    except (OSError, ValueError, yaml.YAMLError) as err:
        raise ConfigError(f"{p} is not a tiebreak run record ({err})") from err
    return {**record, "path": str(p), "config": _flat(config)}


def find_records(root: str | Path) -> list[dict[str, Any]]:
    """Every record under an artifact root, newest first."""
    root = Path(os.path.expanduser(str(root)))
    files = [*root.glob(f"runs/*/*/{RECORD}"), *root.glob(f"sweeps/*/*/{RECORD}")]
    records = []
    for f in files:
        try:
            records.append(load_record(f))
        except ConfigError:
            continue  # a half-written or foreign folder: not a record
    return sorted(records, key=lambda r: (r.get("time", ""), r["path"]), reverse=True)


def select(records: list[dict[str, Any]], env: str | None = None, persona: str | None = None,
           where: Sequence[str] = ()) -> list[dict[str, Any]]:
    """Records of an env, with a persona, and whose config has ``key=value`` for each
    ``where`` (values compared as YAML scalars)."""
    import yaml

    conditions = []
    for w in where:
        key, sep, value = w.partition("=")
        if not sep:
            raise ConfigError(f"--where {w}: expected key=value, e.g. risk.percentile=5")
        conditions.append((key, yaml.safe_load(value)))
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
    return [k for k in keys if len({json.dumps(r["config"].get(k), sort_keys=True)
                                    for r in records}) > 1]


def load_runs(root: str | Path = "outputs") -> list[dict[str, Any]]:
    """Every evaluation under ``root`` as plain rows, one per run x persona: time, command,
    env, persona, verdict, verdict after filtering, within fraction, record path."""
    rows = []
    for r in find_records(root):
        for name, v in r.get("verdicts", {}).items():
            rows.append({"time": r["time"], "command": r["command"], "env": r["env"],
                         "persona": name, "verdict": v["verdict"],
                         "after_filter": v["after_filter"],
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
                                                  "after_filter", "within_fraction", "record"])


def write_sweep_summary(results: Sequence[dict[str, Any]]) -> Path | None:
    """After a multirun: ``summary.csv`` and ``summary.md`` (one row per job x persona: the
    job's overrides, verdict and within fraction before and after the remedy) in the sweep's
    folder, and ``within_vs_percentile.png`` when the jobs differ in ``risk.percentile``.
    Returns the folder (None when no job left a record)."""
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
            after = p.get("after_filter") or {}
            rows.append({"job": Path(r["record"]).name if r.get("record") else "",
                         "overrides": " ".join(r.get("overrides", [])), "persona": name,
                         "verdict": p.get("verdict"), "within": p.get("within_fraction"),
                         "percentile": (r.get("bounds") or {}).get("percentile"),
                         "method": after.get("method"), "after_verdict": after.get("verdict"),
                         "after_within": after.get("within_fraction")})
    if not rows:
        return None
    with open(folder / "summary.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)

    def cell(v: Any) -> str:
        text = f"{v:.2f}" if isinstance(v, float) else ("–" if v is None else str(v))
        return text.replace("|", "\\|")

    cols = list(rows[0])
    lines = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    lines += ["| " + " | ".join(cell(row[c]) for c in cols) + " |" for row in rows]
    _atomic(folder / "summary.md", "\n".join(lines) + "\n")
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
        ax.set_xlabel("percentile p of the lower bound")
        ax.set_ylabel("within fraction (mean; band: min-max over the other keys)")
        ax.set_ylim(-0.02, 1.02)
        ax.legend()
        fig.tight_layout()
        fig.savefig(folder / "within_vs_percentile.png", dpi=100)
        plt.close(fig)
    return folder
