"""The rig groups' entries in the flat parameter vector: their shapes, the sets a layout can
hold, and which set a vector of a given length holds (:mod:`cablecal.identify.params`)."""

from __future__ import annotations

import numpy as np

from cablecal.models.physics_values import RIG_GROUPS

__all__ = ["DRUM_LAYERS", "rig_shapes", "rig_sets", "rig_size", "rig_of_size"]

DRUM_LAYERS = ("drum_changeover_m", "drum_step")
"""The drum layers' groups, named together ``drum_layers`` (or ``layers``, ``drum``)."""


def rig_shapes(n_cables: int, extra: tuple[str, ...]) -> dict[str, tuple[int, ...]]:
    """The shapes of the rig groups ``extra`` (in :data:`RIG_GROUPS`' order; the drum's with
    ``drum_geometry``)."""
    n, out = n_cables, {}
    for g in RIG_GROUPS:
        if g in extra:
            out[g] = {"frame_compliance_m_per_n": (), "compliance_3x3_m_per_n": (n, 6)}.get(g, (n,))
    if any(g in extra for g in DRUM_LAYERS):
        out["drum_geometry"] = (2 * n + 2,)
    return out


def rig_sets() -> tuple[tuple[str, ...], ...]:
    """Every set of rig groups a layout can hold (the drum's two together), in
    :data:`RIG_GROUPS`' order; the sets without ``compliance_3x3_m_per_n`` first."""
    c, f, k = ("compliance_m_per_n",), ("frame_compliance_m_per_n",), ("compliance_3x3_m_per_n",)
    base = ((), c, f, DRUM_LAYERS, c + f, c + DRUM_LAYERS, f + DRUM_LAYERS, c + f + DRUM_LAYERS)
    return base + tuple(s + k for s in base)


def rig_size(n_cables: int, extra: tuple[str, ...]) -> int:
    """The entries the rig groups ``extra`` add to the flat vector (with ``drum_geometry``)."""
    return sum(int(np.prod(s, dtype=int)) for s in rig_shapes(n_cables, extra).values())


def rig_of_size(n_cables: int, size: int) -> tuple[str, ...]:
    """The rig groups whose entries number ``size`` (the flat vector past the other groups;
    :func:`rig_sets` in order, so a 3 x 3 set whose size another set shares is read as that
    one: :func:`cablecal.identify.rigphysics.rig_layout` refuses such a 3 x 3 set)."""
    for extra in rig_sets():
        if rig_size(n_cables, extra) == size:
            return extra
    raise ValueError(f"{size} entries past the groups: no set of rig groups has as many")
