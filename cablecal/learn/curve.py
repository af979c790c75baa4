"""Learning curves: test error vs number of training rows, per method (paper Fig. 9 / 12).

For each training size n and seed s, the same random n rows of the training pool are given to
every method: ``linear``, ``scratch`` and, with a source model, ``offset``, ``affine``,
``head``, ``full`` and ``auto``. One CV pass per (n, s) scores all warm-start candidates
(networks vmapped over folds x L2 strengths) and every candidate is then fitted on the n rows,
so ``auto`` is exactly "the candidate with the best CV score". All methods are scored on one
fixed held-out test set (per-axis MAE, mm).

Every model is fitted by the fit's own path (:func:`cablecal.learn.fit.train_model`, the
training rows chosen by ``samples`` and ``seed`` as ``fit --samples N --seed S`` chooses them),
so with a physics prior (``physics``: a robot config, as ``fit --physics``) the network methods
stand on it where the CV says so, and ``physics`` (the prior alone) joins them.

With a payload-aware source the rows need their payload (column or sidecar); the warm methods
see it as the source's fourth input, ``linear`` and ``scratch`` stay payload-free (today's
single-payload fits), and ``zero-shot`` is the source model itself on the test set (no row of
the target payload; the same value at every size).
"""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path
from typing import Any

import numpy as np

from cablecal.atomic import atomic_write_bytes, atomic_write_json
from cablecal.data.dataset import Dataset, read_dataset
from cablecal.data.payloads import row_payloads
from cablecal.data.posed import (
    refuse_varied_orientations,
    rot_kwargs,
    row_rot_rad,
    varies_orientation,
)
from cablecal.errors import InputError
from cablecal.learn.fit import select_rows, train_model, train_orientation
from cablecal.learn.options import WARM_STRATEGIES, FitOptions
from cablecal.learn.payload import payload_check
from cablecal.learn.strategies import AUTO_ORDER
from cablecal.metrics import rotation_metrics
from cablecal.models.linear import fit_linear
from cablecal.models.modeldir import Compensator, load_compensator
from cablecal.models.orientation import has_orientation, orientation_errors_rad, residual_rad
from cablecal.models.prior import load_prior
from cablecal.progress import ProgressFn

__all__ = ["DEFAULT_SIZES", "curve_files", "learning_curve", "plot_curve", "write_curve"]

DEFAULT_SIZES = (10, 20, 50, 100, 200, 500)


def _mae_mm(e_m: np.ndarray, pred_m: np.ndarray) -> float:
    return float(np.abs(e_m - pred_m).mean() * 1e3)


