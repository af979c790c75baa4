"""Target samplers over the workspace box: grid, uniform, Sobol and Halton; commanded
orientations spread around the platform's own.

All samplers are deterministic functions of their seed and return (N, 3) float64 points in the
robot frame (m) inside ``[lo, hi]``. :func:`sample_orientations` draws rotation vectors
(rad) uniform in a ball of rotations about the platform's commanded orientation.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from cablecal.data.dataset import as_stored
from cablecal.data.orientation import matrix_to_rotvec, rotvec_to_matrix
from cablecal.errors import InputError

__all__ = [
    "SAMPLERS",
    "default_grid_shape",
    "grid_points",
    "sample_targets",
    "sample_orientations",
    "GivenTargets",
    "check_given_targets",
]

SAMPLERS = ("grid", "uniform", "sobol", "halton")


def default_grid_shape(lo_m: np.ndarray, hi_m: np.ndarray, samples: int) -> tuple[int, ...]:
    """A grid shape with about ``samples`` points, spaced about equally on every axis.

    Each axis gets ``max(2, round(s * extent))`` points with ``s = (samples / volume)^(1/3)``,
    so the product is close to (not always equal to) ``samples``.

    Args:
      lo_m: (3,) lower workspace corner (m).
      hi_m: (3,) upper workspace corner (m).
      samples: wanted number of points (>= 1).

    Returns:
      (nx, ny, nz).

    Example:
      >>> default_grid_shape(np.zeros(3), np.array([7.0, 3.0, 1.2]), 2000)
      (29, 12, 5)
    """
    ext = np.asarray(hi_m, float) - np.asarray(lo_m, float)
    s = (samples / float(np.prod(ext))) ** (1.0 / 3.0)
    return tuple(max(2, int(round(s * e))) for e in ext)


def grid_points(lo_m: np.ndarray, hi_m: np.ndarray, shape: tuple[int, ...]) -> np.ndarray:
    """(prod(shape), 3) points of a regular grid including the box corners (x slowest)."""
    axes = [
        np.linspace(lo, hi, n) if n > 1 else np.array([(lo + hi) / 2.0])
        for lo, hi, n in zip(lo_m, hi_m, shape, strict=True)
    ]
    mesh = np.meshgrid(*axes, indexing="ij")
    return np.stack([m.reshape(-1) for m in mesh], axis=-1)


def sample_targets(
    lo_m: np.ndarray,
    hi_m: np.ndarray,
    samples: int,
    sampling: str,
    *,
    seed: int = 0,
    grid: tuple[int, ...] | None = None,
) -> np.ndarray:
    """Targets in the workspace box.

    Args:
      lo_m: (3,) lower corner (m).
      hi_m: (3,) upper corner (m).
      samples: number of points (ignored by ``grid`` when ``grid`` is given).
      sampling: one of :data:`SAMPLERS`.
      seed: random seed (uniform; scrambling of Sobol/Halton).
      grid: (nx, ny, nz) for ``sampling="grid"``; default :func:`default_grid_shape`.

    Returns:
      (N, 3) targets (m); N = samples, or prod(grid) for the grid sampler.

    Raises:
      InputError: unknown sampler, samples < 1, or a bad grid shape.
    """
    lo = np.asarray(lo_m, dtype=np.float64)
    hi = np.asarray(hi_m, dtype=np.float64)
    if sampling not in SAMPLERS:
        raise InputError(f"unknown sampler {sampling!r}; use one of {SAMPLERS}", param="sampling")
    if sampling == "grid":
        shape = default_grid_shape(lo, hi, samples) if grid is None else tuple(grid)
        if len(shape) != 3 or any(int(n) != n or n < 1 for n in shape):
            raise InputError(f"expected 3 whole numbers >= 1, got {shape}", param="grid")
        return grid_points(lo, hi, tuple(int(n) for n in shape))
    if samples < 1:
        raise InputError(f"must be >= 1, got {samples}", param="samples")
    if sampling == "uniform":
        unit = np.random.default_rng(seed).random((samples, 3))
    elif sampling == "sobol":
        from scipy.stats import qmc  # imported here: scipy.stats is slow to import

        eng = qmc.Sobol(d=3, scramble=True, seed=seed)
        m = math.ceil(math.log2(samples)) if samples > 1 else 0
        unit = eng.random_base2(m)[:samples]
    else:
        from scipy.stats import qmc

        unit = qmc.Halton(d=3, scramble=True, seed=seed).random(samples)
    return lo + unit * (hi - lo)


ORIENTATION_STREAM = 1
"""The orientations' random stream: ``default_rng([seed, ORIENTATION_STREAM])`` (the uniform
sampler's targets use ``default_rng(seed)``, unchanged beside it)."""


