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
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import nnx

__all__ = [
    "ACTIVATIONS",
    "ModelConfig",
    "MLP",
    "create_model",
    "Scaler",
    "LinearBaseline",
    "fit_linear",
    "N_POST",
    "post_features",
    "apply_network",
    "predict_standardised",
]

ACTIVATIONS: dict[str, Callable[[jax.Array], jax.Array]] = {
    "tanh": jnp.tanh,
    "relu": jax.nn.relu,
    "gelu": jax.nn.gelu,
    "silu": jax.nn.silu,
    "softplus": jax.nn.softplus,
}
N_POST = 7
"""Post-correction features per row: 3 network outputs, 3 inputs, 1 constant."""


@dataclasses.dataclass(frozen=True)
class ModelConfig:
    """Architecture of the MLP (enough to rebuild it).

    Attributes:
      hidden: widths of the hidden layers, e.g. (64, 64); () is an affine map.
      activation: a key of :data:`ACTIVATIONS`.
      n_in: input size (3: x, y, z in m).
      n_out: output size (3: error x, y, z in m).
    """

    hidden: tuple[int, ...] = (64, 64)
    activation: str = "tanh"
    n_in: int = 3
    n_out: int = 3

    def __post_init__(self) -> None:
        if self.activation not in ACTIVATIONS:
            raise ValueError(f"unknown activation {self.activation!r}; use {sorted(ACTIVATIONS)}")
        if any(int(h) < 1 for h in self.hidden):
            raise ValueError(f"hidden widths must be >= 1, got {self.hidden}")

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form (as stored in model.json under ``architecture``)."""
        return {
            "type": "mlp",
            "hidden": list(self.hidden),
            "activation": self.activation,
            "n_in": self.n_in,
            "n_out": self.n_out,
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> ModelConfig:
        """Inverse of :meth:`to_dict` (KeyError/ValueError/TypeError on bad input)."""
        return cls(
            hidden=tuple(int(h) for h in d["hidden"]),
            activation=str(d["activation"]),
            n_in=int(d.get("n_in", 3)),
            n_out=int(d.get("n_out", 3)),
        )


class MLP(nnx.Module):
    """Dense -> activation -> ... -> Dense (linear output).

    Args:
      cfg: the architecture.
      rngs: random streams for the initial weights.
    """

    def __init__(self, cfg: ModelConfig, *, rngs: nnx.Rngs) -> None:
        sizes = [cfg.n_in, *cfg.hidden, cfg.n_out]
        self.layers = nnx.List(
            [nnx.Linear(a, b, rngs=rngs) for a, b in zip(sizes[:-1], sizes[1:], strict=True)]
        )
        self.activation = cfg.activation

    def __call__(self, x: jax.Array) -> jax.Array:
        """(N, n_in) standardised input -> (N, n_out) standardised output."""
        act = ACTIVATIONS[self.activation]
        for layer in self.layers[:-1]:
            x = act(layer(x))
        return self.layers[-1](x)


def create_model(cfg: ModelConfig, seed: int) -> MLP:
    """The one factory used for training and loading: an MLP with seeded initial weights."""
    return MLP(cfg, rngs=nnx.Rngs(int(seed)))


def apply_network(graphdef: Any, params: Any, xn: jax.Array) -> jax.Array:
    """Run the network given by ``nnx.split`` parts: (N, 3) -> (N, 3), standardised units."""
    return nnx.merge(graphdef, params)(xn)


def post_features(xn: jax.Array, fn: jax.Array) -> jax.Array:
    """(N, 7) features [fn, xn, 1] of the post-correction (standardised units)."""
    ones = jnp.ones_like(xn[..., :1])
    return jnp.concatenate([fn, xn, ones], axis=-1)


def predict_standardised(graphdef: Any, params: Any, post: jax.Array, xn: jax.Array) -> jax.Array:
    """Network output plus post-correction, standardised: (N, 3)."""
    fn = apply_network(graphdef, params, xn)
    return fn + post_features(xn, fn) @ post


@dataclasses.dataclass(frozen=True)
class Scaler:
    """Per-column standardisation ``(v - mean) / std``.

    Attributes:
      mean: (3,) column means (m).
      std: (3,) column standard deviations (m), floored so they are never 0.
    """

    mean: np.ndarray
    std: np.ndarray

    @classmethod
    def fit(cls, v: np.ndarray, *, floor: float = 1e-6) -> Scaler:
        """Fit on rows ``v`` (N, 3), N >= 1 (std floored at ``floor`` m; 1.0 when N = 1)."""
        v = np.asarray(v, dtype=np.float64)
        std = v.std(axis=0) if len(v) > 1 else np.ones(v.shape[1])
        return cls(mean=v.mean(axis=0), std=np.maximum(std, floor))

    def transform(self, v: np.ndarray) -> np.ndarray:
        return (np.asarray(v) - self.mean) / self.std

    def inverse(self, vn: np.ndarray) -> np.ndarray:
        return np.asarray(vn) * self.std + self.mean

    def to_dict(self) -> dict[str, list[float]]:
        return {"mean": [float(v) for v in self.mean], "std": [float(v) for v in self.std]}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Scaler:
        mean = np.asarray(d["mean"], dtype=np.float64)
        std = np.asarray(d["std"], dtype=np.float64)
        if mean.shape != (3,) or std.shape != (3,) or not np.all(std > 0):
            raise ValueError("scaler needs 3 means and 3 positive stds")
        return cls(mean=mean, std=std)


@dataclasses.dataclass(frozen=True)
class LinearBaseline:
    """The affine least-squares inverse map ``e(p) = p @ A + b``.

    Attributes:
      A: (3, 3) matrix (m/m).
      b: (3,) offset (m).
    """

    A: np.ndarray
    b: np.ndarray

    def error_m(self, position_m: np.ndarray) -> np.ndarray:
        """(N, 3) position (m) -> (N, 3) predicted command - reached (m)."""
        return np.asarray(position_m, dtype=np.float64) @ self.A + self.b

    def to_dict(self) -> dict[str, Any]:
        return {"A": self.A.tolist(), "b": self.b.tolist()}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> LinearBaseline:
        A = np.asarray(d["A"], dtype=np.float64)
        b = np.asarray(d["b"], dtype=np.float64)
        if A.shape != (3, 3) or b.shape != (3,):
            raise ValueError("linear baseline needs A (3, 3) and b (3,)")
        return cls(A=A, b=b)


def fit_linear(x: np.ndarray, y: np.ndarray, *, ridge: float = 1e-8) -> LinearBaseline:
    """Affine least squares ``y ~ x @ A + b`` (tiny ridge on A so 1..3 rows still work).

    Args:
      x: (N, 3) reached positions (m).
      y: (N, 3) errors target - measured (m).
      ridge: penalty on A in standardised-input units (the offset is not penalised).

    Returns:
      The baseline. Example: ``fit_linear(p, e).error_m(p)`` reproduces ``e`` for affine e.
    """
    x = np.asarray(x, dtype=np.float64)
    y = np.asarray(y, dtype=np.float64)
    sc = Scaler.fit(x)
    xn = sc.transform(x)
    phi = np.concatenate([xn, np.ones((len(x), 1))], axis=1)
    reg = np.diag([ridge * max(len(x), 1)] * 3 + [0.0])
    coef = np.linalg.solve(phi.T @ phi + reg + 1e-12 * np.eye(4), phi.T @ y)
    A = coef[:3] / sc.std[:, None]
    b = coef[3] - sc.mean @ A
    return LinearBaseline(A=A, b=b)
