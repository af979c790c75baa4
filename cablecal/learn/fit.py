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
"""

from __future__ import annotations

import dataclasses
import os
import time
from pathlib import Path
from typing import Any

import numpy as np

from cablecal import __version__
from cablecal.data.dataset import Dataset, read_dataset
from cablecal.data.payloads import combine_datasets, row_payloads
from cablecal.errors import InputError
from cablecal.learn.model import fit_linear
from cablecal.learn.modeldir import Compensator, load_compensator, save_model_dir
from cablecal.learn.nearest import nearest_payload_kg, single_payload
from cablecal.learn.options import FitOptions
from cablecal.learn.payload import distinct_payloads, extrapolation_kg, model_inputs
from cablecal.learn.plan import FitResult, run_fit
from cablecal.learn.schedule import FIT_MAX_ROWS
from cablecal.metrics import error_metrics
from cablecal.progress import ProgressFn
from cablecal.threads import available_cpus

__all__ = ["fit_files", "fit_model", "select_rows"]


def select_rows(n: int, samples: int | None, seed: int) -> np.ndarray:
    """Sorted indices of the seeded random training subset (all rows when ``samples`` is None)."""
    if samples is None or samples >= n:
        return np.arange(n)
    return np.sort(np.random.default_rng([seed, 0]).choice(n, samples, replace=False))


def _check_source(src: Compensator, init: Path, hidden: Any, activation: str | None) -> None:
    """Refuse a source whose architecture differs from the requested one."""
    arch = src.config
    bad = (hidden is not None and tuple(hidden) != arch.hidden) or (
        activation is not None and activation != arch.activation
    )
    if bad:
        want = f"{list(hidden) if hidden is not None else list(arch.hidden)} "
        want += activation or arch.activation
        raise InputError(
            f"{init}: architecture {list(arch.hidden)} {arch.activation} does not match "
            f"the requested {want} (leave hidden/activation unset to use the source's)",
            param="init",
        )


def _check_robot(src: Compensator, init: Path, data: Dataset, allow: bool) -> None:
    """Refuse a source trained on another robot config than the data's (both must declare it)."""
    a, b = src.meta.get("robot_config_hash"), data.meta.get("robot_config_hash")
    if a and b and a != b and not allow:
        raise InputError(
            f"{init}: the source was trained on another robot config than "
            f"{data.source or 'the data'} (robot_config_hash {a[:12]} vs {b[:12]}); "
            "set the allow-other-robot option to transfer across robots on purpose",
            param="init",
        )


def _payload_aware(o: FitOptions, src: Compensator | None, init: Any) -> bool:
    """Whether the fit is payload-aware: the source's kind with ``init``, else the option."""
    if src is None:
        return bool(o.payload_aware)
    if o.payload_aware is not None and o.payload_aware != src.payload_aware:
        kind = "payload-aware" if src.payload_aware else "payload-free"
        raise InputError(
            f"the source model {init} is {kind}, and so is a model warm-started from it",
            param="payload_aware",
        )
    return src.payload_aware


def _payloads(data: Dataset, rows: np.ndarray, src: Compensator | None, init: Any) -> np.ndarray:
    """(n,) payloads (kg) of the training rows of a payload-aware fit."""
    kg = row_payloads(data)
    if kg is None:
        why = f"the source model {init} is payload-aware" if src else "the fit is payload-aware"
        raise InputError(
            f"{data.source or 'the data'}: no payload (no 'payload_kg' column or sidecar key), "
            f"but {why}; add the payload of the rows"
        )
    return kg[rows]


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
    ``options.payload_aware`` is True.

    Returns:
      The report of :func:`fit_model`.

    Raises:
      InputError: unreadable or incompatible files, bad options or source model.
    """
    datasets = [read_dataset(p) for p in paths]
    if not datasets:
        raise InputError("no dataset given")
    data = datasets[0] if len(datasets) == 1 else combine_datasets(datasets)
    o = options or FitOptions()
    if o.payload_aware is None and init is None and len(datasets) > 1:
        o = dataclasses.replace(o, payload_aware=len(distinct_payloads(data.payload_kg)) > 1)
    return fit_model(data, out_dir=out_dir, init=init, options=o, progress=progress)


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
      payload_aware, payloads_kg, warnings.

    Raises:
      InputError: bad options or source model.  NumericalError: the fit diverged.
    """
    t0 = time.time()
    if options is None:
        try:
            options = FitOptions(**option_values)
        except TypeError as exc:
            raise InputError(f"unknown fit option: {exc}") from None
    elif option_values:
        raise InputError(f"pass either options or option values, not both: {list(option_values)}")
    o = options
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
    src = None
    if init is not None:
        src = load_compensator(init)
        _check_source(src, Path(init), o.hidden, o.activation)
        _check_robot(src, Path(init), data, o.allow_other_robot)
    aware = _payload_aware(o, src, init)
    o = dataclasses.replace(o, payload_aware=aware)
    kg = _payloads(data, rows, src, init) if aware else None
    x_in = model_inputs(x_m, kg) if aware else x_m
    prior, prior_m, prior_cv, prior_val_m, held_rows = _prior(o, data, rows, kg, e_m)
    prior_kw = {"prior_m": prior_m, "prior_cv_mm": prior_cv, "prior_val_m": prior_val_m}
    result = run_fit(x_in, e_m, src=src, options=o, progress=progress, **prior_kw)
    read_at = _nearest_payload(src, kg, options.payload_aware)
    if read_at is not None:  # the source as the single-payload model at its nearest payload
        src_1 = single_payload(src, read_at)
        o_1 = dataclasses.replace(o, payload_aware=False)
        result_1 = run_fit(x_m, e_m, src=src_1, options=o_1, progress=progress, **prior_kw)
        result, keep_1 = _better(result, result_1, f"at {read_at:g}kg: ")
        if keep_1:
            src, o, aware, kg, x_in = src_1, o_1, False, None, x_m
        else:
            read_at = None
    lin = fit_linear(x_in, e_m)
    meta = _meta(data, rows, result, lin, init, src, o, x_in)
    meta["source_read_at_payload_kg"] = read_at
    if prior is not None:
        meta["metrics"]["train"]["physics"] = error_metrics(e_m - prior_m)
        meta["metrics"]["val"]["physics_mae_mm"] = result.cv.candidates_mm.get("physics")
        # rows whose residual candidates were validated on the physics' held-out residual
        meta["metrics"]["val"]["physics_held_out_rows"] = held_rows
        if result.on_prior:
            meta["physics"] = prior.to_dict()
    warnings = list(data.meta.get("warnings") or []) + notes
    far = extrapolation_kg(meta["source_payloads_kg"] or [], kg) if kg is not None else 0.0
    if far > 0:
        warnings.append(f"the new rows lie up to {far:g} kg outside the source's payloads")
    fm = result.model
    save_model_dir(out_dir, meta, fm.params, fm.post, result.history)
    return {
        "out": str(out_dir),
        "rows": len(data),
        "rows_train": len(rows),
        "strategy": fm.strategy,
        "transfer": o.transfer if src else None,
        "cv": result.cv.to_dict(),
        "metrics": meta["metrics"],
        "seconds": round(time.time() - t0, 3),
        "cpu_threads": meta["cpu_threads"],
        "ensemble": meta["ensemble"],
        "payload_aware": aware,
        "payloads_kg": meta["payloads_kg"],
        "physics": (meta.get("physics") or {}).get("path"),
        "warnings": warnings,
    }


