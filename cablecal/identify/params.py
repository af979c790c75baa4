"""The identified parameters: groups, priors, ``fix``, and the flat vector the solver moves.

Every parameter is a *deviation* from the nominal robot config (so the nominal is all zeros):

============================  =====  ================================================  =========
group                         size   meaning                                           prior 1 s
============================  =====  ================================================  =========
``anchor_m``                  n x 3  pulley entry point offsets (m)                    0.01
``winch_scale``               n      paid-out rest = (1 + scale) * commanded + homing  0.002
``winch_homing_m``            n      winch zero offsets (m)                            0.005
``winch_curve``               n      rest += curve * (commanded - reference)^2         0.002
                                     (1/m): a length error that grows with the square
                                     of the paid-out change (drum layering, spooling)
``ea_rel``                    1      log(EA / EA_nominal)                              0.3
``attach_offset_m``           3      cable attachment point offset (m)                 0.01
``pulley_radius_m``           1      pulley radius offset (m); radius kept >= 0        0.01
``weight_n_per_m``            1      cable weight offset (N/m); weight kept >= 0       0.5
``frame``                     6      tracker -> robot correction: rotation vector      flat
                                     (rad), translation (m)
``attachment_m``              n x 3  platform attachment point offsets (m)             0.01
``com_m``                     3      the platform's centre of mass offset (m)          0.01
``tool_m``                    3      tool point offset (m)                             0.01
``compliance_m_per_n``        n      each mount's compliance along its cable (m/N)     1e-5
``frame_compliance_m_per_n``  1      the frame's, shared by every mount (m/N)          1e-5
``drum_changeover_m``         n      first drum layer change-over offset (m)           0.1
``drum_step``                 n      length-per-turn step offset at each change-over   0.005
``compliance_3x3_m_per_n``    n x 6  each mount's symmetric 3 x 3 compliance (xx, yy,  1e-5
                                     zz, xy, xz, yz; m/N): ``u^T C u`` along the
                                     cable, in series with it (may be
                                     < 0: stiffer than EA that way)
============================  =====  ================================================  =========

The platform groups (:data:`cablecal.models.platform_physics.PLATFORM_GROUPS`, platform frame)
exist only for a robot with a ``[platform]``, after ``frame``; there the attachment offsets'
rigid motion is projected out (:func:`deviations_of`: the platform frame is the attachment
points').

The last five, a large rig's (:data:`RIG_GROUPS`, :mod:`cablecal.sim.rig`), are in the layout
only where asked for (``extra``; ``drum_layers`` names the drum's two), after every other
group; the drum's come with ``drum_geometry`` (2n + 2, always held: the config's ``[drum]``
change-overs, steps, layer length and smoothing width, what the offsets add to). The
compliances are kept >= 0 (the mount's plus the frame's).

With measurement stations (:mod:`cablecal.identify.stations`) the ``frame`` group is held and
``station_frame`` (S x 7, flat) gives each of the S stations its own frame: rotation vector
(rad), translation (m) and log scale (held at 0 for rigid frames and for the default
station), after the group above.

Priors are independent Gaussians centred on the nominal (deviation 0) with the 1-sigma spreads
above (``inf``: flat). The solver works in scaled units ``z = deviation / scale`` with ``scale``
the prior sigma (or :data:`FLAT_SCALES` for flat priors), so a prior residual is ``z`` itself.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import jax.numpy as jnp
import numpy as np

from cablecal.errors import InputError
from cablecal.identify.rigshapes import DRUM_LAYERS, rig_of_size, rig_sets, rig_shapes, rig_size
from cablecal.models.physics_values import RIG_GROUPS
from cablecal.models.platform_physics import PLATFORM_GROUPS, PlatformNominal

__all__ = [
    "GROUPS",
    "RIG_GROUPS",
    "DRUM_LAYERS",
    "DEFAULT_PRIORS",
    "FLAT_SCALES",
    "UNITS",
    "Layout",
    "group_shapes",
    "unflatten",
    "parse_fix",
    "parse_priors",
    "make_layout",
    "deviations_of",
    "COMPLIANCE_3X3_KEYS",
    "rig_sets",
    "rig_size",
]

GROUPS = (
    "anchor_m",
    "winch_scale",
    "winch_homing_m",
    "winch_curve",
    "ea_rel",
    "attach_offset_m",
    "pulley_radius_m",
    "weight_n_per_m",
    "frame",
)
DEFAULT_PRIORS = {
    "anchor_m": 0.01,
    "winch_scale": 0.002,
    "winch_homing_m": 0.005,
    "winch_curve": 0.002,
    "ea_rel": 0.3,
    "attach_offset_m": 0.01,
    "pulley_radius_m": 0.01,
    "weight_n_per_m": 0.5,
    "frame": math.inf,
    "attachment_m": 0.01,
    "com_m": 0.01,
    "tool_m": 0.01,
    "compliance_m_per_n": 1e-5,
    "frame_compliance_m_per_n": 1e-5,
    "drum_changeover_m": 0.1,
    "drum_step": 0.005,
    "compliance_3x3_m_per_n": 1e-5,
}
"""Expected spreads (1 sigma) of the deviations from nominal, in each group's unit."""
FLAT_SCALES = {"frame": (1e-3, 1e-3, 1e-3, 1e-3, 1e-3, 1e-3), "station_frame": (1e-3,) * 7}
"""Solver scales of flat-prior entries: 1 mrad and 1 mm for the frame."""
UNITS = {
    "anchor_m": "m",
    "winch_scale": "1",
    "winch_homing_m": "m",
    "winch_curve": "1/m",
    "ea_rel": "log",
    "attach_offset_m": "m",
    "pulley_radius_m": "m",
    "weight_n_per_m": "N/m",
    "frame": "rad|m",
    "attachment_m": "m",
    "com_m": "m",
    "tool_m": "m",
    "compliance_m_per_n": "m/N",
    "frame_compliance_m_per_n": "m/N",
    "drum_changeover_m": "m",
    "drum_step": "1",
    "compliance_3x3_m_per_n": "m/N",
    "drum_geometry": "m|1",
}
_RIG_ALIASES = {
    "compliance": "compliance_m_per_n",
    "frame_compliance": "frame_compliance_m_per_n",
    "compliance_3x3": "compliance_3x3_m_per_n",
}
COMPLIANCE_3X3_KEYS = ("xx", "yy", "zz", "xy", "xz", "yz")
"""The entries of a mount's symmetric 3 x 3 compliance, in the group's order."""
LOWER_BOUNDED = ("pulley_radius_m", "weight_n_per_m")
"""Groups whose *value* (nominal + deviation) must stay >= 0 (projected after each step)."""


