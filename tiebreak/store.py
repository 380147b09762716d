"""Content-addressed artifact store shared by every stage.

An artifact lives in ``<root>/<stage>/<key>/`` where ``key`` hashes the stage name, the config
subtree that affects the stage and the ids of its input artifacts. So re-running a stage with
the same config reuses its result, changing a value recomputes only that stage and what depends
on it, and two configs never write to the same place.

Writes are atomic: files go to a temporary sibling directory, the manifest is written last and
the directory is renamed into place. A per-key file lock makes concurrent jobs of a sweep
compute a shared upstream artifact once; the others wait and reuse it. Loading verifies every
file's SHA-256 against the manifest, and npz files are read with ``allow_pickle=False``.
"""

from __future__ import annotations

import contextlib
import fcntl
import hashlib
import io
import json
import os
import shutil
import sys
import tempfile
import time
import zipfile
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass, field
from importlib import metadata
from pathlib import Path
from typing import Any

import numpy as np

from tiebreak.errors import MissingArtifactError, TiebreakError

SCHEMA_VERSION = 1
MANIFEST = "manifest.json"


def canonical_json(obj: Any) -> str:
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), default=_json_default)


def _json_default(o: Any) -> Any:
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


def npz_bytes(arrays: Mapping[str, np.ndarray]) -> bytes:
    """A compressed npz with fixed zip timestamps: same arrays, same bytes (``np.savez``
    stamps the current time into every member). Loads with ``np.load(allow_pickle=False)``."""
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", compression=zipfile.ZIP_DEFLATED) as zf:
        for key in arrays:
            member = io.BytesIO()
            np.lib.format.write_array(member, np.asanyarray(arrays[key]), allow_pickle=False)
            info = zipfile.ZipInfo(f"{key}.npy", date_time=(1980, 1, 1, 0, 0, 0))
            info.compress_type = zipfile.ZIP_DEFLATED
            zf.writestr(info, member.getvalue())
    return buf.getvalue()


def artifact_key(stage: str, config: Mapping[str, Any], inputs: Mapping[str, str]) -> str:
    blob = canonical_json({"stage": stage, "config": config, "inputs": dict(inputs),
                           "schema": SCHEMA_VERSION})
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def package_versions() -> dict[str, str]:
    out = {"python": sys.version.split()[0]}
    for name in ("tiebreak", "numpy", "numba", "hydra-core", "omegaconf", "gymnasium"):
        with contextlib.suppress(metadata.PackageNotFoundError):
            out[name] = metadata.version(name)
    return out


@dataclass
class Outputs:
    """What a stage produces: npz array groups, JSON documents and PNG figures."""

    arrays: dict[str, dict[str, np.ndarray]] = field(default_factory=dict)
    json: dict[str, Any] = field(default_factory=dict)
    figures: dict[str, Any] = field(default_factory=dict)
    summary: dict[str, Any] = field(default_factory=dict)
    """Small result (goes into the manifest and the stage's ``--json``)."""
    files: dict[str, Path | bytes] = field(default_factory=dict)
    """Other files (e.g. an SB3 model zip, an HTML report): a path to copy or the bytes."""


@dataclass(frozen=True)
class Artifact:
    """A finished artifact on disk."""

    stage: str
    key: str
    path: Path
    manifest: dict[str, Any]
    reused: bool = False

    @property
    def id(self) -> str:
        return f"{self.stage}/{self.key}"

    @property
    def summary(self) -> dict[str, Any]:
        return self.manifest.get("summary", {})

    def arrays(self, name: str) -> dict[str, np.ndarray]:
        try:
            with np.load(self.path / f"{name}.npz", allow_pickle=False) as z:
                return {k: z[k] for k in z.files}
        except Exception as e:  # corrupt zip, pickled object arrays, ...
            raise TiebreakError(f"artifact {self.id}: cannot read {name}.npz ({e}); "
                                f"delete {self.path} and re-run") from e

    def json(self, name: str) -> Any:
        try:
            return json.loads((self.path / f"{name}.json").read_text())
        except Exception as e:
            raise TiebreakError(f"artifact {self.id}: cannot read {name}.json ({e}); "
                                f"delete {self.path} and re-run") from e


