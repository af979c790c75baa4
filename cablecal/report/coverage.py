"""The report's data coverage: where the robot was commanded, in the robot frame.

The targets of a dataset are always in the robot frame (the controller's coordinates); the
measured positions are in the frame the tracker recorded them in, which is the robot's only
where a registration is known. So the coverage views draw the targets of every file, and the
measured positions of a file only when they can be put in the robot frame:

- by the identified tracker frame of a robot config from ``cablecal identify`` given to the
  report (its sidecar's ``data_frame`` is the file's ``frame``, as
  :func:`cablecal.deploy.evaluate.evaluate_robot` applies it; a robot identified on the file
  itself is preferred);
- by the import's registration (the dataset sidecar's ``register``: rigid, similarity or an
  applied transform; the import wrote the measured positions mapped);
- for a simulated dataset (``kind`` "simulated"), whose measured positions the simulator wrote in
  the robot frame.

Any other file (the tracker frame kept on import, a file without a sidecar) shows its targets
alone, and the caption says so: drawn as they are, tracker-frame points sit wherever the
tracker's origin puts them (the paper's tracker frame is about 0.5 m above the robot's).
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from cablecal.data.dataset import Dataset
from cablecal.data.orientation import rotvec_to_matrix
from cablecal.data.payloads import row_payloads
from cablecal.errors import InputError
from cablecal.models.physics import Physics
from cablecal.report import plots
from cablecal.report.provenance import workspace_box
from cablecal.report.sources import RobotInput, Sources

__all__ = [
    "platform_tilt_mrad",
    "REGISTERED",
    "Drawn",
    "measured_in_robot_frame",
    "coverage_points",
    "coverage_views",
    "coverage_section",
]

REGISTERED = ("rigid", "similarity", "applied")
"""The dataset sidecar's ``register`` values of an import that mapped the measured positions."""


@dataclasses.dataclass(frozen=True)
class Drawn:
    """One point set of the coverage views.

    Attributes:
      label: the legend's text.  kind: "target" or "measured".  file: the file's index (its
      colour).  points_m: (N, 3) positions in the robot frame (m).
    """

    label: str
    kind: str
    file: int
    points_m: np.ndarray


def _identified(ds: Dataset, robots: list[RobotInput]) -> RobotInput | None:
    """The identified robot whose tracker frame maps ``ds`` (one fitted on it first)."""
    frame = ds.meta.get("frame", "robot")
    fits = [
        r
        for r in robots
        if r.sidecar and r.sidecar.get("physics") and r.sidecar.get("data_frame") == frame
    ]
    own = [r for r in fits if ds.sha256 in {f.get("sha256") for f in r.sidecar.get("data") or []}]
    return (own or fits or [None])[0]


def measured_in_robot_frame(ds: Dataset, robots: list[RobotInput]) -> tuple[np.ndarray | None, str]:
    """A dataset's measured positions in the robot frame, where a registration is known.

    Args:
      ds: the dataset.  robots: the report's robot configs (those with an ``identify``
        sidecar can map the frame they were identified in).

    Returns:
      ``(points, how)``: (N, 3) positions (m) and how they were mapped, or ``(None, why)``.
    """
    robot = _identified(ds, robots)
    if robot is not None:
        try:
            physics = Physics.from_dict(robot.sidecar["physics"], source=str(robot.path))
            mapped = physics.robot_frame_m(ds.measured_m, ds.station)
            return mapped, f"the identified tracker frame of {robot.path.name}"
        except (InputError, KeyError, TypeError, ValueError):
            pass  # a station without a frame, an unreadable physics: the other ways, or none
    meta = ds.meta
    frame = meta.get("frame", "robot")
    if frame == "robot" and meta.get("register") in REGISTERED:
        return ds.measured_m, f"the import's registration ({meta['register']})"
    if frame == "robot" and meta.get("kind") == "simulated":
        return ds.measured_m, "simulated in the robot frame"
    if frame == "tracker":
        return None, "tracker frame, no registration known"
    return None, "no registration known"


def _name(ds: Dataset) -> str:
    return ds.source.rsplit("/", 1)[-1]


