"""``cablecal verify``: closed-loop check of an exported table in simulation.

Random targets inside the table's box (and the workspace) are turned into commands by trilinear
interpolation of the table, the simulated robot (the same MJX simulator as ``simulate``, same
config and payload) is driven with them, and the *reached* error ``target - reached`` is reported
beside the uncompensated reach (command = target) and, with a model directory, the linear
baseline's and the model's own (non-interpolated) commands. Reached positions are the true
settled positions (no tracker noise): this is the accuracy the shop floor sees. A 4-D table
(payload axis) is interpolated at the simulated payload, which need not be a grid payload.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from cablecal.deploy.table import interpolate, read_table
from cablecal.errors import InputError, NumericalError
from cablecal.metrics import error_metrics
from cablecal.models.modeldir import load_compensator
from cablecal.progress import ProgressFn
from cablecal.sim.config import load_robot
from cablecal.sim.settle import reach

__all__ = ["verify_table"]


def verify_table(
    table_path: str | Path,
    *,
    config: str | Path,
    payload_kg: float,
    model_dir: str | Path | None = None,
    samples: int = 500,
    seed: int = 0,
    progress: ProgressFn | None = None,
) -> dict[str, Any]:
    """Drive the simulated robot with a table's commands and measure where it lands.

    Args:
      table_path: CSV or JSON table from ``cablecal export``.
      config: robot config to simulate.
      payload_kg: payload of the simulated robot (kg).
      model_dir: optional model directory, to add its linear baseline and direct model rows.
      samples: random targets (>= 1).
      seed: seed of the targets and of the simulation.
      progress: ``progress(done, total, info)``.

    Returns:
      ``{"n", "payload_kg", "table_path", "uncompensated", "table", ["linear", "model"],
      "unsettled", "table_vs_uncompensated", "table_payloads_kg", "warnings"}``; each method
      (``uncompensated``, ``table``, ``linear``, ``model``) holds
      :func:`cablecal.metrics.error_metrics`.
    """
    if samples < 1:
        raise InputError(f"must be >= 1, got {samples}", param="samples")
    if payload_kg <= 0:
        raise InputError(f"must be > 0 kg, got {payload_kg}", param="payload_kg")
    table = read_table(table_path)
    robot = load_robot(config)
    lo = np.maximum(table.lo_m, np.asarray(robot.workspace_lo_m))
    hi = np.minimum(table.hi_m, np.asarray(robot.workspace_hi_m))
    if np.any(lo >= hi):
        raise InputError(f"{table_path}: the table's box does not overlap {config}'s workspace")
    rng = np.random.default_rng(seed)
    targets = rng.uniform(lo, hi, size=(samples, 3))
    four = table.payloads_kg is not None
    commands = {
        "uncompensated": targets,
        "table": interpolate(table, targets, payload_kg if four else None),
    }
    warnings = []
    if four and not table.payloads_kg[0] <= payload_kg <= table.payloads_kg[-1]:
        warnings.append(
            f"payload {payload_kg:g} kg lies outside the table's payloads "
            f"{table.payloads_kg[0]:g}-{table.payloads_kg[-1]:g} kg (clamped)"
        )
    if model_dir is not None:
        comp = load_compensator(model_dir).at_payload(payload_kg)
        commands["linear"] = np.asarray(comp.linear_command_m(targets))
        commands["model"] = np.asarray(comp.command_m(targets))
    names = list(commands)
    stacked = np.concatenate([commands[k] for k in names], axis=0)
    result = reach(
        robot,
        stacked,
        float(payload_kg),
        seed=seed,
        noise=False,
        progress=progress,
        randomize_worlds=False,
    )
    reached = np.asarray(result.measured_m).reshape(len(names), samples, 3)
    settled = np.asarray(result.settled).reshape(len(names), samples)
    ok = settled.all(axis=0)
    if not ok.any():
        raise NumericalError("no simulated world settled; check the config's [sim] settings")
    out: dict[str, Any] = {
        "n": int(ok.sum()),
        "payload_kg": float(payload_kg),
        "table_path": str(table_path),
        "unsettled": int((~ok).sum()),
        "table_payloads_kg": None if not four else [float(v) for v in table.payloads_kg],
        "warnings": warnings,
    }
    for i, name in enumerate(names):
        out[name] = error_metrics((targets - reached[i])[ok])
    out["table_vs_uncompensated"] = out["table"]["mae_mm"] / out["uncompensated"]["mae_mm"]
    return out
