"""A loaded model: its error model (the network, on the physics prior, blended with a kernel
field), the linear baseline beside it, the orientation model, and what they are asked at.

What :func:`cablecal.models.modeldir.load_compensator` returns, and what ``evaluate``,
``export``, ``verify`` and the report read (in metres, robot frame; the orientation model in
rad). A model of the commanded orientation (:mod:`cablecal.models.inputs`) is asked at each
position's commanded orientation, by default the platform's own (``model.json
["default_rot_rad"]``).
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from cablecal.errors import InputError
from cablecal.models.compose import Blend, Sum
from cablecal.models.ensemble import Network
from cablecal.models.inputs import inputs_of, reads_orientation, reads_payload
from cablecal.models.kernel import KernelField
from cablecal.models.linear import LinearBaseline
from cablecal.models.prior import PhysicsPrior
from cablecal.models.protocol import ErrorModel, command_m

__all__ = ["AtPayload", "Compensator"]


@dataclasses.dataclass(frozen=True)
class Compensator:
    """A loaded model directory: its error model, the linear baseline beside it, and model.json.

    ``model`` is the error model (:mod:`cablecal.models.protocol`) that ``evaluate``, ``export``
    and ``verify`` use: the network, or ``Sum(physics prior, network)`` for a model fitted with
    a physics prior. Everything in metres, robot frame.

    Attributes:
      meta: the model.json content.
      network: the network ensemble (:class:`cablecal.models.ensemble.Network`).
      linear: the affine baseline fitted on the same rows.
      prior: the physics prior the network stands on (:mod:`cablecal.models.prior`), or None.
      kernel, kernel_weight: a kernel field blended with the network (a few-row fit,
        :mod:`cablecal.learn.blend`; model.json ``kernel_blend``) and its share, or None.
        A warm start from the model reads its network alone.
      rotation: the orientation error model (model.json ``orientation``): a compensator of
        the same kind whose ``error_m`` is the orientation error rotation vector
        ``log(R_meas R_cmd^T)`` (rad, :mod:`cablecal.models.orientation`), or None.
    """

    meta: dict[str, Any]
    network: Network
    linear: LinearBaseline
    prior: PhysicsPrior | None = None
    kernel: KernelField | None = None
    kernel_weight: float = 0.0
    rotation: Compensator | None = None

    @property
    def has_orientation(self) -> bool:
        """The model predicts the orientation error too."""
        return self.rotation is not None

    def rotation_error_rad(
        self, position_m: np.ndarray, payload_kg: Any = None, rot_rad: Any = None
    ) -> np.ndarray:
        """(N, 3) the predicted orientation error (rotation vectors, rad) at positions (m)
        [and commanded orientations ``rot_rad`` (rad), for a model that reads them].

        Raises:
          InputError: the model has no orientation outputs.
        """
        if self.rotation is None:
            raise InputError("the model has no orientation outputs (fitted on positions only)")
        return self.rotation.error_m(position_m, payload_kg, rot_rad=rot_rad)

    @property
    def model(self) -> ErrorModel:
        """The error model: the network, on the physics prior when there is one, blended
        with the kernel field when there is one."""
        base = self.network if self.prior is None else Sum(self.prior, self.network)
        return base if self.kernel is None else Blend(base, self.kernel, self.kernel_weight)

    # the network's fields, read by the warm start and the table export
    config = property(lambda self: self.network.config)
    graphdef = property(lambda self: self.network.graphdef)
    params = property(lambda self: self.network.params)
    post = property(lambda self: self.network.post)
    in_scaler = property(lambda self: self.network.in_scaler)
    out_scaler = property(lambda self: self.network.out_scaler)

    @property
    def ensemble(self) -> int:
        return self.network.ensemble

    @property
    def payload_aware(self) -> bool:
        """The model takes the payload (kg) as its last input."""
        return reads_payload(self.network.n_in)

    @property
    def reads_orientation(self) -> bool:
        """The model takes the commanded orientation (rad) as inputs (n_in 6 or 7)."""
        return reads_orientation(self.network.n_in)

    @property
    def default_rot_rad(self) -> np.ndarray | None:
        """(3,) the orientation a model of the commanded orientation is asked at when none is
        given (the platform's own, model.json ``default_rot_rad``), or None."""
        if not self.reads_orientation:
            return None
        return np.asarray(self.meta.get("default_rot_rad") or (0.0, 0.0, 0.0), np.float64)

    def _rot(self, rot_rad: Any) -> Any:
        """The commanded orientation the model is asked at: the given one, else (for a model
        that reads it) its default; None for a model of positions only."""
        if not self.reads_orientation:
            return None
        return self.default_rot_rad if rot_rad is None else rot_rad

    def _kg(self, payload_kg: Any) -> Any:
        """The payload the model is asked at: the given one, else (with a physics prior, which
        always needs one) the payload it was fitted on."""
        if payload_kg is None and self.prior is not None and not self.payload_aware:
            return self.meta.get("payload_kg")
        return payload_kg

    def inputs(
        self, position_m: np.ndarray, payload_kg: Any = None, rot_rad: Any = None
    ) -> np.ndarray:
        """(N, n_in) network inputs: positions (m), the commanded orientation (rad; by default
        the model's own) for a model that reads it, the payload (kg) when payload-aware.

        Raises:
          InputError: a payload-aware model asked without a payload (``param="payload_kg"``).
        """
        return inputs_of(self.network.n_in, position_m, payload_kg, self._rot(rot_rad))

    def members_error_m(
        self, position_m: np.ndarray, payload_kg: Any = None, rot_rad: Any = None
    ) -> np.ndarray:
        """(N, 3) positions (m) [, payload kg] [, commanded orientation rad] -> (K, N, 3) error
        of each ensemble member (m), the physics prior's error included."""
        net = self.network.members_error_m(position_m, payload_kg, self._rot(rot_rad))
        if self.prior is None:
            return net
        return net + self.prior_error_m(position_m, payload_kg, rot_rad=rot_rad)[None]

    def prior_error_m(
        self,
        position_m: np.ndarray,
        payload_kg: Any = None,
        station: Any = None,
        rot_rad: Any = None,
    ) -> np.ndarray:
        """(N, 3) the physics prior's error alone (m): at ``payload_kg``, else the model's
        payload; ``station``: (N,) the rows' measurement stations (None: the default frame);
        ``rot_rad``: the rows' commanded orientations (rad; None: the model's default).

        Raises:
          InputError: no prior, or no payload for it (``param="payload_kg"``).
        """
        if self.prior is None:
            raise InputError("the model has no physics prior")
        p = np.asarray(position_m).reshape(-1, 3)
        return self.prior.error_m(p, self._kg(payload_kg), station, rot_rad=self._rot(rot_rad))

    def error_m(
        self,
        position_m: np.ndarray,
        payload_kg: Any = None,
        station: Any = None,
        rot_rad: Any = None,
    ) -> np.ndarray:
        """(N, 3) positions (m) [, payload kg: one, or (N,)] -> (N, 3) predicted
        command - reached (m), ensemble mean; ``station``: (N,) the rows' measurement stations
        for the physics prior's frames (None: the default frame, as export and verify use);
        ``rot_rad``: the rows' commanded orientations (rad) for a model that reads them (None:
        its default, the platform's own); a model of positions only ignores it."""
        return self.model.error_m(
            position_m, self._kg(payload_kg), station, rot_rad=self._rot(rot_rad)
        )

    def error_spread_m(
        self, position_m: np.ndarray, payload_kg: Any = None, rot_rad: Any = None
    ) -> np.ndarray | None:
        """(N, 3) ensemble standard deviation of the error (m), or None for a single model."""
        return self.model.spread_m(position_m, self._kg(payload_kg), self._rot(rot_rad))

    def command_m(
        self, target_m: np.ndarray, payload_kg: Any = None, rot_rad: Any = None
    ) -> np.ndarray:
        """(N, 3) desired targets (m) [, payload kg] -> (N, 3) commands t + e(t) (m)."""
        t = np.asarray(target_m, dtype=np.float64).reshape(-1, 3)
        if not self.reads_orientation:
            return command_m(self.model, t, self._kg(payload_kg))
        return t + self.error_m(t, payload_kg, rot_rad=rot_rad)

    def linear_error_m(
        self, position_m: np.ndarray, payload_kg: Any = None, rot_rad: Any = None
    ) -> np.ndarray:
        """(N, 3) error predicted by the linear baseline (m)."""
        return self.linear.error_m(self.inputs(position_m, payload_kg, rot_rad))

    def linear_command_m(
        self, target_m: np.ndarray, payload_kg: Any = None, rot_rad: Any = None
    ) -> np.ndarray:
        """(N, 3) commands of the linear baseline, t + e_lin(t) (m)."""
        t = np.asarray(target_m, dtype=np.float64).reshape(-1, 3)
        return t + self.linear_error_m(t, payload_kg, rot_rad)

    def at_payload(self, payload_kg: float | None, rot_rad: Any = None) -> AtPayload:
        """The model at one payload (and, for a model of the commanded orientation, at one
        orientation ``rot_rad``, rad; None: its default), with the position-only methods of a
        payload-free model."""
        kg = None if payload_kg is None else float(payload_kg)
        rot = None if rot_rad is None else tuple(float(v) for v in np.reshape(rot_rad, 3))
        return AtPayload(self, kg, rot)


@dataclasses.dataclass(frozen=True)
class AtPayload:
    """A :class:`Compensator` at a fixed payload: ``error_m(p)``, ``command_m(t)``, ... (m).

    Attributes:
      comp: the model.  payload_kg: the payload (ignored by a payload-free model).
    """

    comp: Compensator
    payload_kg: float | None
    rot_rad: tuple[float, float, float] | None = None

    @property
    def meta(self) -> dict[str, Any]:
        return self.comp.meta

    def _rot(self) -> np.ndarray | None:
        return None if self.rot_rad is None else np.asarray(self.rot_rad)

    def error_m(self, position_m: np.ndarray) -> np.ndarray:
        return self.comp.error_m(position_m, self.payload_kg, rot_rad=self._rot())

    def command_m(self, target_m: np.ndarray) -> np.ndarray:
        return self.comp.command_m(target_m, self.payload_kg, rot_rad=self._rot())

    def linear_command_m(self, target_m: np.ndarray) -> np.ndarray:
        return self.comp.linear_command_m(target_m, self.payload_kg, rot_rad=self._rot())

    has_orientation = property(lambda self: self.comp.has_orientation)
    reads_orientation = property(lambda self: self.comp.reads_orientation)

    def rotation_error_rad(self, position_m: np.ndarray) -> np.ndarray:
        return self.comp.rotation_error_rad(position_m, self.payload_kg, rot_rad=self._rot())
