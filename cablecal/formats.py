"""Format versions of the artefacts cablecal writes: the one table, the stamp, the reader's check.

Every model directory (``model.json``), identify sidecar (``ROBOT.toml.json``), correction table
(the JSON table, the C header, a CSV table's ``<table>.json`` sidecar) and dataset sidecar
records ``cablecal_version`` (the release that wrote it) and ``format_version`` (an integer per
kind of artefact, :data:`FORMAT_VERSIONS`). A kind's version goes up when a release writes what
an older reader would misread; keys an older reader may safely ignore keep it. A reader refuses
a newer version than it knows, in one line naming both; an artefact without ``format_version``
(written before 0.2.0) is format 1 and loads as before (``tests/test_formats.py``,
``tests/test_old_models.py``).
"""

from __future__ import annotations

from typing import Any

from cablecal import __version__
from cablecal.errors import InputError

__all__ = ["FORMAT_VERSIONS", "KIND_NAMES", "stamp", "check_format_version"]

FORMAT_VERSIONS: dict[str, int] = {
    # 2 (0.2.0): kernel_blend, the physics prior's station frames and regions, cv.prior_gate;
    # 1: cablecal 0.1.0 (format "cablecal-model/1", no format_version key)
    "model": 2,
    # 2 (0.2.0): the physics' station frames and regions, stations, free_auto; 1: 0.1.0
    "identify": 2,
    # 2: a table with orientation columns (correction_rx,ry,rz after the cables); a
    # position-only table is still written as format 1 (its bytes unchanged);
    # 1: CSV, JSON and C tables as 0.1.0 wrote them (JSON may add region_boundary, regions)
    "table": 2,
    # 1: the CSV and its sidecar as 0.1.0 wrote them (the optional station column is new)
    "dataset": 1,
}
"""The format version this cablecal writes, and the newest it reads, per kind of artefact."""

KIND_NAMES = {
    "model": "model directory",
    "identify": "identify sidecar",
    "table": "correction table",
    "dataset": "dataset sidecar",
}
"""How the messages name each kind."""


def stamp(kind: str, version: int | None = None) -> dict[str, Any]:
    """``{"cablecal_version", "format_version"}`` for an artefact of ``kind`` written now, of
    format ``version`` (default the newest, :data:`FORMAT_VERSIONS`; a position-only table
    passes 1, the format an older reader reads)."""
    n = FORMAT_VERSIONS[kind] if version is None else int(version)
    return {"cablecal_version": __version__, "format_version": n}


def check_format_version(doc: dict[str, Any], kind: str, where: str, default: int = 1) -> int:
    """The format version ``doc`` records (``default`` when it records none), checked.

    Args:
      doc: the artefact's metadata (model.json, a sidecar, a JSON table).
      kind: a key of :data:`FORMAT_VERSIONS`.
      where: the file named in the messages.
      default: the version of an artefact without ``format_version`` (those written before
        0.2.0 are format 1).

    Returns:
      The version, 1 to ``FORMAT_VERSIONS[kind]``.

    Raises:
      InputError: not a whole number >= 1, or newer than this cablecal reads (one line naming
        the file's format and cablecal versions and this cablecal's).
    """
    found = doc.get("format_version", default)
    if isinstance(found, bool) or not isinstance(found, int) or found < 1:
        raise InputError(
            f"{where}: key 'format_version' must be a whole number >= 1, got {found!r}"
        )
    known = FORMAT_VERSIONS[kind]
    if found > known:
        writer = doc.get("cablecal_version", "unknown")
        raise InputError(
            f"{where}: {KIND_NAMES[kind]} format {found} (written by cablecal {writer}) is newer "
            f"than cablecal {__version__} reads (format {known}); upgrade cablecal to read it"
        )
    return found
