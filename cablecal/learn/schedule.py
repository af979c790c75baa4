"""How much fitting for how much data: iteration budgets, CV folds, ensemble size, L2 grids.

Every default of ``fit`` that depends on the number of training rows lives here, so that
``cablecal fit data.csv --out m`` is sane on 20 rows and on 20,000 (measurements behind each
choice: ``benchmarks/RESULTS.md``).
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "CV_MAX_ROWS",
    "CV_FULL_BUDGET_ROWS",
    "CV_MAX_ITERATIONS",
    "FIT_MAX_ROWS",
    "CV_PATIENCE",
    "SCRATCH_L2_GRID",
    "TRANSFER_L2_GRID",
    "HEAD_L2_GRID",
    "cv_folds",
    "default_ensemble",
    "iteration_budget",
    "member_row_weights",
]

SCRATCH_L2_GRID = (1e-3, 1e-2, 1e-1, 1.0)
"""L2 prior strengths tried from scratch (the penalty is divided by the row count)."""
TRANSFER_L2_GRID = (0.1, 1.0, 10.0, 100.0)
"""Strengths of the pull towards the source weights tried by ``full``."""
HEAD_L2_GRID = (1e-3, 3e-3, 1e-2, 3e-2, 0.1, 0.3, 1.0, 10.0, 100.0)
"""Strengths of the pull towards the source's output layer tried by the closed-form ``head``
(each value costs one small solve per fold). The CV chose 0.1, the smallest value of
``TRANSFER_L2_GRID``, on most ledger seeds; with this grid it chose 0.003-0.03 on the wide
robot's 12 -> 25 kg warm start at 30 rows, 0.593 -> 0.586 mm (benchmarks/RESULTS.md)."""
CV_MAX_ROWS = 1000
"""CV runs on a seeded subset of at most this many rows (the final fit uses all)."""
CV_FULL_BUDGET_ROWS = 200
"""Up to this many training rows (all rows of the fit, before the ``CV_MAX_ROWS`` subset) the
CV networks get the final fit's whole iteration budget; above it the CV budget is capped at
``CV_MAX_ITERATIONS``. A fixed ``epochs`` is never capped."""
CV_MAX_ITERATIONS = 1000
"""Cap of the CV's iteration budget above ``CV_FULL_BUDGET_ROWS`` rows (L-BFGS iterations, or
Adam epochs); early stopping picks the iteration count within it."""
CV_PATIENCE = 3
"""A group of CV networks stops once none has improved its fold error for this many chunks
(of 50 iterations); early stopping picks the best chunk anyway."""
SMALL_N = 50
SMALL_N_FOLDS = 10
ENSEMBLE_MAX = 5
ENSEMBLE_ROWS = 20_000
FIT_MAX_ROWS = 20_000
"""Without ``samples`` a fit trains on a seeded subset of at most this many rows (measured on
100,000 rows of the default robot: 1,000 full-batch iterations on all rows do not finish in an
hour on 2 cores, and 200 iterations on all of them, the same row-iterations as 1,000 on 20,000,
left 0.94 mm CV against 0.30 mm from 10,000 rows). ``samples=N`` uses N rows."""


def iteration_budget(n: int, optimizer: str, epochs: int | None, warm: bool) -> int:
    """Iteration budget by data size (L-BFGS iterations or Adam epochs).

    Args:
      n: training rows.  optimizer: "lbfgs" or "adam".
      epochs: the user's fixed budget (returned as is) or None.
      warm: a fine-tune of a source model (needs far fewer iterations).

    Returns:
      The budget; early stopping by CV picks the iteration count within it.
    """
    if epochs is not None:
        return int(epochs)
    if optimizer == "adam":
        return 3000
    if warm:
        return 300
    if n <= 100:
        return 500
    if n <= 300:
        return 1000
    return 2000 if n <= 5000 else 1000


def cv_folds(n: int) -> int:
    """Default number of CV folds for ``n`` training rows.

    Leave-one-out up to 10 rows and 10 folds up to ``SMALL_N`` rows: every fold then trains on
    >= 90 % of the rows, so flexible candidates (``full``) are not judged on a much smaller
    set than they are finally fitted on (5-fold CV at n = 20 trains on 16 rows and favoured the
    stiffer ``affine``). Against leave-one-out at n = 20 (sim Mass1 -> Mass2, 5 seeds, from
    scratch and warm-started) 10 folds chose the same L2 strength on every seed and the same
    strategy on 4 of 5 (the fifth: ``full`` instead of ``head``, 1.32 vs 2.14 mm), at half the
    cost. 5 folds up to 200 rows, 3 above (on at most ``CV_MAX_ROWS`` rows).
    """
    if n <= SMALL_N:
        return min(n, SMALL_N_FOLDS)
    return 5 if n <= 200 else 3


def default_ensemble(n: int, src_members: int | None) -> int:
    """Default ensemble size: the source's member count for a warm start, else by data size.

    From scratch, members differ by their initial weights and all see every row; 5 members
    up to 4,000 rows, then fewer so the final fit stays within ~``ENSEMBLE_ROWS`` row-members
    (1 member from 20,000 rows). A warm start fine-tunes each source member once (no bootstrap).
    """
    if src_members is not None:
        return int(src_members)
    return int(np.clip(ENSEMBLE_ROWS // max(n, 1), 1, ENSEMBLE_MAX))


def member_row_weights(n: int, k: int, seed: int, distinct: int = 1) -> np.ndarray:
    """(k, n) training-row counts of the ``k`` ensemble members.

    Members below ``distinct`` (those that start from distinct source members, or from
    distinct initial weights) keep every row once; the others get seeded bootstrap counts,
    their only source of diversity.
    """
    w = np.ones((k, n))
    rng = np.random.default_rng([seed, 2])
    for i in range(max(distinct, 1), k):
        w[i] = np.bincount(rng.integers(0, n, n), minlength=n)
    return w
