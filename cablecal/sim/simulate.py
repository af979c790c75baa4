"""The ``simulate`` workflow: one simulated (target, measured) dataset per payload.

For every payload the same targets (from the chosen sampler) are commanded to the simulated true
robot (:func:`cablecal.sim.settle.reach`, tracker noise on); the rest positions become ``measured``.
Worlds that did not settle within ``sim.max_steps`` are counted, reported and never written.
Everything is simulated before anything is written, so a failure leaves no partial output.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from cablecal.data.dataset import Dataset, make_meta, write_dataset
from cablecal.errors import InputError
from cablecal.progress import ProgressFn
from cablecal.sim.config import load_robot
from cablecal.sim.robot import Robot, command_lengths
from cablecal.sim.sampling import SAMPLERS, default_grid_shape, sample_targets
from cablecal.sim.settle import reach

__all__ = ["format_kg", "dataset_name", "simulate_datasets"]


def format_kg(payload_kg: float) -> str:
    """Payload as it appears in file names: 5 -> ``5kg``, 2.5 -> ``2.5kg``.

    Example:
      >>> format_kg(5.0), format_kg(2.5)
      ('5kg', '2.5kg')
    """
    return np.format_float_positional(float(payload_kg), trim="-") + "kg"


def dataset_name(prefix: str, payload_kg: float) -> str:
    """File name of one payload's dataset: ``<prefix>_<kg>.csv`` (``sim_5kg.csv``)."""
    return f"{prefix}_{format_kg(payload_kg)}.csv"


def _check_inputs(
    payloads: list[float], samples: int, sampling: str, prefix: str, out_dir: Path
) -> None:
    if samples < 1:
        raise InputError(f"must be >= 1, got {samples}", param="samples")
    if not payloads:
        raise InputError("no payload given and the config lists none", param="payloads_kg")
    for p in payloads:
        if not (np.isfinite(p) and p > 0):
            raise InputError(f"must be > 0 kg, got {p:g}", param="payloads_kg")
    names = [format_kg(p) for p in payloads]
    if len(set(names)) != len(names):
        raise InputError(f"repeated payload in {[float(p) for p in payloads]}", param="payloads_kg")
    if sampling not in SAMPLERS:
        raise InputError(f"unknown sampler {sampling!r}; use one of {SAMPLERS}", param="sampling")
    if not prefix or any(c in prefix for c in "/\\:") or prefix.startswith("."):
        raise InputError(f"must be a plain file-name prefix, got {prefix!r}", param="prefix")
    if out_dir.exists() and not out_dir.is_dir():
        raise InputError(f"{out_dir} exists and is not a folder", param="out_dir")


def _write_payload(path: Path, p: float, targets, cables, res, meta, max_steps: int):
    """Write the settled worlds of one payload; its report row (with its ``warnings``)."""
    ok = res.settled
    n, failures = len(ok), int(np.sum(~ok))
    err_mm = np.linalg.norm(targets[ok] - res.measured_m[ok], axis=1) * 1e3
    warnings = []
    if failures:
        warnings.append(
            f"{format_kg(p)}: {failures} of {n} worlds did not settle within "
            f"{max_steps} steps; they are left out of {path.name}"
        )
    written = None
    if not np.any(ok):
        warnings.append(f"{format_kg(p)}: no world settled; {path.name} was not written")
    else:
        ds = Dataset(
            target_m=targets[ok],
            measured_m=res.measured_m[ok],
            payload_kg=np.full(int(ok.sum()), p),
            cables_m=cables[ok],
            measured_rot_rad=None if res.rotation_rad is None else res.rotation_rad[ok],
        )
        written = write_dataset(path, ds, meta)
    return {
        "payload_kg": p,
        "path": str(written) if written is not None else None,
        "samples": int(ok.sum()),
        "mean_error_mm": float(err_mm.mean()) if err_mm.size else None,
        "max_error_mm": float(err_mm.max()) if err_mm.size else None,
        "settle_failures": failures,
        "warnings": warnings,
    }


