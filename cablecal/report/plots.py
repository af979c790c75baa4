"""The report's figures: matplotlib (Agg) drawn into PNG data URIs that the page embeds inline.

Every function takes arrays in metres, draws one figure and returns ``data:image/png;base64,...``
(no file, no network: the page opens offline); :func:`coverage_plot` returns the figure itself,
so what it drew can be read back (:func:`png_uri` makes the URI). Errors are shown in mm. Large
inputs are thinned to :data:`MAX_POINTS` points per panel so the page stays small.
"""

from __future__ import annotations

import base64
import io
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

__all__ = [
    "MAX_POINTS",
    "png_uri",
    "file_uri",
    "z_layers",
    "coverage_plot",
    "error_layers_figure",
    "histogram_figure",
    "field_layers_figure",
]

MAX_POINTS = 2000
"""Points drawn per scatter panel at most (a deterministic thinning beyond it)."""
MAX_ARROWS = 400
"""Arrows drawn per error-map panel at most."""

DPI = 80
VIEWS = (("x", "y", 0, 1), ("x", "z", 0, 2), ("y", "z", 1, 2))
"""The three orthogonal views: (horizontal label, vertical label, their axis indices)."""


def _pyplot() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def png_uri(fig: Any) -> str:
    """Render a matplotlib figure as a PNG data URI and close it.

    Args:
      fig: the figure.

    Returns:
      ``data:image/png;base64,...``.
    """
    plt = _pyplot()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=DPI)
    plt.close(fig)
    return "data:image/png;base64," + base64.b64encode(buf.getvalue()).decode("ascii")


def file_uri(path: str | Path) -> str:
    """A PNG file as a data URI.

    Args:
      path: the PNG (e.g. the error field that ``evaluate`` plots).

    Returns:
      ``data:image/png;base64,...``.
    """
    return "data:image/png;base64," + base64.b64encode(Path(path).read_bytes()).decode("ascii")


def _thin(n: int, most: int = MAX_POINTS) -> np.ndarray:
    """Indices of at most ``most`` of ``n`` rows, evenly spread."""
    if n <= most:
        return np.arange(n)
    return np.linspace(0, n - 1, most).astype(int)


def z_layers(z_m: np.ndarray, count: int = 3) -> list[tuple[float, float]]:
    """Split a z range into ``count`` equal slabs (m), lowest first.

    Args:
      z_m: (N,) heights (m).
      count: number of layers (fewer when the heights span no range).

    Returns:
      ``[(z_lo, z_hi), ...]``; the last slab includes its top.
    """
    lo, hi = float(np.min(z_m)), float(np.max(z_m))
    if hi - lo < 1e-9:
        return [(lo, hi)]
    edges = np.linspace(lo, hi, count + 1)
    return [(float(a), float(b)) for a, b in zip(edges[:-1], edges[1:], strict=True)]


def _in_layer(z_m: np.ndarray, layer: tuple[float, float], last: bool) -> np.ndarray:
    a, b = layer
    return (z_m >= a) & ((z_m <= b) if last else (z_m < b))


def _box_outline(ax: Any, lo_m: Sequence[float], hi_m: Sequence[float], i: int, j: int) -> None:
    xs = [lo_m[i], hi_m[i], hi_m[i], lo_m[i], lo_m[i]]
    ys = [lo_m[j], lo_m[j], hi_m[j], hi_m[j], lo_m[j]]
    ax.plot(xs, ys, color="0.4", lw=1, ls="--")


def coverage_plot(
    sets: list[tuple[str, np.ndarray, str, int]],
    box_m: tuple[Sequence[float], Sequence[float]] | None,
) -> Any:
    """Point sets in three orthogonal views (top, front, side), as a matplotlib figure.

    Args:
      sets: ``(label, (N, 3) positions in m, kind, colour index)`` per set; kind "target"
        draws dots, "measured" crosses (a file's sets share its colour).
      box_m: ``(lo, hi)`` workspace corners (m) drawn as a dashed outline, or None.

    Returns:
      The figure (one scatter collection per set and view, in the order given).
    """
    plt = _pyplot()
    fig, axes = plt.subplots(1, 3, figsize=(15, 4.2))
    fig.subplots_adjust(left=0.05, right=0.99, bottom=0.13, top=0.92, wspace=0.25)
    for ax, (hl, vl, i, j) in zip(axes, VIEWS, strict=True):
        for label, pts, kind, colour in sets:
            k = _thin(len(pts))
            marker, size = ("x", 10) if kind == "measured" else ("o", 4)
            ax.scatter(
                pts[k, i],
                pts[k, j],
                s=size,
                alpha=0.6,
                marker=marker,
                color=f"C{colour % 10}",
                label=label,
            )
        if box_m is not None:
            _box_outline(ax, box_m[0], box_m[1], i, j)
        ax.set_xlabel(f"{hl} (m)")
        ax.set_ylabel(f"{vl} (m)")
        ax.set_title(f"{hl}-{vl} view")
        ax.set_aspect("equal", adjustable="datalim")
    axes[0].legend(loc="upper right", fontsize=8, markerscale=3)
    return fig


