"""Python entry points: compose the real config (with overrides) and run stages on it.

>>> from tiebreak.api import compose
>>> from tiebreak import pipeline
>>> cfg = compose(["scale=smoke", "risk.percentile=10"])
>>> result = pipeline.run(cfg).summary        # doctest: +SKIP
"""

from __future__ import annotations

from tiebreak.pipeline.compose import compose

__all__ = ["compose"]
