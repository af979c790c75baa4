"""The cablecal command line: parse, call one library function, render.

The only package that imports Typer and Rich. Commands are registered in workflow order:
``simulate``, ``import`` (:mod:`.data`), ``fit``, ``curve`` (:mod:`.training`), ``evaluate``,
``export``, ``verify``, ``summary`` (:mod:`.deploy`), ``identify`` (:mod:`.identify`), ``plan``
(:mod:`.plan`), ``report`` (:mod:`.report`). Each command parses its flags, calls one library
function and renders the result dict as a table or as ``--json``.
"""

# isort: off
from . import data  # noqa: F401  (registers simulate, import)
from . import training  # noqa: F401  (registers fit, curve)
from . import deploy  # noqa: F401  (registers evaluate, export, verify, summary)
from . import identify  # noqa: F401  (registers identify)
from . import plan  # noqa: F401  (registers plan)
from . import report  # noqa: F401  (registers report)

# isort: on
from ._app import app, main

__all__ = ["app", "main"]
