"""``cablecal evaluate``: raw, linear-baseline and model errors of a model on a dataset.

For every row (target t = the command that was sent, measured m = where the robot landed) the
compensator predicts the command that would reach m: ``m + e(m)``. Its residual is
``t - (m + e(m))`` — how far the predicted command is from the one that really reached m. Raw
is ``t - m`` (no compensation), linear uses the model directory's affine baseline. All in m,
reported in mm (see :mod:`cablecal.metrics`). A payload-aware model is evaluated at the payload
the file gives (``payload_kg`` column or sidecar) or the one passed, and says how far outside its
trained payloads that lies.
"""

from __future__ import annotations

import dataclasses
import io
from pathlib import Path
from typing import Any

import numpy as np

from cablecal.atomic import atomic_write_bytes
from cablecal.data.dataset import Dataset, read_dataset
from cablecal.data.payloads import payload_of
from cablecal.data.posed import rot_kwargs
from cablecal.deploy.export import extrapolated
from cablecal.errors import InputError
from cablecal.identify.platform import posed_error_m
from cablecal.identify.rows import posed_orientations
from cablecal.learn.payload import distinct_payloads, payload_check
from cablecal.metrics import error_metrics, rotation_metrics
from cablecal.models.modeldir import load_compensator
from cablecal.models.orientation import has_orientation, orientation_errors_rad, residual_rad
from cablecal.models.prior import load_prior

__all__ = [
    "check_compatible",
    "evaluate_model",
    "orientation_figures",
    "evaluate_robot",
    "residuals",
    "plot_error_field",
]


def check_compatible(model_meta: dict[str, Any], data: Dataset) -> list[str]:
    """Refuse data whose units or frame differ from the model's; warn on other mismatches.

    Only keys that both sides declare are compared (plain CSVs without a sidecar pass).

    Args:
      model_meta: the model's ``model.json``.
      data: the dataset (its ``meta`` is the sidecar).

    Returns:
      Warnings (robot config hash differs, payload differs).

    Raises:
      InputError: units or frame differ.
    """
    warnings: list[str] = []
    for key in ("units", "frame"):
        a, b = model_meta.get(key), data.meta.get(key)
        if a is not None and b is not None and a != b:
            raise InputError(
                f"{data.source}: {key} {b!r} do not match the model's {key} {a!r}; "
                "import/convert the data into the model's frame first"
            )
    a, b = model_meta.get("robot_config_hash"), data.meta.get("robot_config_hash")
    if a and b and a != b:
        warnings.append("the data's robot config differs from the model's training config")
    a, b = model_meta.get("payload_kg"), data.meta.get("payload_kg")
    if a is not None and b is not None and not np.isclose(float(a), float(b)):
        warnings.append(f"data payload {b} kg differs from the model's training payload {a} kg")
    return warnings


def residuals(comp: Any, data: Dataset, payload_kg: Any = None) -> dict[str, np.ndarray]:
    """(N, 3) residuals (m) of raw, linear and model compensation on ``data`` (at
    ``payload_kg``: one or (N,) per row, for a payload-aware model; at each row's commanded
    orientation for a model that reads it), and ``physics`` (the physics prior alone) for a
    model that stands on one.

    Raises:
      InputError: a model of positions only on rows at orientations of their own.
    """
    m, err = data.measured_m, data.error_m
    kw = {} if payload_kg is None else {"payload_kg": payload_kg}
    kw.update(rot_kwargs(comp, data, "the model"))
    res = {
        "raw": err,
        "linear": err - np.asarray(comp.linear_error_m(m, **kw)),
    }
    if getattr(comp, "prior", None) is not None:  # the physics prior: each row's station frame
        st = {} if data.station is None else {"station": data.station}
        res["model"] = err - np.asarray(comp.error_m(m, **kw, **st))
        res["physics"] = err - np.asarray(comp.prior_error_m(m, **kw, **st))
    else:
        res["model"] = err - np.asarray(comp.error_m(m, **kw))
    return res


