"""Fit the compensator: from scratch or warm-started, with the choices made by cross-validation.

Default recipe (measured, see benchmarks/RESULTS.md): a 64x64 tanh MLP, L2 loss, full-batch
L-BFGS; the L2 prior strength and the number of iterations (early stopping) are chosen by k-fold
cross-validation on the training rows; then one final fit on all training rows.

Warm start (``init``): strategies ``full`` (fine-tune all layers, L2 pull towards the source
weights), ``head`` (last layer only), ``offset`` (median residual), ``affine`` (ridge affine
correction of the output), and ``auto``: every candidate (and a fit from scratch) is scored by
the same k-fold CV on the new rows and the best one is fitted. The source's scalers are kept.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from cablecal import __version__
from cablecal.data.dataset import Dataset
from cablecal.errors import InputError
from cablecal.learn.model import ModelConfig, fit_linear
from cablecal.learn.modeldir import Compensator, load_compensator, save_model_dir
from cablecal.metrics import error_metrics
from cablecal.threads import available_cpus

__all__ = ["STRATEGIES", "LOSSES", "OPTIMIZERS", "fit_model", "select_rows"]

ProgressFn = Callable[[int, int, dict[str, Any]], None]
STRATEGIES = ("auto", "full", "head", "offset", "affine")
LOSSES = ("l2", "l1")
OPTIMIZERS = ("lbfgs", "adam")


def select_rows(n: int, samples: int | None, seed: int) -> np.ndarray:
    """Sorted indices of the seeded random training subset (all rows when ``samples`` is None)."""
    if samples is None or samples >= n:
        return np.arange(n)
    return np.sort(np.random.default_rng([seed, 0]).choice(n, samples, replace=False))


def _check_args(
    data: Dataset,
    transfer: str,
    samples: int | None,
    loss: str,
    optimizer: str,
    ensemble: int | None,
    epochs: int | None,
) -> None:
    if transfer not in STRATEGIES:
        raise InputError(f"--transfer: unknown strategy {transfer!r}; use one of {STRATEGIES}")
    if loss not in LOSSES:
        raise InputError(f"--loss: unknown loss {loss!r}; use l1 or l2")
    if optimizer not in OPTIMIZERS:
        raise InputError(f"--optimizer: unknown optimizer {optimizer!r}; use lbfgs or adam")
    if samples is not None and not 1 <= samples <= len(data):
        raise InputError(
            f"--samples: {samples} is out of range; {data.source or 'the dataset'} has "
            f"{len(data)} rows (use 1..{len(data)})"
        )
    if ensemble is not None and ensemble < 1:
        raise InputError(f"--ensemble: must be >= 1, got {ensemble}")
    if epochs is not None and epochs < 1:
        raise InputError(f"--epochs: must be >= 1, got {epochs}")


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
            f"--init {init}: architecture {list(arch.hidden)} {arch.activation} does not match "
            f"the requested {want} (drop --hidden/--activation)"
        )


def _check_robot(src: Compensator, init: Path, data: Dataset, allow: bool) -> None:
    """Refuse a source trained on another robot config than the data's (both must declare it)."""
    a, b = src.meta.get("robot_config_hash"), data.meta.get("robot_config_hash")
    if a and b and a != b and not allow:
        raise InputError(
            f"--init {init}: the source was trained on another robot config than "
            f"{data.source or 'the data'} (robot_config_hash {a[:12]} vs {b[:12]}); "
            "pass --allow-other-robot to transfer across robots on purpose"
        )