def _nearest_payload(
    src: Compensator | None, kg: np.ndarray | None, asked: bool | None
) -> float | None:
    """The payload (kg) to read a payload-aware source at for a second set of candidates:
    with one new payload and no explicit payload-aware option, the trained payload nearest it
    (:mod:`cablecal.learn.nearest`); else None."""
    if src is None or not src.payload_aware or kg is None or asked is not None:
        return None
    new = distinct_payloads(kg)
    trained = src.meta.get("payloads_kg") or []
    if len(new) != 1 or not trained:
        return None
    return nearest_payload_kg(trained, new[0])


def _better(a: FitResult, b: FitResult, prefix: str) -> tuple[FitResult, bool]:
    """The result with the lower CV score (``a`` on a tie or without CV), its CV report
    holding both sets of scores (``b``'s keys prefixed), and whether it is ``b``."""
    take_b = a.cv.best_mm is not None and b.cv.best_mm is not None and b.cv.best_mm < a.cv.best_mm
    keep, other = (b, a) if take_b else (a, b)
    tag = (lambda k: prefix + k) if take_b else (lambda k: k)
    tag_other = (lambda k: k) if take_b else (lambda k: prefix + k)
    cv = dataclasses.replace(
        keep.cv,
        scores_mm={
            **{tag_other(k): v for k, v in other.cv.scores_mm.items()},
            **{tag(k): v for k, v in keep.cv.scores_mm.items()},
        },
        candidates_mm={
            **{tag_other(k): v for k, v in other.cv.candidates_mm.items()},
            **{tag(k): v for k, v in keep.cv.candidates_mm.items()},
        },
        chosen=tag(keep.cv.chosen),
    )
    return dataclasses.replace(keep, cv=cv), take_b


def _prior(
    o: FitOptions, data: Dataset, rows: np.ndarray, kg: np.ndarray | None, e_m: np.ndarray
) -> tuple:
    """(prior, (n, 3) its error on the training rows (m), its CV score or None, (n, 3) the
    residuals to validate on or None, how many of them are held-out ones) with ``o.physics``
    (``e_m``: the rows' errors, m), else (None, None, None, None, 0)."""
    if o.physics is None:
        return None, None, None, None, 0
    from cablecal.learn.prior import held_out_residuals, load_prior, prior_cv_mae_mm

    prior = load_prior(o.physics, data.meta.get("frame", "robot"))
    if kg is None:
        kg = row_payloads(data)
        if kg is None:
            raise InputError(
                f"{data.source or 'the data'}: no payload (no 'payload_kg' column or sidecar "
                "key), which the physics prior needs",
                param="physics",
            )
        kg = kg[rows]
    prior_m = prior.error_m(data.measured_m[rows], kg)
    held = held_out_residuals(
        prior, data.sha256 or None, data.target_m[rows], data.measured_m[rows]
    )
    cv_mm = prior_cv_mae_mm(prior, data.sha256 or None)
    if held is None:
        return prior, prior_m, cv_mm, None, 0
    # the residual candidates' validation targets: a row's held-out residual where identify
    # kept one, else what the physics leaves in-sample
    found = ~np.isnan(held[:, 0])
    val_m = np.where(found[:, None], held, e_m - prior_m)
    return prior, prior_m, cv_mm, val_m, int(found.sum())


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
        "architecture": fm.config.to_dict(),
        "ensemble": int(fm.post.shape[0]),
        "input_scaler": fm.in_scaler.to_dict(),
        "output_scaler": fm.out_scaler.to_dict(),
        "linear": lin.to_dict(),
        "units": "m",
        "frame": "robot",
        "direction": "inverse: input reached position (m), output command - reached (m)",
        "robot_config_hash": data.meta.get("robot_config_hash"),
        "data_source": data.source,
        "data_sha256": data.sha256 or None,
        "payload_kg": payload,
        "payload_aware": bool(o.payload_aware),
        "payloads_kg": distinct_payloads(x_in[:, 3]) if o.payload_aware else None,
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
    }
