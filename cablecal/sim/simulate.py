"""The ``simulate`` workflow: one simulated (target, measured) dataset per payload.

For every payload the same targets (from the chosen sampler) are commanded to the simulated true
robot (:func:`cablecal.sim.settle.reach`, tracker noise on); the rest positions become ``measured``.
Worlds that did not settle within ``sim.max_steps`` are counted, reported and never written.
Everything is simulated before anything is written, so a failure leaves no partial output.

``rot_spread_mrad`` > 0 (a platform robot that commands its orientation): every row's commanded
orientation is drawn uniform in a ball of that many mrad about the platform's own
(:func:`cablecal.sim.sampling.sample_orientations`, the same for every payload), written in the
``target_rx,_ry,_rz`` columns; the cable columns are the controller's lengths at it and each
world settles from it (:func:`cablecal.sim.platform_reach.posed_reach`). 0: the rows of before,
to the byte.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from cablecal.data.dataset import Dataset, make_meta, write_dataset
from cablecal.errors import InputError
from cablecal.progress import ProgressFn
from cablecal.sim.config import load_robot
from cablecal.sim.platform_reach import posed_reach
from cablecal.sim.robot import Robot, command_lengths, commands_orientation
from cablecal.sim.sampling import (
    SAMPLERS,
    GivenTargets,
    check_given_targets,
    default_grid_shape,
    sample_orientations,
    sample_targets,
)
from cablecal.sim.settle import ReachResult, reach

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


def check_rot_spread(robot: Robot, rot_spread_mrad: float) -> None:
    """Refuse a bad orientation spread, or one asked of a robot that does not command its
    orientation (a point mass, an underactuated platform, IK without the attachment points).

    Raises:
      InputError: naming ``rot_spread_mrad``.
    """
    spread = float(rot_spread_mrad)
    if not (np.isfinite(spread) and 0.0 <= spread <= 1000.0):
        raise InputError(f"must be within 0..1000 mrad, got {spread:g}", param="rot_spread_mrad")
    if spread > 0 and not commands_orientation(robot):
        what = (
            "is a point mass (no [platform])"
            if robot.platform is None
            else f"does not command its orientation ({robot.n_cables} cables; the controller "
            "needs 6 or more and its IK on the attachment points)"
        )
        raise InputError(f"robot {robot.name!r} {what}", param="rot_spread_mrad")


def _write_payload(path: Path, p: float, targets, cables, res, meta, max_steps: int, rot=None):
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
            target_rot_rad=None if rot is None else rot[ok],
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
    rot_spread_mrad: float = 0.0,
    targets: GivenTargets | None = None,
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
      rot_spread_mrad: each row's commanded orientation uniform in a ball of this radius
        (mrad) about the platform's own (0: the platform's own, no orientation columns);
        only for a robot that commands its orientation.
      targets: the rows' targets (and orientations) to command instead of the sampler's (a
        targets file, :class:`cablecal.sim.sampling.GivenTargets`); ``samples``,
        ``sampling``, ``grid`` and ``rot_spread_mrad`` are then not used (the CLI refuses
        them beside it); the sidecar's ``sampler`` is ``"targets"``.

    Returns:
      ``{"datasets": [{payload_kg, path, samples, mean_error_mm, max_error_mm,
      settle_failures}], "warnings": [...], "sampling", "seed", "targets", "grid"}``. ``samples``
      counts the rows written (settled worlds); errors are Euclidean |target - measured|.

    Raises:
      InputError: bad samples, payload, sampler, prefix, grid, output folder or orientation
        spread.
    """
    if not isinstance(robot, Robot):
        config_source = config_source or str(robot)
        robot = load_robot(robot)
    out = Path(out_dir)
    payloads = [float(p) for p in (robot.payloads_kg if payloads_kg is None else payloads_kg)]
    _check_inputs(payloads, samples, sampling, prefix, out)
    check_rot_spread(robot, rot_spread_mrad)
    lo, hi = np.asarray(robot.workspace_lo_m), np.asarray(robot.workspace_hi_m)
    shape = None
    if targets is not None:
        sampling = "targets"
        targets_m, rot = check_given_targets(robot, targets)
    elif sampling == "grid":
        shape = tuple(grid) if grid is not None else default_grid_shape(lo, hi, samples)
    elif grid is not None:
        raise InputError("only used with the grid sampler", param="grid")
    if targets is None:
        targets_m = sample_targets(lo, hi, samples, sampling, seed=seed, grid=shape)
        rot = None
    n = targets_m.shape[0]
    if targets is None and rot_spread_mrad > 0:
        own = np.asarray(robot.platform.command_rotvec_rad, np.float64)
        rot = sample_orientations(own, n, rot_spread_mrad, seed=seed)
    posed = {} if rot is None else {"rotvec_rad": rot.astype(np.float32)}
    spread = {"rot_spread_mrad": float(rot_spread_mrad)}
    extra = targets.meta() if targets is not None else ({} if rot is None else spread)
    cables = np.asarray(
        command_lengths(robot, targets_m.astype(np.float32), **posed), dtype=np.float64
    )
    total = n * len(payloads)

    results = []
    for i, p in enumerate(payloads):

        def part(
            done: int, _total: int, info: dict[str, Any], base: int = i * n, kg: float = p
        ) -> None:
            if progress is not None:
                progress(base + done, total, {"payload_kg": kg, **info})

        if rot is None:
            results.append(reach(robot, targets_m, p, seed=seed, noise=True, progress=part))
        else:
            results.append(_posed(robot, targets_m, rot, p, seed, part))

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
            **extra,
        )
        path = out / dataset_name(prefix, p)
        steps = robot.sim.max_steps
        rows.append(_write_payload(path, p, targets_m, cables, res, meta, steps, rot))
        warnings += rows[-1].pop("warnings")
    return {
        "datasets": rows,
        "warnings": warnings,
        "sampling": sampling,
        "seed": seed,
        "targets": n,
        "grid": list(shape) if shape else None,
        **extra,
    }


def _posed(robot: Robot, targets, rot, payload_kg: float, seed: int, progress) -> ReachResult:
    """:func:`reach` of rows each commanded at its own orientation ``rot`` (N, 3) (rad)."""
    tool, w, ok = posed_reach(robot, targets, rot, payload_kg, seed=seed, progress=progress)
    return ReachResult(
        measured_m=tool, settled=ok, steps=np.zeros(len(ok), np.int64), rotation_rad=w
    )
