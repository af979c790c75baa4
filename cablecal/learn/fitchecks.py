"""What a fit checks before it trains: the source model against the request and the data,
and whether the fit is payload-aware (with the payload of every row).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from cablecal.data.dataset import Dataset
from cablecal.data.payloads import row_payloads
from cablecal.data.posed import row_rot_rad, varies_orientation
from cablecal.errors import InputError
from cablecal.learn.nearest import nearest_payload_kg
from cablecal.learn.options import FitOptions
from cablecal.learn.payload import distinct_payloads
from cablecal.models.modeldir import Compensator
from cablecal.models.prior import load_prior

__all__ = [
    "check_source",
    "check_robot",
    "payload_aware",
    "row_payloads_of",
    "nearest_payload",
    "rot_inputs_of",
    "default_rot_of",
]


def check_source(src: Compensator, init: Path, hidden: Any, activation: str | None) -> None:
    """Refuse a source whose architecture differs from the requested one."""
    arch = src.config
    bad = (hidden is not None and tuple(hidden) != arch.hidden) or (
        activation is not None and activation != arch.activation
    )
    if bad:
        want = f"{list(hidden) if hidden is not None else list(arch.hidden)} "
        want += activation or arch.activation
        raise InputError(
            f"{init}: architecture {list(arch.hidden)} {arch.activation} does not match "
            f"the requested {want} (leave hidden/activation unset to use the source's)",
            param="init",
        )


def check_robot(src: Compensator, init: Path, data: Dataset, allow: bool) -> None:
    """Refuse a source trained on another robot config than the data's (both must declare it)."""
    a, b = src.meta.get("robot_config_hash"), data.meta.get("robot_config_hash")
    if a and b and a != b and not allow:
        raise InputError(
            f"{init}: the source was trained on another robot config than "
            f"{data.source or 'the data'} (robot_config_hash {a[:12]} vs {b[:12]}); "
            "set the allow-other-robot option to transfer across robots on purpose",
            param="init",
        )


def payload_aware(o: FitOptions, src: Compensator | None, init: Any) -> bool:
    """Whether the fit is payload-aware: the source's kind with ``init``, else the option."""
    if src is None:
        return bool(o.payload_aware)
    if o.payload_aware is not None and o.payload_aware != src.payload_aware:
        kind = "payload-aware" if src.payload_aware else "payload-free"
        raise InputError(
            f"the source model {init} is {kind}, and so is a model warm-started from it",
            param="payload_aware",
        )
    return src.payload_aware


def row_payloads_of(
    data: Dataset, rows: np.ndarray, src: Compensator | None, init: Any
) -> np.ndarray:
    """(n,) payloads (kg) of the training rows of a payload-aware fit."""
    kg = row_payloads(data)
    if kg is None:
        why = f"the source model {init} is payload-aware" if src else "the fit is payload-aware"
        raise InputError(
            f"{data.source or 'the data'}: no payload (no 'payload_kg' column or sidecar key), "
            f"but {why}; add the payload of the rows"
        )
    return kg[rows]


def nearest_payload(
    src: Compensator | None, kg: np.ndarray | None, asked: bool | None
) -> float | None:
    """The payload (kg) to read a payload-aware source at for a second set of candidates:
    with one new payload and no explicit payload-aware option, the trained payload nearest it
    (:mod:`cablecal.learn.nearest`); else None."""
    if src is None or not src.payload_aware or kg is None or asked is not None:
        return None
    if src.reads_orientation:  # read at one payload: positions and payload only
        return None
    new = distinct_payloads(kg)
    trained = src.meta.get("payloads_kg") or []
    if len(new) != 1 or not trained:
        return None
    return nearest_payload_kg(trained, new[0])


def rot_inputs_of(
    data: Dataset, rows: np.ndarray, src: Compensator | None, init: Any
) -> np.ndarray | None:
    """(n, 3) the training rows' commanded orientations (rad) where the model reads them, else
    None: a fit from scratch reads them where the rows vary them
    (:func:`cablecal.data.posed.varies_orientation`); a warm start reads them where its source
    does (rows at one orientation: their own, or the source's default), and keeps the inputs
    of its source.

    Raises:
      InputError: a warm start from a model of positions only on rows at orientations of
        their own (``param="init"``).
    """
    varied = varies_orientation(data)
    if src is None:
        return row_rot_rad(data, rows) if varied else None
    if not src.reads_orientation:
        if varied:
            raise InputError(
                f"the source model {init} reads positions only and {data.source or 'the data'}'s "
                "rows are commanded at orientations of their own: a warm start keeps its "
                "source's inputs; fit from scratch (a model of the commanded orientation)",
                param="init",
            )
        return None
    rot = row_rot_rad(data, rows)
    return np.broadcast_to(src.default_rot_rad, (len(rows), 3)).copy() if rot is None else rot


def default_rot_of(data: Dataset, src: Compensator | None, o: FitOptions) -> list[float]:
    """The orientation a model of the commanded orientation is asked at by default (rad): the
    source's, else the platform's own (the data's sidecar, else the physics' robot config),
    else the identity."""
    if src is not None and src.default_rot_rad is not None:
        return [float(v) for v in src.default_rot_rad]
    own = ((data.meta.get("robot") or {}).get("platform") or {}).get("command_rotvec_rad")
    if own is None and o.physics is not None:
        platform = load_prior(o.physics, "robot").physics.robot.platform
        own = None if platform is None else platform.command_rotvec_rad
    return [float(v) for v in (own if own is not None else (0.0, 0.0, 0.0))]
