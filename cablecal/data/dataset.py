"""The dataset format: a CSV of (target, measured) pairs in metres plus a JSON sidecar.

CSV: a header row, then one row per measurement. Required columns (robot frame, metres):
``target_x,target_y,target_z`` (the position the controller was commanded to reach) and
``measured_x,measured_y,measured_z`` (where the robot really was). Optional: ``payload_kg`` and
``cable_1..cable_n`` (commanded cable lengths, m) and ``station`` (the measurement station of
the row: an integer or a name, letters, digits, ``_ - .``; :data:`STATION_PATTERN`) and the
platform's orientation, rotation vectors in rad (``target_rx,target_ry,target_rz`` commanded,
``measured_rx,measured_ry,measured_rz`` measured; :mod:`cablecal.data.orientation`), each triple
whole or absent. Other columns are ignored.

Sign convention: ``error = target - measured`` (m; reported in mm). A robot that sags below
its target has a positive z error.

Sidecar: ``<name>.json`` beside ``<name>.csv`` with provenance (robot config, payload, seed,
sampler, cablecal version, created_at, units, frame) and its ``format_version``
(:mod:`cablecal.formats`: a newer one is refused). Files without a sidecar are accepted.
"""

from __future__ import annotations

import codecs
import dataclasses
import difflib
import io
import json
import os
import re
import time
from pathlib import Path
from typing import Any

import numpy as np

from cablecal import __version__
from cablecal.atomic import atomic_write_json, atomic_write_text, sha256_bytes
from cablecal.data.orientation import MEASURED_ROT_COLUMNS, TARGET_ROT_COLUMNS, check_rotvecs
from cablecal.data.textcells import (
    check_positive,
    data_rows,
    largest_abs,
    looks_numeric,
    numeric_rows,
    read_csv_rows,
)
from cablecal.errors import InputError, NotADatasetError
from cablecal.formats import check_format_version, stamp

__all__ = [
    "Dataset",
    "TARGET_COLUMNS",
    "MEASURED_COLUMNS",
    "MAX_ABS_M",
    "read_dataset",
    "write_dataset",
    "dataset_to_csv",
    "as_stored",
    "sidecar_path",
    "make_meta",
    "created_at",
    "repeated_targets",
    "STATION_PATTERN",
    "check_stations",
]

TARGET_COLUMNS = ("target_x", "target_y", "target_z")
MEASURED_COLUMNS = ("measured_x", "measured_y", "measured_z")
MAX_ABS_M = 100.0
"""Coordinates or lengths larger than this (m) are taken for millimetres and refused."""
STATION_PATTERN = r"[A-Za-z0-9_.\-]+"
"""A station label: an integer or a name (letters, digits, ``_``, ``-``, ``.``)."""