def learning_curve(
    data: Dataset,
    *,
    test: Dataset | None = None,
    test_fraction: float = 0.4,
    init: str | os.PathLike[str] | None = None,
    sizes: tuple[int, ...] | list[int] = DEFAULT_SIZES,
    seeds: int = 5,
    seed: int = 0,
    hidden: tuple[int, ...] | None = None,
    epochs: int | None = None,
    loss: str = "l2",
    ensemble: int | None = None,
    physics: str | os.PathLike[str] | None = None,
    progress: ProgressFn | None = None,
) -> dict[str, Any]:
    """Sweep training sizes x seeds x methods against a fixed test set.

    Args:
      data: the target dataset (training pool; also the test source without ``test``).
      test: a separate test dataset; else ``test_fraction`` of ``data`` is held out (seeded).
      test_fraction: held-out fraction when ``test`` is None, in (0, 1).
      init: source model directory (adds the warm-start methods).
      sizes: training sizes; sizes larger than the pool are skipped (listed in ``skipped``).
      seeds: number of random subsets per size (seeds ``seed .. seed + seeds - 1``).
      seed: first seed (also seeds the test split).
      hidden: hidden widths for ``scratch`` (default 64, 64).
      epochs: fixed iteration budget (default: by size, early stopping by CV).
      loss: "l2" or "l1".
      ensemble: members per fit (None: as ``fit``, the source's count or by data size).
      physics: a robot config whose physics the fits stand on (as ``fit --physics``), or None.
      progress: ``progress(done, total, info)`` after every (size, seed).

    Returns:
      {"sizes", "seeds", "methods": {method: {size: {"mean", "std", "per_seed"}}},
      "auto_choice": {size: [strategy per seed]}, "test_rows", "pool_rows", "raw_test_mae_mm",
      "skipped", "metric", "init", "ensemble", "zero_shot"}; sizes are string keys (JSON).
      With a payload-aware source, ``methods["zero-shot"]`` and ``zero_shot`` ({"mae_mm",
      "payload_kg", "payloads_kg", "payload_extrapolation_kg"}) hold the source on the test set.
      Where the pool and the test set carry measured orientations, ``orientation``:
      {"metric", "raw_test_mae_rot_mrad", "methods": {"linear", "model": {size: ...}}} (mrad,
      the orientation fit of :func:`cablecal.learn.fit.train_orientation`).

    Raises:
      InputError: bad sizes, seeds, test fraction, or source model.
    """
    _check_sweep(seeds, ensemble, sizes)
    if test is None:
        if not 0.0 < test_fraction < 1.0:
            raise InputError(f"must be in (0, 1), got {test_fraction}", param="test_fraction")
        perm = np.random.default_rng([seed, 7]).permutation(len(data))
        n_test = max(1, int(round(test_fraction * len(data))))
        test, pool = data.subset(np.sort(perm[:n_test])), data.subset(np.sort(perm[n_test:]))
    else:
        pool = data
    src = load_compensator(init) if init is not None else None
    if src is not None and hidden is not None and tuple(hidden) != src.config.hidden:
        raise InputError(f"{list(hidden)} does not match the source model {init}", param="hidden")
    ok = sorted({int(s) for s in sizes if int(s) <= len(pool)})
    skipped = sorted({int(s) for s in sizes if int(s) > len(pool)})
    if not ok:
        raise InputError(f"all sizes exceed the {len(pool)} training rows", param="sizes")
    warm = [*(m for m in AUTO_ORDER if m in WARM_STRATEGIES), "auto"] if src is not None else []
    methods = ["linear", "scratch", *warm]
    per: dict[str, dict[int, list[float]]] = {m: {n: [] for n in ok} for m in methods}
    choice: dict[int, list[str]] = {n: [] for n in ok}
    per_rot: dict[str, dict[int, list[float]]] = {}
    kg_test = _payloads(test, src, init, physics)
    total, done = len(ok) * seeds, 0
    for n in ok:
        for s in range(seed, seed + seeds):
            opts = FitOptions(
                samples=n,
                seed=s,
                epochs=epochs,
                hidden=hidden,
                ensemble=ensemble,
                loss=loss,
                physics=None if physics is None else str(physics),
            )
            got, chosen = _methods_at(pool, test, kg_test, init, src, opts)
            for m, v in got.items():
                per[m][n].append(v)
            for m, v in (_orientation_at(pool, test, kg_test, init, opts) or {}).items():
                per_rot.setdefault(m, {k: [] for k in ok})[n].append(v)
            if chosen is not None:
                choice[n].append(chosen)
            done += 1
            if progress is not None:
                info = {"n": n, "seed": s}
                info.update({m: per[m][n][-1] for m in methods})
                progress(done, total, info)
    zero = _constant_methods(per, methods, test, kg_test, src, physics, ok, seeds)
    out_methods = {
        m: {
            str(n): {
                "mean": float(np.mean(v)),
                "std": float(np.std(v)),
                "per_seed": [float(x) for x in v],
            }
            for n, v in per[m].items()
        }
        for m in methods
    }
    return {
        "metric": "per-axis MAE on the test set (mm)",
        "sizes": ok,
        "skipped": skipped,
        "seeds": int(seeds),
        "first_seed": int(seed),
        "ensemble": "default (as fit)" if ensemble is None else int(ensemble),
        "init": None if init is None else str(init),
        "physics": None if physics is None else str(physics),
        "test_rows": len(test),
        "pool_rows": len(pool),
        "raw_test_mae_mm": float(np.abs(test.error_m).mean() * 1e3),
        "methods": out_methods,
        "auto_choice": {str(n): v for n, v in choice.items()} if src is not None else {},
        "zero_shot": zero,
        **_orientation_curve(per_rot, test),
    }


def _stats(per: dict[int, list[float]]) -> dict[str, dict[str, Any]]:
    return {
        str(n): {"mean": float(np.mean(v)), "std": float(np.std(v)), "per_seed": list(v)}
        for n, v in per.items()
    }


