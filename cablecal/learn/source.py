"""The source model of a warm start, as the warm-start strategies see it.

Member ``i`` of a fit starts from source member ``i % K``; the closed-form strategies
(:mod:`cablecal.learn.strategies`) read the source's output, its last-layer features and its
output layer on the rows (:class:`cablecal.learn.strategies.SourceView`).
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from cablecal.learn.strategies import SourceView
from cablecal.models.mlp import head_features, member, output_layer, predict_members
from cablecal.models.modeldir import Compensator

__all__ = ["source_member", "source_view"]

_head_features = jax.jit(head_features, static_argnums=0)


def source_member(src: Compensator, i: int) -> Any:
    """Weights of member ``i % K`` of the source model."""
    return member(src.params, i % src.ensemble)


def source_view(src: Compensator, graphdef: Any, xn: np.ndarray, i: int) -> SourceView:
    """What closed-form strategies see of source member ``i`` on standardised inputs ``xn``
    (N, C): its standardised output, its head features and its output layer."""
    p = source_member(src, i)
    k = i % src.ensemble
    one = jax.tree.map(lambda a: a[None], p)
    post = jnp.asarray(src.post[k : k + 1], jnp.float32)
    xj = jnp.asarray(xn, jnp.float32)
    fn = np.asarray(predict_members(graphdef, one, post, xj)[0], np.float64)
    h = np.asarray(_head_features(graphdef, p, xj), np.float64)
    return SourceView(xn, fn, h, output_layer(p))