def _alias(name: str, param: str) -> str:
    """Canonical group name: ``anchor`` -> ``anchor_m``, ``ea`` -> ``ea_rel``, ``curve`` ->
    ``winch_curve``, ``weight`` ...; an unknown one is refused naming ``param`` (the argument
    that gave it)."""
    name = name.strip()
    if name in GROUPS + PLATFORM_GROUPS + RIG_GROUPS:
        return name
    if name in _RIG_ALIASES:
        return _RIG_ALIASES[name]
    for g in GROUPS + PLATFORM_GROUPS:
        parts = g.split("_")
        if g.rsplit("_", 1)[0] == name or parts[0] == name or parts[1:2] == [name]:
            return g
    for g in RIG_GROUPS:
        if name == g.split("_")[1] and g.startswith("drum"):
            return g
    raise InputError(
        f"unknown parameter group {name!r}; groups are {', '.join(GROUPS)}, on a large rig "
        f"{', '.join(RIG_GROUPS)} (drum_layers: both drum groups), and on a platform robot "
        f"{', '.join(PLATFORM_GROUPS)}",
        param=param,
    )


def parse_fix(names: list[str] | tuple[str, ...] | None, param: str = "fix") -> tuple[str, ...]:
    """Parameter groups from names (``anchor_m`` or the short ``anchor``; commas ok): those to
    hold at nominal (``fix``), or to estimate again (``free``).

    Raises:
      InputError: an unknown group (the message lists the groups; named by ``param``).
    """
    out: list[str] = []
    for item in names or ():
        for part in str(item).split(","):
            if part.strip() in ("drum_layers", "layers", "drum"):
                out += [g for g in DRUM_LAYERS if g not in out]
            elif part.strip():
                g = _alias(part, param=param)
                if g not in out:
                    out.append(g)
    return tuple(out)


