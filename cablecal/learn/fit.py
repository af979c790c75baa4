"""Fit the compensator: from scratch or warm-started, with the choices made by cross-validation.

Default recipe (measured, see benchmarks/RESULTS.md): a 64x64 tanh MLP, L2 loss, full-batch
L-BFGS; the L2 prior strength and the number of iterations (early stopping) are chosen by k-fold
cross-validation on the training rows; then one final fit on all training rows.

Warm start (``init``): the strategies of :mod:`cablecal.learn.strategies` (``full``, ``head``,
``offset``, ``affine``) and ``auto``: every candidate (and a fit from scratch) is scored by the
same k-fold CV on the new rows (:mod:`cablecal.learn.plan`) and the best one is fitted. The
source's scalers are kept.

Payload-aware (:mod:`cablecal.learn.payload`): ``fit_files`` on several files of different
payloads (or ``payload_aware=True``) fits one model of ``(x, y, z, payload_kg)``; a warm start
from a payload-aware source stays payload-aware and needs the payload of the new rows.

Rows commanded at orientations of their own (``target_rx,_ry,_rz`` varying) give a model of
the commanded orientation (:mod:`cablecal.models.inputs`; a warm start keeps its source's).
"""

from __future__ import annotations

import dataclasses
import functools
import os
import time
from pathlib import Path
from typing import Any

import numpy as np

from cablecal import __version__
from cablecal.data.dataset import Dataset, read_dataset
from cablecal.data.payloads import combine_datasets
from cablecal.errors import InputError
from cablecal.learn.fitchecks import (
    check_robot,
    check_source,
    default_rot_of,
    nearest_payload,
    payload_aware,
    rot_inputs_of,
    row_payloads_of,
)
from cablecal.learn.gate import PriorGate
from cablecal.learn.nearest import single_payload
from cablecal.learn.options import FitOptions, options_of
from cablecal.learn.orientfit import (
    orientation_dataset,
    orientation_meta,
    orientation_options,
    orientation_prior_on_rows,
)
from cablecal.learn.payload import distinct_payloads, extrapolation_kg
from cablecal.learn.plan import FitResult, better_of, run_fit
from cablecal.learn.prior import prior_on_rows
from cablecal.learn.schedule import FIT_MAX_ROWS
from cablecal.metrics import error_metrics
from cablecal.models.inputs import input_names, inputs_of
from cablecal.models.linear import LinearBaseline, fit_linear
from cablecal.models.modeldir import Compensator, load_compensator, save_model_dir
from cablecal.models.orientation import commanded_rotvec_rad, has_orientation
from cablecal.models.prior import PhysicsPrior
from cablecal.progress import ProgressFn
from cablecal.threads import available_cpus

__all__ = ["Trained", "fit_files", "fit_model", "select_rows", "train_model", "train_orientation"]


def select_rows(n: int, samples: int | None, seed: int) -> np.ndarray:
    """Sorted indices of the seeded random training subset (all rows when ``samples`` is None)."""
    if samples is None or samples >= n:
        return np.arange(n)
    return np.sort(np.random.default_rng([seed, 0]).choice(n, samples, replace=False))


def fit_files(
    paths: list[str | os.PathLike[str]],
    *,
    out_dir: str | Path,
    init: str | Path | None = None,
    options: FitOptions | None = None,
    progress: ProgressFn | None = None,
) -> dict[str, Any]:
    """The ``fit`` command: fit one model on one or more dataset files.

    Several files are stacked (:func:`cablecal.data.payloads.combine_datasets`); when they
    hold at least two payloads and neither ``options.payload_aware`` nor ``init`` says
    otherwise, the model is payload-aware. One file keeps the payload-free model unless
    ``options.payload_aware`` is True. Where every file carries measured orientations, the
    stacked rows keep them (with each file's commanded orientation) for the orientation fit.

    Returns:
      The report of :func:`fit_model`.

    Raises:
      InputError: unreadable or incompatible files, bad options or source model.
    """
    datasets = [read_dataset(p) for p in paths]
    if not datasets:
        raise InputError("no dataset given")
    data = datasets[0] if len(datasets) == 1 else combine_datasets(datasets)
    if len(datasets) > 1 and all(has_orientation(d) for d in datasets):  # rows in file order
        data = dataclasses.replace(
            data,
            measured_rot_rad=np.concatenate([d.measured_rot_rad for d in datasets]),
            target_rot_rad=np.concatenate([commanded_rotvec_rad(d) for d in datasets]),
        )
    o = options or FitOptions()
    if o.payload_aware is None and init is None and len(datasets) > 1:
        o = dataclasses.replace(o, payload_aware=len(distinct_payloads(data.payload_kg)) > 1)
    return fit_model(data, out_dir=out_dir, init=init, options=o, progress=progress)


