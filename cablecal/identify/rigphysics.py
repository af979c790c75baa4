"""A large rig's groups in ``identify``: mount compliance and drum layers (``groups``).

The rig groups (:data:`cablecal.identify.params.RIG_GROUPS`) join the layout only where asked
for: ``groups=["compliance", "drum_layers"]`` frees them (``compliance_3x3``: each mount's
symmetric 3 x 3 compliance, ``u^T C u`` along its cable); ``groups="auto"`` identifies the
robot without them, with each, and with all (:data:`GROUP_CANDIDATES`), and keeps a set only
where its held-out CV
physics error beats the set without it by more than one standard error of the paired per-fold
differences (the discipline of ``regions="auto"`` and ``fit --physics``'s gate), else the
groups stay out (the robot of today's model).

Before the fit (:func:`rig_layout`): a drum group needs the config's ``[drum]`` (its nominal
change-overs and layer length); a winch whose commanded lengths never cross a change-over
cannot tell its step or its change-over: its entries are held at their prior with a warning.
After the fit (:func:`undetermined`): a group whose every entry the data leave at more than
half its prior variance (one payload and too little tension variation for a compliance) is
held at its prior, with a warning naming it, and the robot identified again without it.
"""

from __future__ import annotations

import dataclasses
import json
import math
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from cablecal.atomic import atomic_write_json, atomic_write_text
from cablecal.errors import InputError, NumericalError
from cablecal.identify.params import (
    DRUM_LAYERS,
    LOWER_BOUNDED,
    RIG_GROUPS,
    Layout,
    parse_fix,
    rig_sets,
    rig_size,
)
from cablecal.models.sidecar import sidecar_of
from cablecal.sim.rig import rig_deviations

__all__ = [
    "BOUNDED",
    "GROUP_CANDIDATES",
    "parse_groups",
    "rig_layout",
    "rig_nominal_parts",
    "undetermined",
    "choose_groups",
    "identify_groups",
]

COMPLIANCE = ("compliance_m_per_n",)
COMPLIANCES = ("compliance_m_per_n", "frame_compliance_m_per_n")
COMPLIANCE_3X3 = ("compliance_3x3_m_per_n",)
BOUNDED = (*LOWER_BOUNDED, *COMPLIANCES)
"""Groups the solve keeps at values >= 0 (each step projected): the physics takes a compliance
< 0 as 0, and a solve left below it walks on a slope the physics does not have."""
GROUP_CANDIDATES: tuple[tuple[str, ...], ...] = (
    (),
    COMPLIANCE,
    DRUM_LAYERS,
    COMPLIANCE + DRUM_LAYERS,
    COMPLIANCE_3X3,
)
"""The sets of rig groups ``groups="auto"`` identifies (the drum's only with a ``[drum]``)."""
PRIOR_SHARE = 0.5
"""A group is left to its prior where the data leave every entry at more than this share of
its prior variance (the parameter table's ``se`` against ``prior_sigma``)."""


def parse_groups(groups: Any) -> tuple[str, ...] | str:
    """``"auto"``, or the rig groups named (short names allowed, ``drum_layers`` for both drum
    groups).

    Raises:
      InputError: a group that is not a rig group (``param="groups"``).
    """
    items = [groups] if isinstance(groups, str) else list(groups or ())
    if [str(g).strip() for g in items] == ["auto"]:
        return "auto"
    out = parse_fix(items, param="groups")
    bad = [g for g in out if g not in RIG_GROUPS]
    if bad:
        raise InputError(
            f"{', '.join(bad)}: not a rig group; groups are auto, compliance, "
            "frame_compliance, drum_layers, compliance_3x3",
            param="groups",
        )
    return tuple(g for g in RIG_GROUPS if g in out)


