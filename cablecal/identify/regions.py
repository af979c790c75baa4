"""Regions found from the data: a split of the workspace by vertical planes, one frame per side.

A campaign measured from two tracker stations (or re-registered half way) leaves a step in the
error field along a surface; no smooth physics explains it. ``identify --regions`` looks for
that surface as vertical planes (:class:`cablecal.models.regions.Regions`) and gives each side
its own station frame (:mod:`cablecal.identify.stations`) under one shared physics:

1. The physics is identified with one frame (the plain identification, with its CV).
2. Each candidate split is scored by what per-side frames would add to that physics: for every
   row, the point the physics predicts ``p = T m + r`` (``T m`` the measured point in the robot
   frame, ``r = target - c(T m)`` its residual in command space, which is ``p - T m`` to first
   order) is fitted by one similarity ``s R q + t`` of ``q = T m`` per side, in
   :data:`SEARCH_FOLDS`-fold CV (closed form, Umeyama); the score is the held-out per-axis MAE.
   Headings every :data:`COARSE_STEP_DEG` degrees and offsets at the gaps between rows, then a
   finer search around the best few.
3. The best split is identified jointly (shared physics, one frame per side, rigid or
   similarity as given, or for ``auto`` the kind of the lower step-2 score) with the
   identification's own k-fold CV. ``auto`` keeps it only when its CV beats the one-frame
   CV by more than its noise (:func:`keep_split`); a given count keeps it. Each side's frame
   starts at the rigid registration of its measured points onto the one-frame physics'
   predicted points ``p`` (on the real 33 kg file this start reached a lower minimum than the
   registration onto the targets); a CV fold's start registers its training rows onto its
   own one-frame fold's predictions, so that no start has seen the fold's held-out rows.

A point's side is read from its position in the data's frame (the measured point of a row, the
position ``error_m`` is asked at), so the rows, ``evaluate`` and ``export`` agree.
"""

from __future__ import annotations

import dataclasses
import math
import time
from typing import Any

import numpy as np

from cablecal.errors import InputError
from cablecal.identify.fitcv import IdentifyRun, identify_once
from cablecal.identify.params import RIG_GROUPS, make_layout
from cablecal.identify.platform import platform_fixes
from cablecal.identify.rigphysics import rig_layout
from cablecal.identify.stations import StationStart, station_start
from cablecal.models.folds import make_folds
from cablecal.models.prior import PhysicsPrior
from cablecal.models.regions import Regions

__all__ = [
    "REGION_MODES",
    "MIN_REGION_ROWS",
    "MAX_REGIONS",
    "SEARCH_FOLDS",
    "COARSE_STEP_DEG",
    "parse_regions",
    "check_regions",
    "predicted_points",
    "search_planes",
    "keep_split",
    "RegionSplit",
    "split_layout",
    "identify_regions",
]

REGION_MODES = ("none", "auto", "N (2-4)")
MIN_REGION_ROWS = 10
"""Rows a region needs: twice a similarity frame's 5, so each CV fold still fits it."""
MAX_REGIONS = 4
SEARCH_FOLDS = 5
COARSE_STEP_DEG = 2.0
COARSE_OFFSETS = 40
REFINE_TOP = 5
REFINE_STEP_DEG = 0.2
REFINE_WINDOW_M = 0.25


def parse_regions(value: str | int | None) -> int | str | None:
    """``"none"``/None/1 -> None, ``"auto"``, or a region count 2..:data:`MAX_REGIONS`.

    Raises:
      InputError: anything else (``param="regions"``).
    """
    if value is None:
        return None
    text = str(value).strip().lower()
    if text in ("none", "1"):
        return None
    if text == "auto":
        return "auto"
    if text.isdigit() and 2 <= int(text) <= MAX_REGIONS:
        return int(text)
    raise InputError(
        f"unknown {value!r}; choose none, auto or a number of regions 2-{MAX_REGIONS}",
        param="regions",
    )


def check_regions(mode: int | str, n_rows: int, *, stations: bool, frame: str, folds: int) -> None:
    """Refuse a region split the data or options cannot support.

    Raises:
      InputError: stations already give the rows their frames, the frame is not fitted,
        ``auto`` without CV folds, or fewer rows than :data:`MIN_REGION_ROWS` per region.
    """
    if stations:
        raise InputError(
            "the rows already have station frames (a station column, or one frame per file); "
            "regions split one frame (give one file, or frames='shared')",
            param="regions",
        )
    if frame != "fit":
        raise InputError("regions give each side a tracker frame: fit the frame", param="regions")
    if mode == "auto" and folds < 2:
        raise InputError("regions 'auto' decides by CV: needs folds >= 2", param="regions")
    count = 2 if mode == "auto" else int(mode)
    need = count * MIN_REGION_ROWS
    if n_rows < need:
        raise InputError(
            f"{n_rows} rows are too few for {count} regions, each with its own frame: need at "
            f"least {MIN_REGION_ROWS} rows per region ({need})",
            param="regions",
        )


