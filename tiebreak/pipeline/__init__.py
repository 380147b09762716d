"""The pipeline: stages, artifact keys and the evaluate loop, written once for every task."""

from tiebreak.pipeline.context import Context, validate
from tiebreak.pipeline.stages import COMMANDS, STAGES, run

__all__ = ["COMMANDS", "STAGES", "Context", "run", "validate"]
