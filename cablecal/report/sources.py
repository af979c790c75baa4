"""The inputs of a report, read and checked before anything is computed or written.

A report takes model directories (``cablecal fit``), robot configs (``cablecal identify``, with
their ``.json`` sidecar), calibration and test datasets, an exported table and the JSON of a
closed-loop ``verify``. Every file must exist, the output's folder too, and a table must come
from one of the models given: a JSON table names its model's hash (``model_hash``), a CSV
table's commands must be that model's own commands at its grid targets (within
:data:`SAME_COMMAND_M`) or its sidecar (``table.csv.json``, trusted where its ``sha256`` is the
CSV's) must name the model's hash (a platform's table shifts its commands by what its
orientation correction moves). Anything else is refused with one
:class:`~cablecal.errors.InputError` naming the file, so nothing is written.
"""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path
from typing import Any

import numpy as np

from cablecal.atomic import read_json, sha256_file
from cablecal.data.dataset import Dataset, read_dataset
from cablecal.data.payloads import row_payloads
from cablecal.deploy.export import model_hash
from cablecal.deploy.table import Table, read_table, table_sidecar
from cablecal.errors import InputError
from cablecal.formats import check_format_version
from cablecal.models.modeldir import load_compensator
from cablecal.models.sidecar import sidecar_of
from cablecal.sim.config import load_robot

__all__ = [
    "SAME_COMMAND_M",
    "ModelInput",
    "RobotInput",
    "TableInput",
    "VerifyInput",
    "Sources",
    "check_out",
    "load_sources",
    "table_payload_kg",
]

SAME_COMMAND_M = 1e-6
"""A CSV table comes from a model when its commands equal the model's within this (m)."""


@dataclasses.dataclass(frozen=True)
class ModelInput:
    """A model directory. Attributes: path, comp (loaded compensator), hash (of its files),
    written_at (UTC time of its model.json)."""

    path: Path
    comp: Any
    hash: str
    written_at: str

    @property
    def meta(self) -> dict[str, Any]:
        return self.comp.meta


@dataclasses.dataclass(frozen=True)
class RobotInput:
    """A robot config. Attributes: path, sha256 (of the TOML), robot (loaded), sidecar (the
    ``identify`` report beside it, or None)."""

    path: Path
    sha256: str
    robot: Any
    sidecar: dict[str, Any] | None


@dataclasses.dataclass(frozen=True)
class TableInput:
    """An exported table. Attributes: path, sha256, table, model (index into the models it
    came from, or None when no model was given), match (how that was established)."""

    path: Path
    sha256: str
    table: Table
    model: int | None
    match: str


@dataclasses.dataclass(frozen=True)
class VerifyInput:
    """The JSON of ``cablecal verify``. Attributes: path, sha256, result (its dict)."""

    path: Path
    sha256: str
    result: dict[str, Any]


@dataclasses.dataclass(frozen=True)
class Sources:
    """Everything a report is built from (see the module docstring)."""

    models: list[ModelInput]
    robots: list[RobotInput]
    data: list[Dataset]
    test: list[Dataset]
    table: TableInput | None
    verify: VerifyInput | None


def _utc(path: Path) -> str:
    return time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime(path.stat().st_mtime))


def check_out(out: str | Path) -> Path:
    """The report's path, refused when its folder does not exist or it is a folder.

    Args:
      out: the HTML file to write.

    Returns:
      It as a :class:`Path`.

    Raises:
      InputError: with ``param="out"``.
    """
    p = Path(out)
    if p.is_dir():
        raise InputError(f"{p}: is a directory; give the HTML file to write", param="out")
    if not p.parent.is_dir():
        raise InputError(f"{p.parent}: directory does not exist", param="out")
    return p


def _named(read: Any, path: Path, *, param: str) -> Any:
    """``read(path)``, its :class:`InputError` naming ``param`` (the flag, in the CLI)."""
    try:
        return read(path)
    except InputError as exc:
        if exc.param is not None:
            raise
        raise InputError(exc.message, param=param) from None


def _need_file(path: Path, what: str, *, param: str) -> None:
    if not path.exists():
        raise InputError(f"{path}: {what} not found", param=param)
    if path.is_dir():
        raise InputError(f"{path}: is a directory, expected a {what}", param=param)


def _load_model(path: Path) -> ModelInput:
    comp = load_compensator(path)
    return ModelInput(path, comp, model_hash(path), _utc(path / "model.json"))


def _load_robot(path: Path) -> RobotInput:
    side = sidecar_of(path)
    sidecar = read_json(side, what="identify sidecar") if side.is_file() else None
    if sidecar is not None and not isinstance(sidecar, dict):
        raise InputError(f"{side}: not an identify sidecar (a JSON object)")
    if sidecar is not None:
        check_format_version(sidecar, "identify", str(side))
    return RobotInput(path, sha256_file(path), load_robot(path), sidecar)


def _classify(inputs: list[Path]) -> tuple[list[ModelInput], list[RobotInput]]:
    models, robots = [], []
    for p in inputs:
        if p.is_dir():
            models.append(_load_model(p))
        elif p.suffix.lower() == ".toml" and p.is_file():
            robots.append(_load_robot(p))
        elif not p.exists():
            raise InputError(f"{p}: model directory or robot config not found")
        else:
            raise InputError(
                f"{p}: neither a model directory nor a robot config (.toml) from 'cablecal "
                "identify'"
            )
    return models, robots


