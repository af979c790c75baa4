"""Seeded k-fold partitions, shared by the fit's and the identification's cross-validation."""

from __future__ import annotations

import numpy as np

__all__ = ["make_folds"]


def make_folds(n: int, k: int, seed: int) -> np.ndarray:
    """(k, n) boolean validation masks of one seeded k-fold partition (each row in one fold)."""
    perm = np.random.default_rng([seed, 1]).permutation(n)
    masks = np.zeros((k, n), dtype=bool)
    for f in range(k):
        masks[f, perm[f::k]] = True
    return masks
