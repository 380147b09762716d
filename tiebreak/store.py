"""Content-addressed artifact store shared by every stage.

An artifact lives in ``<root>/<stage>/<key>/`` where ``key`` hashes the stage name, the config
subtree that affects the stage and the ids of its input artifacts. So re-running a stage with
the same config reuses its result, changing a value recomputes only that stage and what depends
on it, and two configs never write to the same place.

Writes are atomic: files go to a temporary sibling directory, the manifest is written last and
the directory is renamed into place. A per-key file lock makes concurrent jobs of a sweep
compute a shared upstream artifact once; the others wait and reuse it (saying so on stderr after
a second, with the pid that holds the lock; ``lock_timeout`` bounds the wait).

Artifacts cannot lie: the manifest carries ``manifest_sha256``, the SHA-256 of its own canonical
JSON without that field, and a reused artifact is accepted only if its manifest parses with the
expected types, its self-hash matches, its stage and key are its directory's, its config and
inputs hash to its directory name, and every listed file matches its SHA-256. ``Artifact.arrays``
and ``Artifact.json`` read only listed files, verified again as they are read; npz files are
read with ``allow_pickle=False``. A directory without a manifest at an artifact's final path (an
incomplete or tampered artifact) is moved aside to ``.incomplete-<key>-<time>`` and recomputed.
Every problem is one ``TiebreakError`` line naming the artifact and how to recompute it.
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import hashlib
import io
import json
import os
import re
import shutil
import stat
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

SCHEMA_VERSION = 2
"""Part of every key. 2: manifests carry ``manifest_sha256`` (so version-1 artifacts, which
would be refused for lacking it, are simply not found and get recomputed)."""
MANIFEST = "manifest.json"
SELF_HASH = "manifest_sha256"
LOCK_NOTICE_S = 1.0
"""After waiting this long for another process's lock, say so on stderr (once)."""
_HEX64 = re.compile(r"[0-9a-f]{64}")
MAX_DOC_BYTES = 64 << 20
"""The most bytes of a JSON or YAML document tiebreak reads (a manifest, a run record): far
above any it writes, far below what would exhaust memory."""
MAX_DEPTH = 64
"""The deepest nesting of a document read back (tiebreak's own stay below 10)."""
MAX_NODES = 1_000_000
"""The most values in a document read back (shared YAML aliases count once per use)."""


class UnsafeFileError(TiebreakError):
    """A file that tiebreak will not read or write (a link, a FIFO, a device, too large)."""


def read_regular(path: str | os.PathLike[str], max_bytes: int | None = MAX_DOC_BYTES) -> bytes:
    """The bytes of a regular file, never through a symlink (``O_NOFOLLOW``) and never blocking
    on a FIFO (``O_NONBLOCK``): a link, FIFO, socket or device, or a file over ``max_bytes``,
    is an ``UnsafeFileError`` line; a missing file is ``FileNotFoundError``."""
    flags = os.O_RDONLY | os.O_NOFOLLOW | os.O_NONBLOCK | getattr(os, "O_CLOEXEC", 0)
    try:
        fd = os.open(path, flags)
    except OSError as e:
        if e.errno == errno.ELOOP:
            raise UnsafeFileError(f"{path} is a symbolic link: not read") from e
        if e.errno == errno.ENXIO:  # a socket or a FIFO without a writer on some systems
            raise UnsafeFileError(f"{path} is not a regular file: not read") from e
        raise
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            raise UnsafeFileError(f"{path} is not a regular file (a FIFO, socket or device): "
                                  "not read")
        if max_bytes is not None and st.st_size > max_bytes:
            raise UnsafeFileError(f"{path} is {st.st_size} bytes, over the {max_bytes} bytes "
                                  "tiebreak reads: not read")
        os.set_blocking(fd, True)
        chunks, total = [], 0
        while chunk := os.read(fd, 1 << 20):
            chunks.append(chunk)
            total += len(chunk)
            if max_bytes is not None and total > max_bytes:  # grew while being read
                raise UnsafeFileError(f"{path} is over the {max_bytes} bytes tiebreak reads: "
                                      "not read")
        return b"".join(chunks)
    finally:
        os.close(fd)


