"""The platform's reflectors and tool point from a robot config, for an import of reflectors.

An import that fits poses to reflector readings needs two keys of the robot config's
``[platform]`` section: ``reflectors_m`` (the points, platform frame, m) and ``tool_m`` (the tool
point, platform frame, m; default the origin, as in ``sim/platform_config.py``). ``sim/`` writes
datasets, so ``data/`` cannot import its config loader: this module reads those two keys of the
TOML (a path, or the name of a built-in robot in ``cablecal/robots/``) and checks them as the
loader does, nothing else of the config.
"""

from __future__ import annotations

import dataclasses
import os
import tomllib
from pathlib import Path
from typing import Any

import numpy as np

from cablecal.atomic import sha256_bytes
from cablecal.data.pose import check_reflector_set
from cablecal.errors import ConfigError, InputError

__all__ = ["PlatformPoints", "read_platform_points"]

ROBOTS_DIR = Path(__file__).parents[1] / "robots"


@dataclasses.dataclass(frozen=True)
class PlatformPoints:
    """A platform's reflector points and tool point (platform frame, m).

    Attributes:
      reflectors_m: (k, 3) reflector points, k >= 3, not collinear.
      tool_m: (3,) the tool point.
      source: the config it was read from ("" when built in memory).
      sha256: hash of the config's bytes ("" when built in memory).
    """

    reflectors_m: np.ndarray
    tool_m: np.ndarray
    source: str = ""
    sha256: str = ""


def _resolve(path: str | os.PathLike[str]) -> Path:
    p = Path(path)
    if not p.exists() and p.suffix == "" and (ROBOTS_DIR / f"{p.name}.toml").is_file():
        return ROBOTS_DIR / f"{p.name}.toml"
    return p


def _points(src: str, plat: dict[str, Any], key: str, default: Any) -> np.ndarray:
    try:
        v = np.asarray(plat.get(key, default), dtype=np.float64)
    except (TypeError, ValueError):
        raise ConfigError(f"{src}: key 'platform.{key}' must be numbers (m)") from None
    if not np.all(np.isfinite(v)) or v.size % 3 or v.size == 0:
        raise ConfigError(f"{src}: key 'platform.{key}' must hold finite x, y, z points (m)")
    return v.reshape(-1, 3)


def read_platform_points(path: str | os.PathLike[str]) -> PlatformPoints:
    """The reflectors and tool point of a robot config's ``[platform]`` section.

    Args:
      path: the ``.toml`` file, or a built-in robot's name (``platform4``).

    Returns:
      The points.

    Raises:
      ConfigError: a missing or unreadable file, no ``[platform]`` section, no or bad
        ``platform.reflectors_m`` (fewer than 3, collinear), a bad ``platform.tool_m``;
        naming the key, with ``param="config"``.
    """
    p = _resolve(path)
    src = str(p)
    if not p.is_file():
        raise ConfigError(f"{src}: config file not found", param="config")
    raw = p.read_bytes()
    try:
        cfg = tomllib.loads(raw.decode("utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{src}: not valid TOML: {exc}", param="config") from None
    plat = cfg.get("platform")
    if not isinstance(plat, dict):
        raise ConfigError(
            f"{src}: no [platform] section: a pose from reflectors needs the platform's "
            "reflectors_m and tool_m",
            param="config",
        )
    if not plat.get("reflectors_m"):
        raise ConfigError(f"{src}: key 'platform.reflectors_m' is empty or absent", param="config")
    refl = _points(src, plat, "reflectors_m", [])
    tool = _points(src, plat, "tool_m", [0.0, 0.0, 0.0])
    if tool.shape != (1, 3):
        raise ConfigError(f"{src}: key 'platform.tool_m' must be one point (m)", param="config")
    try:
        check_reflector_set(refl, what=f"{src}: key 'platform.reflectors_m'")
    except InputError as exc:
        raise ConfigError(exc.message, param="config") from None
    return PlatformPoints(refl, tool[0], src, sha256_bytes(raw))
