"""Python entry points: compose the real config (with overrides) and run stages on it.

>>> from tiebreak.api import compose
>>> from tiebreak import pipeline
>>> cfg = compose(["scale=smoke", "risk.percentile=10"])
>>> result = pipeline.run(cfg).summary        # doctest: +SKIP

Runs made with the CLI, one row per run x persona (``runs_frame`` gives a pandas DataFrame):

>>> from tiebreak.api import load_runs
>>> rows = load_runs("outputs")               # doctest: +SKIP
"""

from __future__ import annotations

from tiebreak.pipeline.compose import compose
from tiebreak.pipeline.records import load_runs, runs_frame

__all__ = ["compose", "load_runs", "runs_frame"]
