"""The identify sidecar: ``ROBOT.toml.json`` beside an identified robot config.

``cablecal identify`` writes it (:mod:`cablecal.identify.run`); the physics
(:func:`cablecal.models.physics.load_physics`), the physics prior
(:mod:`cablecal.models.prior`), the fit (held-out residuals) and the report read it. Its keys:
``physics`` (the complete identified model), ``data_frame``, ``data`` (file hashes),
``metrics`` (fit and CV), ``cv_residuals`` (each row's residual from the fold that held it
out), ``parameters``, ``warnings``, the options, and ``cablecal_version`` and
``format_version`` (:mod:`cablecal.formats`).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from cablecal.errors import ConfigError
from cablecal.formats import check_format_version

__all__ = ["sidecar_of", "read_sidecar"]


def sidecar_of(robot_path: str | Path) -> Path:
    """The sidecar of ``ROBOT.toml`` is ``ROBOT.toml.json``."""
    return Path(str(robot_path) + ".json")


def read_sidecar(robot_path: str | Path) -> dict[str, Any] | None:
    """The sidecar of a robot config, or None when it has none.

    Raises:
      ConfigError: the sidecar is not a JSON object.
      InputError: its ``format_version`` is newer than this cablecal reads (one without one is
        format 1, :mod:`cablecal.formats`).
    """
    side = sidecar_of(robot_path)
    if not side.is_file():
        return None
    try:
        meta = json.loads(side.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{side}: not an identify sidecar: {exc}") from None
    if not isinstance(meta, dict):
        raise ConfigError(f"{side}: not an identify sidecar (not a JSON object)")
    check_format_version(meta, "identify", str(side))
    return meta
