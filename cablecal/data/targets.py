"""A targets file: the poses to command, one a row (``cablecal plan`` writes it, ``cablecal
simulate --targets`` reads it).

CSV, a header row and one row per pose: ``target_x,target_y,target_z`` (the commanded position,
robot frame, m) and, for a platform commanded at orientations of its own, the whole triple
``target_rx,target_ry,target_rz`` (rotation vectors, rad: the dataset's convention,
:mod:`cablecal.data.orientation`). Other columns are ignored. The numbers are written with the
dataset's digits (:func:`cablecal.data.dataset.as_stored`), so what is read back is what was
planned. A JSON sidecar ``<name>.json`` beside it says where the poses came from.
"""

from __future__ import annotations

import difflib
import io
import os
from pathlib import Path
from typing import Any

import numpy as np

from cablecal.atomic import atomic_write_json, atomic_write_text, sha256_bytes
from cablecal.data.dataset import MAX_ABS_M, TARGET_COLUMNS, as_stored, sidecar_path
from cablecal.data.orientation import TARGET_ROT_COLUMNS, check_rotvecs
from cablecal.data.textcells import data_rows, largest_abs, numeric_rows, read_csv_rows
from cablecal.errors import InputError

__all__ = ["targets_to_csv", "write_targets", "read_targets"]


def targets_to_csv(target_m: np.ndarray, rot_rad: np.ndarray | None = None) -> str:
    """The CSV text of ``target_m`` (N, 3) and, where given, ``rot_rad`` (N, 3)."""
    cols = list(TARGET_COLUMNS) + ([] if rot_rad is None else list(TARGET_ROT_COLUMNS))
    parts = [np.asarray(target_m, np.float64).reshape(-1, 3)]
    if rot_rad is not None:
        parts.append(np.asarray(rot_rad, np.float64).reshape(-1, 3))
    table = np.concatenate(parts, axis=1)
    buf = io.StringIO()
    buf.write(",".join(cols) + "\n")
    for row in table:
        buf.write(",".join(f"{v:.10g}" for v in row) + "\n")
    return buf.getvalue()


def write_targets(
    path: str | os.PathLike[str],
    target_m: np.ndarray,
    rot_rad: np.ndarray | None,
    meta: dict[str, Any],
) -> Path:
    """Write the targets CSV and its sidecar (``meta`` plus ``rows`` and the CSV's
    ``sha256``), both atomically, after checking everything. Returns the CSV path.

    Raises:
      InputError: non-finite values, rotation vectors beyond pi.
    """
    if not np.all(np.isfinite(target_m)):
        raise InputError(f"{path}: refusing to write non-finite targets")
    if rot_rad is not None:
        check_rotvecs(f"{path}: refusing to write", TARGET_ROT_COLUMNS, rot_rad)
    text = targets_to_csv(target_m, rot_rad)
    m = dict(meta, rows=int(len(target_m)), sha256=sha256_bytes(text.encode()))
    out = atomic_write_text(path, text)
    atomic_write_json(sidecar_path(path), m)
    return out


def read_targets(path: str | os.PathLike[str]) -> tuple[np.ndarray, np.ndarray | None, str]:
    """``(target_m, rot_rad, sha256)`` of a targets file (``rot_rad`` None without the triple).

    Raises:
      InputError: naming file, line and column: a missing file, an empty one, a missing
        ``target_*`` column ("did you mean"), part of the orientation triple, a non-numeric or
        non-finite cell, a value too large for metres, an angle beyond pi.
    """
    src = str(path)
    raw, _, rows, header = read_csv_rows(Path(path))
    for col in TARGET_COLUMNS:
        if col not in header:
            hint = difflib.get_close_matches(col, header, n=1)
            extra = f", did you mean '{hint[0]}'?" if hint else ""
            raise InputError(
                f"{src}:1: missing column '{col}'{extra} (a targets file has "
                "target_x,target_y,target_z in metres, optionally target_rx,_ry,_rz in rad)"
            )
    given = [c for c in TARGET_ROT_COLUMNS if c in header]
    if given and len(given) < 3:
        gone = next(c for c in TARGET_ROT_COLUMNS if c not in header)
        raise InputError(
            f"{src}:1: column '{gone}' missing: the orientation "
            f"{','.join(TARGET_ROT_COLUMNS)} comes as a whole triple or not at all"
        )
    wanted = [*TARGET_COLUMNS, *given]
    data = data_rows(src, rows)
    picks = [(header.index(c), f"'{c}'") for c in wanted]
    arr = numeric_rows(src, data, picks, width=len(header), exact=False)
    lines = np.array([i for i, _ in data], dtype=np.int64)
    row, col, v = largest_abs(dict(zip(TARGET_COLUMNS, arr[:, :3].T, strict=True)))
    if v > MAX_ABS_M:
        raise InputError(
            f"{src}:{lines[row]}: column '{col}': {v:g} is too large for metres (> {MAX_ABS_M:g})"
        )
    rot = None
    if given:
        rot = arr[:, 3:6]
        check_rotvecs(src, TARGET_ROT_COLUMNS, rot, lines)
    return as_stored(arr[:, :3]), rot, sha256_bytes(raw)
