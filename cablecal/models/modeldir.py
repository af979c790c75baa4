"""Model directories: write them atomically, load them back as a :class:`Compensator`.

Layout of ``models/m33/``::

    model.json       architecture, scalers, linear baseline, provenance, CV scores, metrics
    weights.msgpack  flax.serialization msgpack: {"params": {"layers/0/kernel": (K, 3, 64), ...},
                     "post": (K, 7, 3)}  (K = ensemble size; float32)
    history.json     training history (loss per chunk of iterations, CV scores)

``model.json`` records ``format`` (``cablecal-model/N``), ``format_version`` (N) and
``cablecal_version`` (:mod:`cablecal.formats`): a newer format is refused, one of 0.1.0
(``cablecal-model/1``, no ``format_version``) loads. Everything is in metres, robot frame.
``model.json["weights_sha256"]`` is checked on load, so a
truncated or edited weights file is refused. A payload-aware model (``model.json
["payload_aware"]``, 4 inputs) needs a payload (kg) beside every position it is asked about.
A model of the commanded orientation (fitted on rows commanded at orientations of their own:
``architecture.n_in`` 6, or 7 with the payload; ``model.json["inputs"]`` names the columns)
reads each position's commanded orientation (rotation vector, rad), by default the platform's
own (``model.json["default_rot_rad"]``).
"""

from __future__ import annotations

import dataclasses
import json
import os
from pathlib import Path
from typing import Any

import numpy as np
from flax import serialization

from cablecal.atomic import (
    atomic_directory,
    json_default,
    read_json,
    recover_directory,
    sha256_bytes,
)
from cablecal.errors import InputError
from cablecal.formats import FORMAT_VERSIONS, check_format_version, stamp
from cablecal.models.compensator import AtPayload, Compensator
from cablecal.models.ensemble import Network
from cablecal.models.inputs import INPUT_COUNTS
from cablecal.models.kernel import KernelField
from cablecal.models.linear import LinearBaseline
from cablecal.models.mlp import ModelConfig, graphdef_of, n_post
from cablecal.models.orientprior import OrientationPrior, is_orientation_prior
from cablecal.models.prior import PhysicsPrior
from cablecal.models.scaler import Scaler
from cablecal.models.weights import flat_to_params, params_to_flat, template_state

__all__ = [
    "FORMAT",
    "AtPayload",
    "Compensator",
    "load_compensator",
    "save_model_dir",
    "read_model_json",
    "template_state",
    "params_to_flat",
    "flat_to_params",
]

FORMAT = f"cablecal-model/{FORMAT_VERSIONS['model']}"
"""model.json's ``format``: the kind, and the format version written (``format_version`` too)."""
FORMAT_PREFIX = "cablecal-model/"
WEIGHTS = "weights.msgpack"
ORIENTATION_WEIGHTS = "orientation.msgpack"


def read_model_json(model_dir: str | os.PathLike[str]) -> dict[str, Any]:
    """model.json of ``model_dir`` (InputError when missing or not a cablecal model)."""
    d = Path(model_dir)
    recover_directory(d)  # a crash while replacing it may have left it under a hidden name
    if not d.exists():
        raise InputError(f"{d}: model directory not found")
    if not d.is_dir():
        raise InputError(f"{d}: not a directory (expected a model directory from 'cablecal fit')")
    mj = d / "model.json"
    if not mj.is_file():
        raise InputError(f"{mj}: missing; {d} is not a cablecal model directory")
    meta = read_json(mj, what="model.json")
    tag = meta.get("format") if isinstance(meta, dict) else None
    number = tag[len(FORMAT_PREFIX) :] if isinstance(tag, str) else ""
    if not (isinstance(tag, str) and tag.startswith(FORMAT_PREFIX) and number.isdigit()):
        raise InputError(f"{mj}: not a cablecal model.json (key 'format': {FORMAT_PREFIX}N)")
    check_format_version(meta, "model", str(mj), default=int(number))
    return meta


def load_compensator(model_dir: str | os.PathLike[str]) -> Compensator:
    """Load a model directory written by ``cablecal fit``.

    Args:
      model_dir: the directory.

    Returns:
      The compensator (see :class:`Compensator`).

    Raises:
      InputError: missing directory, missing/corrupted weights, or a bad model.json.
    """
    d = Path(model_dir)
    meta = read_model_json(d)
    comp = _compensator(meta, d / "model.json", d / WEIGHTS, "m")
    rot = meta.get("orientation")
    if not rot:
        return comp
    where = f"{d / 'model.json'} 'orientation'"
    if not isinstance(rot, dict):
        raise InputError(f"{where}: bad entry (an object)")
    sub = _compensator(rot, where, d / str(rot.get("weights_file", ORIENTATION_WEIGHTS)), "rad")
    return dataclasses.replace(comp, rotation=sub)