class ArtifactStore:
    def __init__(self, root: str | os.PathLike[str]):
        self.root = Path(root)

    def path(self, stage: str, key: str) -> Path:
        return self.root / stage / key

    @contextlib.contextmanager
    def lock(self, stage: str, key: str) -> Iterator[None]:
        lock_dir = self.root / ".locks"
        try:
            lock_dir.mkdir(parents=True, exist_ok=True)
            f = open(lock_dir / f"{stage}-{key}.lock", "w")
        except OSError as e:
            raise TiebreakError(f"artifact root {self.root} is not writable ({e.strerror}); "
                                "set artifacts.root to a writable directory") from e
        with f:
            fcntl.flock(f, fcntl.LOCK_EX)
            try:
                yield
            finally:
                fcntl.flock(f, fcntl.LOCK_UN)

    def find(self, stage: str, key: str) -> Artifact | None:
        path = self.path(stage, key)
        mf = path / MANIFEST
        if not mf.is_file():
            return None
        try:
            manifest = json.loads(mf.read_text())
        except (OSError, json.JSONDecodeError) as e:
            raise TiebreakError(f"artifact {stage}/{key}: unreadable manifest ({e}); "
                                f"delete {path} and re-run") from e
        for name, digest in manifest.get("files", {}).items():
            p = path / name
            if not p.is_file() or _sha256(p) != digest:
                raise TiebreakError(f"artifact {stage}/{key}: {name} does not match its manifest "
                                    f"hash (corrupted or edited); delete {path} and re-run")
        return Artifact(stage, key, path, manifest, reused=True)

    def require(self, stage: str, key: str, producer: str) -> Artifact:
        art = self.find(stage, key)
        if art is None:
            raise MissingArtifactError(
                f"no {stage} artifact for this config under {self.root} "
                f"(expected {stage}/{key}); run `tiebreak {producer}` with the same overrides first")
        return art

    def get_or_compute(
        self,
        stage: str,
        config: Mapping[str, Any],
        inputs: Mapping[str, str],
        compute: Callable[[], Outputs],
        seed: int | None = None,
        composed: Mapping[str, Any] | None = None,
    ) -> Artifact:
        key = artifact_key(stage, config, inputs)
        art = self.find(stage, key)
        if art is not None:
            return art
        with self.lock(stage, key):
            art = self.find(stage, key)  # another job may have finished it while we waited
            if art is not None:
                return art
            # a killed writer of this key may have left its temporary directory: we hold the
            # key's lock, so nobody else is writing it
            for stale in self.path(stage, key).parent.glob(f".tmp-{key}-*"):
                shutil.rmtree(stale, ignore_errors=True)
            t0 = time.perf_counter()
            out = compute()
            elapsed = time.perf_counter() - t0
            return self._write(stage, key, config, inputs, out, seed, elapsed, composed)

    def _write(self, stage: str, key: str, config: Mapping[str, Any], inputs: Mapping[str, str],
               out: Outputs, seed: int | None, elapsed: float,
               composed: Mapping[str, Any] | None = None) -> Artifact:
        final = self.path(stage, key)
        try:
            final.parent.mkdir(parents=True, exist_ok=True)
            tmp = Path(tempfile.mkdtemp(prefix=f".tmp-{key}-", dir=final.parent))
            tmp.chmod(0o755)  # mkdtemp makes it private; artifacts are meant to be shared
        except OSError as e:
            raise TiebreakError(f"cannot write under {self.root} ({e.strerror}); "
                                "set artifacts.root to a writable directory") from e
        try:
            files: dict[str, str] = {}
            for name, arrays in out.arrays.items():
                files[f"{name}.npz"] = self._put(tmp / f"{name}.npz", npz_bytes(arrays))
            for name, doc in out.json.items():
                text = json.dumps(doc, indent=2, default=_json_default)  # insertion order: config order
                files[f"{name}.json"] = self._put(tmp / f"{name}.json", text.encode())
            for name, src in out.files.items():
                data = src if isinstance(src, bytes) else Path(src).read_bytes()
                files[name] = self._put(tmp / name, data)
            for name, fig in out.figures.items():
                buf = io.BytesIO()
                fig.savefig(buf, format="png", dpi=110, bbox_inches="tight",
                            metadata={"Software": None})
                files[f"{name}.png"] = self._put(tmp / f"{name}.png", buf.getvalue())
            manifest = {
                "stage": stage, "key": key, "id": f"{stage}/{key}", "schema": SCHEMA_VERSION,
                "config": config, "composed_config": composed, "inputs": dict(inputs),
                "seed": seed,
                "summary": out.summary, "files": files,
                "versions": package_versions(),
                "command": " ".join(["tiebreak", *sys.argv[1:]]),
                "timings": {"compute_s": round(elapsed, 6)},
                "created": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
            }
            text = json.dumps(manifest, indent=2, default=_json_default)
            self._put(tmp / MANIFEST, text.encode())  # manifest last: its presence means done
            try:
                os.rename(tmp, final)
            except OSError:
                if (final / MANIFEST).is_file():  # a concurrent writer won the race
                    shutil.rmtree(tmp, ignore_errors=True)
                else:
                    raise
        except OSError as e:
            shutil.rmtree(tmp, ignore_errors=True)
            raise TiebreakError(f"writing {stage}/{key} failed ({e.strerror or e}); nothing "
                                "was changed") from e
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise
        return Artifact(stage, key, final, manifest, reused=False)

    @staticmethod
    def _put(path: Path, data: bytes) -> str:
        with open(path, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        return hashlib.sha256(data).hexdigest()
