"""tiebreak: decide when a preference learned from demonstrations is safe to adopt."""

__version__ = "0.1.0"