def predicted_points(physics: Any, rows: Any) -> tuple[np.ndarray, np.ndarray]:
    """``(q, p)``: (N, 3) the measured points in the robot frame and the points the physics
    predicts for their commands, ``q + target - c(q)`` (m; module docstring, step 2)."""
    prior = PhysicsPrior.identified(physics)
    q = prior.robot_frame_m(rows.measured_m)
    resid = rows.target_m - rows.measured_m - prior.error_m(rows.measured_m, rows.payload_kg)
    return q, q + resid


def _similarity(
    w: np.ndarray, q: np.ndarray, p: np.ndarray, rigid: bool = False
) -> tuple[np.ndarray, ...]:
    """Weighted Umeyama fits of ``p ~ s R q + t`` for K weight rows ``w`` (K, N): ``(s (K,),
    R (K, 3, 3), t (K, 3))``; ``rigid``: ``s`` held at 1."""
    tot = np.maximum(w.sum(axis=1, keepdims=True), 1e-12)
    mq, mp = (w @ q) / tot, (w @ p) / tot
    cov = np.einsum("kn,ni,nj->kij", w, p, q) / tot[:, :, None] - mp[:, :, None] * mq[:, None, :]
    var = (w @ np.sum(q * q, axis=1)) / tot[:, 0] - np.sum(mq * mq, axis=1)
    u, sv, vt = np.linalg.svd(cov)
    d = np.ones((len(w), 3))
    d[:, 2] = np.sign(np.linalg.det(u) * np.linalg.det(vt))
    rot = np.einsum("kij,kj,kjl->kil", u, d, vt)
    scale = np.ones(len(w)) if rigid else np.sum(sv * d, axis=1) / np.maximum(var, 1e-12)
    t = mp - scale[:, None] * np.einsum("kij,kj->ki", rot, mq)
    return scale, rot, t


def _score_mm(
    index: np.ndarray, q: np.ndarray, p: np.ndarray, masks: list, rigid: bool = False
) -> np.ndarray:
    """(K,) held-out per-axis MAE (mm) of one similarity (``rigid``: rigid transform) per
    region for K candidate splits ``index`` (K, N) (each row's region), over the CV ``masks``."""
    k, n = index.shape
    total = np.zeros(k)
    for val in masks:
        train = ~val
        for r in range(int(index.max()) + 1):
            side = index == r
            s, rot, t = _similarity((side & train).astype(np.float64), q, p, rigid)
            pred = s[:, None, None] * np.einsum("kij,nj->kni", rot, q[val]) + t[:, None, :]
            err = np.abs(pred - p[val][None]).sum(axis=2)
            total += np.where(side[:, val], err, 0.0).sum(axis=1)
    return total / (3 * n) * 1e3


def _offsets(s: np.ndarray, how_many: int | None) -> np.ndarray:
    """Candidate offsets along a heading: midpoints between consecutive projections ``s``
    that leave :data:`MIN_REGION_ROWS` on either side (every one, or ``how_many`` spread)."""
    srt = np.sort(s)
    mids = 0.5 * (srt[1:] + srt[:-1])
    lo, hi = MIN_REGION_ROWS - 1, len(srt) - MIN_REGION_ROWS  # ranks of allowed midpoints
    mids = mids[lo:hi] if hi > lo else mids[:0]
    if how_many is not None and len(mids) > how_many:
        mids = mids[np.linspace(0, len(mids) - 1, how_many).round().astype(int)]
    return mids


def _best_offsets(angle, x, count, q, p, masks, how_many, start=None):
    """The offsets of ``count`` regions at heading ``angle`` (rad) by coordinate descent over
    each plane's candidate offsets (one scan for two regions): ``how_many`` spread over the
    range, or (None) every one within :data:`REFINE_WINDOW_M` of ``start``'s; ``(score,
    offsets, candidates scored)``."""
    n = np.array([math.cos(angle), math.sin(angle), 0.0])
    s = x @ n
    every = _offsets(s, how_many)
    if len(every) == 0:
        return math.inf, None, 0
    if start is None:
        start = np.quantile(s, np.arange(1, count) / count)
    off = np.sort(np.asarray(start, np.float64))
    best, scored = math.inf, 0
    for _ in range(1 if count == 2 else 3):
        for j in range(count - 1):
            near = np.abs(every - off[j]) <= REFINE_WINDOW_M
            cand = every if how_many is not None else every[near]
            if len(cand) == 0:
                continue
            scored += len(cand)
            trial = np.repeat(off[None], len(cand), axis=0)
            trial[:, j] = cand
            trial.sort(axis=1)
            index = np.stack([np.searchsorted(o, s, side="left") for o in trial])
            small = np.stack([np.bincount(i, minlength=count).min() for i in index])
            score = _score_mm(index, q, p, masks)
            score[small < MIN_REGION_ROWS] = math.inf
            at = int(np.argmin(score))
            if score[at] < best:
                best, off = float(score[at]), trial[at]
    return best, (off if math.isfinite(best) else None), scored