def parse_priors(specs: list[str] | tuple[str, ...] | dict[str, float] | None) -> dict[str, float]:
    """Prior spreads: the defaults updated by ``NAME=SIGMA`` items (``inf`` = flat).

    Raises:
      InputError: unknown group, malformed item, or a sigma that is not > 0
        (``param="priors"``).
    """
    priors = dict(DEFAULT_PRIORS)
    if isinstance(specs, dict):
        items = [f"{k}={v}" for k, v in specs.items()]
    else:
        items = [p for s in specs or () for p in str(s).split(",") if p.strip()]
    for item in items:
        if "=" not in item:
            raise InputError(f"expected NAME=SIGMA, got {item!r}", param="priors")
        name, value = item.split("=", 1)
        try:
            sigma = float(value)
        except ValueError:
            raise InputError(f"{name.strip()}: not a number: {value!r}", param="priors") from None
        if not sigma > 0:
            raise InputError(
                f"{name.strip()}: sigma must be > 0 (fix the group to hold it)", param="priors"
            )
        priors[_alias(name, param="priors")] = sigma
    return priors


@dataclasses.dataclass(frozen=True)
class Layout:
    """Where each group lives in the flat vector, which entries are free, and their scales.

    Attributes:
      shapes: group -> shape of its deviation array.
      names: (P,) one label per scalar (``anchor_m[2].z``, ``ea_rel``, ``frame.tx``).
      groups: (P,) the group of each scalar.
      free: (P,) bool, the scalars the solver moves.
      scale: (P,) solver scale of each scalar (its prior sigma, or the flat scale).
      prior: (P,) prior sigma (inf: flat).
      base: (P,) deviations the solve starts from, and its priors are centred on (physical
        units; None: the nominal, all zeros). A free entry is ``base + z * scale``.
    """

    shapes: dict[str, tuple[int, ...]]
    names: tuple[str, ...]
    groups: tuple[str, ...]
    free: np.ndarray
    scale: np.ndarray
    prior: np.ndarray
    base: np.ndarray | None = None

    @property
    def start(self) -> np.ndarray:
        """(P,) the start deviations (:attr:`base`, zeros when None)."""
        return np.zeros(len(self.names)) if self.base is None else np.asarray(self.base)

    @property
    def n_free(self) -> int:
        """Number of free scalars."""
        return int(self.free.sum())

    def unflatten(self, full: jnp.ndarray) -> dict[str, jnp.ndarray]:
        """Group -> deviation array from the (P,) full vector (physical units)."""
        return unflatten(self.shapes, full)


def group_shapes(
    n_cables: int, n_stations: int = 0, platform: bool = False, extra: tuple[str, ...] = ()
) -> dict[str, tuple[int, ...]]:
    """Group -> shape of its deviation array, in the flat vector's order (:data:`GROUPS`, the
    platform groups where ``platform``, ``station_frame`` (S, 7) with ``n_stations`` S > 0,
    then the rig groups ``extra``, :func:`rig_shapes`)."""
    n = n_cables
    shapes = {
        "anchor_m": (n, 3),
        "winch_scale": (n,),
        "winch_homing_m": (n,),
        "winch_curve": (n,),
        "ea_rel": (),
        "attach_offset_m": (3,),
        "pulley_radius_m": (),
        "weight_n_per_m": (),
        "frame": (6,),
    }
    assert tuple(shapes) == GROUPS
    if platform:
        shapes |= {"attachment_m": (n, 3), "com_m": (3,), "tool_m": (3,)}
    if n_stations:
        shapes["station_frame"] = (n_stations, 7)
    return shapes | rig_shapes(n, extra)


def deviations_of(
    nom: Any, n_cables: int, full: jnp.ndarray, n_stations: int = 0
) -> dict[str, jnp.ndarray]:
    """Group -> deviation array of the (P,) full vector for the nominal values ``nom``; on a
    platform (:class:`~cablecal.models.platform_physics.PlatformNominal`) the attachment and tool
    offsets with the attachments' rigid motion taken away (``nom.gauge``). The rig groups
    are those whose sizes add up to the entries past the others (:func:`rig_shapes`)."""
    platform = isinstance(nom, PlatformNominal)
    shapes = group_shapes(n_cables, n_stations, platform)
    size = sum(int(np.prod(s, dtype=int)) for s in shapes.values())
    extra = rig_of_size(n_cables, int(full.shape[0]) - size) if full.shape[0] > size else ()
    dev = unflatten(group_shapes(n_cables, n_stations, platform, extra), full)
    if platform:
        flat = nom.gauge @ jnp.concatenate([dev["attachment_m"].reshape(-1), dev["tool_m"]])
        dev["attachment_m"], dev["tool_m"] = flat[:-3].reshape(-1, 3), flat[-3:]
    return dev