def _datasets(paths: list[Path], *, param: str) -> list[Dataset]:
    out = []
    for p in paths:
        _need_file(p, "dataset", param=param)
        out.append(_named(read_dataset, p, param=param))
    return out


def table_payload_kg(table: Table, model: ModelInput, data: list[Dataset]) -> float | None:
    """The payload a 3-D table of a payload-aware model was exported at.

    Args:
      table: the table.  model: the model it should come from.  data: the datasets given.

    Returns:
      The table JSON's ``payload_kg``, else the (median) payload of the first dataset that
      gives one (kg); None when unknown, for a 4-D table and for a payload-free model.
    """
    if not model.comp.payload_aware or table.payloads_kg is not None:
        return None
    if table.meta.get("payload_kg") is not None:
        return float(table.meta["payload_kg"])
    for ds in data:
        kg = row_payloads(ds)
        if kg is not None:
            return float(np.median(kg))
    return None


def _same_commands(table: Table, model: ModelInput, data: list[Dataset]) -> bool | None:
    """Whether the table's commands are the model's (None: the payload is unknown)."""
    comp = model.comp
    if table.payloads_kg is not None:
        if not comp.payload_aware:
            return False
        kg = table.payload_column
        command = comp.command_m(table.target_m, kg)
    else:
        kg = table_payload_kg(table, model, data)
        if comp.payload_aware and kg is None:
            return None
        command = comp.at_payload(kg).command_m(table.target_m)
    gap = np.abs(np.asarray(command, np.float64) - table.command_m).max()
    return bool(gap <= SAME_COMMAND_M)


def _sidecar_model_hash(path: Path) -> str | None:
    """The model hash a CSV table's sidecar records, where the sidecar is that CSV's (its
    ``sha256``); None otherwise (a JSON table carries it in the table itself)."""
    side = table_sidecar(path)
    if path.suffix.lower() != ".csv" or not side.is_file():
        return None
    doc = read_json(side, what="table sidecar")
    return doc.get("model_hash") if doc.get("sha256") == sha256_file(path) else None


def _match_table(
    path: Path, table: Table, models: list[ModelInput], data: list[Dataset]
) -> tuple[int | None, str]:
    """(index of the model the table came from, how that was checked).

    Raises:
      InputError: the table comes from none of the models (``param="table"``).
    """
    if not models:
        return None, "no model given: not checked"
    want = table.meta.get("model_hash")
    if want:
        for i, m in enumerate(models):
            if m.hash == want:
                return i, f"model_hash {want[:12]} (recorded in the table)"
        given = ", ".join(f"{m.path} {m.hash[:12]}" for m in models)
        raise InputError(
            f"{path}: exported from a model with hash {want[:12]}, not from the model(s) given "
            f"({given})",
            param="table",
        )
    unknown = []
    for i, m in enumerate(models):
        same = _same_commands(table, m, data)
        if same:
            return i, f"commands equal {m.path.name}'s own within {SAME_COMMAND_M * 1e3:g} mm"
        if same is None:
            unknown.append(i)
    if unknown:
        return unknown[0], "payload unknown: the table's commands were not compared"
    side = _sidecar_model_hash(path)  # a platform's commands also carry its orientation's shift
    for i, m in enumerate(models):
        if side is not None and m.hash == side:
            return i, f"model_hash {side[:12]} (recorded in the table's sidecar)"
    raise InputError(
        f"{path}: its commands are not those of the model(s) given "
        f"({', '.join(str(m.path) for m in models)}); it was exported from another model",
        param="table",
    )


def _load_verify(path: Path) -> VerifyInput:
    _need_file(path, "verify result (JSON)", param="verify")
    doc = _named(lambda p: read_json(p, what="verify result (JSON)"), path, param="verify")
    if not isinstance(doc, dict) or "table_vs_uncompensated" not in doc:
        raise InputError(f"{path}: not the JSON of 'cablecal verify'", param="verify")
    return VerifyInput(path, sha256_file(path), doc)


def load_sources(
    inputs: list[str | Path],
    *,
    data: list[str | Path],
    test: list[str | Path],
    table: str | Path | None,
    verify: str | Path | None,
) -> Sources:
    """Read and check every input of a report.

    Args:
      inputs: model directories and robot configs (``.toml``).
      data: calibration datasets (CSV).
      test: held-out test datasets (CSV).
      table: an exported table (CSV or JSON), or None.
      verify: the JSON of ``cablecal verify``, or None.

    Returns:
      The loaded sources.

    Raises:
      InputError: no input at all, a missing or unreadable file, a table from another model.
    """
    if not (inputs or data or test or table or verify):
        raise InputError("give at least one model directory, robot config or file to report on")
    tab_path = None if table is None else Path(table)
    if tab_path is not None:
        _need_file(tab_path, "table file", param="table")
    ver = None if verify is None else _load_verify(Path(verify))
    models, robots = _classify([Path(p) for p in inputs])
    datasets = _datasets([Path(p) for p in data], param="data")
    tests = _datasets([Path(p) for p in test], param="test")
    tab = None
    if tab_path is not None:
        t = _named(read_table, tab_path, param="table")
        index, how = _match_table(tab_path, t, models, tests + datasets)
        tab = TableInput(tab_path, sha256_file(tab_path), t, index, how)
    return Sources(models, robots, datasets, tests, tab, ver)