@dataclasses.dataclass(frozen=True)
class Trained:
    """A fit in memory, before anything is written: what :func:`fit_model` saves.

    Attributes:
      result: the CV choice and the chosen model (and the ``also`` candidates).
      linear: the affine baseline on the same rows.  meta: the model.json content.
      prior: the physics prior of the fit (``options.physics``) or None; the chosen model
        stands on it when ``result.on_prior``.
      warnings: what the report says beside the numbers.
      rows: (n,) the training rows of the data.  payload_aware: the model reads the payload.
      rot_rad: (n, 3) the rows' commanded orientations (rad) where the model reads them.
    """

    result: FitResult
    linear: LinearBaseline
    meta: dict[str, Any]
    prior: PhysicsPrior | None
    warnings: list[str]
    rows: np.ndarray
    payload_aware: bool
    rot_rad: np.ndarray | None = None

    def compensator(self, label: str | None = None) -> Compensator:
        """The chosen model (or the fitted candidate ``label`` of ``also``) as a loaded model
        directory would be: its network, on the prior when the candidate stands on it."""
        fm = self.result.model if label is None else self.result.others[label]
        prior = self.prior if fm.candidate.on_prior else None
        blend = self.result.blend if fm is self.result.model else None
        kernel, share = (None, 0.0) if blend is None else (blend.kernel, blend.weight)
        return Compensator(self.meta, fm.network, self.linear, prior, kernel, share)


def train_model(
    data: Dataset,
    *,
    init: str | Path | None = None,
    options: FitOptions | None = None,
    progress: ProgressFn | None = None,
    also: tuple[str, ...] = (),
    source: Compensator | None = None,
    prior_fn: Any = None,
    **option_values: Any,
) -> Trained:
    """Fit the compensator and the linear baseline on ``data``, in memory (see :func:`fit_model`).

    Args:
      data, init, options, progress, option_values: as :func:`fit_model`.
      also: further candidates to fit on all rows (by label), see ``FitResult.others``.
      source: the model directory ``init`` already loaded (read from ``init`` when None).
      prior_fn: the prior of ``options.physics`` on the rows, as
        :func:`cablecal.learn.prior.prior_on_rows` (its default; the orientation fit's:
        :func:`cablecal.learn.orientfit.orientation_prior_on_rows`).

    Raises:
      InputError: bad options or source model.  NumericalError: the fit diverged.
    """
    o = options_of(options, option_values)
    o.check(len(data))
    samples, notes = o.samples, []
    if samples is None and len(data) > FIT_MAX_ROWS:
        samples = FIT_MAX_ROWS
        notes.append(
            f"trained on a seeded subset of {FIT_MAX_ROWS:,} of the {len(data):,} rows "
            "(set samples to use more)"
        )
    rows = select_rows(len(data), samples, o.seed)
    x_m = data.measured_m[rows]
    e_m = data.target_m[rows] - x_m
    src = source
    if init is not None:
        src = src if src is not None else load_compensator(init)
        check_source(src, Path(init), o.hidden, o.activation)
        check_robot(src, Path(init), data, o.allow_other_robot)
    aware = payload_aware(o, src, init)
    asked_aware = o.payload_aware
    o = dataclasses.replace(o, payload_aware=aware)
    kg = row_payloads_of(data, rows, src, init) if aware else None
    rot = rot_inputs_of(data, rows, src, init)
    n_in = 3 + (3 if rot is not None else 0) + (1 if aware else 0)
    x_in = inputs_of(n_in, x_m, kg, rot)
    on_rows = None
    if o.physics is not None:
        on_rows = (prior_fn or prior_on_rows)(o.physics, data, rows, kg, e_m)
    prior_kw = on_rows.run_fit_kwargs() if on_rows is not None else {}
    result = run_fit(x_in, e_m, src=src, options=o, progress=progress, also=also, **prior_kw)
    read_at = nearest_payload(src, kg, asked_aware)
    if read_at is not None:  # the source as the single-payload model at its nearest payload
        src_1 = single_payload(src, read_at)
        o_1 = dataclasses.replace(o, payload_aware=False)
        result_1 = run_fit(
            x_m, e_m, src=src_1, options=o_1, progress=progress, also=also, **prior_kw
        )
        result, keep_1 = better_of(result, result_1, f"at {read_at:g}kg: ")
        if keep_1:
            src, o, aware, kg, x_in = src_1, o_1, False, None, x_m
        else:
            read_at = None
    lin = fit_linear(x_in, e_m)
    meta = _meta(data, rows, result, lin, init, src, o, x_in)
    meta["source_read_at_payload_kg"] = read_at
    if rot is not None:  # a model of the commanded orientation: its inputs and default
        meta["inputs"] = input_names(x_in.shape[1])
        meta["default_rot_rad"] = default_rot_of(data, src, o)
    if on_rows is not None:
        meta["metrics"]["train"]["physics"] = error_metrics(e_m - on_rows.error_m)
        meta["metrics"]["val"]["physics_mae_mm"] = result.cv.candidates_mm.get("physics")
        # rows whose residual candidates were validated on the physics' held-out residual
        meta["metrics"]["val"]["physics_held_out_rows"] = on_rows.held_out_rows
        if result.on_prior:
            meta["physics"] = on_rows.prior.to_dict()
    warnings = list(data.meta.get("warnings") or []) + notes
    if result.cv.prior_gate is not None:  # a warning where the plain candidate was kept
        note = PriorGate(**result.cv.prior_gate).note()
        warnings += [] if note is None else [note]
    far = extrapolation_kg(meta["source_payloads_kg"] or [], kg) if kg is not None else 0.0
    if far > 0:
        warnings.append(f"the new rows lie up to {far:g} kg outside the source's payloads")
    prior = None if on_rows is None else on_rows.prior
    return Trained(result, lin, meta, prior, warnings, rows, aware, rot)


