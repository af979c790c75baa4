"""The options of an identification checked before anything is read: loss, frame, station
frames, folds and iteration counts (each refused naming its ``param``)."""

from __future__ import annotations

from cablecal.errors import InputError
from cablecal.identify.stations import FRAME_SHARING, STATION_FRAMES
from cablecal.identify.workflow import FRAMES, LOSSES

__all__ = ["check_options"]


def check_options(
    loss: str,
    frame: str,
    folds: int,
    max_iterations: int | None,
    station_frame: str = "auto",
    frames: str = "per-file",
) -> None:
    """Refuse unknown loss/frame/station-frame values and bad fold or iteration counts
    (named in ``param``)."""
    if loss not in LOSSES:
        raise InputError(f"unknown {loss!r}; choose one of {', '.join(LOSSES)}", param="loss")
    if frame not in FRAMES:
        raise InputError(f"unknown {frame!r}; choose one of {', '.join(FRAMES)}", param="frame")
    if station_frame not in STATION_FRAMES:
        raise InputError(
            f"unknown {station_frame!r}; choose one of {', '.join(STATION_FRAMES)}",
            param="station_frame",
        )
    if frames not in FRAME_SHARING:
        raise InputError(
            f"unknown {frames!r}; choose one of {', '.join(FRAME_SHARING)}", param="frames"
        )
    if folds < 0 or folds == 1:
        raise InputError(f"must be 0 (no cross-validation) or >= 2, got {folds}", param="folds")
    if max_iterations is not None and max_iterations < 1:
        raise InputError(f"must be >= 1, got {max_iterations}", param="max_iterations")
