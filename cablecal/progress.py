"""The progress callback that long library calls take (one definition for the whole package).

``progress(done, total, info)``: ``done`` of ``total`` units of work are finished; ``info`` is a
small dict of numbers or strings to show beside the bar (phase, loss, validation error, ...).
The CLI renders it as a Rich progress bar; library code never prints.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

__all__ = ["ProgressFn"]

ProgressFn = Callable[[int, int, dict[str, Any]], None]