def fit_model(
    data: Dataset,
    *,
    out_dir: str | Path,
    init: str | Path | None = None,
    options: FitOptions | None = None,
    progress: ProgressFn | None = None,
    **option_values: Any,
) -> dict[str, Any]:
    """Fit the compensator and the linear baseline on ``data``; write ``out_dir``.

    Args:
      data: training dataset (robot frame, m; with the payload of every row for a
        payload-aware fit).
      out_dir: model directory to write (atomically; nothing is written on failure).
      init: source model directory for a warm start, or None (from scratch).
      options: the :class:`FitOptions` (default: ``cablecal fit`` with no flags).
      progress: ``progress(done, total, info)``.
      **option_values: instead of ``options``, its fields by name (``samples=20, seed=1``).

    Returns:
      The report: rows, strategy, cv scores, metrics (train / val: raw, linear, model), paths,
      payload_aware, payloads_kg, kernel_weight (the kernel field's share of a blended
      few-row fit, else 0), warnings.

    Raises:
      InputError: bad options or source model.  NumericalError: the fit diverged.
    """
    t0 = time.time()
    o = options_of(options, option_values)
    orientation_dataset(data)  # measured orientations without a commanded one: refused first
    t = train_model(data, init=init, options=o, progress=progress)
    rot = train_orientation(data, init=init, options=o, progress=progress)
    fm, meta, history, extra = t.result.model, t.meta, t.result.history, {}
    orientation = None
    if rot is not None:
        net = rot[0].result.model.network
        orientation = (rot[1], net.params, net.post)
        history = {**history, "orientation": rot[0].result.history}
        extra["orientation"] = {
            "strategy": rot[1]["strategy"],
            "cv": rot[1]["cv"],
            "metrics": rot[1]["metrics"],
        }
    save_model_dir(out_dir, meta, fm.network.params, fm.network.post, history, orientation)
    return {
        "out": str(out_dir),
        "rows": len(data),
        "rows_train": len(t.rows),
        "strategy": fm.strategy,
        "transfer": meta["options"]["transfer"] if meta["source_model"] else None,
        "cv": t.result.cv.to_dict(),
        "metrics": meta["metrics"],
        "seconds": round(time.time() - t0, 3),
        "cpu_threads": meta["cpu_threads"],
        "ensemble": meta["ensemble"],
        "payload_aware": t.payload_aware,
        "payloads_kg": meta["payloads_kg"],
        "physics": (meta.get("physics") or {}).get("path"),
        "kernel_weight": 0.0 if t.result.blend is None else t.result.blend.weight,
        "warnings": t.warnings,
        **extra,
    }