def rig_layout(robot: Any, lengths_m: np.ndarray, layout: Layout) -> tuple[Layout, list[str]]:
    """``layout`` with the drum's nominal (``drum_geometry``) as its start, and the entries of
    winches whose commanded lengths ``lengths_m`` (N, n) never cross a change-over held.

    Raises:
      InputError: a drum group on a robot without ``[drum]``; ``compliance_3x3`` on a
        platform robot, or on a cable count where its entries number as many as another set
        of rig groups' (the sidecar could not tell them apart).
    """
    _check_3x3(robot, layout)
    if "drum_geometry" not in layout.shapes:
        return layout, []
    if robot.drum is None:
        raise InputError(
            "drum_layers needs the config's [drum] section (the nominal change-overs and "
            "the cable per layer)",
            param="groups",
        )
    start = layout.start.copy()
    at = [i for i, g in enumerate(layout.groups) if g == "drum_geometry"]
    if not np.any(start[at]):  # an init brings its own
        start[at] = rig_deviations(robot)["drum_geometry"]
    change, _, _, smooth = robot.drum
    free, warnings = layout.free.copy(), []
    top = np.max(np.asarray(lengths_m), axis=0)
    for i, c in enumerate(change):
        if top[i] < c - 3.0 * smooth:  # below the first change-over: one layer throughout
            for g in DRUM_LAYERS:
                free[layout.names.index(f"{g}[{i}]")] = False
            warnings.append(
                f"drum_layers: winch {i}'s commanded lengths (up to {top[i]:.3f} m) never "
                f"cross its change-over at {c:.3f} m; its drum_changeover_m and drum_step are "
                "held at their prior"
            )
    return dataclasses.replace(layout, base=start, free=free), warnings


def _check_3x3(robot: Any, layout: Layout) -> None:
    if "compliance_3x3_m_per_n" not in layout.shapes:
        return
    if robot.platform is not None:
        raise InputError("compliance_3x3: on a point-mass robot only", param="groups")
    n = robot.n_cables
    extra = tuple(g for g in RIG_GROUPS if g in layout.shapes)
    same = [s for s in rig_sets() if s != extra and rig_size(n, s) == rig_size(n, extra)]
    if same:
        raise InputError(
            f"compliance_3x3 with {', '.join(extra)} on {n} cables has as many entries as "
            f"{', '.join(same[0]) or 'no rig group'}; drop a group",
            param="groups",
        )


def rig_nominal_parts(robot: Any, layout: Layout) -> dict[str, np.ndarray]:
    """The parameter table's nominal values of the rig groups in ``layout`` (the drum's
    change-overs and steps from ``[drum]``, compliance 0, the held geometry 0: its estimate is
    the value)."""
    out = {}
    for g, shape in layout.shapes.items():
        if g in RIG_GROUPS or g == "drum_geometry":
            out[g] = np.zeros(int(np.prod(shape, dtype=int)))
    if "drum_geometry" in layout.shapes and robot.drum is not None:
        out["drum_changeover_m"] = np.asarray(robot.drum[0], np.float64)
        out["drum_step"] = np.asarray(robot.drum[1], np.float64)
    return out


def undetermined(table: list[dict[str, Any]], extra: tuple[str, ...]) -> list[str]:
    """The rig groups of ``extra`` whose every free entry the data leave at more than
    :data:`PRIOR_SHARE` of its prior variance (from the parameter table)."""
    out = []
    for g in extra:
        rows = [r for r in table if r["group"] == g and r["free"]]
        share = [(r["se"] / r["prior_sigma"]) ** 2 for r in rows if r["prior_sigma"]]
        if share and min(share) > PRIOR_SHARE:
            out.append(g)
    return out


