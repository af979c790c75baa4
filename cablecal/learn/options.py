"""The options of a fit, as one frozen dataclass that the CLI fills and ``model.json`` records.

Every field has the default of ``cablecal fit`` with no flags; ``None`` means "chosen by data
size and cross-validation" (:mod:`cablecal.learn.schedule`). :meth:`FitOptions.check` refuses
bad values naming the option (``InputError.param``), not a CLI flag.
"""

from __future__ import annotations

import dataclasses
from typing import Any

from cablecal.errors import InputError

__all__ = [
    "DEFAULT_HIDDEN",
    "LOSSES",
    "OPTIMIZERS",
    "TRANSFERS",
    "WARM_STRATEGIES",
    "ACTIVATION_NAMES",
    "FitOptions",
    "options_of",
]

ACTIVATION_NAMES = ("tanh", "relu", "gelu", "silu", "softplus")
"""The activations of :data:`cablecal.models.mlp.ACTIVATIONS` (named here without JAX, which
the CLI does not import to parse its options)."""
WARM_STRATEGIES = ("full", "head", "offset", "affine")
"""The strategies that start from a source model (:mod:`cablecal.learn.strategies`)."""
TRANSFERS = ("auto", *WARM_STRATEGIES)
"""Warm-start choices (``auto``: every strategy of :mod:`cablecal.learn.strategies`, by CV)."""
LOSSES = ("l2", "l1")
OPTIMIZERS = ("lbfgs", "adam")
DEFAULT_HIDDEN = (64, 64)


@dataclasses.dataclass(frozen=True)
class FitOptions:
    """How to fit (see ``cablecal fit --help`` for each option).

    Attributes:
      transfer: warm-start strategy with a source model (one of :data:`TRANSFERS`).
      samples: train on a seeded random subset of this many rows (None: all rows).
      seed: seed of the subset, folds, initial weights and bootstrap.
      epochs: fixed iteration budget (L-BFGS iterations / Adam epochs); disables early stopping.
      hidden: hidden widths (None: 64, 64; with a source model it must match it).
      activation: hidden activation (None: tanh; with a source model it must match it).
      ensemble: members trained at once (None: by data size, or the source's count).
      loss: "l2" or "l1" (the paper's).
      optimizer: "lbfgs" (full batch) or "adam".
      l2: fixed L2 prior strength (None: by CV).
      folds: CV folds (None: by data size).
      lr: Adam learning rate.
      batch: Adam minibatch rows (None: full batch).
      allow_other_robot: accept a source model trained on another robot config.
      payload_aware: take the payload (kg) as a fourth input (None: payload-aware when fitting
        several files of different payloads or warm-starting a payload-aware source).
      physics: a robot config (TOML, e.g. from ``cablecal identify``) whose physics' correction
        the network's stands on (:mod:`cablecal.learn.prior`); None: no physics prior.
    """

    transfer: str = "auto"
    samples: int | None = None
    seed: int = 0
    epochs: int | None = None
    hidden: tuple[int, ...] | None = None
    activation: str | None = None
    ensemble: int | None = None
    loss: str = "l2"
    optimizer: str = "lbfgs"
    l2: float | None = None
    folds: int | None = None
    lr: float = 1e-3
    batch: int | None = None
    allow_other_robot: bool = False
    payload_aware: bool | None = None
    physics: str | None = None

    def __post_init__(self) -> None:
        if self.hidden is not None:
            object.__setattr__(self, "hidden", tuple(int(h) for h in self.hidden))

    def check(self, n_rows: int) -> None:
        """Refuse values that cannot work on a dataset of ``n_rows`` rows.

        Raises:
          InputError: naming the option in ``param``.
        """
        _choice(self.transfer, TRANSFERS, param="transfer")
        _choice(self.loss, LOSSES, param="loss")
        _choice(self.optimizer, OPTIMIZERS, param="optimizer")
        if self.activation is not None:
            _choice(self.activation, ACTIVATION_NAMES, param="activation")
        if self.samples is not None and not 1 <= self.samples <= n_rows:
            raise InputError(
                f"{self.samples} is out of range; the dataset has {n_rows} rows (use 1..{n_rows})",
                param="samples",
            )
        _at_least_1(self.ensemble, param="ensemble")
        _at_least_1(self.epochs, param="epochs")
        _at_least_1(self.batch, param="batch")
        if self.folds is not None and self.folds < 2:
            raise InputError(f"must be >= 2, got {self.folds}", param="folds")
        if self.hidden is not None and (not self.hidden or min(self.hidden) < 1):
            raise InputError(f"widths must be >= 1, got {list(self.hidden)}", param="hidden")
        if self.l2 is not None and not self.l2 >= 0:
            raise InputError(f"must be >= 0, got {self.l2}", param="l2")
        if not self.lr > 0:
            raise InputError(f"must be > 0, got {self.lr}", param="lr")

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form (recorded in ``model.json`` under ``options``)."""
        d = dataclasses.asdict(self)
        d["hidden"] = None if self.hidden is None else list(self.hidden)
        return d


def _choice(value: str, allowed: tuple[str, ...], *, param: str) -> None:
    if value not in allowed:
        raise InputError(f"unknown {param} {value!r}; use one of {', '.join(allowed)}", param=param)


def _at_least_1(value: int | None, *, param: str) -> None:
    if value is not None and value < 1:
        raise InputError(f"must be >= 1, got {value}", param=param)


def options_of(options: FitOptions | None, option_values: dict[str, Any]) -> FitOptions:
    """``options``, or the options of ``option_values`` by name (not both).

    Raises:
      InputError: an unknown option name, or both given.
    """
    if options is None:
        try:
            return FitOptions(**option_values)
        except TypeError as exc:
            raise InputError(f"unknown fit option: {exc}") from None
    if option_values:
        raise InputError(f"pass either options or option values, not both: {list(option_values)}")
    return options
