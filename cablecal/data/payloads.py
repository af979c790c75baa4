"""The payload of every row, and several datasets of different payloads as one.

A row's payload comes from the ``payload_kg`` column, else from the sidecar's ``payload_kg``; a
file that gives neither has no payload, and one whose column disagrees with its sidecar is
refused. :func:`combine_datasets` stacks the files of a payload-aware fit after checking that
they can share one model: the same units and frame, no payload measured on two different
robots (``robot_config_hash``), and stations and orientations in every file or in none.
"""

from __future__ import annotations

import hashlib
from typing import Any

import numpy as np

from cablecal.data.dataset import Dataset
from cablecal.errors import InputError

__all__ = ["row_payloads", "payload_of", "combine_datasets"]


def row_payloads(ds: Dataset) -> np.ndarray | None:
    """(N,) payload of every row (kg), or None when the file gives none.

    Raises:
      InputError: the ``payload_kg`` column disagrees with the sidecar's ``payload_kg``.
    """
    side = ds.meta.get("payload_kg")
    if ds.payload_kg is not None:
        col = np.asarray(ds.payload_kg, dtype=np.float64)
        if side is not None and not np.allclose(col, float(side)):
            vals = ", ".join(f"{v:g}" for v in np.unique(col)[:4])
            raise InputError(
                f"{ds.source}: column 'payload_kg' ({vals} kg) conflicts with the sidecar's "
                f"payload_kg {float(side):g} kg"
            )
        return col
    if side is None:
        return None
    try:
        kg = float(side)
    except (TypeError, ValueError):
        raise InputError(f"{ds.source}: sidecar payload_kg {side!r} is not a number") from None
    if not kg > 0:
        raise InputError(f"{ds.source}: sidecar payload_kg must be > 0 kg, got {kg:g}")
    return np.full(len(ds), kg)


def payload_of(ds: Dataset, payload_kg: float | None) -> np.ndarray | None:
    """(N,) payloads of ``ds``'s rows from the file or, when it has none, ``payload_kg``.

    Raises:
      InputError: the file's payload differs from ``payload_kg`` (``param="payload_kg"``), or
        its column conflicts with its sidecar.
    """
    rows = row_payloads(ds)
    if payload_kg is None:
        return rows
    if not payload_kg > 0:
        raise InputError(f"must be > 0 kg, got {payload_kg:g}", param="payload_kg")
    if rows is not None and not np.allclose(rows, payload_kg):
        raise InputError(
            f"{payload_kg:g} kg conflicts with the payload {ds.source} gives "
            f"({', '.join(f'{v:g}' for v in np.unique(rows)[:4])} kg)",
            param="payload_kg",
        )
    return np.full(len(ds), float(payload_kg))


def _common(datasets: list[Dataset], key: str) -> Any:
    """The value of sidecar ``key`` that the files declare (refused when two differ)."""
    seen: dict[Any, str] = {}
    for d in datasets:
        v = d.meta.get(key)
        if v is not None:
            seen.setdefault(v, d.source)
    if len(seen) > 1:
        (a, fa), (b, fb) = list(seen.items())[:2]
        raise InputError(
            f"{fb}: {key} {b!r} differs from {fa}: {key} {a!r}; bring every file into one "
            f"{key} (cablecal import) before fitting them together"
        )
    return next(iter(seen), None)


def _check_robots(datasets: list[Dataset], payloads: list[np.ndarray]) -> list[str]:
    """Refuse one payload from two robots; warn when payloads come from different robots."""
    robot_at: dict[float, tuple[str, str]] = {}
    hashes = set()
    for d, kg in zip(datasets, payloads, strict=True):
        h = d.meta.get("robot_config_hash")
        if not h:
            continue
        hashes.add(h)
        for v in np.unique(np.round(kg, 6)):
            prev = robot_at.setdefault(float(v), (h, d.source))
            if prev[0] != h:
                raise InputError(
                    f"{d.source}: payload {v:g} kg also comes from {prev[1]}, measured on "
                    f"another robot (robot_config_hash {h[:12]} vs {prev[0][:12]}); fit one "
                    "robot at a time"
                )
    if len(hashes) > 1:
        return ["the files come from different robot configs (robot_config_hash differs)"]
    return []


def combine_datasets(datasets: list[Dataset]) -> Dataset:
    """Stack datasets of (usually) different payloads into one with a payload per row.

    Args:
      datasets: the files, each giving its payload (column or sidecar).

    Returns:
      One dataset: rows in file order, ``payload_kg`` per row, ``meta`` with the common
      ``units``, ``frame``, ``robot_config_hash`` (None when they differ), ``files`` (path,
      sha256, rows, payloads of each) and ``warnings``.

    Raises:
      InputError: a file without payload, column and sidecar in conflict, different units or
        frames, or one payload measured on two robots.
    """
    if not datasets:
        raise InputError("no dataset given")
    payloads = []
    for d in datasets:
        kg = row_payloads(d)
        if kg is None:
            raise InputError(
                f"{d.source}: no payload: add a 'payload_kg' column or a payload_kg key to "
                "its sidecar (a fit on several files learns the payload's effect)"
            )
        payloads.append(kg)
    units, frame = _common(datasets, "units"), _common(datasets, "frame")
    warnings = _check_robots(datasets, payloads)
    hashes = {d.meta.get("robot_config_hash") for d in datasets}
    n_cables = {None if d.cables_m is None else d.cables_m.shape[1] for d in datasets}
    files = [
        {
            "path": d.source,
            "sha256": d.sha256 or None,
            "rows": len(d),
            "payloads_kg": [float(v) for v in np.unique(kg)],
        }
        for d, kg in zip(datasets, payloads, strict=True)
    ]
    meta = {
        "units": units or "m",
        "frame": frame or "robot",
        "robot_config_hash": hashes.pop() if len(hashes) == 1 else None,
        "files": files,
        "warnings": warnings,
    }
    joined = hashlib.sha256("".join(d.sha256 for d in datasets).encode()).hexdigest()
    with_station = [d.station is not None for d in datasets]
    if any(with_station) and not all(with_station):
        bare = next(d.source for d, s in zip(datasets, with_station, strict=True) if not s)
        raise InputError(
            f"{bare}: no 'station' column while other files have one; give every file its "
            "station (an import with a station name)"
        )
    rot = {key: _stacked(datasets, key) for key in ("measured_rot_rad", "target_rot_rad")}
    return Dataset(
        target_m=np.concatenate([d.target_m for d in datasets]),
        measured_m=np.concatenate([d.measured_m for d in datasets]),
        payload_kg=np.concatenate(payloads),
        cables_m=(
            np.concatenate([d.cables_m for d in datasets])
            if None not in n_cables and len(n_cables) == 1
            else None
        ),
        meta=meta,
        source=", ".join(d.source for d in datasets),
        sha256=joined,
        station=np.concatenate([d.station for d in datasets]) if all(with_station) else None,
        **rot,
    )


def _stacked(datasets: list[Dataset], key: str) -> np.ndarray | None:
    """The orientation ``key`` of every file stacked; None when no file has it.

    Raises:
      InputError: some files have it and others not (rows would lose or invent orientations).
    """
    parts = [getattr(d, key) for d in datasets]
    if all(p is None for p in parts):
        return None
    if any(p is None for p in parts):
        bare = next(d.source for d, p in zip(datasets, parts, strict=True) if p is None)
        cols = "measured_rx,ry,rz" if key.startswith("measured") else "target_rx,ry,rz"
        raise InputError(
            f"{bare}: no orientation columns ({cols}) while other files have them; give "
            "every file its orientation or none"
        )
    return np.concatenate(parts)
