"""The dataset format: a CSV of (target, measured) pairs in metres plus a JSON sidecar.

CSV: a header row, then one row per measurement. Required columns (robot frame, metres):
``target_x,target_y,target_z`` (the position the controller was commanded to reach) and
``measured_x,measured_y,measured_z`` (where the robot really was). Optional: ``payload_kg`` and
``cable_1..cable_n`` (commanded cable lengths, m). Other columns are ignored.

Sign convention: ``error = target - measured`` (m; reported in mm). A robot that sags below
its target has a positive z error.

Sidecar: ``<name>.json`` beside ``<name>.csv`` with provenance (robot config, payload, seed,
sampler, cablecal version, created_at, units, frame). Files without a sidecar are accepted.
"""

from __future__ import annotations

import csv
import dataclasses
import difflib
import io
import json
import math
import os
import time
from pathlib import Path
from typing import Any

import numpy as np

from cablecal.atomic import atomic_write_json, atomic_write_text, sha256_bytes
from cablecal.errors import InputError

__all__ = [
    "Dataset",
    "TARGET_COLUMNS",
    "MEASURED_COLUMNS",
    "MAX_ABS_M",
    "read_dataset",
    "write_dataset",
    "dataset_to_csv",
    "sidecar_path",
    "make_meta",
    "created_at",
    "repeated_targets",
]

TARGET_COLUMNS = ("target_x", "target_y", "target_z")
MEASURED_COLUMNS = ("measured_x", "measured_y", "measured_z")
MAX_ABS_M = 100.0
"""Coordinates or lengths larger than this (m) are taken for millimetres and refused."""


@dataclasses.dataclass(frozen=True)
class Dataset:
    """(target, measured) pairs, robot frame, metres.

    Attributes:
      target_m: (N, 3) commanded positions (m).
      measured_m: (N, 3) reached positions (m).
      payload_kg: (N,) payload per row, or None.
      cables_m: (N, n) commanded cable lengths (m), or None.
      meta: the sidecar's provenance (empty when there is none).
      source: the file it was read from ("" when built in memory).
      sha256: hash of the CSV bytes ("" when built in memory).
    """

    target_m: np.ndarray
    measured_m: np.ndarray
    payload_kg: np.ndarray | None = None
    cables_m: np.ndarray | None = None
    meta: dict[str, Any] = dataclasses.field(default_factory=dict)
    source: str = ""
    sha256: str = ""

    def __len__(self) -> int:
        return int(self.target_m.shape[0])

    @property
    def error_m(self) -> np.ndarray:
        """(N, 3) error = target - measured (m)."""
        return self.target_m - self.measured_m

    def subset(self, index: np.ndarray) -> Dataset:
        """The rows at ``index`` (integer array or boolean mask), same provenance."""
        idx = np.asarray(index)
        return dataclasses.replace(
            self,
            target_m=self.target_m[idx],
            measured_m=self.measured_m[idx],
            payload_kg=None if self.payload_kg is None else self.payload_kg[idx],
            cables_m=None if self.cables_m is None else self.cables_m[idx],
        )


def sidecar_path(csv_path: str | os.PathLike[str]) -> Path:
    """The sidecar of ``data.csv`` is ``data.json``."""
    return Path(csv_path).with_suffix(".json")


def created_at() -> str:
    """UTC ISO-8601 time stamp; honours SOURCE_DATE_EPOCH for reproducible artefacts."""
    epoch = os.environ.get("SOURCE_DATE_EPOCH")
    t = float(epoch) if epoch else time.time()
    return time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime(t))


def make_meta(**provenance: Any) -> dict[str, Any]:
    """Standard sidecar fields plus ``provenance`` (robot config, payload_kg, seed, sampler...)."""
    from cablecal import __version__

    meta = {"units": "m", "frame": "robot", "cablecal_version": __version__}
    meta["created_at"] = created_at()
    meta.update(provenance)
    return meta


def _fmt(v: float) -> str:
    return f"{v:.10g}"


def dataset_to_csv(ds: Dataset) -> str:
    """The CSV text of ``ds`` (header, then x-y-z columns as documented)."""
    cols = [*TARGET_COLUMNS, *MEASURED_COLUMNS]
    parts = [ds.target_m, ds.measured_m]
    if ds.payload_kg is not None:
        cols.append("payload_kg")
        parts.append(np.asarray(ds.payload_kg).reshape(-1, 1))
    if ds.cables_m is not None:
        cols += [f"cable_{i + 1}" for i in range(ds.cables_m.shape[1])]
        parts.append(ds.cables_m)
    table = np.concatenate([np.asarray(p, dtype=np.float64) for p in parts], axis=1)
    buf = io.StringIO()
    buf.write(",".join(cols) + "\n")
    for row in table:
        buf.write(",".join(_fmt(v) for v in row) + "\n")
    return buf.getvalue()


def write_dataset(path: str | os.PathLike[str], ds: Dataset, meta: dict[str, Any] | None = None):
    """Write ``ds`` as CSV plus sidecar, both atomically. Returns the CSV path.

    Args:
      path: destination ``.csv``.
      ds: the dataset; refused if it holds NaN/inf.
      meta: sidecar content (defaults to ``ds.meta``); the CSV hash is added as ``sha256``.
    """
    for name, arr in (("target", ds.target_m), ("measured", ds.measured_m)):
        if not np.all(np.isfinite(arr)):
            raise InputError(f"{path}: refusing to write non-finite {name} values")
    text = dataset_to_csv(ds)
    m = dict(ds.meta if meta is None else meta)
    m["rows"] = len(ds)
    m["sha256"] = sha256_bytes(text.encode())
    out = atomic_write_text(path, text)
    atomic_write_json(sidecar_path(path), m)
    return out