def shape_problem(doc: Any, max_depth: int = MAX_DEPTH, max_nodes: int = MAX_NODES
                  ) -> str | None:
    """What makes a parsed document too deep or too large, or None (iterative: no recursion,
    and shared YAML aliases are counted at every use, so an alias bomb stops at the budget)."""
    stack: list[tuple[Any, int]] = [(doc, 1)]
    nodes = 0
    while stack:
        node, depth = stack.pop()
        nodes += 1
        if nodes > max_nodes:
            return f"holds more than {max_nodes} values"
        if depth > max_depth:
            return f"is nested more than {max_depth} levels deep"
        if isinstance(node, dict):
            stack.extend((v, depth + 1) for v in node.values())
            nodes += len(node)  # the keys
        elif isinstance(node, list | tuple):
            stack.extend((v, depth + 1) for v in node)
    return None


def parse_json(data: bytes, what: str) -> Any:
    """JSON bytes parsed, with the depth and size limits; a ``ValueError`` naming ``what``."""
    try:
        doc = json.loads(data.decode("utf-8"))
    except UnicodeDecodeError as e:
        raise ValueError(f"{what} is not UTF-8 text ({e})") from e
    except RecursionError as e:
        raise ValueError(f"{what} is nested too deeply") from e
    except ValueError as e:  # also an integer over Python's digit limit
        raise ValueError(f"{what} is not valid JSON ({_one_line(str(e))[:200]})") from e
    problem = shape_problem(doc)
    if problem is not None:
        raise ValueError(f"{what} {problem}")
    return doc


def parse_yaml(text: str, what: str, max_aliases: int = 0) -> Any:
    """YAML text parsed safely (``SafeLoader``), with at most ``max_aliases`` aliases (a
    handful of them can expand exponentially, and tiebreak never writes one) and the depth and
    size limits; a ``ValueError`` naming ``what``."""
    import yaml

    class Loader(yaml.SafeLoader):
        aliases = 0

        def compose_node(self, parent: Any, index: Any) -> Any:
            if self.check_event(yaml.AliasEvent):
                self.aliases += 1
                if self.aliases > max_aliases:
                    raise ValueError(f"{what} uses more than {max_aliases} YAML aliases")
            return super().compose_node(parent, index)

    try:
        doc = yaml.load(text, Loader=Loader)  # noqa: S506  (a SafeLoader)
    except RecursionError as e:
        raise ValueError(f"{what} is nested too deeply") from e
    except yaml.YAMLError as e:
        raise ValueError(f"{what} is not valid YAML ({_one_line(str(e))[:200]})") from e
    problem = shape_problem(doc)
    if problem is not None:
        raise ValueError(f"{what} {problem}")
    return doc


