"""A payload-aware model read as the single-payload model it is at one payload.

A payload-aware network (:mod:`cablecal.models.mlp`) reads ``(x, y, z)`` through its trunk and
the payload only through the weights of its output fields, ``out = sum_k b_k(q) field_k``; its
post-correction is affine in the standardised payload ``q``. At a fixed payload both are plain
linear maps again, so the model at that payload *is* a payload-free network of the same trunk:
output layer ``sum_k b_k(q) W_k``, the payload's post row folded into the constant row, the
payload column of the linear baseline folded into its offset. :func:`single_payload` builds
that network; its errors equal the source's at that payload to float32 rounding.

A warm start from a payload-aware source onto one new payload is then scored two ways on the
same folds (:func:`cablecal.learn.fit.fit_model`): from the payload-aware source as it is, and
from this single-payload view at the trained payload nearest the new one
(:func:`nearest_payload_kg`). Far outside the source's payloads the first extrapolates its
payload terms and can start worse than the nearest trained payload does (measured:
benchmarks/RESULTS.md, the accuracy ledger's ``aware warm`` case).
"""

from __future__ import annotations

import dataclasses

import jax.numpy as jnp
import numpy as np

from cablecal.models.ensemble import Network
from cablecal.models.linear import LinearBaseline
from cablecal.models.mlp import ModelConfig, graphdef_of, payload_basis
from cablecal.models.modeldir import Compensator, flat_to_params, params_to_flat
from cablecal.models.scaler import Scaler

__all__ = ["nearest_payload_kg", "single_payload"]


def nearest_payload_kg(trained_kg: list[float], payload_kg: float) -> float:
    """The trained payload (kg) nearest ``payload_kg``: ``payload_kg`` clipped to their range
    when it lies inside, else the nearer end. Example: ``nearest_payload_kg([4, 12], 25)`` is
    12.0; ``nearest_payload_kg([4, 12], 8)`` is 8.0."""
    lo, hi = float(min(trained_kg)), float(max(trained_kg))
    return float(np.clip(float(payload_kg), lo, hi))


def single_payload(src: Compensator, payload_kg: float) -> Compensator:
    """The payload-free model equal to the payload-aware ``src`` at ``payload_kg``.

    Args:
      src: a payload-aware model (``src.payload_aware``).
      payload_kg: the payload it is read at (kg).

    Returns:
      A payload-free :class:`Compensator` (3 inputs): same trunk, scalers of the positions,
      output layer, post-correction and linear baseline at that payload; ``meta["payload_kg"]``
      is the payload and ``meta["read_at_payload_kg"]`` records it.

    Raises:
      ValueError: ``src`` is not payload-aware.
    """
    if not src.payload_aware:
        raise ValueError("single_payload needs a payload-aware model")
    cfg = src.config
    q = float(src.in_scaler.transform(np.array([[0.0, 0.0, 0.0, payload_kg]]))[0, 3])
    nodes = cfg.payload_nodes
    if cfg.payload_basis:
        b = np.asarray(payload_basis(jnp.asarray([q]), cfg.payload_basis, nodes), np.float64)[0]
    else:
        b = np.ones(1)
    flat = params_to_flat(src.params)
    last = max(int(k.split("/")[1]) for k in flat)
    k_terms = len(b)
    kern = np.asarray(flat[f"layers/{last}/kernel"], np.float64)  # (E, H, 3 K)
    bias = np.asarray(flat[f"layers/{last}/bias"], np.float64)  # (E, 3 K)
    e, h = kern.shape[:2]
    flat = dict(flat)
    flat[f"layers/{last}/kernel"] = np.einsum("ehkc,k->ehc", kern.reshape(e, h, k_terms, 3), b)
    flat[f"layers/{last}/bias"] = np.einsum("ekc,k->ec", bias.reshape(e, k_terms, 3), b)
    if not cfg.payload_basis:  # a plain 4-input network: the payload column into the bias
        w0 = np.asarray(flat["layers/0/kernel"], np.float64)
        flat["layers/0/bias"] = np.asarray(flat["layers/0/bias"], np.float64) + q * w0[:, 3]
        flat["layers/0/kernel"] = w0[:, :3]
    new_cfg = ModelConfig(cfg.hidden, cfg.activation, 3, cfg.n_out)
    params = flat_to_params(new_cfg, flat, e)
    post = np.asarray(src.post, np.float64)  # (E, 8, 3): [fn (3), xn (4), 1]
    post3 = np.concatenate([post[:, :6], post[:, 7:8] + q * post[:, 6:7]], axis=1)
    lin = LinearBaseline(A=src.linear.A[:3].copy(), b=src.linear.b + payload_kg * src.linear.A[3])
    in_sc = Scaler(mean=src.in_scaler.mean[:3].copy(), std=src.in_scaler.std[:3].copy())
    meta = dict(
        src.meta,
        architecture=new_cfg.to_dict(),
        input_scaler=in_sc.to_dict(),
        linear=lin.to_dict(),
        payload_aware=False,
        payload_kg=float(payload_kg),
        payloads_kg=None,
        read_at_payload_kg=float(payload_kg),
    )
    network = Network(
        new_cfg, graphdef_of(new_cfg), params, post3.astype(np.float32), in_sc, src.out_scaler
    )
    return dataclasses.replace(
        src,
        meta=meta,
        network=network,
        linear=lin,
    )