def coverage_points(sources: Sources) -> tuple[list[Drawn], str, list[str | None]]:
    """What the coverage views draw: every file's targets, and its measured positions where
    a registration is known (:func:`measured_in_robot_frame`), all in the robot frame.

    Args:
      sources: the report's inputs.

    Returns:
      ``(drawn, caption, how)``: the point sets in drawing order, the caption that says what
      was drawn, and per file (data, then test) how its measured positions were mapped (None:
      not drawn).
    """
    files = [("data", d) for d in sources.data] + [("test", d) for d in sources.test]
    drawn: list[Drawn] = []
    shown, hidden, how = [], [], []
    for i, (role, ds) in enumerate(files):
        label = f"{role}: {_name(ds)}"
        drawn.append(Drawn(f"{label} targets", "target", i, ds.target_m))
        points, why = measured_in_robot_frame(ds, sources.robots)
        if points is None:
            hidden.append(f"{_name(ds)} ({why})")
            how.append(None)
            continue
        drawn.append(Drawn(f"{label} measured", "measured", i, points))
        shown.append(f"{_name(ds)} ({why})")
        how.append(why)
    caption = "Drawn in the robot frame: the targets of every file (dots)"
    if shown:
        caption += "; the measured positions (crosses) of " + ", ".join(shown)
    if hidden:
        caption += "; the targets alone for " + ", ".join(hidden)
    return drawn, caption + ".", how


def _file_coverage(ds: Dataset, role: str, measured: str | None) -> dict[str, Any]:
    kg = row_payloads(ds)
    per: dict[str, int] = {}
    if kg is not None:
        values, counts = np.unique(np.round(kg, 6), return_counts=True)
        per = {f"{v:g}": int(c) for v, c in zip(values, counts, strict=True)}
    meta = ds.meta
    return {
        "path": ds.source,
        "role": role,
        "rows": len(ds),
        "rows_per_payload_kg": per,
        "lo_m": ds.target_m.min(axis=0).tolist(),
        "hi_m": ds.target_m.max(axis=0).tolist(),
        "frame": meta.get("frame", "robot"),
        "measured_drawn": measured,
        "imported": "outliers" in meta or "register" in meta,
        "outliers": list(meta.get("outliers") or []),
        "dropped": list(meta.get("dropped") or []),
        "outlier_rule": meta.get("outlier_rule"),
        "registration": meta.get("register"),
        "registration_residual_mm": meta.get("residual_mm"),
        "tilt_mrad": platform_tilt_mrad(ds),
    }


def platform_tilt_mrad(ds: Dataset) -> dict[str, float] | None:
    """The measured platform's tilt: the angle of its z axis from the robot's (mrad; min,
    mean, max over the rows), or None for a dataset without orientations (a point mass)."""
    if ds.measured_rot_rad is None:
        return None
    z_axis = rotvec_to_matrix(np.asarray(ds.measured_rot_rad, np.float64))[:, :, 2]
    tilt = 1e3 * np.arccos(np.clip(z_axis[:, 2], -1.0, 1.0))
    return {"min": float(tilt.min()), "mean": float(tilt.mean()), "max": float(tilt.max())}


def coverage_views(sources: Sources) -> tuple[Any, str, list[str | None]]:
    """The coverage figure as a matplotlib figure (:func:`cablecal.report.plots.coverage_plot`
    of :func:`coverage_points`, over the workspace box).

    Args:
      sources: the report's inputs.

    Returns:
      ``(figure, caption, how)`` (see :func:`coverage_points`); the caller closes the figure
      (:func:`cablecal.report.plots.png_uri` does).
    """
    drawn, caption, how = coverage_points(sources)
    sets = [(d.label, d.points_m, d.kind, d.file) for d in drawn]
    return plots.coverage_plot(sets, workspace_box(sources)), caption, how


def coverage_section(sources: Sources) -> tuple[dict[str, Any] | None, dict[str, str]]:
    """Where the robot was commanded, the payloads, and what the import found.

    Args:
      sources: the inputs.

    Returns:
      ``(section, figures)``; the section (None without datasets) has ``caption`` (what the
      views draw), ``box_m`` and per file its rows, rows per payload (kg), the targets'
      bounding box (m, robot frame), its measured positions' ``frame`` and how they were put in
      the robot frame (``measured_drawn``, None: not drawn), outliers flagged and dropped on
      import (source line numbers) and the tracker registration's residual (mm: mean, max,
      rms as the import recorded them); ``figures["coverage"]`` shows :func:`coverage_points`
      in three orthogonal views.
    """
    files = [("data", d) for d in sources.data] + [("test", d) for d in sources.test]
    if not files:
        return None, {}
    fig, caption, how = coverage_views(sources)
    section = {
        "files": [_file_coverage(d, role, h) for (role, d), h in zip(files, how, strict=True)],
        "box_m": workspace_box(sources),
        "caption": caption,
    }
    return section, {"coverage": plots.png_uri(fig)}