def _orientation_curve(per_rot: dict[str, dict[int, list[float]]], test: Dataset) -> dict:
    """``{"orientation": {"metric", "raw_test_mae_rot_mrad", "methods"}}`` where the data
    carry the orientation (``linear`` and ``model``: the orientation fit), else {}."""
    if not per_rot:
        return {}
    raw = rotation_metrics(orientation_errors_rad(test))["mae_rot_mrad"]
    return {
        "orientation": {
            "metric": "mean orientation error angle on the test set (mrad)",
            "raw_test_mae_rot_mrad": raw,
            "methods": {m: _stats(v) for m, v in per_rot.items()},
        }
    }


def _orientation_at(pool, test, kg_test, init, opts) -> dict[str, float] | None:
    """Test ``mae_rot_mrad`` of the orientation fit (``model``, as ``fit`` fits it) and of its
    linear baseline on the rows ``opts`` selects; None without orientations in both sets."""
    if not (has_orientation(pool) and has_orientation(test)):
        return None
    t, _ = train_orientation(pool, init=init, options=opts)
    comp, w = t.compensator(), orientation_errors_rad(test)
    kw = rot_kwargs(comp, test, "curve's orientation model")
    preds = {
        "linear": comp.linear_error_m(test.measured_m, kg_test, **kw),
        "model": comp.error_m(test.measured_m, kg_test, **kw),
    }
    return {
        k: rotation_metrics(residual_rad(w, np.asarray(v)))["mae_rot_mrad"]
        for k, v in preds.items()
    }


def _constant_methods(per, methods, test, kg_test, src, physics, ok, seeds) -> dict | None:
    """Add the methods that fit nothing (the same value at every size) to ``per`` and
    ``methods``: ``zero-shot`` (a payload-aware source on the test set) and ``physics`` (the
    physics prior alone). Returns the zero-shot summary, or None."""
    zero = None
    if src is not None and src.payload_aware:  # the source itself: no row of the new payload
        mae = _mae_mm(test.error_m, src.error_m(test.measured_m, kg_test))
        per["zero-shot"] = {n: [mae] * seeds for n in ok}
        methods.append("zero-shot")
        zero = {"mae_mm": mae, **payload_check(src.meta, kg_test)[0]}
    if physics is not None:  # the physics alone: the same value at every size
        prior = load_prior(physics, test.meta.get("frame", "robot"))
        rot = row_rot_rad(test)  # each row's command at its commanded orientation
        mae = _mae_mm(test.error_m, prior.error_m(test.measured_m, kg_test, test.station, rot))
        per["physics"] = {n: [mae] * seeds for n in ok}
        methods.append("physics")
    return zero


def _check_sweep(seeds: int, ensemble: int | None, sizes: Any) -> None:
    if seeds < 1:
        raise InputError(f"must be >= 1, got {seeds}", param="seeds")
    if ensemble is not None and ensemble < 1:
        raise InputError(f"must be >= 1, got {ensemble}", param="ensemble")
    if not sizes or any(int(s) < 1 for s in sizes):
        raise InputError(f"need whole numbers >= 1, got {list(sizes)}", param="sizes")


def _payloads(ds: Dataset, src: Any, init: Any, physics: Any) -> np.ndarray | None:
    """(N,) payloads (kg) of ``ds``'s rows when a payload-aware source or the physics needs
    them (refused when ``ds`` gives none), else None."""
    if (src is None or not src.payload_aware) and physics is None:
        return None
    kg = row_payloads(ds)
    if kg is None and physics is not None:
        raise InputError(
            f"{ds.source or 'the data'}: no payload (no 'payload_kg' column or sidecar key), "
            "which the physics prior needs",
            param="physics",
        )
    if kg is None:
        raise InputError(
            f"{ds.source or 'the data'}: no payload (no 'payload_kg' column or sidecar key), "
            f"but the source model {init} is payload-aware",
            param="init",
        )
    return kg


def _mae_of(comp: Compensator, test: Dataset, kg: np.ndarray | None) -> float:
    kw = rot_kwargs(comp, test, "curve's model")
    return _mae_mm(test.error_m, comp.error_m(test.measured_m, kg, **kw))


