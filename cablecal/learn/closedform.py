"""Closed-form warm starts: exact least-squares solves on features of the source network.

All in the source's standardised units. ``fn`` (N, 3) is a source member's corrected output,
``xn`` (N, C) the standardised input (C = 3 positions, or 4 with the payload of a payload-aware
model, so the corrections can depend on the payload), ``w`` (N,) row weights (bootstrap counts
or fold masks). A post-correction has P = 3 + C + 1 rows (:func:`cablecal.models.mlp.n_post`).

- ``offset``: ``post[6] = median(y - fn)`` per axis (robust to a few bad rows);
- ``affine``: ridge regression of the residual ``y - fn`` on ``[fn, xn, 1]``; the slope rows
  are pulled towards 0 with strength ``ridge``, the intercept is free;
- ``head``: the output layer refitted on the features it is linear in, ``Phi`` (the last hidden
  layer's activations and 1, times each payload term for a payload-aware network, see
  :func:`cablecal.models.mlp.head_features`): weighted ridge regression of ``y`` on ``Phi``
  pulled towards the source's output layer ``B0``. It is the exact minimiser of the training
  objective of :mod:`cablecal.learn.trainloop` with only the last layer trainable
  (``(Phi' W Phi + 3 lam I) B = Phi' W y + 3 lam B0``).

``offset`` and ``affine`` leave the network untouched and return a post-correction (P, 3) of
:mod:`cablecal.models.mlp`; :func:`compose_post` puts it on top of the source member's own.
"""

from __future__ import annotations

import numpy as np

from cablecal.models.mlp import n_post

__all__ = [
    "AFFINE_RIDGE_GRID",
    "fit_offset",
    "fit_affine",
    "fit_head",
    "post_predict",
    "head_predict",
    "compose_post",
]

AFFINE_RIDGE_GRID = (1.0, 3.0, 10.0, 30.0, 100.0, 300.0)
"""Ridge strengths tried by cross-validation for ``affine`` (standardised units)."""


def fit_offset(
    fn: np.ndarray, yn: np.ndarray, w: np.ndarray | None = None, n_in: int = 3
) -> np.ndarray:
    """``offset`` post-correction (P, 3): per-axis (weighted) median of ``yn - fn``.

    Args:
      fn: (N, 3) source network outputs, standardised.
      yn: (N, 3) new errors in the source's standardised output units.
      w: (N,) integer row weights (bootstrap counts, 0 drops a row) or None.
      n_in: the network's inputs (P = n_in + 4).
    """
    r = yn - fn
    if w is not None:
        r = np.repeat(r, np.asarray(w, dtype=int), axis=0)
    post = np.zeros((n_post(n_in), 3))
    post[-1] = np.median(r, axis=0)
    return post


def _phi(xn: np.ndarray, fn: np.ndarray) -> np.ndarray:
    return np.concatenate([fn, xn, np.ones((len(xn), 1))], axis=1)


def fit_affine(
    xn: np.ndarray, fn: np.ndarray, yn: np.ndarray, ridge: float, w: np.ndarray | None = None
) -> np.ndarray:
    """``affine`` post-correction (P, 3) by weighted ridge regression (see module docstring).

    Args:
      xn: (N, C) standardised inputs.  fn: (N, 3) source outputs.  yn: (N, 3) targets.
      ridge: prior strength on the slope rows.
      w: (N,) row weights or None.
    """
    phi = _phi(xn, fn)
    ww = np.ones(len(xn)) if w is None else np.asarray(w, dtype=np.float64)
    d = np.full(phi.shape[1], float(ridge))
    d[-1] = 1e-9
    a = phi.T @ (ww[:, None] * phi) + np.diag(d)
    return np.linalg.solve(a, phi.T @ (ww[:, None] * (yn - fn)))


def post_predict(xn: np.ndarray, fn: np.ndarray, post: np.ndarray) -> np.ndarray:
    """(N, 3) standardised prediction ``fn + [fn, xn, 1] @ post``."""
    return fn + _phi(xn, fn) @ post


def fit_head(
    phi: np.ndarray, yn: np.ndarray, b0: np.ndarray, lam: float, w: np.ndarray | None = None
) -> np.ndarray:
    """``head``: output layer ``B`` (P, 3) in the layout of ``model.output_layer``.

    Args:
      phi: (N, P) the source member's head features (``model.head_features``).
      yn: (N, 3) standardised targets.
      b0: (P, 3) the source's output layer (the prior mean).
      lam: L2 prior strength (the same meaning as in the training loop).
      w: (N,) row weights or None.

    Returns:
      B minimising ``sum w |Phi B - y|^2 / (3 sum w) + lam / sum w |B - B0|^2``.
    """
    ww = np.ones(len(phi)) if w is None else np.asarray(w, dtype=np.float64)
    eye = np.eye(phi.shape[1])
    a = phi.T @ (ww[:, None] * phi) + (3.0 * lam + 1e-9) * eye
    return np.linalg.solve(a, phi.T @ (ww[:, None] * yn) + 3.0 * lam * b0)


def head_predict(phi: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(N, 3) output of the refitted layer ``Phi @ B``."""
    return phi @ b


def compose_post(p_src: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Compose post-corrections: the (P, 3) post of ``f_src + [f_src, x, 1] @ w``, where
    ``f_src = f + [f, x, 1] @ p_src`` is the source's corrected output (standardised units).

    Args:
      p_src: (P, 3) the source member's post.  w: (P, 3) the new correction of its output.
    """
    n = p_src.shape[0]
    m = np.zeros((n, n))
    m[:, :3] = p_src
    m[:3, :3] += np.eye(3)
    m[3:, 3:] = np.eye(n - 3)
    return p_src + m @ w