def simulate_datasets(
    robot: Robot | str | Path,
    *,
    out_dir: str | Path,
    payloads_kg: list[float] | None = None,
    samples: int = 2000,
    sampling: str = "uniform",
    seed: int = 0,
    prefix: str = "sim",
    grid: tuple[int, int, int] | None = None,
    config_source: str = "",
    progress: ProgressFn | None = None,
) -> dict[str, Any]:
    """Simulate and write one dataset per payload.

    Args:
      robot: the robot (nominal description, errors, randomisation, sim settings), or a robot
        config to load (a TOML file or a built-in name; ``config_source`` defaults to it).
      out_dir: output folder (created if missing).
      payloads_kg: payloads (kg); default the config's ``payload.masses_kg``.
      samples: targets per payload (the grid sampler uses ``grid`` or a shape derived from it:
        :func:`cablecal.sim.sampling.default_grid_shape`).
      sampling: ``grid``, ``uniform``, ``sobol`` or ``halton``.
      seed: seed of the targets, world draws and tracker noise (same seed, same CSV bytes).
      prefix: file-name prefix: ``<prefix>_<kg>.csv`` plus the ``.json`` sidecar.
      grid: (nx, ny, nz) grid shape for ``sampling="grid"``.
      config_source: where the config came from (recorded in the sidecar).
      progress: ``progress(done, total, info)`` over all payloads' worlds.

    Returns:
      ``{"datasets": [{payload_kg, path, samples, mean_error_mm, max_error_mm,
      settle_failures}], "warnings": [...], "sampling", "seed", "targets", "grid"}``. ``samples``
      counts the rows written (settled worlds); errors are Euclidean |target - measured|.

    Raises:
      InputError: bad samples, payload, sampler, prefix, grid or output folder.
    """
    if not isinstance(robot, Robot):
        config_source = config_source or str(robot)
        robot = load_robot(robot)
    out = Path(out_dir)
    payloads = [float(p) for p in (robot.payloads_kg if payloads_kg is None else payloads_kg)]
    _check_inputs(payloads, samples, sampling, prefix, out)
    lo, hi = np.asarray(robot.workspace_lo_m), np.asarray(robot.workspace_hi_m)
    shape = None
    if sampling == "grid":
        shape = tuple(grid) if grid is not None else default_grid_shape(lo, hi, samples)
    elif grid is not None:
        raise InputError("only used with the grid sampler", param="grid")
    targets = sample_targets(lo, hi, samples, sampling, seed=seed, grid=shape)
    n = targets.shape[0]
    cables = np.asarray(command_lengths(robot, targets.astype(np.float32)), dtype=np.float64)
    total = n * len(payloads)

    results = []
    for i, p in enumerate(payloads):

        def part(
            done: int, _total: int, info: dict[str, Any], base: int = i * n, kg: float = p
        ) -> None:
            if progress is not None:
                progress(base + done, total, {"payload_kg": kg, **info})

        results.append(reach(robot, targets, p, seed=seed, noise=True, progress=part))

    out.mkdir(parents=True, exist_ok=True)
    rows, warnings = [], []
    for p, res in zip(payloads, results, strict=True):
        meta = make_meta(
            kind="simulated",
            payload_kg=p,
            seed=seed,
            sampler=sampling,
            grid=list(shape) if shape else None,
            requested_samples=n,
            settle_failures=int(np.sum(~res.settled)),
            config=config_source,
            robot_config_hash=robot.config_hash,
            robot=robot.config,
            simulator="mujoco-mjx (cablecal.sim.settle)",
        )
        path = out / dataset_name(prefix, p)
        rows.append(_write_payload(path, p, targets, cables, res, meta, robot.sim.max_steps))
        warnings += rows[-1].pop("warnings")
    return {
        "datasets": rows,
        "warnings": warnings,
        "sampling": sampling,
        "seed": seed,
        "targets": n,
        "grid": list(shape) if shape else None,
    }
