"""What a large rig adds to the point mass's cables: compliant mounts and multi-layer drums.

**Mount compliance.** Each anchor's mount (or the whole frame) yields under its cable's tension
``T``: the pulley moves by ``c T`` along the cable's free span, towards the payload (``c``,
m/N: the anchor's ``[errors] anchor_compliance_m_per_n`` plus the shared
``frame_compliance_m_per_n``). A mount that yields along the span keeps the span's line (and a
pulley's wrap), so the geometric length from the moved exit is the rigid one minus ``c T``, and
``T = k (len - c T - L)`` with ``k = EA / L`` gives ``T = (len - L) / (L / EA + c)``: a spring in
series with the cable, of stiffness :func:`series_stiffness`. That is exact for straight cables
(with or without pulleys) and for an isotropic mount too (its deflection is along its force,
the cable's tension); the oracle, the settle and the identified physics all use it. On a
catenary the tension varies along the cable; the identified physics then uses the same series
form through an effective EA (:func:`effective_ea_n`), exact to first order in the sag.

**Drum layers.** On a multi-layer drum the cable paid out per turn steps at each layer
change-over. The controller's winch model is linear (scale, homing, curve); the true winch pays
out ``step * sum_k ramp(L - changeover - k * layer)`` more for a commanded length ``L``
(:func:`layer_length_m`): change-overs every ``layer_m`` of cable from the first one, each adding
``step`` to the length per commanded metre (the radius grows by a cable diameter per layer);
``ramp`` is the kink ``max(u, 0)``, or with ``smooth_m`` > 0 the softplus ``s log(1 + e^(u/s))``
(a change-over spread over a few turns). The optional ``[drum]`` config section holds it.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from cablecal.errors import ConfigError

__all__ = [
    "DRUM_CHANGEOVERS",
    "DRUM_KEYS",
    "DrumLayers",
    "series_stiffness",
    "effective_ea_n",
    "layer_length_m",
    "parse_drum",
    "compliance_of",
    "rig_deviations",
]

DRUM_CHANGEOVERS = 16
"""Change-overs modelled from the first one on (at ``changeover + k * layer``, k < 16): more
than any winch of a robot crosses (16 layers of at least 0.5 m)."""
MIN_LAYER_M = 0.5
"""The shortest cable length per layer accepted (m)."""

DRUM_KEYS: dict[str, tuple[str, Any]] = {
    "changeover_m": ("vecn", "REQ"),
    "layer_m": ("pos", "REQ"),
    "step": ("numorvec", 0.0),
    "smooth_m": ("nonneg", 0.0),
}
"""The optional ``[drum]`` section: per winch the commanded length of its first change-over
(m), the cable per layer (m), the relative length-per-turn step at each change-over (one for
all winches or one per winch) and the smoothing width (m, 0: a kink)."""

DrumLayers = tuple[tuple[float, ...], tuple[float, ...], float, float]
"""``(changeover_m (n,), step (n,), layer_m, smooth_m)``: a robot's drums (static, hashable)."""


def series_stiffness(rest_m: jax.Array, ea_n: jax.Array, compliance: jax.Array) -> jax.Array:
    """(..., n) stiffness (N/m) of a cable of rest length ``rest_m`` and stiffness ``ea_n``
    in series with its mount's compliance (m/N): ``1 / (L / EA + c)``."""
    return 1.0 / (rest_m / ea_n + compliance)


def effective_ea_n(rest_m: jax.Array, ea_n: jax.Array, compliance: jax.Array) -> jax.Array:
    """(..., n) the EA (N) whose cable alone is as stiff as the cable and its mount:
    ``L / (L / EA + c)``."""
    return rest_m / (rest_m / ea_n + compliance)


def _ramp(u: jax.Array, smooth_m: jax.Array | float) -> jax.Array:
    s = jnp.maximum(jnp.asarray(smooth_m, u.dtype), 1e-12)
    soft = s * jax.nn.softplus(u / s)
    return jnp.where(jnp.asarray(smooth_m) > 0.0, soft, jnp.maximum(u, 0.0))


