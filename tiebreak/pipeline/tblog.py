"""TensorBoard scalars, when tensorboard is installed: the IRL objective and gradient norm per
step, and EVD where it is known, under ``<artifacts.root>/tensorboard/`` beside SB3's DQN logs
(``tensorboard --logdir outputs/tensorboard``). Written with tensorboard's own event writer
(no torch import); silently nothing without tensorboard."""

from __future__ import annotations

import os
import time
from collections.abc import Iterable
from pathlib import Path

from omegaconf import DictConfig

from tiebreak.store import check_inside


def log_dir(cfg: DictConfig, *parts: str) -> Path:
    """``<artifacts.root>/tensorboard/<parts>``, refused unless it resolves inside the store (a
    linked ``tensorboard`` folder is never written through: its series are replaced)."""
    root = Path(os.path.expanduser(str(cfg.artifacts.root)))
    return check_inside(root, root.joinpath("tensorboard", *parts), "the tensorboard folder")


def available() -> bool:
    """Whether tensorboard's event writer can be imported."""
    try:
        from tensorboard.summary.writer.event_file_writer import EventFileWriter  # noqa: F401
    except ImportError:
        return False
    return True


def write_scalars(directory: Path, series: dict[str, Iterable[float]]) -> bool:
    """One event file of scalar series (tag -> values by step), replacing ``directory``'s;
    False without tensorboard or where it cannot be written. Written in a private folder and
    renamed into place, so jobs of a sweep that share an artifact never see each other's half
    written series (they write the same ones: whichever lands is kept); logs, so a failure here
    never fails the run."""
    try:
        from tensorboard.compat.proto import event_pb2, summary_pb2
        from tensorboard.summary.writer.event_file_writer import EventFileWriter
    except ImportError:
        return False
    import shutil
    import uuid

    tmp = directory.with_name(f".tmp-{directory.name}-{os.getpid()}-{uuid.uuid4().hex[:8]}")
    try:
        tmp.mkdir(parents=True)
        writer = EventFileWriter(str(tmp))
        now = time.time()
        for tag, values in series.items():
            for step, v in enumerate(values):
                value = summary_pb2.Summary.Value(tag=tag, simple_value=float(v))
                writer.add_event(event_pb2.Event(wall_time=now, step=step,
                                                 summary=summary_pb2.Summary(value=[value])))
        writer.close()
        shutil.rmtree(directory, ignore_errors=True)  # a recomputation replaces its series
        try:
            os.rename(tmp, directory)
        except OSError:  # another job put the same series there in between: it stands
            return True
        return True
    except OSError:
        return False
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
