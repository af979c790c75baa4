"""Which groups a new payload's rows re-estimate: ``identify --init ROBOT --free auto``.

A robot identified on one payload keeps its geometry, winches and frames on another; what the
new payload's few rows can move is its cable stretch (``ea_rel``), the tracker frame of the new
campaign (``frame``), or both. ``--free auto`` identifies each candidate set from the init with
the same options and keeps the one of the lowest k-fold CV physics error (ties: the smaller
set), so the choice is the identification's own held-out score, never its fit.
"""

from __future__ import annotations

import json
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

from cablecal.atomic import atomic_write_json, atomic_write_text
from cablecal.errors import InputError, NumericalError
from cablecal.identify.rigphysics import COMPLIANCES
from cablecal.models.physics import load_physics
from cablecal.models.sidecar import sidecar_of

__all__ = ["FREE_CANDIDATES", "choose_free", "free_candidates", "free_is_auto"]

FREE_CANDIDATES: tuple[tuple[str, ...], ...] = (("ea_rel",), ("frame",), ("ea_rel", "frame"))


def free_candidates(init_groups: Any) -> tuple[tuple[str, ...], ...]:
    """:data:`FREE_CANDIDATES`, and where the init carries a mount compliance (``init_groups``:
    its deviations' groups) EA with it, and EA, it and the frame: with one payload a
    compliance trades with EA (a stretch ``T (L / EA + c)``), which a second payload's rows
    tell apart."""
    rig = tuple(g for g in COMPLIANCES if g in init_groups)
    if not rig:
        return FREE_CANDIDATES
    return (*FREE_CANDIDATES, ("ea_rel", *rig), ("ea_rel", "frame", *rig))


def free_is_auto(free: tuple[str, ...] | list[str] | str | None) -> bool:
    """True where ``free`` is ``auto`` (alone: ``auto`` with named groups is refused).

    Raises:
      InputError: ``auto`` among named groups (``param="free"``).
    """
    given = [free] if isinstance(free, str) else list(free or ())
    items = [p.strip() for f in given for p in str(f).split(",") if p.strip()]
    if "auto" not in items:
        return False
    if len(items) > 1:
        raise InputError("auto chooses the groups itself; give auto alone", param="free")
    return True


def choose_free(
    identify: Callable[..., dict[str, Any]], *, out: str | Path, folds: int, init: Any
) -> dict[str, Any]:
    """Identify every set of :func:`free_candidates` and keep the lowest CV physics error.

    Args:
      identify: ``identify(free=GROUPS, out=PATH) -> report``, the identification with every
        other option bound (:func:`cablecal.identify.run.identify_robot`).
      out: the identified robot config to write for the chosen set.
      folds: the CV folds of the identifications (the choice needs at least 2).
      init: the identified robot the candidates start from (None is refused).

    Returns:
      The chosen identification's report (its robot and sidecar written to ``out``, not
      identified again) with ``free_auto``: ``chosen`` (the groups, comma separated),
      ``cv_physics_mae_mm`` (per candidate, mm) and ``failed`` (candidates whose solve failed,
      with the reason); also in the sidecar.

    Raises:
      InputError: no init, or fewer than 2 folds.
      NumericalError: no candidate could be identified.
    """
    if init is None:
        raise InputError("needs an identified robot to start from (init)", param="free")
    if folds < 2:
        raise InputError(f"auto chooses by CV: needs folds >= 2 (got {folds})", param="free")
    scores: dict[str, float] = {}
    failed: dict[str, str] = {}
    reports: dict[str, tuple[dict[str, Any], Path]] = {}
    candidates = free_candidates(load_physics(init)[0].deviations)
    with tempfile.TemporaryDirectory(prefix="cablecal-free-") as tmp:
        for k, groups in enumerate(candidates):
            name = ",".join(groups)
            path = Path(tmp) / f"candidate{k}.toml"
            try:
                reports[name] = (identify(free=list(groups), out=path), path)
            except NumericalError as exc:
                failed[name] = str(exc)
                continue
            scores[name] = float(reports[name][0]["metrics"]["cv"]["physics"]["mae_mm"])
        if not scores:
            raise NumericalError(f"no set of free groups could be identified: {failed}")
        best = min(scores, key=lambda name: (scores[name], name.count(",")))
        result, path = reports[best]  # its files move to ``out``: the report names them
        out = Path(out)
        moved = {"out": str(out), "sidecar": str(sidecar_of(out))}
        auto = {"chosen": best, "cv_physics_mae_mm": scores, "failed": failed}
        side = {**json.loads(sidecar_of(path).read_text()), **moved, "free_auto": auto}
        atomic_write_text(out, path.read_text())
        atomic_write_json(sidecar_of(out), side)
    return {**result, **moved, "free_auto": auto}
