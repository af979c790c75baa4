"""A network ensemble's weights as flat arrays: what a model directory's msgpack files hold.

``{"layers/0/kernel": (K, 3, 64), ...}`` (K = ensemble size; float32) and back, checked against
the architecture's template (:mod:`cablecal.models.mlp`). The position model's
``weights.msgpack`` and an orientation model's ``orientation.msgpack``
(:mod:`cablecal.models.modeldir`) both use it.
"""

from __future__ import annotations

from typing import Any

import jax
import numpy as np
from flax import nnx

from cablecal.models.mlp import ModelConfig, abstract_of

__all__ = ["template_state", "params_to_flat", "flat_to_params"]


def _key(path: tuple[Any, ...]) -> str:
    parts = []
    for p in path:
        parts.append(str(getattr(p, "key", getattr(p, "idx", p))))
    return "/".join(parts)


def template_state(cfg: ModelConfig, ensemble: int = 1) -> tuple[Any, Any]:
    """(graphdef, params) of ``cfg`` with a leading ensemble axis of size ``ensemble``."""
    graphdef, state = abstract_of(cfg)
    stacked = jax.tree.map(lambda a: np.zeros((ensemble, *a.shape), a.dtype), state)
    return graphdef, stacked


def params_to_flat(params: Any) -> dict[str, np.ndarray]:
    """nnx.State (any leading axes) -> {"layers/0/kernel": array, ...}."""
    pure = nnx.to_pure_dict(params)
    leaves = jax.tree_util.tree_flatten_with_path(pure)[0]
    return {_key(path): np.asarray(v, dtype=np.float32) for path, v in leaves}


def flat_to_params(cfg: ModelConfig, flat: dict[str, Any], ensemble: int) -> Any:
    """Inverse of :func:`params_to_flat`; ValueError on a missing key or a wrong shape."""
    _, template = template_state(cfg, ensemble)
    pure = nnx.to_pure_dict(template)
    leaves, treedef = jax.tree_util.tree_flatten_with_path(pure)
    new = []
    for path, ref in leaves:
        k = _key(path)
        if k not in flat:
            raise ValueError(f"weights lack {k!r}")
        v = np.asarray(flat[k], dtype=np.float32)
        if v.shape != ref.shape:
            raise ValueError(f"weights {k!r} have shape {v.shape}, architecture needs {ref.shape}")
        new.append(v)
    nnx.replace_by_pure_dict(template, jax.tree_util.tree_unflatten(treedef, new))
    return template