def layer_length_m(
    lengths_m: jax.Array,
    changeover_m: jax.Array,
    step: jax.Array,
    layer_m: jax.Array | float,
    smooth_m: jax.Array | float = 0.0,
) -> jax.Array:
    """(..., n) the length (m) the layers add to what winches pay out for commanded
    ``lengths_m`` (..., n): ``step * sum_k ramp(L - changeover - k * layer_m)``.

    Args:
      lengths_m: (..., n) commanded lengths (m).
      changeover_m: (n,) or (..., n) first change-over of each winch (m).
      step: (n,) or (..., n) relative step of the length per turn at each change-over.
      layer_m: () cable per layer (m).
      smooth_m: () smoothing width (m); 0: a kink at each change-over.

    Example:
      >>> float(layer_length_m(jnp.array([3.0]), jnp.array([1.0]), jnp.array([0.01]), 1.5)[0])
      0.025
    """
    k = jnp.arange(DRUM_CHANGEOVERS, dtype=lengths_m.dtype)
    u = lengths_m[..., None] - jnp.asarray(changeover_m)[..., None] - k * layer_m
    return jnp.asarray(step) * jnp.sum(_ramp(u, smooth_m), axis=-1)


def parse_drum(table: dict[str, Any], n: int, source: str) -> DrumLayers:
    """The checked ``[drum]`` section (as parsed by the schema) of a robot of ``n`` winches.

    Raises:
      ConfigError: a list of the wrong length, a layer shorter than :data:`MIN_LAYER_M`.
    """
    change = np.asarray(table["changeover_m"], np.float64)
    for key in ("changeover_m", "step"):
        v = np.asarray(table[key])
        if v.ndim == 1 and v.shape != (n,):
            raise ConfigError(f"{source}: key 'drum.{key}' must have {n} numbers, got {v.size}")
    step = np.broadcast_to(np.asarray(table["step"], np.float64), change.shape)
    if table["layer_m"] < MIN_LAYER_M:
        raise ConfigError(
            f"{source}: key 'drum.layer_m' must be >= {MIN_LAYER_M} m, got {table['layer_m']}"
        )
    return (
        tuple(float(x) for x in change),
        tuple(float(x) for x in step),
        float(table["layer_m"]),
        float(table["smooth_m"]),
    )


def compliance_of(errors: dict[str, Any], n: int, source: str) -> tuple[float, ...] | None:
    """(n,) each mount's compliance (m/N) from ``[errors]``: ``anchor_compliance_m_per_n``
    plus ``frame_compliance_m_per_n``; None where the config gives neither (a rigid frame).

    Raises:
      ConfigError: a list of the wrong length or a negative compliance.
    """
    per, shared = errors.get("anchor_compliance_m_per_n"), errors.get("frame_compliance_m_per_n")
    if per is None and shared is None:
        return None
    c = np.zeros(n) if per is None else np.asarray(per, np.float64)
    if c.shape != (n,):
        raise ConfigError(
            f"{source}: key 'errors.anchor_compliance_m_per_n' must have {n} numbers, got {c.size}"
        )
    if np.any(c < 0):
        raise ConfigError(f"{source}: key 'errors.anchor_compliance_m_per_n' must be >= 0")
    return tuple(float(x) for x in c + (shared or 0.0))


def rig_deviations(robot: Any) -> dict[str, np.ndarray]:
    """The rig groups of a robot config's true robot (its ``[errors]`` compliance and its
    ``[drum]``) as deviations (:data:`cablecal.models.physics_values.RIG_GROUPS`); empty for a
    rigid robot with single-layer drums."""
    out: dict[str, np.ndarray] = {}
    if robot.errors.compliance_m_per_n is not None:
        out["compliance_m_per_n"] = np.asarray(robot.errors.compliance_m_per_n, np.float64)
    if robot.drum is not None:
        change, step, layer, smooth = robot.drum
        n = len(change)
        out |= {"drum_changeover_m": np.zeros(n), "drum_step": np.zeros(n)}
        out["drum_geometry"] = np.array([*change, *step, layer, smooth], np.float64)
    return out
