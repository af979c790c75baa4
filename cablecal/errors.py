"""Domain errors: everything the CLI turns into one clear line on stderr.

Library code raises :class:`CablecalError` (or a subclass) with a message that names the input
(file, line, column, key) and what is wrong. ``cli.py`` catches it in one place, prints the message
in red on stderr and exits with :attr:`CablecalError.exit_code`.
"""

from __future__ import annotations

__all__ = ["CablecalError", "InputError", "ConfigError", "NumericalError"]


class CablecalError(Exception):
    """Base class of all errors a user can act on. Exit code 1."""

    exit_code: int = 1


class InputError(CablecalError):
    """A data file, model directory or argument is missing, malformed or inconsistent."""


class ConfigError(CablecalError):
    """A robot configuration (TOML) is missing a key, has a wrong type or a bad value."""


class NumericalError(CablecalError):
    """A computation diverged (NaN loss, unsettled simulation) and nothing was written."""