def fit_model(
    data: Dataset,
    *,
    out_dir: str | Path,
    init: str | Path | None = None,
    transfer: str = "auto",
    samples: int | None = None,
    seed: int = 0,
    epochs: int | None = None,
    hidden: tuple[int, ...] | list[int] | None = None,
    ensemble: int | None = None,
    loss: str | None = None,
    activation: str | None = None,
    optimizer: str = "lbfgs",
    l2: float | None = None,
    folds: int | None = None,
    lr: float = 1e-3,
    batch: int | None = None,
    allow_other_robot: bool = False,
    progress: ProgressFn | None = None,
) -> dict[str, Any]:
    """Fit the compensator and the linear baseline on ``data``; write ``out_dir``.

    Args:
      data: training dataset (robot frame, m).
      out_dir: model directory to write (atomically; nothing is written on failure).
      init: source model directory for a warm start, or None (from scratch).
      transfer: warm-start strategy (see module docstring); ignored without ``init``.
      samples: train on a seeded random subset of this many rows (1..len(data)).
      seed: seed of the subset, the folds, the initial weights and the bootstrap.
      epochs: iteration budget (L-BFGS iterations / Adam epochs); disables early stopping.
      hidden: hidden widths (default 64, 64; with ``init`` it must match the source).
      ensemble: number of members trained at once (vmap); prediction is their mean. None:
        the source's member count with ``init``, else 5 up to 4,000 rows, fewer above
        (``schedule.default_ensemble``).
      loss: "l2" (default) or "l1" (the paper's).
      activation: "tanh" (default) or another key of ``model.ACTIVATIONS``.
      optimizer: "lbfgs" (default, full batch) or "adam" (cosine decay).
      l2: fixed L2 prior strength (skips its CV choice).
      folds: number of CV folds (default 5 up to 200 rows, else 3).
      lr: Adam learning rate.  batch: Adam minibatch size (None: full batch).
      allow_other_robot: accept an ``init`` trained on another robot config (e.g. a
        randomised family) than the one ``data`` declares.
      progress: ``progress(done, total, info)``.

    Returns:
      The report: rows, strategy, cv scores, metrics (train / val: raw, linear, model), paths.

    Raises:
      InputError: bad arguments or source model.  NumericalError: the fit diverged.
    """
    t0 = time.time()
    loss = loss or "l2"
    _check_args(data, transfer, samples, loss, optimizer, ensemble, epochs)
    n_all = len(data)
    rows = select_rows(n_all, samples, seed)
    x_m = data.measured_m[rows]
    e_m = data.target_m[rows] - x_m
    n = len(rows)
    req_cfg = None
    if hidden is not None or activation is not None:
        try:
            req_cfg = ModelConfig(tuple(hidden or (64, 64)), activation or "tanh")
        except ValueError as exc:
            raise InputError(f"--hidden/--activation: {exc}") from None
    src = None
    if init is not None:
        src = load_compensator(init)
        _check_source(src, Path(init), hidden, activation)
        _check_robot(src, Path(init), data, allow_other_robot)
    from cablecal.learn.plan import run_fit

    result = run_fit(
        x_m=x_m,
        e_m=e_m,
        src=src,
        req_cfg=req_cfg,
        transfer=transfer if src else "scratch",
        seed=seed,
        epochs=epochs,
        ensemble=ensemble,
        loss=loss,
        optimizer=optimizer,
        l2=l2,
        folds=folds,
        lr=lr,
        batch=batch,
        progress=progress,
    )
    lin = fit_linear(x_m, e_m)
    meta = _meta(data, rows, result, lin, seed, init, src, loss, optimizer)
    save_model_dir(out_dir, meta, result["params"], result["post"], result["history"])
    report = {
        "out": str(out_dir),
        "rows": n_all,
        "rows_train": n,
        "strategy": result["strategy"],
        "transfer": transfer if src else None,
        "cv": result["cv"],
        "metrics": meta["metrics"],
        "seconds": round(time.time() - t0, 3),
        "cpu_threads": meta["cpu_threads"],
        "ensemble": meta["ensemble"],
    }
    return report


def _meta(data, rows, result, lin, seed, init, src, loss, optimizer) -> dict[str, Any]:
    x_m = data.measured_m[rows]
    e_m = data.target_m[rows] - x_m
    lin_cv = result["linear_cv_mm"]
    train_pred = result["train_pred_m"]
    metrics = {
        "train": {
            "raw": error_metrics(e_m),
            "linear": error_metrics(e_m - lin.error_m(x_m)),
            "model": error_metrics(e_m - train_pred),
        },
        "val": {
            "method": result["cv"].get("method"),
            "raw_mae_mm": error_metrics(e_m)["mae_mm"],
            "linear_mae_mm": lin_cv,
            "model_mae_mm": result["cv"].get("best_mm"),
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
    cfg: ModelConfig = result["config"]
    return {
        "architecture": cfg.to_dict(),
        "ensemble": int(result["post"].shape[0]),
        "input_scaler": result["in_scaler"].to_dict(),
        "output_scaler": result["out_scaler"].to_dict(),
        "linear": lin.to_dict(),
        "units": "m",
        "frame": "robot",
        "direction": "inverse: input reached position (m), output command - reached (m)",
        "robot_config_hash": data.meta.get("robot_config_hash"),
        "data_source": data.source,
        "data_sha256": data.sha256 or None,
        "payload_kg": payload,
        "rows_total": len(data),
        "rows_train": int(len(rows)),
        "train_rows_index": None if len(rows) == len(data) else rows.tolist(),
        "seed": int(seed),
        "strategy": result["strategy"],
        "hyper": result["hyper"],
        "loss": loss,
        "optimizer": optimizer,
        "source_model": source,
        "cv": result["cv"],
        "metrics": metrics,
        "cablecal_version": __version__,
        "cpu_threads": available_cpus(),
        "train_lo_m": [float(v) for v in x_m.min(axis=0)],
        "train_hi_m": [float(v) for v in x_m.max(axis=0)],
    }
