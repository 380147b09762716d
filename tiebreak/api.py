"""Python entry points: compose the real config (with overrides) and run stages on it.

>>> from tiebreak.api import compose
>>> from tiebreak import pipeline
>>> cfg = compose(["scale=smoke", "risk.percentile=10"])
>>> result = pipeline.run(cfg).summary        # doctest: +SKIP
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from omegaconf import DictConfig


def compose(overrides: Sequence[str] = (), config_dir: str | Path | None = None) -> DictConfig:
    """The composed, validated config of ``tiebreak`` for these Hydra overrides."""
    from hydra.core.global_hydra import GlobalHydra

    from tiebreak.cli import _compose, _hydra

    try:
        return _compose(_hydra(Path(config_dir) if config_dir else None), list(overrides))
    finally:
        GlobalHydra.instance().clear()
