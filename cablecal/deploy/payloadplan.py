"""What a table is built at: one payload (a 3-D table) or several (a 4-D table of a
payload-aware model), with the payload report and warnings of
:func:`cablecal.learn.payload.payload_check` (``cablecal export``)."""

from __future__ import annotations

from typing import Any

import numpy as np

from cablecal.errors import InputError
from cablecal.learn.payload import payload_check

__all__ = ["payload_plan"]


def payload_plan(comp: Any, payload_kg: float | None, payloads_kg: list[float] | None):
    """What to tabulate: (model at one payload or the model, 4-D payloads or None, the payload
    report of :func:`payload_check`, its warnings).

    Raises:
      InputError: both or (payload-aware) neither of ``payload_kg`` and ``payloads_kg``;
        ``payloads_kg`` not increasing, <= 0, fewer than 2, or for a payload-free model.
    """
    if payload_kg is not None and payloads_kg is not None:
        raise InputError("give one payload or a list of payloads, not both", param="payloads_kg")
    if payloads_kg is not None:
        kg = np.asarray(payloads_kg, float)
        if len(kg) < 2 or not np.all(np.isfinite(kg)) or np.any(kg <= 0):
            raise InputError(
                f"needs >= 2 payloads > 0 kg, got {list(payloads_kg)}", param="payloads_kg"
            )
        if np.any(np.diff(kg) <= 0):
            raise InputError(
                f"must be strictly increasing, got {','.join(f'{v:g}' for v in kg)}",
                param="payloads_kg",
            )
        if not comp.payload_aware:
            raise InputError(
                "the model is payload-free, so its table does not depend on the payload "
                "(fit several payloads for a 4-D table)",
                param="payloads_kg",
            )
        return comp, kg, *_payload_report(comp.meta, kg, kg)
    if comp.payload_aware and payload_kg is None:
        raise InputError(
            "the model is payload-aware: give one payload (a 3-D table) or, with the list of "
            "payloads, a 4-D table",
            param="payload_kg",
        )
    if payload_kg is not None and not payload_kg > 0:
        raise InputError(f"must be > 0 kg, got {payload_kg:g}", param="payload_kg")
    return comp.at_payload(payload_kg), None, *_payload_report(comp.meta, payload_kg, None)


def _payload_report(meta: dict[str, Any], used: Any, table_kg: np.ndarray | None):
    """({payload_kg, payloads_kg (the 4-D table's), trained_payloads_kg,
    payload_extrapolation_kg}, warnings)."""
    report, warns = payload_check(meta, used if meta.get("payload_aware") else None)
    return {
        "payload_kg": None if table_kg is not None else used,
        "payloads_kg": None if table_kg is None else [float(v) for v in table_kg],
        "trained_payloads_kg": report["payloads_kg"],
        "payload_extrapolation_kg": report["payload_extrapolation_kg"],
    }, warns
