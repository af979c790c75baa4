"""An identification's parameter table: each scalar's nominal value, estimate and standard
error (:func:`cablecal.identify.report.parameter_table`), the frames as whole transforms."""

from __future__ import annotations

from typing import Any

import numpy as np

from cablecal.identify import platform as plat
from cablecal.identify.report import parameter_table
from cablecal.identify.rigphysics import rig_nominal_parts
from cablecal.identify.workflow import rotvec

__all__ = ["parameters_of", "nominal_vector"]


def parameters_of(robot: Any, layout: Any, fit: Any, phys: Any, full: np.ndarray) -> list[dict]:
    """The parameter table: estimates (the frame as rotation vector + translation) and SEs."""
    idx = np.flatnonzero(layout.free)
    cov = np.linalg.inv(fit.normal)
    se = np.zeros(len(layout.names))
    se[idx] = np.sqrt(np.maximum(np.diag(cov), 0.0)) * layout.scale[idx]
    report_full = full.copy()
    fr = [i for i, g in enumerate(layout.groups) if g == "frame"]
    report_full[fr] = np.concatenate([rotvec(phys.frame_rotation), phys.frame_translation_m])
    if phys.stations and "station_frame" in layout.shapes:  # the default station's whole frame,
        # the others' relative to it (an init's stations are its own, not parameters here)
        r0, t0, s0 = phys.stations[phys.default_station]
        for name, (rot, tr, sc) in phys.stations.items():
            at = [i for i, n in enumerate(layout.names) if n.startswith(f"station_frame[{name}].")]
            if name != phys.default_station:
                rot, tr, sc = r0.T @ rot, r0.T @ (tr - t0) / s0, sc / s0
            report_full[at] = np.concatenate([rotvec(rot), tr, [sc - 1.0]])
    return parameter_table(layout, nominal_vector(robot, layout), report_full, se)


def nominal_vector(robot: Any, layout: Any) -> np.ndarray:
    """(P,) each scalar's nominal value in the parameter table's units (EA in N)."""
    n = robot.n_cables
    parts = {
        "anchor_m": np.asarray(robot.anchors_m).reshape(-1),
        "winch_scale": np.zeros(n),
        "winch_homing_m": np.zeros(n),
        "winch_curve": np.zeros(n),
        "ea_rel": [float(np.asarray(robot.cable_ea_n))],
        "attach_offset_m": np.asarray(robot.attach_offset_m),
        "pulley_radius_m": [float(np.asarray(robot.pulley_radius_m))],
        "weight_n_per_m": [float(np.asarray(robot.cable_weight_n_per_m))],
        "frame": np.zeros(6),
        **plat.platform_nominal_parts(robot),
        **rig_nominal_parts(robot, layout),
    }
    if "station_frame" in layout.shapes:  # rotation, translation 0, scale 1
        s = layout.shapes["station_frame"][0]
        parts["station_frame"] = np.tile([0.0, 0, 0, 0, 0, 0, 1.0], s)
    return np.concatenate([np.asarray(parts[g], np.float64) for g in layout.shapes])
