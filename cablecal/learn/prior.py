"""A physics prior under the network: the identified robot's own correction.

``cablecal fit DATA --physics ROBOT.toml`` (a robot config, usually from ``cablecal identify``)
makes the model's correction the physics' correction plus a network trained on what the physics
leaves::

    e(p) = e_phys(p) + net(p),     e_phys(p) = c(T p) - p

where ``c(q)`` is the command the physics needs to make the tracked point reach ``q``
(:func:`cablecal.identify.model.commands_for`, Newton through the catenary oracle) and ``T`` the
identified tracker -> robot transform, applied when the data is in the frame the robot was
identified on (as :func:`cablecal.deploy.evaluate.evaluate_robot` does). The physics needs the
payload of every row: a payload-aware model's input, else the model's one payload.

The prior travels inside ``model.json`` (``physics``: its physics model, path and hash), so a
model directory stays self-contained; ``export`` and ``verify`` see the sum through
:class:`cablecal.learn.modeldir.Compensator`.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import numpy as np

from cablecal.atomic import sha256_bytes
from cablecal.errors import InputError

__all__ = ["CHUNK", "PhysicsPrior", "load_prior", "prior_cv_mae_mm", "held_out_residuals"]

CHUNK = 256
"""Rows go through the physics' Newton solve in chunks of this many (the last one padded), so it
compiles once for every call: training rows, CV rows, export grids, verify samples."""


@dataclasses.dataclass(frozen=True)
class PhysicsPrior:
    """The physics a model adds under its network.

    Attributes:
      physics: the physics model (:class:`cablecal.identify.model.Physics`).
      use_frame: map positions by the identified tracker -> robot transform first.
      path: the robot config it was read from.  toml_sha256: that file's hash (None for a
        built-in name).
      identify: the identify sidecar's summary (data hashes, CV metrics) or None.
    """

    physics: Any
    use_frame: bool
    path: str
    toml_sha256: str | None
    identify: dict[str, Any] | None

    def error_m(self, position_m: np.ndarray, payload_kg: Any) -> np.ndarray:
        """(N, 3) positions (m), payload (kg: one, or (N,)) -> (N, 3) ``c(T p) - p`` (m)."""
        from cablecal.identify.model import commands_for

        p = np.asarray(position_m, np.float64).reshape(-1, 3)
        n = len(p)
        if n == 0:
            return np.zeros((0, 3))
        kg = np.broadcast_to(np.asarray(payload_kg, np.float64), (n,))
        q = p
        if self.use_frame:
            q = p @ np.asarray(self.physics.frame_rotation).T + self.physics.frame_translation_m
        size = -(-n // CHUNK) * CHUNK
        qp = np.concatenate([q, np.repeat(q[-1:], size - n, axis=0)])
        kp = np.concatenate([kg, np.repeat(kg[-1:], size - n)])
        parts = [
            commands_for(self.physics, qp[i : i + CHUNK], kp[i : i + CHUNK])
            for i in range(0, size, CHUNK)
        ]
        cmd = np.concatenate(parts)[:n]
        if not np.all(np.isfinite(cmd)):
            raise InputError(f"{self.path}: the physics gives no finite command for some rows")
        return cmd - p

    def to_dict(self) -> dict[str, Any]:
        """JSON-able form for ``model.json["physics"]``."""
        return {
            "path": self.path,
            "toml_sha256": self.toml_sha256,
            "use_frame": self.use_frame,
            "model": self.physics.to_dict(),
            "identify": self.identify,
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> PhysicsPrior:
        """Inverse of :meth:`to_dict`."""
        from cablecal.identify.model import Physics

        return cls(
            physics=Physics.from_dict(d["model"], source="model.json physics"),
            use_frame=bool(d["use_frame"]),
            path=str(d["path"]),
            toml_sha256=d.get("toml_sha256"),
            identify=d.get("identify"),
        )


def load_prior(path: str | Path, data_frame: str) -> PhysicsPrior:
    """The physics prior of a robot config for data measured in ``data_frame``.

    Args:
      path: a robot config TOML (``<path>.json`` from ``cablecal identify`` beside it gives
        the complete identified model), or a built-in robot name.
      data_frame: the training data's frame ("robot" or "tracker").

    Raises:
      InputError: a model directory instead of a robot config (``param="physics"``).
      ConfigError: an unreadable config or sidecar.
    """
    from cablecal.atomic import read_json
    from cablecal.identify.model import load_physics

    p = Path(path)
    if p.is_dir():
        raise InputError(
            f"{p} is a directory (a model?); the physics prior is a robot config TOML, e.g. "
            "from 'cablecal identify'",
            param="physics",
        )
    physics, fitted_frame = load_physics(path)
    side = Path(str(path) + ".json")
    summary = None
    if side.is_file():
        meta = read_json(side, what="identify sidecar")
        summary = {
            "data_sha256": [f.get("sha256") for f in meta.get("data", [])],
            "metrics": meta.get("metrics"),
        }
    return PhysicsPrior(
        physics=physics,
        use_frame=fitted_frame is not None and fitted_frame == data_frame,
        path=str(path),
        toml_sha256=sha256_bytes(p.read_bytes()) if p.is_file() else None,
        identify=summary,
    )


def prior_cv_mae_mm(prior: PhysicsPrior, data_sha256: str | None) -> float | None:
    """The identification's cross-validated physics MAE (mm) when it was fitted on this data.

    The physics fitted on the training rows themselves scores them in-sample; its own k-fold CV
    (``cablecal identify``) is the honest score of "physics only" then. None otherwise.
    """
    ident = prior.identify or {}
    if not data_sha256 or data_sha256 not in (ident.get("data_sha256") or []):
        return None
    cv = (ident.get("metrics") or {}).get("cv") or {}
    mae = (cv.get("physics") or {}).get("mae_mm")
    return None if mae is None else float(mae)


def held_out_residuals(
    prior: PhysicsPrior, data_sha256: str | None, target_m: np.ndarray, measured_m: np.ndarray
) -> np.ndarray | None:
    """(N, 3) what the physics leaves on each row when the row was held out of its fit (m).

    A physics identified on the training rows leaves less on them than on new rows, so a network
    on its residual, scored on those rows, looks better than it is. ``cablecal identify`` keeps
    each row's residual from the CV fold that did not fit it (sidecar ``cv_residuals``); rows
    are matched by target and measured point as in the file. NaN rows: not found.

    Args:
      prior: the physics prior.  data_sha256: the training file's hash.
      target_m, measured_m: (N, 3) the training rows, as in the file (m).

    Returns:
      The residuals, or None when the physics was not identified on this file or kept none.
    """
    from cablecal.atomic import read_json

    ident = prior.identify or {}
    if not data_sha256 or data_sha256 not in (ident.get("data_sha256") or []):
        return None
    side = Path(prior.path + ".json")
    table = read_json(side, what="identify sidecar").get("cv_residuals") if side.is_file() else None
    if not table:
        return None
    key = lambda t, m: tuple(np.round(np.concatenate([t, m]), 9))  # noqa: E731
    known = {
        key(t, m): r
        for t, m, r in zip(
            np.asarray(table["target_m"]),
            np.asarray(table["measured_m"]),
            np.asarray(table["residual_m"]),
            strict=True,
        )
    }
    out = np.full((len(target_m), 3), np.nan)
    for i, (t, m) in enumerate(zip(np.asarray(target_m), np.asarray(measured_m), strict=True)):
        r = known.get(key(t, m))
        if r is not None:
            out[i] = r
    return out