def _parse_float(src: str, line: int, col: str, cell: str) -> float:
    try:
        v = float(cell)
    except ValueError:
        raise InputError(f"{src}:{line}: column '{col}': not a number: {cell.strip()!r}") from None
    if not math.isfinite(v):
        raise InputError(f"{src}:{line}: column '{col}': value is {cell.strip()} (NaN/inf)")
    return v


def read_dataset(path: str | os.PathLike[str], *, check_units: bool = True) -> Dataset:
    """Read and validate a dataset CSV (and its sidecar, if present).

    Args:
      path: the ``.csv`` file.
      check_units: refuse values whose size says millimetres (|v| > ``MAX_ABS_M``).

    Returns:
      The dataset.

    Raises:
      InputError: naming file, line and column: missing file, directory, empty file, header
        only, missing column (with a suggestion), non-numeric cell, NaN/inf, wrong units.
    """
    p = Path(path)
    src = str(p)
    if not p.exists():
        raise InputError(f"{src}: file not found")
    if p.is_dir():
        raise InputError(f"{src}: is a directory, expected a CSV file")
    raw = p.read_bytes()
    if not raw.strip():
        raise InputError(f"{src}: empty file")
    if b"\x00" in raw:
        raise InputError(f"{src}: binary data (NUL bytes), expected a CSV text file")
    try:
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise InputError(f"{src}: not UTF-8 text (byte {exc.start})") from None
    try:
        rows = list(csv.reader(io.StringIO(text)))
    except csv.Error as exc:
        raise InputError(f"{src}: not a readable CSV: {exc}") from None
    header = [h.strip() for h in rows[0]]
    required = [*TARGET_COLUMNS, *MEASURED_COLUMNS]
    for col in required:
        if col not in header:
            hint = difflib.get_close_matches(col, header, n=1)
            extra = f" (did you mean '{hint[0]}'?)" if hint else ""
            raise InputError(
                f"{src}:1: missing required column '{col}'{extra}; header is {','.join(header)}"
            )
    cable_cols = []
    i = 1
    while f"cable_{i}" in header:
        cable_cols.append(f"cable_{i}")
        i += 1
    wanted = required + (["payload_kg"] if "payload_kg" in header else []) + cable_cols
    index = {c: header.index(c) for c in wanted}
    values: list[list[float]] = []
    for line_no, row in enumerate(rows[1:], start=2):
        if not row or all(not c.strip() for c in row):
            continue
        if len(row) < len(header):
            raise InputError(f"{src}:{line_no}: expected {len(header)} columns, found {len(row)}")
        vals = [_parse_float(src, line_no, c, row[index[c]]) for c in wanted]
        if check_units:
            for c, v in zip(wanted, vals, strict=True):
                if c != "payload_kg" and abs(v) > MAX_ABS_M:
                    raise InputError(
                        f"{src}:{line_no}: column '{c}': {v:g} is too large for metres "
                        f"(> {MAX_ABS_M:g}); millimetres? convert with 'cablecal import --units mm'"
                    )
        if "payload_kg" in index and vals[6] <= 0:
            raise InputError(f"{src}:{line_no}: column 'payload_kg': must be > 0, got {vals[6]:g}")
        values.append(vals)
    if not values:
        raise InputError(f"{src}: header only, no data rows")
    arr = np.asarray(values, dtype=np.float64)
    meta: dict[str, Any] = {}
    side = sidecar_path(p)
    if side.exists():
        try:
            meta = json.loads(side.read_text(encoding="utf-8"))
        except (json.JSONDecodeError, UnicodeDecodeError) as exc:
            raise InputError(f"{side}: sidecar is not valid JSON: {exc}") from None
        if not isinstance(meta, dict):
            raise InputError(f"{side}: sidecar must be a JSON object")
        if meta.get("units", "m") != "m":
            raise InputError(f"{side}: units are {meta['units']!r}; datasets must be in metres")
    has_payload = "payload_kg" in index
    ncab = len(cable_cols)
    return Dataset(
        target_m=arr[:, 0:3],
        measured_m=arr[:, 3:6],
        payload_kg=arr[:, 6] if has_payload else None,
        cables_m=arr[:, 6 + has_payload : 6 + has_payload + ncab] if ncab else None,
        meta=meta,
        source=src,
        sha256=sha256_bytes(raw),
    )


def repeated_targets(target_m: np.ndarray, *, tol_m: float = 1e-9) -> list[list[int]]:
    """Groups of row indices (0-based) that share a target (repeat measurements; not errors)."""
    keys = np.round(np.asarray(target_m) / max(tol_m, 1e-12)).astype(np.int64)
    _, inverse, counts = np.unique(keys, axis=0, return_inverse=True, return_counts=True)
    groups: dict[int, list[int]] = {}
    for i, g in enumerate(inverse.reshape(-1)):
        if counts[g] > 1:
            groups.setdefault(int(g), []).append(i)
    return sorted(groups.values())