def _widest_gap(x: np.ndarray, deg: float, off: np.ndarray) -> tuple[float, np.ndarray]:
    """The plane through the middle of the widest gap that keeps the same rows on each side
    (headings within :data:`COARSE_STEP_DEG` of ``deg``): every plane between the nearest rows
    of the two sides scores the same, and the middle one is the best guess of where the step
    lies (a maximum-margin separator)."""
    n0 = np.array([math.cos(math.radians(deg)), math.sin(math.radians(deg)), 0.0])
    side = x @ n0 > off[0]
    best = (-math.inf, deg, off)
    for d in np.arange(deg - COARSE_STEP_DEG, deg + COARSE_STEP_DEG + 1e-9, 0.02):
        n = np.array([math.cos(math.radians(d)), math.sin(math.radians(d)), 0.0])
        s = x @ n
        gap = float(s[side].min() - s[~side].max())
        if gap > best[0]:
            best = (gap, float(d), np.array([0.5 * (s[side].min() + s[~side].max())]))
    return (best[1], best[2]) if best[0] > 0 else (deg, off)


def search_planes(
    q: np.ndarray, p: np.ndarray, x: np.ndarray, count: int, seed: int
) -> tuple[Regions, dict[str, Any]]:
    """The split into ``count`` regions by parallel vertical planes that per-region frames
    score best on (module docstring, step 2).

    Args:
      q: (N, 3) measured points in the robot frame (m).
      p: (N, 3) the points the physics predicts (m).
      x: (N, 3) the rows' positions that decide their side (data frame, m).
      count: regions (2..:data:`MAX_REGIONS`).
      seed: seed of the search's CV folds.

    Returns:
      ``(regions, info)``: info holds the one-region and best proxy scores (mm), the number
      of candidates scored and the final split's score with rigid and similarity frames
      (``proxy_frame_mm``).
    """
    masks = make_folds(len(q), SEARCH_FOLDS, seed)
    one = float(_score_mm(np.zeros((1, len(q)), np.int64), q, p, masks)[0])
    coarse, scored = [], 0
    for deg in np.arange(0.0, 180.0, COARSE_STEP_DEG):
        score, off, k = _best_offsets(math.radians(deg), x, count, q, p, masks, COARSE_OFFSETS)
        coarse.append((score, deg, off))
        scored += k
    coarse.sort(key=lambda c: c[0])
    best = coarse[0]
    for _, deg0, off0 in coarse[:REFINE_TOP]:
        if off0 is None:
            continue
        half = COARSE_STEP_DEG
        for deg in np.arange(deg0 - half, deg0 + half + 1e-9, REFINE_STEP_DEG):
            score, off, k = _best_offsets(math.radians(deg), x, count, q, p, masks, None, off0)
            scored += k
            if score < best[0]:
                best = (score, float(deg), off)
    if best[2] is None:
        raise InputError(f"no split leaves {MIN_REGION_ROWS} rows in each region", param="regions")
    deg, off = best[1], best[2]
    if count == 2:
        deg, off = _widest_gap(x, deg, off)
    regions = Regions.vertical(math.radians(deg % 360.0), off)
    index = regions.index_of(x)[None]
    kinds = {
        k: float(_score_mm(index, q, p, masks, k == "rigid")[0]) for k in ("rigid", "similarity")
    }
    info = {"proxy_one_mm": one, "proxy_split_mm": best[0], "candidates": int(scored)}
    return regions, {**info, "proxy_frame_mm": kinds}


def keep_split(one: Any, split: Any) -> tuple[bool, dict[str, float]]:
    """Whether CV prefers the split: the held-out physics residuals of each row (m, (N, 3)) of
    both identifications, paired; kept when the split's per-axis MAE is lower by more than
    two standard errors of the paired difference and by at least 1 %.

    Returns:
      ``(keep, {"gain_mm", "se_mm"})``.
    """
    a = np.abs(np.asarray(one, np.float64)).mean(axis=1)
    b = np.abs(np.asarray(split, np.float64)).mean(axis=1)
    d = a - b
    gain, se = float(d.mean()), float(d.std(ddof=1) / math.sqrt(len(d)))
    keep = gain > 2.0 * se and gain > 0.01 * float(a.mean())
    return keep, {"gain_mm": gain * 1e3, "se_mm": se * 1e3}