def _compensator(meta: dict[str, Any], mj: Any, wf: Path, units: str) -> Compensator:
    """One network with its baseline, prior and kernel from ``meta`` and the weights ``wf``
    (the position model: units ``m``; an orientation model: ``rad``)."""
    try:
        cfg = ModelConfig.from_dict(meta["architecture"])
        k = int(meta["ensemble"])
        in_sc = Scaler.from_dict(meta["input_scaler"])
        out_sc = Scaler.from_dict(meta["output_scaler"])
        lin = LinearBaseline.from_dict(meta["linear"])
        if meta.get("units") != units or meta.get("frame") != "robot":
            raise ValueError(f"units must be {units!r} and frame 'robot'")
        if (
            cfg.n_in not in INPUT_COUNTS
            or len(in_sc.mean) != cfg.n_in
            or lin.A.shape[0] != cfg.n_in
        ):
            raise ValueError(f"the input scaler and linear baseline need {cfg.n_in} inputs")
    except (KeyError, TypeError, ValueError) as exc:
        raise InputError(f"{mj}: bad or missing entry: {exc}") from None
    if not wf.is_file():
        raise InputError(f"{wf}: weights file missing")
    raw = wf.read_bytes()
    if meta.get("weights_sha256") and sha256_bytes(raw) != meta["weights_sha256"]:
        raise InputError(f"{wf}: corrupted (SHA-256 differs from model.json 'weights_sha256')")
    try:
        blob = serialization.msgpack_restore(raw)
        params = flat_to_params(cfg, blob["params"], k)
        post = np.asarray(blob["post"], dtype=np.float32)
        if post.shape != (k, n_post(cfg.n_in), 3):
            raise ValueError(f"post has shape {post.shape}, expected {(k, n_post(cfg.n_in), 3)}")
    except Exception as exc:  # msgpack raises many types on garbage
        raise InputError(f"{wf}: unreadable or inconsistent weights: {exc}") from None
    graphdef = graphdef_of(cfg)
    prior = None
    if meta.get("physics"):
        try:
            if is_orientation_prior(meta["physics"]):  # an orientation model's physics
                prior = OrientationPrior.from_dict(meta["physics"])
            else:
                prior = PhysicsPrior.from_dict(meta["physics"])
        except Exception as exc:  # noqa: BLE001  (any malformed entry: one message)
            raise InputError(f"{mj}: bad 'physics' entry: {exc}") from None
    kernel, share = None, 0.0
    if meta.get("kernel_blend"):
        try:
            kernel = KernelField.from_dict(meta["kernel_blend"]["kernel"])
            share = float(meta["kernel_blend"]["weight"])
            if not 0.0 < share <= 1.0:
                raise ValueError(f"weight {share} outside (0, 1]")
        except Exception as exc:  # noqa: BLE001  (any malformed entry: one message)
            raise InputError(f"{mj}: bad 'kernel_blend' entry: {exc}") from None
    network = Network(cfg, graphdef, params, post, in_sc, out_sc)
    return Compensator(meta, network, lin, prior, kernel, share)


def _weights_blob(params: Any, post: np.ndarray) -> bytes:
    blob = {"params": params_to_flat(params), "post": np.asarray(post, dtype=np.float32)}
    return serialization.msgpack_serialize(blob)


def save_model_dir(
    out_dir: str | os.PathLike[str],
    meta: dict[str, Any],
    params: Any,
    post: np.ndarray,
    history: dict[str, Any],
    orientation: tuple[dict[str, Any], Any, np.ndarray] | None = None,
) -> Path:
    """Write a model directory atomically (old directory kept until the new one is complete).

    Args:
      out_dir: destination directory.
      meta: model.json content without ``format``, ``format_version``, ``cablecal_version``
        and ``weights_sha256`` (added here).
      params: stacked network weights (K, ...) as an nnx.State.
      post: (K, P, 3) post-correction.
      history: training history (JSON-ready).
      orientation: ``(meta, params, post)`` of the orientation error model, or None (a
        position-only model: the files are those of before). Its weights go to
        ``orientation.msgpack``, its meta to model.json's ``orientation``.

    Returns:
      The directory path.
    """
    raw = _weights_blob(params, post)
    full = dict(meta, format=FORMAT, weights_sha256=sha256_bytes(raw), weights_file=WEIGHTS)
    full.update(stamp("model"))
    raw_rot = None
    if orientation is not None:
        raw_rot = _weights_blob(orientation[1], orientation[2])
        sha = sha256_bytes(raw_rot)
        full["orientation"] = dict(
            orientation[0], weights_sha256=sha, weights_file=ORIENTATION_WEIGHTS
        )
    with atomic_directory(out_dir) as tmp:
        (tmp / WEIGHTS).write_bytes(raw)
        if raw_rot is not None:
            (tmp / ORIENTATION_WEIGHTS).write_bytes(raw_rot)
        (tmp / "model.json").write_text(
            json.dumps(full, indent=2, sort_keys=True, default=json_default) + "\n",
            encoding="utf-8",
        )
        (tmp / "history.json").write_text(
            json.dumps(history, indent=2, sort_keys=True, default=json_default) + "\n",
            encoding="utf-8",
        )
    return Path(out_dir)
