"""The physics prior earns its place: a candidate that stands on the prior (``physics``,
``physics+NAME``) is chosen over the best plain candidate only where its CV gain exceeds the
gain's fold-to-fold standard error.

The candidates on the prior are validated on what the physics leaves on rows held out of its
own identification (:mod:`cablecal.learn.prior`). On a few dozen rows that held-out residual is
a noisy estimate of its own, shared by every candidate on the prior, so the smallest CV score
there may be the luck of those rows. Measured (benchmarks/RESULTS.md, "The physics earns its
place"): on the paper's real 33 kg data, 30 rows, seed 1, ``identify``'s 5-fold CV gave the
physics alone 5.94 mm against 6.17 for the plain network; on the 474 test rows they left 9.26
and 5.94 mm. The gain (the difference of the two CV scores) is compared with its standard
error over the fit's own folds (paired: the same rows held out); the best candidate on the
prior that clears one standard error is kept, else the best plain candidate (a network or a
closed-form warm start). Where the physics is right (robots of the tool's own model class) its
gain is many standard errors and nothing changes.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from cablecal.learn.strategies import Candidate

__all__ = ["GATE_SE", "PriorGate", "gate_prior"]

GATE_SE = 1.0
"""Standard errors by which a candidate on the prior must beat the best plain candidate."""


@dataclasses.dataclass(frozen=True)
class PriorGate:
    """The comparison of a candidate on the prior with the best plain one.

    Attributes:
      prior: the label of the candidate on the prior (the one kept, else the best-scoring).
      plain: the best plain one.
      gain_mm: the plain candidate's CV score minus the prior's (mm; > 0: the prior scores
        better).  se_mm: the standard error of that gain from the paired per-fold differences.
      kept_prior: whether the candidate on the prior was kept (``gain_mm > GATE_SE * se_mm``).
    """

    prior: str
    plain: str
    gain_mm: float
    se_mm: float
    kept_prior: bool

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    def note(self) -> str | None:
        """The fit report's warning when the plain candidate was kept, else None."""
        if self.kept_prior:
            return None
        return (
            f"the physics prior's best candidate ({self.prior}) scored {self.gain_mm:.3f} mm "
            f"better than {self.plain} in CV, within the standard error of that gain "
            f"({self.se_mm:.3f} mm): {self.plain} is kept"
        )


def paired_gain(
    plain_mm: Sequence[float], prior_mm: Sequence[float], fold_weight: np.ndarray
) -> tuple[float, float]:
    """(gain, standard error) in mm of the fold-weighted mean of ``plain - prior`` over the
    folds of nonzero weight (``fold_weight`` sums to 1); NaN when not finite or one fold."""
    d = np.asarray(plain_mm, np.float64) - np.asarray(prior_mm, np.float64)
    w = np.asarray(fold_weight, np.float64)
    live = w > 0
    k = int(live.sum())
    if k < 2 or not np.all(np.isfinite(d[live])):
        return math.nan, math.nan
    gain = float(np.dot(w[live], d[live]))
    var = k / (k - 1) * float(np.sum(w[live] ** 2 * (d[live] - gain) ** 2))
    return gain, math.sqrt(var)


def gate_prior(
    chosen: Candidate,
    scores_mm: Mapping[Candidate, float],
    per_fold_mm: Mapping[Candidate, Sequence[float]],
    fold_weight: np.ndarray,
) -> tuple[Candidate, PriorGate | None]:
    """The candidate to fit: ``chosen`` where it is plain; else the best-scoring candidate on
    the prior whose CV gain over the best plain candidate exceeds :data:`GATE_SE` standard
    errors, or that plain candidate where none does (module docstring).

    The gain is the difference of the two CV scores (as the choice reads them: the physics
    alone may be scored by its identification's own CV); its standard error comes from the
    paired per-fold differences.

    Args:
      chosen: the candidate of the lowest CV score.
      scores_mm: every candidate's CV score (mm).
      per_fold_mm: each candidate's MAE (mm) on every fold (the folds of ``fold_weight``).
      fold_weight: (k,) the folds' weights in the CV score.

    Returns:
      (candidate, the comparison of the candidate on the prior that was kept, else of the best
      one), the comparison None where there was none to make (a plain choice, no plain
      candidate, or no per-fold scores).
    """
    if not chosen.on_prior or chosen not in per_fold_mm:
        return chosen, None
    finite = [c for c in scores_mm if c in per_fold_mm and np.isfinite(scores_mm[c])]
    plain = [c for c in finite if not c.on_prior]
    if not plain:
        return chosen, None
    alt = min(plain, key=lambda c: scores_mm[c])
    first = None
    for c in sorted((c for c in finite if c.on_prior), key=lambda c: scores_mm[c]):
        _, se = paired_gain(per_fold_mm[alt], per_fold_mm[c], fold_weight)
        if not np.isfinite(se):
            continue
        gain = float(scores_mm[alt] - scores_mm[c])
        keep = gain > GATE_SE * se
        report = PriorGate(c.label, alt.label, gain, se, keep)
        if keep:
            return c, report
        first = first or report
    if first is None:  # no comparison could be made
        return chosen, None
    return alt, first
