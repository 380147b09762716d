"""Errors that the CLI turns into one line on stderr and an exit code."""


class TiebreakError(Exception):
    """A runtime error the user can act on (exit code 1)."""

    exit_code = 1


class ConfigError(TiebreakError):
    """A usage or configuration error (exit code 2)."""

    exit_code = 2


class MissingArtifactError(TiebreakError):
    """An upstream artifact is absent; the message names the command that produces it."""

    exit_code = 1
