"""What an identification reports: the parameter table, what the data cannot separate, the
identified robot config as TOML.

Standard errors come from the posterior covariance ``A^-1`` (``A = J^T W J / sigma^2 + priors``,
:mod:`cablecal.identify.solve`). Warnings flag (1) pairs of parameters whose estimates are
correlated beyond 0.95, (2) parameters set mostly by their prior (posterior variance above half
the prior's: the data barely inform them) and (3) directions of the data-only Jacobian whose
singular value is below 1e-4 of the largest (combinations the data cannot determine at all,
e.g. moving every anchor and the tracker frame together), with the parameters that make them up.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from cablecal.identify.params import Layout

__all__ = ["parameter_table", "diagnostics", "robot_toml"]


def _estimate(group: str, nominal: float, dev: float) -> float:
    if group == "ea_rel":
        return nominal * math.exp(dev)
    if group in ("pulley_radius_m", "weight_n_per_m"):
        return max(nominal + dev, 0.0)
    return nominal + dev


def parameter_table(
    layout: Layout, nominal: np.ndarray, full: np.ndarray, se_dev: np.ndarray
) -> list[dict[str, Any]]:
    """One row per scalar: name, group, unit, nominal, estimate, se, prior_sigma, free.

    EA is reported in N (``ea_n``; its se from the log-ratio's); the frame entries are the full
    tracker -> robot transform's rotation vector (rad) and translation (m), nominal 0.

    Args:
      layout: the parameter layout.
      nominal: (P,) nominal value of each scalar in reporting units (EA in N).
      full: (P,) deviations at the optimum.
      se_dev: (P,) standard errors of the deviations (0 for fixed entries).
    """
    rows = []
    for i, (name, group) in enumerate(zip(layout.names, layout.groups, strict=True)):
        est = _estimate(group, float(nominal[i]), float(full[i]))
        se = float(se_dev[i]) * (est if group == "ea_rel" else 1.0)
        unit = {"ea_rel": "N", "frame": "rad" if name[-2] == "r" else "m"}.get(group)
        if group == "station_frame":  # rotation vector, translation, scale (nominal 1)
            unit = "1" if name.endswith(".s") else ("rad" if name[-2] == "r" else "m")
        rows.append(
            {
                "name": "ea_n" if group == "ea_rel" else name,
                "group": group,
                "unit": unit or layout_unit(group),
                "nominal": float(nominal[i]),
                "estimate": est,
                "se": se,
                "prior_sigma": float(layout.prior[i]) if layout.free[i] else 0.0,
                "free": bool(layout.free[i]),
            }
        )
    return rows


def layout_unit(group: str) -> str:
    """Unit of a group's entries in the parameter table."""
    return {"winch_scale": "1", "winch_curve": "1/m", "weight_n_per_m": "N/m"}.get(group, "m")


def diagnostics(layout: Layout, normal: np.ndarray, data_jacobian: np.ndarray) -> list[str]:
    """Warnings about parameters the data cannot separate (see the module docstring).

    Args:
      layout: the layout (its free entries are the columns below).
      normal: (P, P) posterior precision of the free scaled unknowns.
      data_jacobian: (M, P) data-only Jacobian of the free scaled unknowns.
    """
    names = [n for n, f in zip(layout.names, layout.free, strict=True) if f]
    prior = layout.prior[layout.free]
    cov = np.linalg.inv(normal)
    sd = np.sqrt(np.maximum(np.diag(cov), 1e-300))
    corr = cov / np.outer(sd, sd)
    out: list[str] = []
    pairs = [
        (abs(corr[i, j]), i, j)
        for i in range(len(names))
        for j in range(i + 1, len(names))
        if abs(corr[i, j]) > 0.95
    ]
    pairs.sort(reverse=True)
    for _, i, j in pairs[:8]:
        out.append(f"{names[i]} and {names[j]} are correlated ({corr[i, j]:+.3f})")
    if len(pairs) > 8:
        out.append(f"... and {len(pairs) - 8} more correlated pairs (|r| > 0.95)")
    by_prior = [names[i] for i in range(len(names)) if np.isfinite(prior[i]) and cov[i, i] > 0.5]
    if by_prior:
        shown = ", ".join(by_prior[:12]) + (" ..." if len(by_prior) > 12 else "")
        out.append(f"set mostly by their priors (the data barely inform them): {shown}")
    if data_jacobian.size:
        col = np.linalg.norm(data_jacobian, axis=0)
        jn = data_jacobian / np.where(col > 0, col, 1.0)
        _, s, vt = np.linalg.svd(jn, full_matrices=False)
        weak = np.flatnonzero(s < 1e-4 * s[0])
        for k in weak[:4]:
            v = vt[k]
            top = np.argsort(-np.abs(v))[:4]
            combo = " ".join(f"{v[t]:+.2f}*{names[t]}" for t in top if abs(v[t]) > 0.1)
            out.append(
                f"the data cannot determine {combo} (singular value {s[k] / s[0]:.1e} of the "
                "largest); its priors decide"
            )
    return out


def _fmt(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, int | float):
        return repr(float(v)) if isinstance(v, float) else str(v)
    if isinstance(v, list | tuple):
        return "[" + ", ".join(_fmt(x) for x in v) + "]"
    raise TypeError(type(v).__name__)


def robot_toml(config: dict[str, Any], header: list[str]) -> str:
    """TOML text of a canonical robot config (``Robot.config`` form) with comment lines on top.

    Args:
      config: section -> key -> value (plus ``name``); ``None`` values are left out.
      header: comment lines (without ``#``).
    """
    lines = [f"# {h}".rstrip() for h in header]
    lines.append(f"name = {_fmt(config.get('name', 'robot'))}")
    for section, table in config.items():
        if section == "name" or not isinstance(table, dict):
            continue
        lines.append("")
        lines.append(f"[{section}]")
        for key, value in table.items():
            if value is not None:
                lines.append(f"{key} = {_fmt(value)}")
    return "\n".join(lines) + "\n"
