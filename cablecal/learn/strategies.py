"""The fit strategies, one table: how each starts, what it trains, and whether it is closed-form.

A strategy is a small frozen record in the spirit of optax's transformations: the fit plan
(:mod:`cablecal.learn.plan`) never branches on a strategy's name, it asks the record. Adding a
strategy is one new entry in :data:`STRATEGY_TABLE`.

Payload-aware models (:mod:`cablecal.learn.payload`) take the payload as a fourth input. The
cold strategy that builds one is an entry of its own (``payload``: from scratch on
``(x, y, z, payload_kg)``, ``payload_basis="inverse"``) beside ``scratch``; a
fit picks the cold entry that matches the data (:func:`candidates`). Warm strategies take the
inputs of their source, so from a payload-aware source their features hold the payload too.

Iterative strategies (``closed_form=False``) are trained by :func:`cablecal.learn.trainloop.
run_loop`: ``from_source`` says whether they start from (and are pulled towards) the source
weights or start from seeded random weights (pulled towards 0); the CV grid is the L2 prior
strength and the iteration count is chosen by early stopping.

Closed-form strategies are exact solves on features of one source member (:class:`SourceView`):
``solve(view, yn, value, w) -> coef``, ``predict(view, coef) -> (N, 3)`` standardised, and
``install(params, post, coef) -> (params, post)`` builds the member of the final model.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any, NamedTuple

import numpy as np

from cablecal.learn import closedform as cf
from cablecal.learn.schedule import HEAD_L2_GRID, SCRATCH_L2_GRID, TRANSFER_L2_GRID
from cablecal.models.mlp import with_output_layer

__all__ = [
    "PHYSICS_ONLY",
    "Candidate",
    "SourceView",
    "Strategy",
    "STRATEGY_TABLE",
    "AUTO_ORDER",
    "candidates",
    "cold_strategy",
]


class SourceView(NamedTuple):
    """What a closed-form strategy sees of one source member on N rows (standardised units).

    Attributes:
      xn: (N, C) inputs (C = 3, or 4 with the payload).  fn: (N, 3) the member's corrected
        output (network + its post).
      h: (N, P) the features its output layer is linear in (``model.head_features``).
      b0: (P, 3) its output layer (``model.output_layer``).
    """

    xn: np.ndarray
    fn: np.ndarray
    h: np.ndarray
    b0: np.ndarray


@dataclasses.dataclass(frozen=True)
class Strategy:
    """One way to fit the compensator.

    Attributes:
      name: the name in ``model.json`` and in ``FitOptions.transfer``.
      warm: needs a source model.
      closed_form: solved exactly (no training loop).
      hyper: name of the hyperparameter chosen by CV ("l2", "ridge" or "" for none).
      grid: its candidate values.
      default: its value when there are too few rows to cross-validate.
      from_source: (iterative) start from and pull towards the source weights.
      payload_basis: (cold) None: positions only; else the payload is a fourth input, read
        through this basis (``ModelConfig.payload_basis``).
      solve, predict, install: (closed-form) see the module docstring.
    """

    name: str
    warm: bool
    closed_form: bool
    hyper: str
    grid: tuple[float, ...]
    default: float | None
    from_source: bool = False
    payload_basis: str | None = None
    solve: Callable[[SourceView, np.ndarray, float, np.ndarray | None], np.ndarray] | None = None
    predict: Callable[[SourceView, np.ndarray], np.ndarray] | None = None
    install: Callable[[Any, np.ndarray, np.ndarray], tuple[Any, np.ndarray]] | None = None


def _post_install(params: Any, post: np.ndarray, coef: np.ndarray) -> tuple[Any, np.ndarray]:
    return params, cf.compose_post(np.asarray(post, np.float64), coef)


def _head_install(params: Any, post: np.ndarray, coef: np.ndarray) -> tuple[Any, np.ndarray]:
    return with_output_layer(params, coef), np.zeros(np.shape(post))


PHYSICS_ONLY = "physics"
"""The label of "physics only" in a fit with a physics prior; ``physics+NAME`` labels strategy
NAME fitted on what the physics leaves."""


@dataclasses.dataclass(frozen=True)
class Candidate:
    """One candidate of the fit plan.

    Attributes:
      strategy: the strategy's name (:data:`cablecal.learn.strategies.STRATEGY_TABLE`), or None
        for the prior alone.
      on_prior: the strategy is fitted on what the physics prior leaves.
    """

    strategy: str | None
    on_prior: bool = False

    @property
    def label(self) -> str:
        """How reports and ``model.json`` name it: ``NAME``, ``physics+NAME`` or ``physics``."""
        if self.strategy is None:
            return PHYSICS_ONLY
        return f"{PHYSICS_ONLY}+{self.strategy}" if self.on_prior else self.strategy


STRATEGY_TABLE: dict[str, Strategy] = {
    s.name: s
    for s in (
        Strategy("scratch", False, False, "l2", SCRATCH_L2_GRID, 0.1),
        Strategy("payload", False, False, "l2", SCRATCH_L2_GRID, 0.1, payload_basis="inverse"),
        Strategy("full", True, False, "l2", TRANSFER_L2_GRID, 10.0, from_source=True),
        Strategy(
            "head",
            True,
            True,
            "l2",
            HEAD_L2_GRID,
            10.0,
            solve=lambda v, yn, lam, w: cf.fit_head(v.h, yn, v.b0, lam, w),
            predict=lambda v, b: cf.head_predict(v.h, b),
            install=_head_install,
        ),
        Strategy(
            "offset",
            True,
            True,
            "",
            (0.0,),
            0.0,
            solve=lambda v, yn, _, w: cf.fit_offset(v.fn, yn, w, v.xn.shape[1]),
            predict=lambda v, post: cf.post_predict(v.xn, v.fn, post),
            install=_post_install,
        ),
        Strategy(
            "affine",
            True,
            True,
            "ridge",
            cf.AFFINE_RIDGE_GRID,
            30.0,
            solve=lambda v, yn, r, w: cf.fit_affine(v.xn, v.fn, yn, r, w),
            predict=lambda v, post: cf.post_predict(v.xn, v.fn, post),
            install=_post_install,
        ),
    )
}
"""Every strategy by name."""

AUTO_ORDER = ("offset", "affine", "head", "full", "scratch")
"""The candidates of ``auto`` (ties go to the earlier, simpler one); ``scratch`` stands for the
cold entry that matches the inputs (``payload`` for a payload-aware source)."""


def cold_strategy(payload_aware: bool) -> Strategy:
    """The from-scratch entry that reads the payload (``payload_basis`` set) or does not."""
    return next(
        s
        for s in STRATEGY_TABLE.values()
        if not s.warm and (s.payload_basis is not None) == payload_aware
    )


def candidates(transfer: str, warm: bool, payload_aware: bool = False) -> tuple[Strategy, ...]:
    """The strategies a fit scores: the cold entry without a source, else ``transfer`` (all of
    :data:`AUTO_ORDER` for ``auto``, with the cold entry that matches ``payload_aware``).

    Example: ``[s.name for s in candidates("auto", True)]`` is ``list(AUTO_ORDER)``;
    ``candidates("auto", False, payload_aware=True)[0].name`` is ``"payload"``.
    """
    cold = cold_strategy(payload_aware)
    if not warm:
        return (cold,)
    names = AUTO_ORDER if transfer == "auto" else (transfer,)
    return tuple(STRATEGY_TABLE[n] if STRATEGY_TABLE[n].warm else cold for n in names)
