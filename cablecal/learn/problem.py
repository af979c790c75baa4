"""What a training loop is given: the networks' weights, rows and priors, and the loop's spec.

:func:`cablecal.learn.trainloop.run_loop` trains the M networks of a :class:`Problem` as the
:class:`LoopSpec` says.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from cablecal.learn import lbfgs

__all__ = ["LoopSpec", "Problem"]


@dataclasses.dataclass(frozen=True)
class LoopSpec:
    """Static description of a training loop.

    Attributes:
      optimizer: "lbfgs" (full batch, :mod:`cablecal.learn.lbfgs`) or "adam".
      loss: "l2" or "l1".
      steps: L-BFGS iterations or Adam epochs.
      chunk: steps per jitted call (progress and validation are reported between chunks).
      lr: Adam learning rate (cosine-decayed to 1% over ``steps`` when ``decay``).
      batch: Adam minibatch size (None: full batch).
      decay: use a cosine learning-rate decay with Adam.
      memory: L-BFGS curvature pairs (:data:`cablecal.learn.lbfgs.MEMORY`).
    """

    optimizer: str = "lbfgs"
    loss: str = "l2"
    steps: int = 1000
    chunk: int = 50
    lr: float = 1e-3
    batch: int | None = None
    decay: bool = True
    memory: int = lbfgs.MEMORY


@dataclasses.dataclass(frozen=True)
class Problem:
    """What M networks are trained on (standardised units).

    Attributes:
      params0: (M, ...) initial weights (nnx.State with a leading network axis).
      anchor: (M, ...) weights the L2 penalty pulls towards.
      tmask: 0/1 trainable mask, (M, ...) or one (...) for all networks.
      x: inputs, (N, C) shared or (M, N, C) per network.  y: targets, (N, 3) or (M, N, 3).
      w: (M, N) training row weights (fold masks, bootstrap counts).
      lam: (M,) L2 prior strengths.
    """

    params0: Any
    anchor: Any
    tmask: Any
    x: np.ndarray
    y: np.ndarray
    w: np.ndarray
    lam: np.ndarray
