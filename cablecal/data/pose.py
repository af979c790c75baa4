"""A platform's measured pose from its reflectors: the rigid least-squares fit (Kabsch).

With ``k >= 3`` non-collinear reflector points ``p_j`` (platform frame) measured at ``q_j``
(tracker or robot frame), the pose ``(r, R)`` minimising ``sum_j |r + R p_j - q_j|^2`` is
Kabsch's (Umeyama's without scale): the SVD of the centred cross-covariance, its sign fixed so
that ``det R = +1``. The tool point is then ``r + R t``. NumPy, float64, vectorised over rows.
"""

from __future__ import annotations

import numpy as np

from cablecal.errors import InputError

__all__ = ["MeasuredPose", "rigid_fit", "pose_from_reflectors", "check_reflector_set"]

COLLINEAR_REL = 1e-6
"""A reflector set whose second singular value is below this share of the first is collinear."""


def check_reflector_set(reflectors_m: np.ndarray, *, what: str = "reflectors") -> None:
    """Refuse fewer than 3 reflector points, or points on one line (no orientation about it).

    Raises:
      InputError: naming ``what``.
    """
    p = np.asarray(reflectors_m, dtype=np.float64).reshape(-1, 3)
    if len(p) < 3:
        raise InputError(f"{what}: a pose needs at least 3 reflector points, got {len(p)}")
    sv = np.linalg.svd(p - p.mean(axis=0), compute_uv=False)
    if sv[1] <= COLLINEAR_REL * max(sv[0], 1e-300):
        raise InputError(f"{what}: the reflector points are collinear (no pose about their line)")


class MeasuredPose:
    """Poses fitted to measured reflectors (leading axis = rows).

    Attributes:
      r_m: (N, 3) platform origins (m).
      rotation: (N, 3, 3) orientations.
      rms_m: (N,) RMS distance of the reflectors from the fitted rigid body (m).
    """

    def __init__(self, r_m: np.ndarray, rotation: np.ndarray, rms_m: np.ndarray):
        self.r_m, self.rotation, self.rms_m = r_m, rotation, rms_m


def rigid_fit(reflectors_m: np.ndarray, measured_m: np.ndarray) -> MeasuredPose:
    """The rigid pose that best maps the platform-frame reflectors onto their measurements.

    Args:
      reflectors_m: (k, 3) reflector points, platform frame (m), k >= 3, not collinear.
      measured_m: (N, k, 3) their measured positions per row (m).

    Returns:
      The fitted poses and each row's residual RMS.

    Example:
      >>> p = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0]])
      >>> fit = rigid_fit(p, (p + [0.0, 0.0, 2.0])[None])
      >>> [round(float(v), 9) for v in fit.r_m[0]]
      [0.0, 0.0, 2.0]
    """
    p = np.asarray(reflectors_m, dtype=np.float64)
    q = np.asarray(measured_m, dtype=np.float64)
    check_reflector_set(p)
    if q.ndim != 3 or q.shape[1:] != p.shape:
        raise InputError(f"measured reflectors must have shape (rows, {len(p)}, 3), got {q.shape}")
    pc = p - p.mean(axis=0)
    qm = q.mean(axis=1, keepdims=True)
    h = np.einsum("kj,nki->nji", pc, q - qm)  # (N, 3, 3): sum_k pc_k (q_k - qm)^T
    u, _, vt = np.linalg.svd(h)
    d = np.sign(
        np.linalg.det(np.einsum("nij,njk->nik", vt.transpose(0, 2, 1), u.transpose(0, 2, 1)))
    )
    fix = np.ones((len(q), 3))
    fix[:, 2] = np.where(d == 0, 1.0, d)
    rot = np.einsum("nji,nj,nkj->nik", vt, fix, u)  # V diag(1, 1, d) U^T
    r = qm[:, 0, :] - np.einsum("nij,j->ni", rot, p.mean(axis=0))
    fitted = r[:, None, :] + np.einsum("nij,kj->nki", rot, p)
    rms = np.sqrt(np.mean(np.sum((fitted - q) ** 2, axis=-1), axis=1))
    return MeasuredPose(r, rot, rms)


def pose_from_reflectors(
    reflectors_m: np.ndarray, measured_m: np.ndarray, tool_m: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The tool point's measured position and the platform's orientation per row.

    Args:
      reflectors_m: (k, 3) reflector points, platform frame (m).
      measured_m: (N, k, 3) measured reflector positions (m).
      tool_m: (3,) the tool point, platform frame (m).

    Returns:
      ``(tool_point_m, rotation, rms_m)``: (N, 3), (N, 3, 3), (N,).
    """
    fit = rigid_fit(reflectors_m, measured_m)
    tool = fit.r_m + np.einsum("nij,j->ni", fit.rotation, np.asarray(tool_m, dtype=np.float64))
    return tool, fit.rotation, fit.rms_m
