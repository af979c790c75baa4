"""The network error model: an ensemble of MLPs with their scalers and post-corrections.

``error_m(p)`` is the members' mean of ``out.inverse(net_k(in(p)) + phi @ post_k)``
(:mod:`cablecal.models.mlp`), ``spread_m(p)`` their standard deviation. What ``fit`` trains,
what a model directory stores next to ``model.json`` (``weights.msgpack``: params and post), and
what ``evaluate``, ``export`` and ``verify`` read, is this one value.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax.numpy as jnp
import numpy as np

from cablecal.models.inputs import inputs_of
from cablecal.models.mlp import ModelConfig, predict_members
from cablecal.models.scaler import Scaler

__all__ = ["Network", "members_error_m"]


def members_error_m(
    graphdef: Any, params: Any, post: np.ndarray, scalers: tuple[Scaler, Scaler], x_m: np.ndarray
) -> np.ndarray:
    """(N, C) inputs (positions m, [payload kg]) -> (K, N, 3) error of each ensemble member (m),
    given the (input, output) scalers: the one prediction path of fitted and loaded models."""
    p = np.asarray(x_m, dtype=np.float64).reshape(-1, len(scalers[0].mean))
    xn = jnp.asarray(scalers[0].transform(p), dtype=jnp.float32)
    yn = np.asarray(predict_members(graphdef, params, jnp.asarray(post, jnp.float32), xn))
    return scalers[1].inverse(yn.astype(np.float64))


@dataclasses.dataclass(frozen=True)
class Network:
    """An ensemble of K networks of one architecture: an error model (m).

    Attributes:
      config: the architecture.  graphdef: its static NNX graph.
      params: (K, ...) stacked network weights.  post: (K, P, 3) post-corrections (zero unless
        an ``offset`` / ``affine`` warm start), P = n_in + 4.
      in_scaler: input standardisation (m; kg for the payload).  out_scaler: output
        standardisation (m).
    """

    config: ModelConfig
    graphdef: Any
    params: Any
    post: np.ndarray
    in_scaler: Scaler
    out_scaler: Scaler

    KIND = "network"

    @property
    def ensemble(self) -> int:
        """Members K."""
        return int(np.shape(self.post)[0])

    @property
    def n_in(self) -> int:
        """Inputs: 3 (positions), 4 (with the payload), 6 (with the commanded orientation)
        or 7 (both): :mod:`cablecal.models.inputs`."""
        return int(self.config.n_in)

    def members_error_m(
        self, position_m: np.ndarray, payload_kg: Any = None, rot_rad: Any = None
    ) -> np.ndarray:
        """(N, 3) positions (m) [, payload kg] [, commanded orientation rad], or (N, n_in)
        inputs -> (K, N, 3) error of every member (m).

        Raises:
          InputError: a payload-aware network without a payload (``param="payload_kg"``), a
            network of the orientation without one (``param="rot_rad"``).
        """
        x = inputs_of(self.n_in, position_m, payload_kg, rot_rad)
        return members_error_m(
            self.graphdef, self.params, self.post, (self.in_scaler, self.out_scaler), x
        )

    def error_m(
        self,
        position_m: np.ndarray,
        payload_kg: Any = None,
        station: Any = None,
        rot_rad: Any = None,
    ) -> np.ndarray:
        """(N, 3) the members' mean error (m); ``station`` is not read (one robot frame)."""
        return self.members_error_m(position_m, payload_kg, rot_rad).mean(axis=0)

    def spread_m(
        self, position_m: np.ndarray, payload_kg: Any = None, rot_rad: Any = None
    ) -> np.ndarray | None:
        """(N, 3) the members' standard deviation (m), or None for one network."""
        if self.ensemble < 2:
            return None
        return self.members_error_m(position_m, payload_kg, rot_rad).std(axis=0)

    def to_dict(self) -> dict[str, Any]:
        """The JSON part (``model.json``: architecture, ensemble, scalers); the weights are
        arrays and go to ``weights.msgpack`` (:mod:`cablecal.models.modeldir`)."""
        return {
            "architecture": self.config.to_dict(),
            "ensemble": self.ensemble,
            "input_scaler": self.in_scaler.to_dict(),
            "output_scaler": self.out_scaler.to_dict(),
        }