def train_orientation(
    data: Dataset,
    *,
    init: str | Path | None = None,
    options: FitOptions | None = None,
    progress: ProgressFn | None = None,
) -> tuple[Trained, dict[str, Any]] | None:
    """The orientation error model of ``data`` (:mod:`cablecal.learn.orientfit`), fitted by
    :func:`train_model` on the rows' orientation errors, and its model.json entry; None for
    a dataset without measured orientations.

    Raises:
      InputError: measured orientations without a commanded one, bad options or source.
    """
    rot_data = orientation_dataset(data)
    if rot_data is None:
        return None
    src = load_compensator(init).rotation if init is not None else None
    o = orientation_options(options or FitOptions(), src is not None)
    on_rows = functools.partial(orientation_prior_on_rows, original=data)
    t = train_model(
        rot_data,
        init=None if src is None else init,
        options=o,
        progress=progress,
        source=src,
        prior_fn=on_rows,
    )
    comp = t.compensator()
    x = rot_data.measured_m[t.rows]
    kg = row_payloads_of(data, t.rows, src, init) if t.payload_aware else None
    w = rot_data.error_m[t.rows]
    kw = {} if t.rot_rad is None else {"rot_rad": t.rot_rad}
    preds = {"linear": comp.linear_error_m(x, kg, **kw), "model": comp.error_m(x, kg, **kw)}
    return t, orientation_meta(t.meta, w, preds)


def _meta(data, rows, result, lin, init, src, o: FitOptions, x_in) -> dict[str, Any]:
    x_m = data.measured_m[rows]
    e_m = data.target_m[rows] - x_m
    lin_cv = result.linear_cv_mm
    train_pred = result.train_pred_m
    cv = result.cv.to_dict()
    fm = result.model
    metrics = {
        "train": {
            "raw": error_metrics(e_m),
            "linear": error_metrics(e_m - lin.error_m(x_in)),
            "model": error_metrics(e_m - train_pred),
        },
        "val": {
            "method": cv["method"],
            "raw_mae_mm": error_metrics(e_m)["mae_mm"],
            "linear_mae_mm": lin_cv,
            "model_mae_mm": cv["best_mm"],
        },
    }
    payload = data.meta.get("payload_kg")
    if payload is None and data.payload_kg is not None:
        vals = np.unique(data.payload_kg[rows])
        payload = float(vals[0]) if len(vals) == 1 else None
    source = None
    if src is not None:
        source = {
            "path": str(init),
            "hash": src.meta.get("weights_sha256"),
            "data_sha256": src.meta.get("data_sha256"),
        }
    return {
        **fm.network.to_dict(),
        "linear": lin.to_dict(),
        "units": "m",
        "frame": "robot",
        "direction": "inverse: input reached position (m), output command - reached (m)",
        "robot_config_hash": data.meta.get("robot_config_hash"),
        "data_source": data.source,
        "data_sha256": data.sha256 or None,
        "payload_kg": payload,
        "payload_aware": bool(o.payload_aware),
        "payloads_kg": distinct_payloads(x_in[:, -1]) if o.payload_aware else None,
        "source_payloads_kg": (src.meta.get("payloads_kg") if src is not None else None),
        "training_files": data.meta.get("files"),
        "rows_total": len(data),
        "rows_train": int(len(rows)),
        "train_rows_index": None if len(rows) == len(data) else rows.tolist(),
        "seed": int(o.seed),
        "strategy": fm.strategy,
        "hyper": fm.hyper,
        "loss": o.loss,
        "optimizer": o.optimizer,
        "options": o.to_dict(),
        "source_model": source,
        "cv": cv,
        "metrics": metrics,
        "cablecal_version": __version__,
        "cpu_threads": available_cpus(),
        "train_lo_m": [float(v) for v in x_m.min(axis=0)],
        "train_hi_m": [float(v) for v in x_m.max(axis=0)],
        "kernel_blend": None if result.blend is None else result.blend.to_dict(),
    }