def check_stations(src: str, labels: Any, lines: Any = None) -> np.ndarray:
    """(N,) station labels as strings, each checked against :data:`STATION_PATTERN`.

    Args:
      src: the file (or option) named in the message.
      labels: (N,) labels (strings or integers).
      lines: (N,) 1-based source lines for the message, or None.

    Raises:
      InputError: an empty or malformed label, naming the line.
    """
    out = np.asarray([str(v).strip() for v in np.asarray(labels).reshape(-1)], dtype=object)
    for i, v in enumerate(out):
        if not re.fullmatch(STATION_PATTERN, v):
            where = f"{src}:{lines[i]}" if lines is not None else src
            raise InputError(
                f"{where}: column 'station': {v!r} is not a station label (an integer or a "
                "name of letters, digits, _ - .)"
            )
    return out.astype(str)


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
      station: (N,) measurement station of each row (strings), or None (one frame).
      measured_rot_rad: (N, 3) measured platform orientation, rotation vectors (rad), or None.
      target_rot_rad: (N, 3) commanded orientation (rad), or None (the robot's own).
    """

    target_m: np.ndarray
    measured_m: np.ndarray
    payload_kg: np.ndarray | None = None
    cables_m: np.ndarray | None = None
    meta: dict[str, Any] = dataclasses.field(default_factory=dict)
    source: str = ""
    sha256: str = ""
    station: np.ndarray | None = None
    measured_rot_rad: np.ndarray | None = None
    target_rot_rad: np.ndarray | None = None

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
            station=None if self.station is None else self.station[idx],
            measured_rot_rad=_rows(self.measured_rot_rad, idx),
            target_rot_rad=_rows(self.target_rot_rad, idx),
        )


def _rows(a: np.ndarray | None, idx: np.ndarray) -> np.ndarray | None:
    return None if a is None else a[idx]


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
    meta = {"units": "m", "frame": "robot", "cablecal_version": __version__}
    meta["created_at"] = created_at()
    meta.update(provenance)
    return meta


def _fmt(v: float) -> str:
    return f"{v:.10g}"


def as_stored(values: np.ndarray) -> np.ndarray:
    """``values`` as a dataset's CSV stores and reads them back (:func:`_fmt`'s digits)."""
    return np.vectorize(lambda v: float(_fmt(v)))(values)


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
    for names, rot in (
        (TARGET_ROT_COLUMNS, ds.target_rot_rad),
        (MEASURED_ROT_COLUMNS, ds.measured_rot_rad),
    ):
        if rot is not None:
            cols += names
            parts.append(np.asarray(rot).reshape(-1, 3))
    table = np.concatenate([np.asarray(p, dtype=np.float64) for p in parts], axis=1)
    labels = None if ds.station is None else check_stations("station", ds.station)
    buf = io.StringIO()
    buf.write(",".join(cols + (["station"] if labels is not None else [])) + "\n")
    for k, row in enumerate(table):
        tail = "" if labels is None else "," + labels[k]
        buf.write(",".join(_fmt(v) for v in row) + tail + "\n")
    return buf.getvalue()


def write_dataset(path: str | os.PathLike[str], ds: Dataset, meta: dict[str, Any] | None = None):
    """Write ``ds`` as CSV plus sidecar, both atomically. Returns the CSV path.

    Args:
      path: destination ``.csv``.
      ds: the dataset; refused if it holds NaN/inf.
      meta: sidecar content (defaults to ``ds.meta``); the CSV hash is added as ``sha256``,
        the row count as ``rows``, and ``cablecal_version`` and ``format_version``
        (:mod:`cablecal.formats`).
    """
    for name, arr in (("target", ds.target_m), ("measured", ds.measured_m)):
        if not np.all(np.isfinite(arr)):
            raise InputError(f"{path}: refusing to write non-finite {name} values")
    for names, rot in (
        (TARGET_ROT_COLUMNS, ds.target_rot_rad),
        (MEASURED_ROT_COLUMNS, ds.measured_rot_rad),
    ):
        if rot is not None:
            check_rotvecs(f"{path}: refusing to write", names, rot)
    text = dataset_to_csv(ds)
    m = dict(ds.meta if meta is None else meta)
    m.update(stamp("dataset"), rows=len(ds), sha256=sha256_bytes(text.encode()))
    out = atomic_write_text(path, text)
    atomic_write_json(sidecar_path(path), m)
    return out


_SEPARATORS = {";": "';'", "\t": "tab", "|": "'|'"}
WORKBOOK_SUFFIXES = (".xlsx", ".xlsm")
"""Spreadsheet workbooks: never a dataset, read by the import workflow."""


def _not_a_dataset(
    src: str, raw: bytes, first: str, header: list[str], col: str
) -> NotADatasetError:
    """What a file without the dataset's columns is (its BOM, delimiter, header), as the error
    that points to the import workflow."""
    found = ["a UTF-8 BOM"] if raw.startswith(codecs.BOM_UTF8) else []
    sep = next((s for s in _SEPARATORS if first.count(s) > first.count(",")), None)
    cells, joiner = header, ","
    if sep is not None:
        found.insert(0, f"{_SEPARATORS[sep]}-separated")
        cells, joiner = [c.strip() for c in first.split(sep)], "," if sep == "\t" else sep
    elif len(header) == 1 and len(first.split()) > 1:
        found.insert(0, "space-separated")
        cells, joiner = first.split(), " "
    shown = joiner.join(cells)
    shown = shown if len(shown) <= 80 else shown[:77] + "..."
    names = {c.lower() for c in cells}
    if cells and all(looks_numeric(c) for c in cells):
        found.append(f"line 1 is numbers ({shown}), no header")
    elif set(TARGET_COLUMNS + MEASURED_COLUMNS) <= names:
        found.append(f"header {shown}")
    else:
        hint = difflib.get_close_matches(col, cells, n=1)
        extra = f", did you mean '{hint[0]}'?" if hint else ""
        found.append(f"header {shown} (missing required column '{col}'{extra})")
    return NotADatasetError(
        f"{src}:1: not a cablecal dataset ({', '.join(found)}; a dataset is comma-separated, "
        "with target_x,y,z and measured_x,y,z columns in metres)",
        path=src,
    )


def _wanted_columns(src: str, header: list[str], raw: bytes, first: str) -> list[str]:
    """The columns read, in order: the six coordinates, payload_kg if any, cable_1..cable_n, the
    orientation triples present; ``raw`` (the file's bytes) and ``first`` (its first line) say
    what a file without them is."""
    required = [*TARGET_COLUMNS, *MEASURED_COLUMNS]
    for col in required:
        if col not in header:
            raise _not_a_dataset(src, raw, first, header, col)
    cable_cols = []
    while f"cable_{len(cable_cols) + 1}" in header:
        cable_cols.append(f"cable_{len(cable_cols) + 1}")
    rot_cols: list[str] = []
    for triple in (TARGET_ROT_COLUMNS, MEASURED_ROT_COLUMNS):
        given = [c for c in triple if c in header]
        if given and len(given) < 3:
            gone = next(c for c in triple if c not in header)
            raise InputError(
                f"{src}:1: column '{gone}' missing: the orientation {','.join(triple)} comes "
                "as a whole triple or not at all"
            )
        rot_cols += given
    payload = ["payload_kg"] if "payload_kg" in header else []
    return required + payload + cable_cols + rot_cols


def _read_sidecar(side: Path) -> dict[str, Any]:
    if not side.exists():
        return {}
    try:
        meta = json.loads(side.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise InputError(f"{side}: sidecar is not valid JSON: {exc}") from None
    if not isinstance(meta, dict):
        raise InputError(f"{side}: sidecar must be a JSON object")
    if meta.get("units", "m") != "m":
        raise InputError(f"{side}: units are {meta['units']!r}; datasets must be in metres")
    check_format_version(meta, "dataset", str(side))
    return meta


def read_dataset(path: str | os.PathLike[str], *, check_units: bool = True) -> Dataset:
    """Read and validate a dataset CSV (and its sidecar, if present).

    Args:
      path: the ``.csv`` file.
      check_units: refuse values whose size says millimetres (|v| > ``MAX_ABS_M``).

    Returns:
      The dataset.

    Raises:
      InputError: naming file, line and column: missing file, directory, empty file, header
        only, non-numeric cell, NaN/inf, wrong units.
      NotADatasetError: a file without the dataset's columns (another delimiter, a header of
        other names, no header, a workbook), saying what it is.
    """
    p = Path(path)
    src = str(p)
    if p.suffix.lower() in WORKBOOK_SUFFIXES and p.is_file():
        raise NotADatasetError(f"{src}: not a cablecal dataset (a spreadsheet workbook)", path=src)
    raw, text, rows, header = read_csv_rows(p)
    wanted = _wanted_columns(src, header, raw, text.splitlines()[0])
    data = data_rows(src, rows)
    picks = [(header.index(c), f"'{c}'") for c in wanted]
    arr = numeric_rows(src, data, picks, width=len(header), exact=False)
    lines = np.array([i for i, _ in data], dtype=np.int64)
    cols = dict(zip(wanted, arr.T, strict=True))
    if check_units:
        angles = ("payload_kg", *TARGET_ROT_COLUMNS, *MEASURED_ROT_COLUMNS)
        row, col, v = largest_abs({c: a for c, a in cols.items() if c not in angles})
        if v > MAX_ABS_M:
            raise InputError(
                f"{src}:{lines[row]}: column '{col}': {v:g} is too large for metres "
                f"(> {MAX_ABS_M:g}); millimetres? import the file with units mm"
            )
    if "payload_kg" in cols:
        check_positive(src, "payload_kg", cols["payload_kg"], lines)
    cables = [c for c in wanted if c.startswith("cable_")]
    rot = {}
    for key, triple in (("target", TARGET_ROT_COLUMNS), ("measured", MEASURED_ROT_COLUMNS)):
        if triple[0] in cols:
            rot[key] = np.stack([cols[c] for c in triple], axis=1)
            check_rotvecs(src, triple, rot[key], lines)
    station = None
    if "station" in header:
        j = header.index("station")
        station = check_stations(src, [row[j] for _, row in data], lines)
    return Dataset(
        target_m=arr[:, 0:3],
        measured_m=arr[:, 3:6],
        payload_kg=cols.get("payload_kg"),
        cables_m=np.stack([cols[c] for c in cables], axis=1) if cables else None,
        meta=_read_sidecar(sidecar_path(p)),
        source=src,
        sha256=sha256_bytes(raw),
        station=station,
        measured_rot_rad=rot.get("measured"),
        target_rot_rad=rot.get("target"),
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