def evaluate_model(
    model_dir: str | Path,
    data_path: str | Path,
    *,
    plot: str | Path | None = None,
    payload_kg: float | None = None,
) -> dict[str, Any]:
    """Evaluate a model directory (or, physics only, a robot config) on a dataset.

    Args:
      model_dir: directory written by ``cablecal fit``; a robot config file goes to
        :func:`evaluate_robot`.
      data_path: dataset CSV.
      plot: optional PNG path for the before/after error field.
      payload_kg: the payload of the rows when the file gives none (a payload-aware model
        needs one; a file's own payload that differs is refused).

    Returns:
      ``{"n", "raw", "linear", "model", ...}``; each of raw/linear/model holds the metrics of
      :func:`cablecal.metrics.error_metrics`. ``model`` also has ``spread_mm`` (mean ensemble
      spread) when the model is an ensemble; ``extrapolated`` counts rows outside the
      training inputs' bounding box (grown by 5 % of its extent per axis); ``payload_kg``,
      ``payloads_kg`` (trained) and ``payload_extrapolation_kg`` (kg outside them). Where the
      data carry measured orientations, raw/linear/model also hold the orientation figures
      (``mae_rot_mrad``, ``max_rot_mrad``, ``mae_rot_x_mrad``.., :func:`orientation_figures`).

    Raises:
      InputError: a payload-aware model and no payload (``param="payload_kg"``), units or
        frame that differ from the model's.
    """
    if Path(model_dir).is_file():
        return evaluate_robot(model_dir, data_path, plot=plot, payload_kg=payload_kg)
    comp = load_compensator(model_dir)
    data = read_dataset(data_path)
    rot_kw = rot_kwargs(comp, data, f"the model {model_dir}")  # refused first, one line
    warnings = check_compatible(comp.meta, data)
    kg = payload_of(data, payload_kg) if comp.payload_aware or payload_kg is not None else None
    if comp.payload_aware and kg is None:
        raise InputError(
            f"{model_dir} is payload-aware and {data_path} gives no payload (no 'payload_kg' "
            "column or sidecar key); give the payload of its rows",
            param="payload_kg",
        )
    trained = comp.meta.get("payload_kg")
    if not comp.payload_aware and payload_kg is not None and trained is not None:
        if not np.isclose(float(trained), payload_kg):
            warnings.append(f"payload {payload_kg:g} kg differs from the model's {trained:g} kg")
    kg = kg if comp.payload_aware else None
    res = residuals(comp, data, kg)
    out: dict[str, Any] = {"n": len(data), "model_dir": str(model_dir), "data": str(data_path)}
    for name, r in res.items():
        out[name] = error_metrics(r)
    spread = comp.error_spread_m(data.measured_m, kg, **rot_kw)
    if spread is not None:
        out["model"]["spread_mm"] = float(np.linalg.norm(np.asarray(spread), axis=1).mean() * 1e3)
    outside = extrapolated(comp.meta, data.measured_m)
    out["extrapolated"] = int(outside.sum())
    if outside.any():
        warnings.append(f"{int(outside.sum())} rows lie outside the model's training box")
    report, more = payload_check(comp.meta, kg)
    out.update(report)
    warnings += orientation_figures(comp, data, kg, out)
    out["warnings"] = warnings + more
    if plot is not None:
        plot_error_field(data, res, plot)
        out["plot"] = str(plot)
    return out


def orientation_figures(comp: Any, data: Dataset, kg: Any, out: dict[str, Any]) -> list[str]:
    """Add the orientation figures (:func:`cablecal.metrics.rotation_metrics`, mrad) beside
    the position ones in ``out["raw"]``, ``out["linear"]`` and ``out["model"]`` where the data
    carry measured orientations (raw only for a position-only model); return the notes.

    A model with orientation outputs on data without orientations keeps its position figures
    and gets a note naming the missing columns.
    """
    if not has_orientation(data):
        if not comp.has_orientation:
            return []
        return [
            f"no orientation figures: {data.source or 'the data'} has no columns "
            "'measured_rx,measured_ry,measured_rz'"
        ]
    w = orientation_errors_rad(data)
    strip = lambda m: {k: v for k, v in m.items() if k != "n"}  # noqa: E731
    out["raw"].update(strip(rotation_metrics(w)))
    if not comp.has_orientation:
        return ["the model has no orientation outputs: orientation figures for raw only"]
    rot, m = comp.rotation, data.measured_m
    kw = rot_kwargs(rot, data, "the model")
    preds = {"linear": rot.linear_error_m(m, kg, **kw), "model": rot.error_m(m, kg, **kw)}
    for name, pred in preds.items():
        out[name].update(strip(rotation_metrics(residual_rad(w, np.asarray(pred)))))
    spread = rot.error_spread_m(m, kg, **kw)
    if spread is not None:
        out["model"]["rot_spread_mrad"] = float(np.linalg.norm(spread, axis=1).mean() * 1e3)
    return []