def check_inside(root: str | os.PathLike[str], path: str | os.PathLike[str], what: str) -> Path:
    """``path`` resolved (symlinks followed, ``..`` collapsed), refused with one line unless it
    lies inside ``root`` resolved: nothing is written outside the artifact store."""
    base = Path(os.path.expanduser(str(root))).resolve()
    target = Path(os.path.expanduser(str(path)))
    target = (target if target.is_absolute() else Path.cwd() / target).resolve()
    if target != base and base not in target.parents:
        raise TiebreakError(_one_line(f"{what} {path} resolves to {target}, outside "
                                      f"artifacts.root ({base}): tiebreak writes only inside "
                                      "its store"))
    return target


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
    stamps the current time into every member). Loads with ``np.load(allow_pickle=False)``.
    Deflate level 1: large maps' arrays are mostly zeros, which the fastest level already
    packs well; a higher level costs several times the time for about half the bytes."""
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", compression=zipfile.ZIP_DEFLATED) as zf:
        for key in arrays:
            member = io.BytesIO()
            np.lib.format.write_array(member, np.asanyarray(arrays[key]), allow_pickle=False)
            info = zipfile.ZipInfo(f"{key}.npy", date_time=(1980, 1, 1, 0, 0, 0))
            info.compress_type = zipfile.ZIP_DEFLATED
            zf.writestr(info, member.getvalue(), compresslevel=1)
    return buf.getvalue()


def artifact_key(stage: str, config: Mapping[str, Any], inputs: Mapping[str, str]) -> str:
    blob = canonical_json({"stage": stage, "config": config, "inputs": dict(inputs),
                           "schema": SCHEMA_VERSION})
    # hash the JSON form: a manifest's config, read back, must give the same key (JSON turns
    # int dict keys into strings, which sort differently); a no-op for string-keyed configs
    blob = canonical_json(json.loads(blob))
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


def _one_line(text: str) -> str:
    return " ".join(text.splitlines())


def _damaged(art_id: str, path: Path, problem: str) -> TiebreakError:
    return TiebreakError(_one_line(f"artifact {art_id}: {problem}; delete {path} and re-run"))


def _holder(fd: int) -> str:
    """Who holds a lock, from the pid its holder wrote into the lock file."""
    with contextlib.suppress(OSError, ValueError):
        return f"pid {int(os.pread(fd, 32, 0).decode().strip())}"
    return "another process (pid unknown)"


def _self_hash(manifest: Mapping[str, Any]) -> str:
    body = {k: v for k, v in manifest.items() if k != SELF_HASH}
    return hashlib.sha256(canonical_json(body).encode()).hexdigest()


def _type_problem(m: Any) -> str | None:
    """What is wrong with the shape of a parsed manifest, or None."""
    if not isinstance(m, dict):
        return f"manifest.json holds a JSON {type(m).__name__}, not an object"

    def bad(field: str, want: str) -> str:
        got = "missing" if field not in m else f"a {type(m[field]).__name__}"
        return f"manifest.json field `{field}` is {got}, not {want}"

    for name in ("stage", "key", SELF_HASH):
        if not isinstance(m.get(name), str):
            return bad(name, "a string")
    if not isinstance(m.get("schema"), int) or isinstance(m["schema"], bool):
        return bad("schema", "an integer")
    for name in ("config", "summary"):
        if not isinstance(m.get(name), dict):
            return bad(name, "an object")
    inputs = m.get("inputs")
    if not (isinstance(inputs, dict) and all(isinstance(v, str) for v in inputs.values())):
        return bad("inputs", "an object of artifact ids")
    files = m.get("files")
    if not (isinstance(files, dict) and all(isinstance(v, str) and _HEX64.fullmatch(v)
                                            for v in files.values())):
        return bad("files", "an object of file name to sha256 hex digest")
    for name in files:
        parts = Path(name).parts
        if not name or Path(name).is_absolute() or ".." in parts or name == MANIFEST:
            return f"manifest.json lists a file outside the artifact ({name!r})"
    return None


def read_manifest(path: str | os.PathLike[str]) -> dict[str, Any]:
    """The manifest of an artifact (its directory or its manifest.json), parsed, type-checked
    and checked against its own ``manifest_sha256``; any problem is one ``TiebreakError`` line.
    Its files are not hashed here (``ArtifactStore.find`` does that)."""
    path = Path(path)
    mf = path if path.name == MANIFEST and not path.is_dir() else path / MANIFEST
    art_dir = mf.parent
    art_id = f"{art_dir.parent.name}/{art_dir.name}"
    try:
        raw = read_regular(mf)
    except FileNotFoundError as e:
        raise _damaged(art_id, art_dir, f"no {MANIFEST} (an incomplete or tampered artifact)"
                       ) from e
    except UnsafeFileError as e:
        raise _damaged(art_id, art_dir, str(e)) from e
    except OSError as e:
        raise _damaged(art_id, art_dir, f"cannot read {MANIFEST} ({e.strerror or e})") from e
    try:
        manifest = parse_json(raw, MANIFEST)
    except ValueError as e:
        raise _damaged(art_id, art_dir, str(e)) from e
    problem = _type_problem(manifest)
    if problem is not None:
        raise _damaged(art_id, art_dir, problem)
    if _self_hash(manifest) != manifest[SELF_HASH]:
        raise _damaged(art_id, art_dir, f"{MANIFEST} does not match its {SELF_HASH} "
                                        "(edited or corrupted)")
    return manifest


def _sha256(path: Path) -> str:
    """The SHA-256 of a regular file (never through a symlink, never blocking on a FIFO)."""
    h = hashlib.sha256()
    flags = os.O_RDONLY | os.O_NOFOLLOW | os.O_NONBLOCK | getattr(os, "O_CLOEXEC", 0)
    try:
        fd = os.open(path, flags)
    except OSError as e:
        if e.errno in (errno.ELOOP, errno.ENXIO):
            raise UnsafeFileError(f"{path.name} is a symbolic link or not a regular file"
                                  ) from e
        raise
    with os.fdopen(fd, "rb") as f:
        if not stat.S_ISREG(os.fstat(fd).st_mode):
            raise UnsafeFileError(f"{path.name} is not a regular file (a FIFO, socket or "
                                  "device)")
        os.set_blocking(fd, True)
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
    manifest: dict[str, Any] = field(repr=False)
    reused: bool = False

    @property
    def id(self) -> str:
        return f"{self.stage}/{self.key}"

    @property
    def summary(self) -> dict[str, Any]:
        return self.manifest.get("summary", {})

    def _listed_bytes(self, filename: str) -> bytes:
        """A file of this artifact that its manifest lists, checked against its SHA-256."""
        files = self.manifest.get("files")
        digest = files.get(filename) if isinstance(files, dict) else None
        if not isinstance(digest, str):
            raise _damaged(self.id, self.path, f"{filename} is not listed in its manifest "
                                               "(added by hand, or not produced by this stage)")
        try:
            data = read_regular(self.path / filename, max_bytes=None)
        except UnsafeFileError as e:
            raise _damaged(self.id, self.path, f"{filename}: {e}") from e
        except OSError as e:
            raise _damaged(self.id, self.path,
                           f"cannot read {filename} ({e.strerror or e})") from e
        if hashlib.sha256(data).hexdigest() != digest:
            raise _damaged(self.id, self.path, f"{filename} does not match its manifest hash "
                                               "(corrupted or edited)")
        return data

    def arrays(self, name: str) -> dict[str, np.ndarray]:
        data = self._listed_bytes(f"{name}.npz")
        try:
            with np.load(io.BytesIO(data), allow_pickle=False) as z:
                return {k: z[k] for k in z.files}
        except Exception as e:  # corrupt zip, pickled object arrays, ...
            raise _damaged(self.id, self.path, f"cannot read {name}.npz ({e})") from e

    def json(self, name: str) -> Any:
        data = self._listed_bytes(f"{name}.json")
        try:
            return json.loads(data.decode("utf-8"))
        except Exception as e:
            raise _damaged(self.id, self.path, f"cannot read {name}.json ({e})") from e


class ArtifactStore:
    def __init__(self, root: str | os.PathLike[str], lock_timeout: float | None = None):
        """``lock_timeout``: the most seconds to wait for a key locked by another process
        before a ``TiebreakError`` (None: wait as long as it takes)."""
        self.root = Path(root)
        if lock_timeout is not None and not lock_timeout >= 0:
            raise ValueError(f"lock_timeout must be >= 0 seconds or None, not {lock_timeout!r}")
        self.lock_timeout = lock_timeout

    def path(self, stage: str, key: str) -> Path:
        return self.root / stage / key

    @contextlib.contextmanager
    def lock(self, stage: str, key: str) -> Iterator[None]:
        """Hold the key's lock (an exclusive ``flock`` on ``.locks/<stage>-<key>.lock``, which
        holds the holder's pid while it is held)."""
        lock_dir = self.root / ".locks"
        lock_file = lock_dir / f"{stage}-{key}.lock"
        check_inside(self.root, lock_dir, "the lock folder")
        try:
            lock_dir.mkdir(parents=True, exist_ok=True)
            check_inside(self.root, lock_dir, "the lock folder")
            # never through a link: truncating it would truncate its target
            fd = os.open(lock_file, os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW | os.O_NONBLOCK
                         | getattr(os, "O_CLOEXEC", 0), 0o666)
        except OSError as e:
            if e.errno == errno.ELOOP:
                raise TiebreakError(f"lock file {lock_file} is a symbolic link (tiebreak never "
                                    "makes one); delete it and re-run") from e
            raise TiebreakError(f"artifact root {self.root} is not writable ({e.strerror}); "
                                "set artifacts.root to a writable directory") from e
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode) or st.st_nlink != 1:  # a FIFO, or a hard link
            os.close(fd)
            raise TiebreakError(f"lock file {lock_file} is not a plain file of its own (a FIFO, "
                                "device or hard link); delete it and re-run")
        try:
            self._acquire(fd, stage, key)
            try:
                with contextlib.suppress(OSError):  # the pid is information only
                    os.ftruncate(fd, 0)
                    os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
                yield
            finally:
                with contextlib.suppress(OSError):
                    os.ftruncate(fd, 0)
                fcntl.flock(fd, fcntl.LOCK_UN)
        finally:
            os.close(fd)

    def _acquire(self, fd: int, stage: str, key: str) -> None:
        start = time.monotonic()
        announced = False
        delay = 0.02
        while True:
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
                return
            except OSError as e:
                if e.errno not in (errno.EAGAIN, errno.EACCES):
                    raise
            waited = time.monotonic() - start
            timeout = self.lock_timeout
            if timeout is not None and waited >= timeout:
                raise TiebreakError(_one_line(
                    f"artifact {stage}/{key} is locked by {_holder(fd)} for more than "
                    f"{timeout:g} s; wait for that run to finish (or stop it), then re-run"))
            if not announced and waited >= LOCK_NOTICE_S:
                print(_one_line(f"tiebreak: waiting for artifact {stage}/{key}: locked by "
                                f"{_holder(fd)} (another run is computing it)"),
                      file=sys.stderr, flush=True)
                announced = True
            step = delay
            if not announced:
                step = min(step, max(LOCK_NOTICE_S - waited, 0.001))
            if timeout is not None:
                step = min(step, max(timeout - waited, 0.001))
            time.sleep(step)
            delay = min(delay * 1.5, 0.25)

    def find(self, stage: str, key: str) -> Artifact | None:
        """The finished artifact ``stage/key``, verified (see the module docstring); None if
        its directory has no manifest; a ``TiebreakError`` line if anything does not add up."""
        path = self.path(stage, key)
        if not (path / MANIFEST).is_file():
            return None
        art_id = f"{stage}/{key}"
        manifest = read_manifest(path)
        if (manifest["stage"], manifest["key"]) != (stage, key):
            raise _damaged(art_id, path, f"its manifest belongs to {manifest['stage']}/"
                                         f"{manifest['key']} (moved or copied from another key)")
        if manifest["schema"] != SCHEMA_VERSION:
            raise _damaged(art_id, path, f"its manifest has schema {manifest['schema']}, not "
                                         f"{SCHEMA_VERSION} (written by another tiebreak version)")
        try:
            actual = artifact_key(stage, manifest["config"], manifest["inputs"])
        except (TypeError, ValueError) as e:
            raise _damaged(art_id, path, f"its manifest's config cannot be hashed ({e})") from e
        if actual != key:
            raise _damaged(art_id, path, f"its manifest's config and inputs hash to key {actual}, "
                                         "not its directory's (moved, copied or edited)")
        for name, digest in manifest["files"].items():
            p = path / name
            if not os.path.lexists(p):
                raise _damaged(art_id, path, f"{name} is listed in its manifest but missing")
            try:
                actual_digest = _sha256(p)
            except UnsafeFileError as e:
                raise _damaged(art_id, path, str(e)) from e
            except OSError as e:
                raise _damaged(art_id, path, f"cannot read {name} ({e.strerror or e})") from e
            if actual_digest != digest:
                raise _damaged(art_id, path, f"{name} does not match its manifest hash "
                                             "(corrupted or edited)")
        return Artifact(stage, key, path, manifest, reused=True)

    def _move_aside(self, stage: str, key: str) -> None:
        """Under the key's lock: a directory (or file) at the final path without a manifest is
        an incomplete or tampered artifact; keep it, renamed, and let the key be recomputed."""
        final = self.path(stage, key)
        if not os.path.lexists(final):
            return
        stamp = time.strftime("%Y%m%dT%H%M%S")
        aside = final.parent / f".incomplete-{key}-{stamp}"
        n = 1
        while os.path.lexists(aside):
            n += 1
            aside = final.parent / f".incomplete-{key}-{stamp}-{n}"
        try:
            os.rename(final, aside)
        except OSError as e:
            raise _damaged(f"{stage}/{key}", final, f"it has no {MANIFEST} and cannot be moved "
                                                    f"aside ({e.strerror or e})") from e
        print(_one_line(f"tiebreak: artifact {stage}/{key} had no {MANIFEST} (incomplete or "
                        f"tampered); moved it aside to {aside} and recomputing it"),
              file=sys.stderr, flush=True)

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
            # nothing below is removed, renamed or written through a stage folder that links
            # out of the store
            check_inside(self.root, self.path(stage, key).parent, f"the {stage} folder")
            # a killed writer of this key may have left its temporary directory: we hold the
            # key's lock, so nobody else is writing it
            for stale in self.path(stage, key).parent.glob(f".tmp-{key}-*"):
                shutil.rmtree(stale, ignore_errors=True)
            self._move_aside(stage, key)
            t0 = time.perf_counter()
            out = compute()
            elapsed = time.perf_counter() - t0
            return self._write(stage, key, config, inputs, out, seed, elapsed, composed)

    def _write(self, stage: str, key: str, config: Mapping[str, Any], inputs: Mapping[str, str],
               out: Outputs, seed: int | None, elapsed: float,
               composed: Mapping[str, Any] | None = None) -> Artifact:
        if not isinstance(out.summary, dict):
            raise TypeError(f"Outputs.summary must be a dict, not {type(out.summary).__name__}")
        final = self.path(stage, key)
        check_inside(self.root, final.parent, f"the {stage} folder")  # a symlink out of it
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
            # the self-hash of the manifest as it will be read back (JSON types, string keys)
            body = json.loads(json.dumps(manifest, default=_json_default))
            manifest[SELF_HASH] = _self_hash(body)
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
