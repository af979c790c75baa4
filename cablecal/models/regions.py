"""Regions of the workspace split by parallel vertical planes, each with its own tracker frame.

``cablecal identify --regions`` finds where the measured error field steps (a second tracker
station, a re-registered reflector) and fits one station frame per side
(:mod:`cablecal.identify.regions`). The split travels in the identified physics: a point ``p``
(m, the data's frame, as ``error_m`` is asked) lies in region ``k`` where
``offsets_m[k-1] < normal . p <= offsets_m[k]``, and its frame is the station frame named
``labels[k]``. Rows without a station label take their region's frame, so ``evaluate``,
``fit --physics`` and ``export`` read each side in its own frame.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np

__all__ = [
    "Regions",
    "region_labels",
    "straddling_cells",
    "straddling_points",
    "in_straddling_cell",
]


def region_labels(count: int) -> tuple[str, ...]:
    """The station labels of ``count`` regions: ``region1`` ... (by increasing projection)."""
    return tuple(f"region{k + 1}" for k in range(count))


@dataclasses.dataclass(frozen=True)
class Regions:
    """A split of space by parallel planes ``normal . p = offset`` (m).

    Attributes:
      normal: (3,) unit normal of the planes (vertical planes: z component 0).
      offsets_m: the planes' increasing offsets along ``normal`` (m); ``len + 1`` regions.
      labels: one station label per region, in order of increasing ``normal . p``.
    """

    normal: tuple[float, float, float]
    offsets_m: tuple[float, ...]
    labels: tuple[str, ...]

    @classmethod
    def vertical(cls, angle_rad: float, offsets_m: Any) -> Regions:
        """Vertical planes of normal ``(cos a, sin a, 0)`` at ``offsets_m`` (m)."""
        off = tuple(sorted(float(v) for v in np.atleast_1d(offsets_m)))
        n = (math.cos(angle_rad), math.sin(angle_rad), 0.0)
        return cls(n, off, region_labels(len(off) + 1))

    @property
    def angle_deg(self) -> float:
        """The normal's heading in the xy plane (degrees)."""
        return math.degrees(math.atan2(self.normal[1], self.normal[0]))

    def index_of(self, position_m: np.ndarray) -> np.ndarray:
        """(N,) each point's region index (0 ... len(offsets_m)); ``position_m`` (N, 3) m."""
        s = np.asarray(position_m, np.float64).reshape(-1, 3) @ np.asarray(self.normal)
        return np.searchsorted(np.asarray(self.offsets_m), s, side="left")

    def label_of(self, position_m: np.ndarray) -> np.ndarray:
        """(N,) each point's region label (the station whose frame it is read in)."""
        return np.asarray(self.labels)[self.index_of(position_m)]

    def equation(self) -> str:
        """The planes as text, e.g. ``0.9119 x + 0.4104 y = 0.0912 m``."""
        a, b, c = self.normal
        lhs = f"{a:.4f} x {'+' if b >= 0 else '-'} {abs(b):.4f} y"
        if abs(c) > 0:
            lhs += f" {'+' if c >= 0 else '-'} {abs(c):.4f} z"
        return "; ".join(f"{lhs} = {d:.4f} m" for d in self.offsets_m)

    def to_dict(self) -> dict[str, Any]:
        """JSON-able form (the sidecar's ``physics.regions``)."""
        return {
            "normal": list(self.normal),
            "offsets_m": list(self.offsets_m),
            "labels": list(self.labels),
            "angle_deg": self.angle_deg,
            "equation": self.equation(),
            "frame": "data (the frame the rows' measured points are in)",
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any] | None) -> Regions | None:
        """Inverse of :meth:`to_dict` (None stays None)."""
        if d is None:
            return None
        n = tuple(float(v) for v in d["normal"])
        return cls((n[0], n[1], n[2]), tuple(float(v) for v in d["offsets_m"]), tuple(d["labels"]))


def straddling_cells(
    regions: Regions, lo_m: np.ndarray, hi_m: np.ndarray, shape: tuple[int, int, int]
) -> np.ndarray:
    """(nz-1, ny-1, nx-1) True for the cells of a regular grid (``shape`` points per axis from
    ``lo_m`` to ``hi_m``, m) whose corners lie in different regions: interpolating there blends
    two regions' corrections."""
    nx, ny, nz = (int(v) for v in shape)
    axes = [np.linspace(lo_m[i], hi_m[i], n) for i, n in enumerate((nx, ny, nz))]
    zz, yy, xx = np.meshgrid(axes[2], axes[1], axes[0], indexing="ij")
    pts = np.stack([xx.ravel(), yy.ravel(), zz.ravel()], axis=1)
    idx = regions.index_of(pts).reshape(nz, ny, nx)
    corners = np.stack(
        [
            idx[a : nz - 1 + a, b : ny - 1 + b, c : nx - 1 + c]
            for a in (0, 1)
            for b in (0, 1)
            for c in (0, 1)
        ]
    )
    return corners.min(axis=0) != corners.max(axis=0)


def straddling_points(
    regions: Regions, lo_m: np.ndarray, hi_m: np.ndarray, shape: tuple[int, int, int]
) -> tuple[np.ndarray, int]:
    """Grid points (x fastest, as :func:`cablecal.deploy.table.grid_targets`) that are a corner
    of a straddling cell (:func:`straddling_cells`), and the number of such cells.

    Returns:
      ``((N,) bool per grid point, cells)``.
    """
    cell = straddling_cells(regions, lo_m, hi_m, shape)
    nz, ny, nx = (v + 1 for v in cell.shape)
    point = np.zeros((nz, ny, nx), bool)
    for a in (0, 1):
        for b in (0, 1):
            for c in (0, 1):
                point[a : nz - 1 + a, b : ny - 1 + b, c : nx - 1 + c] |= cell
    return point.ravel(), int(cell.sum())


def in_straddling_cell(
    regions: Regions, lo_m: np.ndarray, hi_m: np.ndarray, shape: tuple[int, int, int], p: Any
) -> np.ndarray:
    """(M,) True for points ``p`` (M, 3) (m) inside a straddling cell of the grid."""
    cell = straddling_cells(regions, lo_m, hi_m, shape)
    lo, hi = np.asarray(lo_m, np.float64), np.asarray(hi_m, np.float64)
    n = np.array(shape) - 1
    ijk = np.clip(np.floor((np.asarray(p) - lo) / (hi - lo) * n).astype(int), 0, n - 1)
    return cell[ijk[:, 2], ijk[:, 1], ijk[:, 0]]
