"""The ``cablecal plan`` workflow: choose the poses to measure, write them as a targets file.

A pool of ``candidates x samples`` poses from ``simulate``'s sampler, their Jacobians at the
nominal robot and the greedy pick (:mod:`cablecal.identify.design`); the chosen poses are
written as a targets CSV (:mod:`cablecal.data.targets`, for ``cablecal simulate --targets`` or
the robot's controller) with a JSON sidecar: the options, the criterion, and the standard
errors identify would report for the plan against the same number of uniform rows (the
``simulate --samples N --seed S`` rows). Everything is computed before anything is written.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from cablecal import __version__
from cablecal.data.dataset import created_at, sidecar_path
from cablecal.data.targets import write_targets
from cablecal.errors import InputError
from cablecal.identify.covariance import covariance, largest_error_mm
from cablecal.identify.design import (
    CRITERIA,
    candidates,
    chunk_rows_for,
    greedy_pick,
    standard_errors,
)
from cablecal.identify.params import parse_fix
from cablecal.identify.workflow import FRAMES, load_nominal
from cablecal.progress import ProgressFn
from cablecal.sim.simulate import check_rot_spread

__all__ = ["plan_poses"]

MAX_CANDIDATES = 200_000
"""The largest pool (candidates x samples) a plan evaluates."""


def _check(samples: int, candidates_per_row: int, criterion: str, frame: str, out: Path) -> None:
    if samples < 1:
        raise InputError(f"must be >= 1, got {samples}", param="samples")
    if candidates_per_row < 1:
        raise InputError(f"must be >= 1, got {candidates_per_row}", param="candidates")
    if samples * candidates_per_row > MAX_CANDIDATES:
        raise InputError(
            f"{samples} x {candidates_per_row} candidates exceed {MAX_CANDIDATES:,}",
            param="candidates",
        )
    if criterion not in CRITERIA:
        raise InputError(
            f"unknown criterion {criterion!r}; use one of {CRITERIA}", param="criterion"
        )
    if frame not in FRAMES:
        raise InputError(f"unknown frame {frame!r}; use one of {FRAMES}", param="frame")
    if out.suffix.lower() != ".csv":
        raise InputError(f"must be a .csv file, got {out}", param="out")
    if out.is_dir():
        raise InputError(f"{out} is a folder", param="out")
    if not out.parent.is_dir():
        raise InputError(f"{out.parent} is not a folder", param="out")


def _expected(pool: Any, index: np.ndarray) -> dict[str, Any]:
    """The standard errors under each row's own noise and identify's default (Huber) loss,
    with the largest anchor error's distribution where the anchors are free."""
    cov = covariance(pool, index, noise="per_row", loss="huber")
    out = standard_errors(pool, index, cov)
    sel = np.flatnonzero(np.asarray(pool.groups) == "anchor_m")
    if len(sel):
        out["anchor_m"] |= largest_error_mm(cov[np.ix_(sel, sel)])
    return out


def plan_poses(
    config: str | Path,
    *,
    samples: int,
    out: str | Path,
    candidates_per_row: int = 10,
    rot_spread_mrad: float = 0.0,
    payload_kg: float | None = None,
    seed: int = 0,
    criterion: str = "d",
    frame: str = "fit",
    fix: tuple[str, ...] = (),
    progress: ProgressFn | None = None,
) -> dict[str, Any]:
    """Plan ``samples`` measurement poses for identifying the robot ``config``; write them.

    Args:
      config: the nominal robot (TOML or built-in name).
      samples: rows to plan (N).
      out: the targets CSV (its sidecar ``<out>.json`` beside it).
      candidates_per_row: the pool is ``candidates_per_row x samples`` poses (K x N).
      rot_spread_mrad: orientations uniform in a ball of this radius (mrad) about the
        platform's (a robot that commands its orientation; 0: the platform's own).
      payload_kg: the payload the rows are measured with (default: the config's first).
      seed: the pool's seed (simulate's sampler); the uniform rows compared are
        ``simulate --samples N --seed SEED``'s.
      criterion: ``d``, ``a-anchors`` or ``worst-anchor`` (:mod:`cablecal.identify.criteria`).
      frame: identify's ``--frame`` (``fit``: the tracker frame fitted too; ``none``).
      fix: identify's ``--fix``: the groups it will hold (planned for the rest).
      progress: ``progress(done, total, info)``.

    Returns:
      The sidecar's content plus ``out``: options, pool size and reachable candidates, and
      ``predicted`` (``plan`` and ``uniform``: :func:`cablecal.identify.design.standard_errors`,
      every row at the pool's one noise level: what identify's parameter table reports) and
      ``expected`` (the same under each row's own noise and identify's Huber loss at its
      fitted level, :func:`cablecal.identify.covariance.covariance`, with the largest anchor
      error's median, 90th percentile and odds within 0.5 mm).

    Raises:
      InputError: a bad option (named), more rows than reachable candidates.
    """
    out_path = Path(out)
    _check(samples, candidates_per_row, criterion, frame, out_path)
    held = parse_fix(fix)
    robot = load_nominal(config)
    check_rot_spread(robot, rot_spread_mrad)
    kg = float(robot.payloads_kg[0] if payload_kg is None else payload_kg)
    if not (np.isfinite(kg) and kg > 0):
        raise InputError(f"must be > 0 kg, got {kg:g}", param="payload_kg")
    n_pool = samples * candidates_per_row
    common = {
        "payload_kg": kg,
        "rot_spread_mrad": rot_spread_mrad,
        "seed": seed,
        "frame": frame,
        "fix": held,
        "chunk_rows": chunk_rows_for(samples),  # the program identify runs on N rows
    }
    pool = candidates(robot, n_pool, progress=progress, **common)
    chosen, logdet = greedy_pick(pool, samples, criterion=criterion, progress=progress)
    plan_se = standard_errors(pool, chosen)
    uniform = candidates(robot, samples, **common)  # simulate --samples N --seed S's rows
    uniform_idx = np.flatnonzero(uniform.reachable)
    uniform_se = standard_errors(uniform, uniform_idx)
    expected = {"plan": _expected(pool, chosen), "uniform": _expected(uniform, uniform_idx)}
    target = pool.target_m[chosen]
    rot = None if pool.rot_rad is None else pool.rot_rad[chosen]
    meta = {
        "kind": "targets",
        "cablecal_version": __version__,
        "created_at": created_at(),
        "planner": "cablecal plan",
        "config": str(config),
        "robot_config_hash": robot.config_hash,
        "criterion": criterion,
        "samples": samples,
        "candidates": candidates_per_row,
        "pool": n_pool,
        "reachable": int(pool.reachable.sum()),
        "payload_kg": kg,
        "rot_spread_mrad": float(rot_spread_mrad),
        "seed": seed,
        "frame": frame,
        "fix": list(held),
        "orientation_measured": pool.orientation,
        "sigma_m": pool.sigma_m,
        "free_parameters": len(pool.names),
        "logdet_gain": float(logdet[-1] - logdet[0]),
        "pool_index": chosen.tolist(),
        "predicted": {"plan": plan_se, "uniform": uniform_se},
        "expected": expected,
    }
    written = write_targets(out_path, target, rot, meta)
    return {**meta, "out": str(written), "sidecar": str(sidecar_path(written))}
