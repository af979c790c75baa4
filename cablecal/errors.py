"""Domain errors: everything the CLI turns into one clear line on stderr.

Library code raises :class:`CablecalError` (or a subclass) with a message that names the input
(file, line, column, key) and what is wrong. When the culprit is a function argument, the error
carries its name in ``param`` (``InputError("must be >= 1, got 0", param="samples")``) and no CLI
spelling: ``cablecal.cli._app.command`` catches every error in one place, prefixes the flag of
that parameter (``--samples: must be >= 1, got 0``), prints it in red on stderr and exits with
:attr:`CablecalError.exit_code`.
"""

from __future__ import annotations

__all__ = ["CablecalError", "InputError", "NotADatasetError", "ConfigError", "NumericalError"]


class CablecalError(Exception):
    """Base class of all errors a user can act on. Exit code 1.

    Args:
      message: what is wrong, naming the input.
      param: the library parameter at fault (e.g. ``"samples"``), or None.
    """

    exit_code: int = 1

    def __init__(self, message: str, *, param: str | None = None) -> None:
        super().__init__(message)
        self.message = message
        self.param = param

    def __str__(self) -> str:
        return self.message if self.param is None else f"{self.param}: {self.message}"


class InputError(CablecalError):
    """A data file, model directory or argument is missing, malformed or inconsistent."""


class NotADatasetError(InputError):
    """A file given as a dataset is another table (a raw export that ``import`` converts).

    Args:
      found: what the file is, naming it (``"euro.csv:1: not a cablecal dataset: ..."``).
      path: the file, as given; the CLI spells the command that converts it
        (``cablecal import PATH --out DATASET.csv``), the message names the import workflow.
    """

    def __init__(self, found: str, *, path: str) -> None:
        super().__init__(f"{found}; convert it with cablecal import (cablecal.import_file)")
        self.found = found
        self.path = path


class ConfigError(CablecalError):
    """A robot configuration (TOML) is missing a key, has a wrong type or a bad value."""


class NumericalError(CablecalError):
    """A computation diverged (NaN loss, unsettled simulation) and nothing was written."""