def error_layers_figure(
    position_m: np.ndarray, residual_m: dict[str, np.ndarray], layers: int = 3
) -> str:
    """Error maps per z layer: colour = Euclidean error (mm), arrows = its horizontal part.

    Each column is one method (e.g. raw before, model after) with its own colour scale; each
    row one z slab, lowest at the bottom.

    Args:
      position_m: (N, 3) positions of the rows (m).
      residual_m: method -> (N, 3) residuals (m).
      layers: number of z slabs.

    Returns:
      PNG data URI.
    """
    plt = _pyplot()
    slabs = z_layers(position_m[:, 2], layers)
    names = list(residual_m)
    fig, axes = plt.subplots(
        len(slabs), len(names), figsize=(6.5 * len(names), 2.7 * len(slabs)), squeeze=False
    )
    fig.subplots_adjust(left=0.06, right=0.98, bottom=0.08, top=0.94, hspace=0.45, wspace=0.18)
    for c, name in enumerate(names):
        r = residual_m[name]
        mag = np.linalg.norm(r, axis=1) * 1e3
        vmax = max(float(np.percentile(mag, 99)), 1e-6)
        for row, slab in enumerate(slabs):
            ax = axes[len(slabs) - 1 - row, c]
            sel = np.flatnonzero(_in_layer(position_m[:, 2], slab, row == len(slabs) - 1))
            sel = sel[_thin(len(sel))]
            p = position_m[sel]
            sc = ax.scatter(p[:, 0], p[:, 1], c=mag[sel], s=9, cmap="viridis", vmin=0, vmax=vmax)
            arrows = sel[_thin(len(sel), MAX_ARROWS)]
            if len(arrows) and np.any(r[arrows, :2] != 0):
                q = position_m[arrows]
                ax.quiver(
                    q[:, 0],
                    q[:, 1],
                    r[arrows, 0],
                    r[arrows, 1],
                    angles="xy",
                    color="k",
                    alpha=0.45,
                    width=0.002,
                )
            mean = f"mean {mag[sel].mean():.3f} mm" if len(sel) else "no rows"
            ax.set_title(f"{name}, z {slab[0]:.2f}-{slab[1]:.2f} m: {mean}", fontsize=9)
            ax.set_aspect("equal", adjustable="datalim")
            ax.set_xlabel("x (m)", fontsize=8)
            ax.set_ylabel("y (m)", fontsize=8)
            fig.colorbar(sc, ax=ax, label="|error| (mm)", pad=0.01)
    return png_uri(fig)


def histogram_figure(residual_m: dict[str, np.ndarray]) -> str:
    """Histogram of the Euclidean residual (mm) of every method, on a logarithmic axis.

    Args:
      residual_m: method -> (N, 3) residuals (m).

    Returns:
      PNG data URI.
    """
    plt = _pyplot()
    mags = {k: np.linalg.norm(v, axis=1) * 1e3 for k, v in residual_m.items()}
    every = np.concatenate(list(mags.values()))
    lo = max(float(np.min(every[every > 0])) if np.any(every > 0) else 1e-3, 1e-4)
    hi = max(float(np.max(every)), lo * 10)
    bins = np.geomspace(lo, hi, 50)
    fig, ax = plt.subplots(figsize=(9, 3.6))
    fig.subplots_adjust(left=0.08, right=0.98, bottom=0.15, top=0.95)
    for name, m in mags.items():
        ax.hist(np.clip(m, lo, hi), bins=bins, histtype="step", lw=1.6, label=name)
    ax.set_xscale("log")
    ax.set_xlabel("|residual| (mm, log scale)")
    ax.set_ylabel("rows")
    ax.legend()
    return png_uri(fig)


def field_layers_figure(
    layers: list[dict[str, Any]],
    *,
    label: str,
    points_m: np.ndarray | None = None,
) -> str:
    """A scalar field (mm) on a grid per z layer, cells beyond the training data hatched.

    Args:
      layers: per layer ``{"z_m", "x_m" (nx,), "y_m" (ny,), "value_mm" (ny, nx),
        "outside" (ny, nx) bool: beyond the training data}``.
      label: colour-bar label.
      points_m: (N, 3) training rows to overlay (those within half a layer of each z), or None.

    Returns:
      PNG data URI.
    """
    plt = _pyplot()
    n = len(layers)
    height = 2.6 * n + 0.4
    fig, axes = plt.subplots(n, 1, figsize=(9, height), squeeze=False)
    fig.subplots_adjust(
        left=0.08, right=0.97, bottom=0.5 / height, top=1 - 0.3 / height, hspace=0.45
    )
    vmax = max(max(float(np.nanmax(lay["value_mm"])) for lay in layers), 1e-9)
    dz = np.diff([lay["z_m"] for lay in layers]).min() / 2 if n > 1 else np.inf
    for row, lay in enumerate(layers):
        ax = axes[n - 1 - row, 0]
        x, y = lay["x_m"], lay["y_m"]
        im = ax.pcolormesh(
            x, y, lay["value_mm"], cmap="magma", vmin=0, vmax=vmax, shading="nearest"
        )
        if np.any(lay["outside"]):  # hatch exactly the cells beyond the training data
            beyond = np.ma.masked_where(~lay["outside"], np.ones(lay["outside"].shape))
            ax.pcolor(
                x,
                y,
                beyond,
                shading="nearest",
                facecolor="none",
                edgecolor="0.35",
                linewidth=0,
                hatch="///",
                alpha=0.7,
            )
        if points_m is not None:
            near = np.abs(points_m[:, 2] - lay["z_m"]) <= dz
            p = points_m[near][_thin(int(near.sum()))]
            ax.scatter(p[:, 0], p[:, 1], s=9, c="c", edgecolors="k", linewidths=0.3)
        ax.set_title(f"z = {lay['z_m']:.2f} m (hatched: beyond the training data)", fontsize=9)
        ax.set_aspect("equal", adjustable="box")
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
        fig.colorbar(im, ax=ax, label=label, pad=0.01)
    return png_uri(fig)
