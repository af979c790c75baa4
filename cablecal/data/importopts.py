"""The options of an import, as one frozen dataclass that the ``import`` command fills.

Every field has the default of ``cablecal import`` with no flags. :meth:`ImportOptions.check`
refuses bad or conflicting values naming the option (``InputError.param``), not a CLI flag;
the file-dependent checks (units, columns) are made while reading.
"""

from __future__ import annotations

import dataclasses
import math
import os
import re
from pathlib import Path

from cablecal.data.dataset import STATION_PATTERN
from cablecal.data.decimalmark import DECIMALS
from cablecal.data.orientation import QUATERNION_ORDERS
from cablecal.data.platformfile import PlatformPoints
from cablecal.data.registration import MODES, Transform
from cablecal.data.textread import LAYOUTS, OUTLIER_K, Layout
from cablecal.errors import InputError

__all__ = ["ImportOptions"]

PathLike = str | os.PathLike[str]


@dataclasses.dataclass(frozen=True)
class ImportOptions:
    """How to read an external file (see ``cablecal import --help`` for each option).

    Attributes:
      layout: "paper-real", "paper-sim" or None (generic: ``columns``/header decide).
      columns: dataset name per source column ("skip"/"" to ignore); default: layout or header.
      units: "m" or "mm"; default: the layout's, else "m".
      header: first row is a header (None: auto-detect; layouts fix it).
      delimiter: ",", ";", "tab", "space"; None: auto-detect.
      decimal: the decimal mark of a text file, "." or ","; None: detect (a decimal comma
        only where the delimiter is not ","; :mod:`cablecal.data.decimalmark`).
      sheet: the sheet of an ``.xlsx`` workbook, by name or 1-based position; None: the
        first.
      paired: a second file, row by row, holding the coordinates the source lacks (measured,
        when the source holds targets).
      payload_kg: payload of every row (kg), stored as a column.
      station: measurement station of every row (an integer or a name), stored as the
        ``station`` column; None: the file's own ``station`` column, if any.
      register: "none", "rigid" or "similarity" (tracker -> robot fit on this file's pairs);
        default: "rigid" for paper-real, else "none".
      transform: a saved transform (path or :class:`Transform`) to apply instead of fitting.
      drop_outliers: drop rows flagged by the MAD rule (the fit is redone without them).
      outlier_k: MAD threshold (see :func:`cablecal.data.textread.mad_outliers`).
      save_transform: where :func:`cablecal.data.importing.import_file` also writes the
        transform used (fitted or applied), as JSON; None: not written.
      quaternion_order: "wxyz" (scalar first) or "xyzw" (scalar last) of the file's quaternion
        columns; required when it has some (never guessed).
      config: the robot config (path or built-in name) whose ``[platform]`` gives the
        reflectors and tool point of reflector columns, or those points
        (:class:`cablecal.data.platformfile.PlatformPoints`).
    """

    layout: str | None = None
    columns: tuple[str, ...] | None = None
    units: str | None = None
    header: bool | None = None
    delimiter: str | None = None
    decimal: str | None = None
    sheet: str | None = None
    paired: PathLike | None = None
    payload_kg: float | None = None
    station: str | None = None
    register: str | None = None
    transform: Transform | PathLike | None = None
    drop_outliers: bool = False
    outlier_k: float = OUTLIER_K
    save_transform: PathLike | None = None
    quaternion_order: str | None = None
    config: PlatformPoints | PathLike | None = None

    def __post_init__(self) -> None:
        if self.columns is not None:
            object.__setattr__(self, "columns", tuple(self.columns))

    @property
    def preset(self) -> Layout | None:
        """The layout preset, or None for a generic file."""
        return LAYOUTS[self.layout] if self.layout else None

    def check(self) -> None:
        """Refuse unknown choices and options that cannot go together.

        Raises:
          InputError: naming the option in ``param``.
        """
        if self.layout is not None and self.layout not in LAYOUTS:
            raise InputError(
                f"unknown {self.layout!r}; choose one of {', '.join(LAYOUTS)}", param="layout"
            )
        if self.register is not None and self.register not in MODES:
            raise InputError(
                f"unknown {self.register!r}; choose one of {', '.join(MODES)}", param="register"
            )
        if self.decimal is not None and self.decimal not in DECIMALS:
            raise InputError(f"unknown {self.decimal!r}; choose . or ,", param="decimal")
        if self.layout and self.paired is not None:
            raise InputError(f"cannot be combined with layout {self.layout}", param="paired")
        if self.transform is not None and self.register not in (None, "none"):
            raise InputError(
                "cannot be combined with transform (a saved transform is applied, not fitted)",
                param="register",
            )
        if self.payload_kg is not None and not (
            math.isfinite(self.payload_kg) and self.payload_kg > 0
        ):
            raise InputError(f"must be > 0, got {self.payload_kg:g}", param="payload_kg")
        if self.quaternion_order is not None and self.quaternion_order not in QUATERNION_ORDERS:
            raise InputError(
                f"unknown {self.quaternion_order!r}; choose wxyz or xyzw",
                param="quaternion_order",
            )
        if self.station is not None and not re.fullmatch(STATION_PATTERN, str(self.station)):
            raise InputError(
                f"{self.station!r} is not a station label (an integer or a name of letters, "
                "digits, _ - .)",
                param="station",
            )

    def check_outputs(self, src: PathLike, out: PathLike) -> Path:
        """The destination, refused if it is no .csv or would overwrite an input.

        Raises:
          InputError: naming ``out`` or ``save_transform``.
        """
        o = self
        dest = Path(out)
        if dest.suffix.lower() != ".csv":
            raise InputError(
                f"{dest} must end in .csv (the sidecar is the .json beside it)", param="out"
            )
        written = (dest.resolve(), dest.with_suffix(".json").resolve())
        for other in (src, o.paired, o.transform, o.config):
            if isinstance(other, str | os.PathLike) and Path(other).resolve() in written:
                raise InputError(
                    f"{dest} (or its sidecar) would overwrite the input {other}", param="out"
                )
        if o.save_transform is not None and Path(o.save_transform).resolve() in written:
            raise InputError(
                f"{o.save_transform} clashes with the output {dest} (or its sidecar)",
                param="save_transform",
            )
        return dest
