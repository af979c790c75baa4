"""The compensator: a Flax NNX MLP with input/output scalers, and the linear baseline.

Direction (see docs/DESIGN.md): the inverse map. Input p = a reached/desired position (m, robot
frame); output e(p) = command - reached (m). The command for a desired target t is t + e(t).

The full prediction of one network is::

    xn = (p - in.mean) / in.std                      # (N, 3) standardised input
    fn = net(xn)                                     # (N, 3) standardised output
    e  = out.mean + out.std * (fn + phi @ post)      # (N, 3) metres
    phi = [fn, xn, 1]                                # (N, 7) post-correction features

``post`` (7, 3) is zero for a fresh network; the warm-start strategies ``offset`` and ``affine``
fit only ``post`` and leave the network weights untouched.

Payload-aware networks (``n_in = 4``; the 4th input is ``q = m / m_ref``, the payload over the
mean training payload, :func:`cablecal.learn.payload.input_scaler`) with a ``payload_basis``
feed only x, y, z through the hidden layers and read the payload through K node payloads
``q_1..q_K`` (``payload_nodes``, K <= 3, trained payloads): the output layer gives K fields and
``net(xn) = sum_j L_j(q) f_j(x, y, z)``, where ``L_j`` are the interpolation weights through
the nodes (``L_j(q_i) = 1 if i == j else 0``) within the family ``1, q, 1/q`` (``"inverse"``:
errors of elastic cables go with the payload and its inverse) or ``1, q, q**2``
(``"quadratic"``), cut to K terms. So ``f_j`` is the field at node payload j (a well-conditioned
fit of K fields on one trunk), and at every position the error is one such curve of the
payload, which cannot wiggle between the nodes.
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import nnx

__all__ = [
    "PAYLOAD_BASES",
    "payload_basis",
    "ACTIVATIONS",
    "ModelConfig",
    "MLP",
    "create_model",
    "n_post",
    "post_features",
    "graphdef_of",
    "abstract_of",
    "state_of",
    "stack_states",
    "member",
    "apply_network",
    "head_features",
    "output_layer",
    "with_output_layer",
    "predict_standardised",
    "predict_members",
]

ACTIVATIONS: dict[str, Callable[[jax.Array], jax.Array]] = {
    "tanh": jnp.tanh,
    "relu": jax.nn.relu,
    "gelu": jax.nn.gelu,
    "silu": jax.nn.silu,
    "softplus": jax.nn.softplus,
}


def n_post(n_in: int) -> int:
    """Post-correction features of a network with ``n_in`` inputs: 3 outputs, the inputs, 1."""
    return 3 + int(n_in) + 1


@dataclasses.dataclass(frozen=True)
class ModelConfig:
    """Architecture of the MLP (enough to rebuild it).

    Attributes:
      hidden: widths of the hidden layers, e.g. (64, 64); () is an affine map.
      activation: a key of :data:`ACTIVATIONS`.
      n_in: input size (3: x, y, z in m; 4: x, y, z in m and payload in kg; 6 and 7: the
        commanded orientation rx, ry, rz in rad after x, y, z: :mod:`cablecal.models.inputs`).
      n_out: output size (3: error x, y, z in m).
      payload_basis: with n_in = 4 or 7, how the payload enters (module docstring): "inverse",
        "quadratic", or "" (a plain input of the hidden layers).
    """

    hidden: tuple[int, ...] = (64, 64)
    activation: str = "tanh"
    n_in: int = 3
    n_out: int = 3
    payload_basis: str = ""
    payload_nodes: tuple[float, ...] = ()

    def __post_init__(self) -> None:
        if self.activation not in ACTIVATIONS:
            raise ValueError(f"unknown activation {self.activation!r}; use {sorted(ACTIVATIONS)}")
        if any(int(h) < 1 for h in self.hidden):
            raise ValueError(f"hidden widths must be >= 1, got {self.hidden}")
        object.__setattr__(self, "payload_nodes", tuple(float(v) for v in self.payload_nodes))
        ok = not self.payload_basis or (self.n_in in (4, 7) and 1 <= len(self.payload_nodes) <= 3)
        if self.payload_basis not in PAYLOAD_BASES or not ok:
            raise ValueError(
                f"payload_basis {self.payload_basis!r} needs n_in 4 or 7, 1 to 3 payload_nodes and "
                f"one of {PAYLOAD_BASES}"
            )

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form (as stored in model.json under ``architecture``)."""
        return {
            "type": "mlp",
            "hidden": list(self.hidden),
            "activation": self.activation,
            "n_in": self.n_in,
            "n_out": self.n_out,
            "payload_basis": self.payload_basis,
            "payload_nodes": list(self.payload_nodes),
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> ModelConfig:
        """Inverse of :meth:`to_dict` (KeyError/ValueError/TypeError on bad input)."""
        return cls(
            hidden=tuple(int(h) for h in d["hidden"]),
            activation=str(d["activation"]),
            n_in=int(d.get("n_in", 3)),
            n_out=int(d.get("n_out", 3)),
            payload_basis=str(d.get("payload_basis", "")),
            payload_nodes=tuple(float(v) for v in d.get("payload_nodes", ())),
        )


class MLP(nnx.Module):
    """Dense -> activation -> ... -> Dense (linear output); with a ``payload_basis`` the output
    layer gives one field per basis term (module docstring).

    Args:
      cfg: the architecture.
      rngs: random streams for the initial weights.
    """

    def __init__(self, cfg: ModelConfig, *, rngs: nnx.Rngs) -> None:
        k = len(cfg.payload_nodes) if cfg.payload_basis else 1
        sizes = [cfg.n_in - bool(cfg.payload_basis), *cfg.hidden, cfg.n_out * k]
        self.layers = nnx.List(
            [nnx.Linear(a, b, rngs=rngs) for a, b in zip(sizes[:-1], sizes[1:], strict=True)]
        )
        self.activation = cfg.activation
        self.payload_basis = cfg.payload_basis
        self.payload_nodes = cfg.payload_nodes
        self.n_out = int(cfg.n_out)

    def trunk(self, x: jax.Array) -> jax.Array:
        """(N, H) activations of the last hidden layer (x, y, z only with payload terms)."""
        act = ACTIVATIONS[self.activation]
        h = x[..., :-1] if self.payload_basis else x
        for layer in self.layers[:-1]:
            h = act(layer(h))
        return h

    def __call__(self, x: jax.Array) -> jax.Array:
        """(N, n_in) standardised input -> (N, n_out) standardised output."""
        out = self.layers[-1](self.trunk(x))
        if not self.payload_basis:
            return out
        fields = out.reshape(*out.shape[:-1], len(self.payload_nodes), self.n_out)
        basis = payload_basis(x[..., -1], self.payload_basis, self.payload_nodes)
        return jnp.einsum("...k,...kc->...c", basis, fields)


def create_model(cfg: ModelConfig, seed: int) -> MLP:
    """The one factory used for training and loading: an MLP with seeded initial weights."""
    return MLP(cfg, rngs=nnx.Rngs(int(seed)))


_ABSTRACT: dict[ModelConfig, tuple[Any, Any]] = {}


def abstract_of(cfg: ModelConfig) -> tuple[Any, Any]:
    """(graphdef, nnx.State of ``ShapeDtypeStruct`` leaves), cached per architecture: built by
    ``nnx.eval_shape``, no weights drawn (an eager construction costs ~0.25 s of small ops)."""
    if cfg not in _ABSTRACT:
        _ABSTRACT[cfg] = nnx.split(nnx.eval_shape(lambda: create_model(cfg, 0)))
    return _ABSTRACT[cfg]


def graphdef_of(cfg: ModelConfig) -> Any:
    """The (cached, so jitted code is reused across fits) NNX graphdef of an architecture."""
    return abstract_of(cfg)[0]


_INITS: dict[ModelConfig, Any] = {}


def state_of(cfg: ModelConfig, seed: int) -> Any:
    """The seeded initial weights (nnx.State) of one network: those of
    ``create_model(cfg, seed)``, drawn by one jitted program per architecture (the seed is
    an argument, so every seed reuses it)."""
    if cfg not in _INITS:
        _INITS[cfg] = jax.jit(lambda key: nnx.split(MLP(cfg, rngs=nnx.Rngs(key)))[1])
    return _INITS[cfg](jax.random.key(int(seed)))


def stack_states(states: list[Any]) -> Any:
    """Stack nnx.States of one architecture along a new leading (network) axis (host arrays:
    stacking and slicing on the host compiles nothing)."""
    return jax.tree.map(lambda *a: np.stack([np.asarray(v) for v in a]), *states)


def member(params: Any, i: int) -> Any:
    """Network ``i`` of stacked ``params``."""
    return jax.tree.map(lambda a: np.asarray(a)[i], params)


def apply_network(graphdef: Any, params: Any, xn: jax.Array) -> jax.Array:
    """Run the network given by ``nnx.split`` parts: (N, 3) -> (N, 3), standardised units."""
    return nnx.merge(graphdef, params)(xn)


def head_features(graphdef: Any, params: Any, xn: jax.Array) -> jax.Array:
    """(N, P) features the network's output is linear in, for the layout of
    :func:`output_layer`: ``[h, 1]`` (P = H + 1), with a payload basis ``[b_k h, b_k]`` for
    every term k (P = K (H + 1)). Example: ``head_features(...) @ output_layer(p)`` is the
    network's output."""
    net = nnx.merge(graphdef, params)
    h = net.trunk(xn)
    phi = jnp.concatenate([h, jnp.ones_like(h[..., :1])], axis=-1)
    if not net.payload_basis:
        return phi
    basis = payload_basis(xn[..., -1], net.payload_basis, net.payload_nodes)
    return (basis[..., :, None] * phi[..., None, :]).reshape(*phi.shape[:-1], -1)


def _layer_leaves(params: Any) -> tuple[list[tuple[int, str]], Any, list[Any]]:
    leaves, treedef = jax.tree_util.tree_flatten_with_path(params)
    keys = [(int(getattr(p[1], "key", 0)), str(getattr(p[2], "key", ""))) for p, _ in leaves]
    return keys, treedef, [v for _, v in leaves]


def output_layer(params: Any) -> np.ndarray:
    """(P, 3) the output layer of one network's ``params``: kernel rows then bias (P = H + 1),
    stacked per payload term (P = K (H + 1)) in the order of :func:`head_features`."""
    keys, _, vals = _layer_leaves(params)
    last = max(i for i, _ in keys)
    got = {n: np.asarray(v, np.float64) for (i, n), v in zip(keys, vals, strict=True) if i == last}
    full = np.concatenate([got["kernel"], got["bias"][None, :]], axis=0)  # (H + 1, 3 K)
    k = full.shape[1] // 3
    return full.reshape(len(full), k, 3).transpose(1, 0, 2).reshape(-1, 3)


def with_output_layer(params: Any, b: np.ndarray) -> Any:
    """``params`` of one network with the output layer replaced by ``b`` (P, 3), the layout
    of :func:`output_layer`."""
    keys, treedef, vals = _layer_leaves(params)
    last = max(i for i, _ in keys)
    width = next(v for (i, n), v in zip(keys, vals, strict=True) if i == last and n == "bias")
    k = int(np.shape(width)[-1]) // 3
    full = np.asarray(b).reshape(k, -1, 3).transpose(1, 0, 2).reshape(-1, 3 * k)
    new = {"kernel": full[:-1], "bias": full[-1]}
    out = [
        jnp.asarray(new[name], v.dtype) if i == last else v
        for (i, name), v in zip(keys, vals, strict=True)
    ]
    return jax.tree_util.tree_unflatten(treedef, out)


def post_features(xn: jax.Array, fn: jax.Array) -> jax.Array:
    """(N, 7) features [fn, xn, 1] of the post-correction (standardised units)."""
    ones = jnp.ones_like(xn[..., :1])
    return jnp.concatenate([fn, xn, ones], axis=-1)


def predict_standardised(graphdef: Any, params: Any, post: jax.Array, xn: jax.Array) -> jax.Array:
    """Network output plus post-correction, standardised: (N, 3)."""
    fn = apply_network(graphdef, params, xn)
    return fn + post_features(xn, fn) @ post


@functools.partial(jax.jit, static_argnums=0)
def predict_members(graphdef: Any, params: Any, post: jax.Array, xn: jax.Array) -> jax.Array:
    """(K, ...) params, (K, 7, 3) post, (N, 3) xn -> (K, N, 3) standardised outputs."""
    return jax.vmap(predict_standardised, in_axes=(None, 0, 0, None))(graphdef, params, post, xn)


PAYLOAD_BASES = ("", "inverse", "quadratic")
"""How a payload-aware network reads the payload (:mod:`cablecal.models.mlp`)."""


def _terms(q: Any, kind: str, k: int, xp: Any = jnp) -> Any:
    """(..., k) the first k terms of the family ``kind`` at scaled payloads q."""
    terms = [xp.ones_like(q), q, 1.0 / q if kind == "inverse" else q * q]
    return xp.stack(terms[:k], axis=-1)


def payload_basis(q: jax.Array, kind: str, nodes: tuple[float, ...]) -> jax.Array:
    """(N,) scaled payloads q = m / m_ref -> (N, K) interpolation weights through the K
    ``nodes`` (:mod:`cablecal.models.mlp`); q <= 0 (the zero rows that pad a batch) reads as q = 1.

    Example: at ``q = nodes[j]`` the weights are the unit vector j.
    """
    k = len(nodes)
    inv = np.linalg.inv(_terms(np.asarray(nodes, np.float64), kind, k, np))
    q = jnp.where(q > 0, q, 1.0)
    return _terms(q, kind, k) @ jnp.asarray(inv, q.dtype)