def _linear_mae(pool: Dataset, rows: np.ndarray, test: Dataset) -> float:
    """Test MAE (mm) of the affine baseline on the rows: of the positions, and of the
    commanded orientation where the pool varies it (as ``fit``'s baseline)."""
    x_m, e_m = pool.measured_m[rows], pool.error_m[rows]
    if not varies_orientation(pool):
        refuse_varied_orientations(test, "curve's linear baseline")
        return _mae_mm(test.error_m, fit_linear(x_m, e_m).error_m(test.measured_m))
    cmd = row_rot_rad(pool, rows)
    lin = fit_linear(np.concatenate([x_m, cmd], axis=1), e_m)
    rot = row_rot_rad(test)
    rot = np.broadcast_to(cmd.mean(0), (len(test), 3)) if rot is None else rot
    return _mae_mm(test.error_m, lin.error_m(test.measured_m, rot_rad=rot))


def _methods_at(
    pool: Dataset,
    test: Dataset,
    kg_test: np.ndarray | None,
    init: Any,
    src: Compensator | None,
    opts: FitOptions,
) -> tuple[dict[str, float], str | None]:
    """Test MAE (mm) of every method fitted on the rows of ``pool`` that ``opts`` selects, and
    the strategy ``auto`` chose (None without a source)."""
    rows = select_rows(len(pool), opts.samples, opts.seed)
    out = {"linear": _linear_mae(pool, rows, test)}
    fitted: dict[str, Compensator] = {}
    chosen = None
    if src is not None:
        t = train_model(pool, init=init, source=src, options=opts, also=AUTO_ORDER)
        fitted = {m: t.compensator(m) for m in t.result.others}
        out["auto"] = _mae_of(t.compensator(), test, kg_test)
        chosen = t.result.model.strategy
    if "scratch" not in fitted:  # no source, a payload-aware one, or too few rows for CV
        fitted["scratch"] = train_model(pool, options=opts).compensator()
    for m in WARM_STRATEGIES if src is not None else ():
        if m not in fitted:  # too few rows for CV: fit it with its defaults
            one = dataclasses.replace(opts, transfer=m)
            fitted[m] = train_model(pool, init=init, source=src, options=one).compensator()
    for m, comp in fitted.items():
        if m in WARM_STRATEGIES or m == "scratch":
            out[m] = _mae_of(comp, test, kg_test)
    return out, chosen


def curve_files(
    data_path: str | os.PathLike[str],
    *,
    out: str | os.PathLike[str],
    test_path: str | os.PathLike[str] | None = None,
    plot: str | os.PathLike[str] | None = None,
    progress: ProgressFn | None = None,
    **options: Any,
) -> dict[str, Any]:
    """The ``curve`` command: read the files, sweep (:func:`learning_curve` with ``options``),
    write the JSON (and the PNG with ``plot``).

    Returns:
      The result of :func:`learning_curve`, with ``out`` (and ``plot``).
    """
    data = read_dataset(data_path)
    test = read_dataset(test_path) if test_path is not None else None
    result = learning_curve(data, test=test, progress=progress, **options)
    result["out"] = str(out)
    write_curve(result, out)
    if plot is not None:
        plot_curve(result, plot)
        result["plot"] = str(plot)
    return result


def plot_curve(result: dict[str, Any], path: str | os.PathLike[str], *, title: str = "") -> Path:
    """PNG of MAE vs training rows (log x), one line per method with a +-1 std band."""
    import io

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4.5), dpi=120)
    sizes = result["sizes"]
    for m, by_n in result["methods"].items():
        mean = np.array([by_n[str(n)]["mean"] for n in sizes])
        std = np.array([by_n[str(n)]["std"] for n in sizes])
        (line,) = ax.plot(sizes, mean, marker="o", ms=3, label=m)
        ax.fill_between(sizes, mean - std, mean + std, color=line.get_color(), alpha=0.15)
    ax.axhline(result["raw_test_mae_mm"], color="grey", ls=":", lw=1, label="raw")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("training rows")
    ax.set_ylabel("test per-axis MAE (mm)")
    ax.set_title(
        title or f"learning curve ({result['seeds']} seeds, {result['test_rows']} test rows)"
    )
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    buf = io.BytesIO()
    fig.tight_layout()
    fig.savefig(buf, format="png")
    plt.close(fig)
    return atomic_write_bytes(path, buf.getvalue())


def write_curve(result: dict[str, Any], path: str | os.PathLike[str]) -> Path:
    """Write the curve JSON atomically."""
    return atomic_write_json(path, result)