def unflatten(shapes: dict[str, tuple[int, ...]], full: jnp.ndarray) -> dict[str, jnp.ndarray]:
    """Group -> deviation array from the (P,) full vector laid out as ``shapes``."""
    out, i = {}, 0
    for g, shape in shapes.items():
        size = int(np.prod(shape, dtype=int))
        out[g] = full[i : i + size].reshape(shape)
        i += size
    return out


def make_layout(
    n_cables: int,
    fix: tuple[str, ...],
    priors: dict[str, float],
    stations: tuple[str, ...] = (),
    free_scale: bool = False,
    default_station: str | None = None,
    platform: bool = False,
    extra: tuple[str, ...] = (),
) -> Layout:
    """The layout for ``n_cables`` cables with ``fix`` groups held and ``priors`` spreads;
    with ``stations`` (labels, two or more) one frame per station instead of ``frame``, with
    its scale free when ``free_scale`` (but the ``default_station``'s: the tracker is metric,
    the other stations' scales are relative to it); ``platform``: with the platform groups;
    ``extra``: with those rig groups (:data:`RIG_GROUPS`; ``drum_geometry`` held)."""
    shapes = group_shapes(n_cables, len(stations), platform, extra)
    names, groups, scale, prior = [], [], [], []
    for g, shape in shapes.items():
        if g == "anchor_m":
            labels = [f"anchor_m[{i}].{ax}" for i in range(n_cables) for ax in "xyz"]
        elif g in ("winch_scale", "winch_homing_m", "winch_curve", *DRUM_LAYERS) or (
            g == "compliance_m_per_n"
        ):
            labels = [f"{g}[{i}]" for i in range(n_cables)]
        elif g == "attach_offset_m":
            labels = [f"attach_offset_m.{ax}" for ax in "xyz"]
        elif g == "attachment_m":
            labels = [f"attachment_m[{i}].{ax}" for i in range(n_cables) for ax in "xyz"]
        elif g in ("com_m", "tool_m"):
            labels = [f"{g}.{ax}" for ax in "xyz"]
        elif g == "frame":
            labels = [f"frame.{k}" for k in ("rx", "ry", "rz", "tx", "ty", "tz")]
        elif g == "compliance_3x3_m_per_n":
            labels = [f"{g}[{i}].{k}" for i in range(n_cables) for k in COMPLIANCE_3X3_KEYS]
        elif g == "drum_geometry":
            n = n_cables
            labels = [f"drum_geometry.changeover_m[{i}]" for i in range(n)]
            labels += [f"drum_geometry.step[{i}]" for i in range(n)] + [
                "drum_geometry.layer_m",
                "drum_geometry.smooth_m",
            ]
        elif g == "station_frame":
            keys = ("rx", "ry", "rz", "tx", "ty", "tz", "s")
            labels = [f"station_frame[{st}].{k}" for st in stations for k in keys]
        else:
            labels = [g]
        sigma = priors.get(g, math.inf)
        flat = FLAT_SCALES.get(g, (1e-3,) * len(labels))
        for j, lab in enumerate(labels):
            names.append(lab)
            groups.append(g)
            prior.append(sigma)
            scale.append(sigma if math.isfinite(sigma) else flat[j % len(flat)])
        assert len(labels) == int(np.prod(shape, dtype=int))
    free = np.array([g not in fix and g != "drum_geometry" for g in groups])
    if stations:
        names_a = np.asarray(names)
        free &= np.asarray(groups) != "frame"  # each station has its own
        free &= np.asarray([g != "station_frame" or "frame" not in fix for g in groups])
        scales = np.char.endswith(names_a.astype(str), ".s")
        if not free_scale:
            free &= ~scales
        free &= names_a != f"station_frame[{default_station}].s"
    return Layout(shapes, tuple(names), tuple(groups), free, np.array(scale), np.array(prior))