def sample_orientations(
    own_rotvec_rad: np.ndarray, samples: int, spread_mrad: float, *, seed: int = 0
) -> np.ndarray:
    """(N, 3) commanded orientations ``exp(d) R_own`` (rotation vectors, rad, robot frame)
    with ``d`` uniform in the ball ``|d| <= spread_mrad`` (a uniform direction, the angle
    ``spread * u^(1/3)``): a deterministic function of ``seed``.

    Args:
      own_rotvec_rad: (3,) the platform's own commanded orientation.
      samples: number of orientations.  spread_mrad: the ball's radius (mrad, >= 0; 0 gives
        ``own`` for every row).  seed: random seed.

    Returns:
      The rotation vectors rounded to the 10 significant digits a dataset's CSV stores, so
      the lengths commanded at them are the lengths of the orientations read back.

    Example:
      >>> w = sample_orientations(np.zeros(3), 1000, 100.0, seed=0)
      >>> bool(np.linalg.norm(w, axis=1).max() <= 0.1)
      True
    """
    own = np.asarray(own_rotvec_rad, np.float64).reshape(3)
    rng = np.random.default_rng([seed, ORIENTATION_STREAM])
    direction = rng.standard_normal((samples, 3))
    direction /= np.maximum(np.linalg.norm(direction, axis=1, keepdims=True), 1e-300)
    angle = 1e-3 * float(spread_mrad) * np.cbrt(rng.random(samples))
    d = direction * angle[:, None]
    w = matrix_to_rotvec(rotvec_to_matrix(d) @ rotvec_to_matrix(own)[None])
    return as_stored(w)


@dataclasses.dataclass(frozen=True)
class GivenTargets:
    """Targets to command instead of a sampler's (a targets file,
    :func:`cablecal.data.targets.read_targets`): ``target_m`` (N, 3) m, ``rot_rad`` (N, 3)
    commanded orientations (rad) or None, the file's ``source`` and ``sha256``."""

    target_m: np.ndarray
    rot_rad: np.ndarray | None = None
    source: str = ""
    sha256: str = ""

    def meta(self) -> dict[str, str]:
        """The sidecar's record of the file."""
        return {"targets_file": self.source, "targets_sha256": self.sha256}


TARGETS_TOLERANCE_M = 1e-3
"""Given targets may lie this far outside the workspace box (as identify's rows)."""


def check_given_targets(robot, given: GivenTargets) -> tuple[np.ndarray, np.ndarray | None]:
    """``(target_m, rot_rad)`` of ``given`` (float64) once checked against ``robot``.

    Raises:
      InputError: naming ``targets``: a target outside the workspace box (the row named), or
        orientations for a robot that does not command its orientation.
    """
    from cablecal.sim.robot import commands_orientation  # imports jax: only when used

    t = np.asarray(given.target_m, np.float64).reshape(-1, 3)
    lo = np.asarray(robot.workspace_lo_m) - TARGETS_TOLERANCE_M
    hi = np.asarray(robot.workspace_hi_m) + TARGETS_TOLERANCE_M
    outside = ~np.all((t >= lo) & (t <= hi), axis=1)
    if outside.any():
        i = int(np.argmax(outside))
        raise InputError(
            f"{given.source}: row {i + 1}: target {np.round(t[i], 4).tolist()} m leaves the "
            f"workspace {np.asarray(robot.workspace_lo_m).tolist()}.."
            f"{np.asarray(robot.workspace_hi_m).tolist()} ({int(outside.sum())} rows outside)",
            param="targets",
        )
    rot = None if given.rot_rad is None else np.asarray(given.rot_rad, np.float64).reshape(-1, 3)
    if rot is not None and not commands_orientation(robot):
        raise InputError(
            f"{given.source} has target_rx,_ry,_rz but robot {robot.name!r} does not command "
            "its orientation (a point mass, or a platform on fewer than 6 cables)",
            param="targets",
        )
    return t, rot
