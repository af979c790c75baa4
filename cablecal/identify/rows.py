"""The measurements an identification fits: datasets read, checked and stacked.

Each row gives the commanded target (robot frame), the measured point (robot or tracker frame, as
the sidecar says), its payload (the ``payload_kg`` column or the sidecar's ``payload_kg``) and the
commanded cable lengths (the dataset's ``cable_1..n`` columns when present, else the nominal
robot's IK of the target, :func:`cablecal.sim.robot.command_lengths`, as the controller
computed them: at the row's commanded orientation where the file has ``target_rx,_ry,_rz``).
Several files (e.g. one per payload) identify one robot jointly.

Rows commanded at orientations of their own (a robot that commands its orientation, some row's
``target_r*`` not the platform's own) carry them in ``posed_rot_rad``: the identify physics
starts each row's rest there and inverts each row at it. Rows at the platform's own orientation
(or without the columns) have none, and run the programs of before, to the bit.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from cablecal.data.dataset import read_dataset
from cablecal.errors import InputError
from cablecal.sim.robot import Robot, command_lengths, commands_orientation

__all__ = ["Rows", "WORKSPACE_TOLERANCE_M", "load_rows"]

WORKSPACE_TOLERANCE_M = 1e-3
"""Targets may lie this far outside the nominal workspace box (grid points on its faces)."""


@dataclasses.dataclass(frozen=True)
class Rows:
    """Stacked measurement rows (float64).

    Attributes:
      target_m: (N, 3) commanded targets, robot frame (m).
      measured_m: (N, 3) measured points in the data's frame (m).
      payload_kg: (N,) payload per row (kg).
      lengths_m: (N, n) commanded cable lengths (m).
      file_index: (N,) which input file each row came from.
      frame: "robot" or "tracker" (the frame of ``measured_m``).
      files: per file: path, sha256, rows, payload_kg (distinct values), commands (recorded or
        nominal_ik), frame, and stations (the labels of its ``station`` column) when it has one.
      station: (N,) measurement station of each row (the files' ``station`` columns), or None.
      measured_rot_rad: (N, 3) measured orientations (rotation vectors, rad, the data's frame)
        where every file has them, else None.  target_rot_rad: (N, 3) the commanded ones
        where every file has them, else None (the robot's own).
      orientation_scale_m: where the orientations enter the fit, the scale of their residual
        (m/rad, :mod:`cablecal.identify.orientation`), else None (positions only).
      posed_rot_rad: (N, 3) each row's commanded orientation (rad) where the robot commands
        its orientation and some row's is not the platform's own, else None
        (:func:`posed_orientations`).
    """

    target_m: np.ndarray
    measured_m: np.ndarray
    payload_kg: np.ndarray
    lengths_m: np.ndarray
    file_index: np.ndarray
    frame: str
    files: list[dict[str, Any]]
    station: np.ndarray | None = None
    measured_rot_rad: np.ndarray | None = None
    target_rot_rad: np.ndarray | None = None
    orientation_scale_m: float | None = None
    posed_rot_rad: np.ndarray | None = None

    def __len__(self) -> int:
        return int(self.target_m.shape[0])

    def subset(self, samples: int | None, seed: int) -> Rows:
        """A seeded random subset of ``samples`` rows (all rows when None or more): the same
        rows a fit with ``samples=N, seed=S`` (:func:`cablecal.learn.fit.select_rows`) trains
        on for one file."""
        n = len(self)
        if samples is None or samples >= n:
            return self
        idx = np.sort(np.random.default_rng([seed, 0]).choice(n, samples, replace=False))
        files = [
            dict(f, rows_used=int(np.sum(self.file_index[idx] == k)))
            for k, f in enumerate(self.files)
        ]
        return dataclasses.replace(
            self,
            target_m=self.target_m[idx],
            measured_m=self.measured_m[idx],
            payload_kg=self.payload_kg[idx],
            lengths_m=self.lengths_m[idx],
            file_index=self.file_index[idx],
            files=files,
            station=None if self.station is None else self.station[idx],
            measured_rot_rad=None if self.measured_rot_rad is None else self.measured_rot_rad[idx],
            target_rot_rad=None if self.target_rot_rad is None else self.target_rot_rad[idx],
            posed_rot_rad=None if self.posed_rot_rad is None else self.posed_rot_rad[idx],
        )


def load_rows(paths: list[str | Path], robot: Robot) -> Rows:
    """Read, check and stack datasets for identifying ``robot``'s parameters.

    Args:
      paths: dataset CSVs (sidecars beside them are read too).
      robot: the nominal robot (workspace, IK, cable count).

    Returns:
      The rows.

    Raises:
      InputError: no files, a bad file (as :func:`cablecal.data.dataset.read_dataset`), no
        payload, mixed frames, a cable-column count that does not match the robot, or a target
        outside the nominal workspace (file and row named).
    """
    if not paths:
        raise InputError("no dataset given", param="data")
    lo = np.asarray(robot.workspace_lo_m) - WORKSPACE_TOLERANCE_M
    hi = np.asarray(robot.workspace_hi_m) + WORKSPACE_TOLERANCE_M
    parts: list[tuple[np.ndarray, ...]] = []
    files: list[dict[str, Any]] = []
    frames = set()
    labels: list[np.ndarray | None] = []
    rots: list[tuple[np.ndarray | None, np.ndarray | None, int]] = []
    for k, path in enumerate(paths):
        ds = read_dataset(path)
        n = len(ds)
        if ds.payload_kg is not None:
            payload = np.asarray(ds.payload_kg, np.float64)
        elif ds.meta.get("payload_kg") is not None:
            payload = np.full(n, float(ds.meta["payload_kg"]))
        else:
            raise InputError(
                f"{ds.source}: no payload: add a payload_kg column or sidecar key "
                "('cablecal import' adds one from its payload option)"
            )
        outside = ~np.all((ds.target_m >= lo) & (ds.target_m <= hi), axis=1)
        if outside.any():
            i = int(np.argmax(outside))
            raise InputError(
                f"{ds.source}: row {i + 1}: target {np.round(ds.target_m[i], 4).tolist()} m "
                f"leaves the nominal workspace {robot.workspace_lo_m.tolist()}.."
                f"{robot.workspace_hi_m.tolist()} ({int(outside.sum())} rows outside)"
            )
        if ds.cables_m is not None:
            if ds.cables_m.shape[1] != robot.n_cables:
                raise InputError(
                    f"{ds.source}: {ds.cables_m.shape[1]} cable columns, the robot has "
                    f"{robot.n_cables} cables"
                )
            lengths, how = np.asarray(ds.cables_m, np.float64), "recorded"
        else:
            lengths, how = _nominal_lengths(robot, ds.target_m, ds.target_rot_rad), "nominal_ik"
        frame = str(ds.meta.get("frame", "robot"))
        frames.add(frame)
        parts.append((ds.target_m, ds.measured_m, payload, lengths, np.full(n, k)))
        labels.append(ds.station)
        rots.append((ds.measured_rot_rad, ds.target_rot_rad, n))
        files.append(
            {
                "path": str(path),
                "sha256": ds.sha256,
                "rows": n,
                "payload_kg": sorted({float(p) for p in payload}),
                "commands": how,
                "frame": frame,
                **({} if ds.station is None else {"stations": sorted(set(ds.station.tolist()))}),
            }
        )
    if len(frames) > 1:
        raise InputError(
            f"the files mix measurement frames ({', '.join(sorted(frames))}); import them "
            "into one frame",
            param="data",
        )
    if any(lab is None for lab in labels) and not all(lab is None for lab in labels):
        bare = next(f["path"] for f, lab in zip(files, labels, strict=True) if lab is None)
        raise InputError(
            f"{bare}: no 'station' column while other files have one; give every file its "
            "station (an import with a station name)"
        )
    cat = [np.concatenate([p[j] for p in parts]) for j in range(5)]
    return Rows(
        target_m=np.asarray(cat[0], np.float64),
        measured_m=np.asarray(cat[1], np.float64),
        payload_kg=cat[2],
        lengths_m=cat[3],
        file_index=cat[4].astype(np.int64),
        frame=frames.pop(),
        files=files,
        station=None if labels[0] is None else np.concatenate(labels),
        **_orientations(robot, rots),
    )


def posed_orientations(robot: Robot, target_rot_rad: np.ndarray | None) -> np.ndarray | None:
    """(N, 3) the rows' commanded orientations where they change what the controller commands
    (a robot that commands its orientation, :func:`cablecal.sim.robot.commands_orientation`'s
    test, and some row not at the platform's own ``command_rotvec_rad``), else None."""
    if target_rot_rad is None or not commands_orientation(robot):
        return None  # the lengths and the rest do not follow a commanded orientation
    rot = np.asarray(target_rot_rad, np.float64).reshape(-1, 3)
    own = np.asarray(robot.platform.command_rotvec_rad, np.float64).reshape(1, 3)
    return None if np.array_equal(rot, np.broadcast_to(own, rot.shape)) else rot


def _nominal_lengths(robot: Robot, target_m: np.ndarray, target_rot_rad: Any) -> np.ndarray:
    """(N, n) the nominal controller's lengths for the targets (float64): at each row's
    commanded orientation where it is one of its own (:func:`posed_orientations`)."""
    posed = posed_orientations(robot, target_rot_rad)
    with jax.enable_x64(True):
        kw = {} if posed is None else {"rotvec_rad": jnp.asarray(posed)}
        return np.asarray(command_lengths(robot, jnp.asarray(target_m), **kw), np.float64)


def _orientations(
    robot: Robot, rots: list[tuple[np.ndarray | None, np.ndarray | None, int]]
) -> dict[str, Any]:
    """The stacked measured orientations where every file has them; the commanded ones where
    any file has them (a file without: the platform's own), and the posed rows' orientations."""
    out: dict[str, Any] = {}
    if rots and all(m is not None for m, _, _ in rots):
        out["measured_rot_rad"] = np.concatenate([np.asarray(m, np.float64) for m, _, _ in rots])
    if robot.platform is not None and any(t is not None for _, t, _ in rots):
        own = np.asarray(robot.platform.command_rotvec_rad, np.float64).reshape(1, 3)
        target = [np.repeat(own, n, axis=0) if t is None else t for _, t, n in rots]
        out["target_rot_rad"] = np.concatenate([np.asarray(t, np.float64) for t in target])
        out["posed_rot_rad"] = posed_orientations(robot, out["target_rot_rad"])
    return out
