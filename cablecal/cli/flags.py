"""Where a library argument is spelled as a CLI flag: the one table, and its lookup.

Library errors name the argument at fault by its library name (``InputError.param``, e.g.
``tolerance_mm``); the CLI prefixes the spelling of that argument in the command that ran
(``--tolerance: ...``). Most names agree with their flag once ``_`` becomes ``-`` (``samples``
is ``--samples``, ``test_fraction`` is ``--test-fraction``); :data:`FLAGS` lists, per command,
only the names that do not. A name in neither (the dashed form is no option of the command) gets
no prefix: the message alone. ``tests/test_no_flags.py`` checks that every ``param`` the library
raises resolves to a real flag and every entry here to an option or argument of its command.
"""

from __future__ import annotations

from typing import Any

__all__ = ["FLAGS", "spelling", "spellings"]

FLAGS: dict[str, dict[str, str]] = {
    # command: {library argument name: its flag (or ARGUMENT) in that command}
    "simulate": {"payloads_kg": "--payload", "payload_kg": "--payload", "out_dir": "--out"},
    "import": {"mode": "--register"},  # register(mode=...) gets ImportOptions.register
    "evaluate": {"payload_kg": "--payload"},
    "export": {
        "fmt": "--format",
        "tolerance_mm": "--tolerance",
        "lo_m": "--lo",
        "hi_m": "--hi",
        "payload_kg": "--payload",
        "payloads_kg": "--payloads",
        "rot_rad": "--orientation-mrad",  # the table's commanded orientation
    },
    "verify": {"payload_kg": "--payload"},
    "identify": {"priors": "--prior", "data": "DATA"},
    "plan": {"payload_kg": "--payload"},
}
"""Per command (its Typer name), the library argument names that are not their flag dashed.
The app's own options (``threads`` is ``--threads``) all agree, so the app has no entry."""


def spellings(command: Any) -> set[str]:
    """Every spelling of a Click command's parameters: option flags (``--payload``,
    ``--no-header``) and arguments as usage shows them (``DATA``)."""
    out: set[str] = set()
    for p in command.params:
        if p.param_type_name == "argument":
            out.add(p.name.upper())
        else:
            out.update(p.opts)
            out.update(p.secondary_opts)
    return out


def spelling(param: str, command: Any) -> str | None:
    """The CLI spelling of library argument ``param`` in a Click ``command`` (a command of the
    app, or the app's group for its callback): :data:`FLAGS`, else ``--param-dashed`` when that
    is an option of the command, else None (no prefix)."""
    table = FLAGS.get(command.name or "", {})
    if param in table:
        return table[param]
    dashed = "--" + param.replace("_", "-")
    return dashed if dashed in spellings(command) else None