def choose_groups(each: Callable[..., dict[str, Any]], *, out: Path, folds: int) -> dict[str, Any]:
    """``groups="auto"``: identify with every set of :data:`GROUP_CANDIDATES` and keep the
    set of the lowest CV physics MAE among those whose held-out rows' Euclidean physics errors
    beat the set without rig groups by more than their paired standard error (none beats it:
    no rig group). The chosen identification's files move to ``out``.

    Args:
      each: ``each(groups=SET, out=PATH) -> report``, the identification with every other
        option bound.
      out: the identified robot config to write.
      folds: the CV folds (the choice needs at least 2).

    Returns:
      The chosen report with ``groups_auto``: ``chosen`` (the groups), ``candidates`` (per set
      its CV physics MAE, its paired gain over no rig group and that gain's SE, mm, and
      whether it was kept); also in the sidecar.

    Raises:
      InputError: ``folds`` < 2.
    """
    if folds < 2:
        raise InputError(f"auto chooses by CV: needs folds >= 2 (got {folds})", param="groups")
    reports, errors, sets = {}, {}, []
    with tempfile.TemporaryDirectory(prefix="cablecal-groups-") as tmp:
        for k, s in enumerate(GROUP_CANDIDATES):
            path = Path(tmp) / f"candidate{k}.toml"
            try:
                reports[s] = (each(groups=s, out=path), path)
            except InputError as exc:  # a drum's sets without a [drum]: not candidates
                if set(s) & set(DRUM_LAYERS) and exc.param == "groups":
                    continue
                raise
            sets.append(s)
            held = json.loads(sidecar_of(path).read_text()).get("cv_residuals")
            errors[s] = None if not held else np.linalg.norm(held["residual_m"], axis=1) * 1e3
        scores = {s: float(r[0]["metrics"]["cv"]["physics"]["mae_mm"]) for s, r in reports.items()}
        chosen, table = _choose(sets, scores, errors)
        result, path = reports[chosen]
        moved = {"out": str(out), "sidecar": str(sidecar_of(out))}
        auto = {"chosen": list(chosen), "candidates": table}
        side = {**json.loads(sidecar_of(path).read_text()), **moved, "groups_auto": auto}
        atomic_write_text(out, path.read_text())
        atomic_write_json(sidecar_of(out), side)
    return {**result, **moved, "groups_auto": auto}


def _choose(sets, scores, errors) -> tuple[tuple[str, ...], list[dict[str, Any]]]:
    """The chosen set and the candidates' table (see :func:`choose_groups`)."""
    best, table = (), []
    for s in sets:
        a, b = errors.get(()), errors.get(s)
        if s and a is not None and b is not None and a.shape == b.shape:
            d = a - b
            gain, se = float(np.mean(d)), float(np.std(d, ddof=1) / math.sqrt(len(d)))
        else:  # no held-out rows kept (too many rows): the CV MAEs' difference alone
            gain, se = (scores[()] - scores[s], 0.0) if s else (0.0, 0.0)
        if s and gain > se and scores[s] < scores[best]:
            best = s
        table.append({"groups": list(s), "cv_mae_mm": scores[s], "gain_mm": gain, "se_mm": se})
    for r in table:
        r["kept"] = tuple(r["groups"]) == best
    return best, table


def identify_groups(
    each: Callable[..., dict[str, Any]],
    groups: Any,
    *,
    out: Path,
    folds: int,
    fix: tuple[str, ...] | list[str],
) -> dict[str, Any]:
    """``identify(groups=...)``: the rig groups named (identified, then any the data leave to
    their prior held there, :func:`undetermined`, and the robot identified again), or
    ``"auto"`` (:func:`choose_groups` over the named path).

    Args:
      each: ``each(extra=GROUPS, out=PATH, fix=GROUPS) -> report``, the identification with
        every other option bound (:func:`cablecal.identify.run.identify_robot`).
      groups: ``"auto"`` or rig group names (:func:`parse_groups`).
      out: the identified robot config to write.
      folds: the CV folds.
      fix: the groups the user holds.
    """
    parsed = parse_groups(groups)

    def named(extra: tuple[str, ...], path: Path) -> dict[str, Any]:
        try:
            rep = each(extra=extra, out=path, fix=tuple(fix))
            held = undetermined(rep["parameters"], tuple(g for g in extra if g not in fix))
            why = f"each entry keeps more than {PRIOR_SHARE:.0%} of its prior variance"
        except NumericalError as exc:  # the compliances are the groups EA can trade with
            held = [g for g in extra if g in COMPLIANCES + COMPLIANCE_3X3 and g not in fix]
            if not held:
                raise
            why = f"the solve with it free failed: {exc}"
        if not held:
            return rep
        rep = each(extra=extra, out=path, fix=(*fix, *held))
        notes = [
            f"{g}: the data do not determine it ({why}: one payload and too little tension "
            "variation, or too few rows); held at its prior"
            for g in held
        ]
        rep["warnings"] = notes + rep["warnings"]
        side = json.loads(sidecar_of(path).read_text())
        atomic_write_json(sidecar_of(path), {**side, "warnings": rep["warnings"]})
        return rep

    if parsed != "auto":
        return named(parsed, Path(out))
    each_set = lambda groups, out: named(groups, out)  # noqa: E731
    return choose_groups(each_set, out=Path(out), folds=folds)