def split_layout(robot, rows, one_layout, start, similarity, fixed, prior):
    """The split's layout: a frame per region (``start``), the one frame's rig groups with
    their drum start and held winches (:func:`rig_layout`; its notes are the one frame's)."""
    rig = tuple(g for g in RIG_GROUPS if g in one_layout.shapes)
    fix, platform = platform_fixes(robot, fixed)[0], robot.platform is not None
    lay = make_layout(robot.n_cables, fix, prior, start.labels, similarity, start.default,
                      platform=platform, extra=rig)  # fmt: skip
    return rig_layout(robot, rows.lengths_m, lay)[0]


@dataclasses.dataclass(frozen=True)
class RegionSplit:
    """The identification with one frame per region.

    Attributes:
      regions: the planes.  rows: the rows with their regions as stations.
      start: the regions' start frames.  layouts, runs: per station frame kind tried, as
        ``identify_robot`` keeps them.  kind: the kind chosen.  kept: whether it replaces the
        one-frame identification.  report: the report's ``regions`` block.
    """

    regions: Regions
    rows: Any
    start: StationStart
    layouts: dict[str, Any]
    runs: dict[str, IdentifyRun]
    kind: str
    kept: bool
    report: dict[str, Any]


def identify_regions(
    robot, rows, one_run, one_layout, mode, *, fixed, prior, station_frame, how, progress
):
    """Search the planes, identify the split jointly and decide whether to keep it (module
    docstring). ``one_run`` is the one-frame identification (an :class:`IdentifyRun`) with
    layout ``one_layout``, ``how`` its folds, seed, loss and iteration budget. Each solve of
    the split starts at its one-frame counterpart's physics (the same rows and folds). With
    ``station_frame`` "auto" the frame kind is the one of the lower search score (the final
    split's proxy CV with rigid and with similarity frames).

    Returns:
      A :class:`RegionSplit`.
    """
    count = 2 if mode == "auto" else int(mode)
    t0 = time.perf_counter()
    q, p = predicted_points(one_run.physics, rows)
    regions, info = search_planes(q, p, rows.measured_m, count, how["seed"])
    info["seconds"] = round(time.perf_counter() - t0, 3)
    labels = regions.label_of(rows.measured_m)
    split_rows = dataclasses.replace(rows, station=labels)
    # each side's start frame registers it onto the one-frame physics' predictions: the
    # per-side frames the search scored, not the raw registration onto the targets
    start = station_start(split_rows, labels, "regions", station_frame, True, reference_m=p)
    kind = station_frame
    if kind == "auto":  # by the search's CV: one joint identification instead of two
        kind = min(info["proxy_frame_mm"], key=info["proxy_frame_mm"].get)
    lay = split_layout(robot, rows, one_layout, start, kind == "similarity", fixed, prior)
    warm = (one_layout, one_run.full, one_run.fold_full)  # each solve from its counterpart

    def fold_frames(f: int, train: np.ndarray) -> StationStart:
        """Fold ``f``'s side frames: its training rows registered onto its own one-frame
        fold's predictions (no start sees the fold's held-out rows)."""
        pred = predicted_points(one_run.fold_physics[f], rows)[1]
        return station_start(
            split_rows, labels, "regions", station_frame, True, reference_m=pred, use=train
        )

    runs = {
        kind: identify_once(
            robot,
            split_rows,
            lay,
            start,
            kind=kind,
            progress=progress,
            warm=warm,
            fold_frames=fold_frames,
            **how,
        )
    }
    cv_one, cv_split = one_run.cv, runs[kind].cv
    paired: dict[str, float] = {}
    if mode != "auto":
        kept = True
    elif one_run.held_out is not None and runs[kind].held_out is not None:
        kept, paired = keep_split(one_run.held_out["residual_m"], runs[kind].held_out["residual_m"])
    else:  # too many rows to keep the held-out residuals: the pooled MAE, 2 % better
        kept = cv_split["physics"]["mae_mm"] < 0.98 * cv_one["physics"]["mae_mm"]
    mae = lambda cv: None if cv is None else cv["physics"]["mae_mm"]  # noqa: E731
    report = {
        "mode": mode,
        "kept": bool(kept),
        "count": count if kept else 1,
        "plane": regions.to_dict(),
        "rows": {name: int(np.sum(labels == name)) for name in regions.labels},
        "cv_physics_mae_mm": {"one_frame": mae(cv_one), "regions": mae(cv_split)},
        "cv_paired": paired,
        "station_frame": kind,
        "station_frame_by": "search CV" if station_frame == "auto" else "given",
        "search": info,
    }
    return RegionSplit(regions, split_rows, start, {kind: lay}, runs, kind, bool(kept), report)