def evaluate_robot(
    robot_path: str | Path,
    data_path: str | Path,
    *,
    plot: str | Path | None = None,
    payload_kg: float | None = None,
) -> dict[str, Any]:
    """Physics-only prediction of a robot config (e.g. from ``cablecal identify``) on a dataset.

    The physics is the config's error model (:class:`cablecal.models.prior.PhysicsPrior`, the
    identify sidecar's complete model when present), ``physics`` its residual
    ``target - c(T measured)``, beside ``raw`` (``target - T measured``); ``T`` is the
    identified tracker -> robot transform for data measured in the frame the robot was
    identified on (else the identity).

    Args:
      robot_path: a robot config TOML.  data_path: dataset CSV.  plot: PNG to write, or None.
      payload_kg: the payload of the rows (kg) when the file gives none; a file's own payload
        that differs is refused.

    Returns:
      ``{"n", "robot", "data", "raw", "physics", "frame", "payload_kg", "warnings"}``, metrics
      as in :func:`evaluate_model`.

    Raises:
      InputError: no payload, or tracker-frame data for a robot with no identified tracker
        frame.
    """
    data = read_dataset(data_path)
    prior = load_prior(robot_path, data.meta.get("frame", "robot"))
    kg = payload_of(data, payload_kg)
    if kg is None:
        raise InputError(
            f"{data.source}: no payload (payload_kg column or sidecar key); give the payload "
            "of its rows",
            param="payload_kg",
        )
    measured = prior.robot_frame_m(data.measured_m, data.station)
    posed = posed_orientations(prior.physics.robot, data.target_rot_rad)  # each row's own
    res = {
        "raw": data.target_m - measured,
        "physics": data.error_m - posed_error_m(prior, data.measured_m, kg, data.station, posed),
    }
    out: dict[str, Any] = {"n": len(data), "robot": str(robot_path), "data": str(data_path)}
    out.update({k: error_metrics(v) for k, v in res.items()})
    out["frame"] = "identified" if prior.use_frame else "as measured"
    used = distinct_payloads(kg)
    out["payload_kg"] = used[0] if len(used) == 1 else None
    out["warnings"] = []
    if plot is not None:
        plot_error_field(dataclasses.replace(data, measured_m=measured), res, plot)
        out["plot"] = str(plot)
    return out


def plot_error_field(data: Dataset, res: dict[str, np.ndarray], path: str | Path) -> Path:
    """Top-view scatter of the Euclidean error per point, before and after (PNG, atomic).

    Args:
      data: the dataset (for positions).
      res: residuals by method (m), as from :func:`residuals`.
      path: PNG to write.

    Returns:
      The PNG path.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = list(res)
    mags = {k: np.linalg.norm(v, axis=1) * 1e3 for k, v in res.items()}
    fig, axes = plt.subplots(1, len(names), figsize=(5 * len(names), 3.6), constrained_layout=True)
    xy = data.measured_m
    for ax, name in zip(np.atleast_1d(axes), names, strict=True):
        vmax = max(float(np.percentile(mags[name], 99)), 1e-6)
        sc = ax.scatter(xy[:, 0], xy[:, 1], c=mags[name], s=8, cmap="viridis", vmin=0, vmax=vmax)
        r = res[name]
        if np.any(r[:, :2] != 0):  # arrows: horizontal part of the residual (auto-scaled)
            ax.quiver(
                xy[:, 0], xy[:, 1], r[:, 0], r[:, 1], angles="xy", color="k", alpha=0.4, width=0.002
            )
        ax.set_title(f"{name}: mean {mags[name].mean():.2f} mm, max {mags[name].max():.2f} mm")
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
        ax.set_aspect("equal")
        fig.colorbar(sc, ax=ax, label="|error| (mm)")
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    plt.close(fig)
    return atomic_write_bytes(path, buf.getvalue())
