"""Closed-form pieces of the fit: fold masks, the output-offset and affine warm starts.

Both warm starts keep the source network untouched and fit only the post-correction ``post``
(7, 3) of :mod:`cablecal.learn.model`, in the source's standardised output units:

- ``offset``: ``post[6] = median(y - f(x))`` per axis (robust to a few bad rows);
- ``affine``: ridge regression of the residual ``y - f(x)`` on ``[f(x), x, 1]``; the six slope
  rows are pulled towards 0 with prior strength ``ridge``, the intercept is free.
"""

from __future__ import annotations

import numpy as np

from cablecal.learn.model import N_POST

__all__ = [
    "AFFINE_RIDGE_GRID",
    "make_folds",
    "fit_offset",
    "fit_affine",
    "post_predict",
    "cv_closed_form",
    "compose_post",
]

AFFINE_RIDGE_GRID = (1.0, 3.0, 10.0, 30.0, 100.0, 300.0)
"""Ridge strengths tried by cross-validation for ``affine`` (standardised units)."""


def make_folds(n: int, k: int, seed: int) -> np.ndarray:
    """(k, n) boolean validation masks of one seeded k-fold partition (each row in one fold)."""
    perm = np.random.default_rng([seed, 1]).permutation(n)
    masks = np.zeros((k, n), dtype=bool)
    for f in range(k):
        masks[f, perm[f::k]] = True
    return masks


def fit_offset(fn: np.ndarray, yn: np.ndarray, w: np.ndarray | None = None) -> np.ndarray:
    """``offset`` post-correction (7, 3): per-axis (weighted) median of ``yn - fn``.

    Args:
      fn: (N, 3) source network outputs, standardised.
      yn: (N, 3) new errors in the source's standardised output units.
      w: (N,) integer row weights (bootstrap counts) or None.
    """
    r = yn - fn
    if w is not None:
        r = np.repeat(r, np.asarray(w, dtype=int), axis=0)
    post = np.zeros((N_POST, 3))
    post[N_POST - 1] = np.median(r, axis=0)
    return post


def _phi(xn: np.ndarray, fn: np.ndarray) -> np.ndarray:
    return np.concatenate([fn, xn, np.ones((len(xn), 1))], axis=1)


def fit_affine(
    xn: np.ndarray, fn: np.ndarray, yn: np.ndarray, ridge: float, w: np.ndarray | None = None
) -> np.ndarray:
    """``affine`` post-correction (7, 3) by weighted ridge regression (see module docstring).

    Args:
      xn: (N, 3) standardised inputs.  fn: (N, 3) source outputs.  yn: (N, 3) targets.
      ridge: prior strength on the six slope rows.
      w: (N,) row weights or None.
    """
    phi = _phi(xn, fn)
    ww = np.ones(len(xn)) if w is None else np.asarray(w, dtype=np.float64)
    d = np.full(N_POST, float(ridge))
    d[-1] = 1e-9
    a = phi.T @ (ww[:, None] * phi) + np.diag(d)
    return np.linalg.solve(a, phi.T @ (ww[:, None] * (yn - fn)))


def post_predict(xn: np.ndarray, fn: np.ndarray, post: np.ndarray) -> np.ndarray:
    """(N, 3) standardised prediction ``fn + [fn, xn, 1] @ post``."""
    return fn + _phi(xn, fn) @ post


def cv_closed_form(
    xn: np.ndarray, fn: np.ndarray, yn: np.ndarray, folds: np.ndarray, out_std: np.ndarray
) -> dict[str, float]:
    """Out-of-fold per-axis MAE (mm) of ``offset`` and each ``affine[ridge=...]``.

    Args:
      xn, fn, yn: (N, 3) standardised inputs, source outputs and targets.
      folds: (k, N) validation masks.
      out_std: (3,) output scale (m).

    Returns:
      {"offset": mm, "affine[ridge=10]": mm, ...}.
    """
    scores: dict[str, float] = {}
    cands: list[tuple[str, float | None]] = [("offset", None)]
    cands += [(f"affine[ridge={r:g}]", r) for r in AFFINE_RIDGE_GRID]
    for name, ridge in cands:
        total, count = 0.0, 0
        for v in folds:
            t = ~v
            if ridge is None:
                post = fit_offset(fn[t], yn[t])
            else:
                post = fit_affine(xn[t], fn[t], yn[t], ridge)
            err = post_predict(xn[v], fn[v], post) - yn[v]
            total += float((np.abs(err) * out_std).sum())
            count += err.size
        scores[name] = total / count * 1e3
    return scores


def compose_post(p_src: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Compose post-corrections: the (7, 3) post of ``f_src + [f_src, x, 1] @ w``, where
    ``f_src = f + [f, x, 1] @ p_src`` is the source's corrected output (standardised units).

    Args:
      p_src: (7, 3) the source member's post.  w: (7, 3) the new correction of its output.
    """
    m = np.zeros((N_POST, N_POST))
    m[:, :3] = p_src
    m[:3, :3] += np.eye(3)
    m[3:6, 3:6] = np.eye(3)
    m[6, 6] = 1.0
    return p_src + m @ w
