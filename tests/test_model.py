"""Model pieces and the model directory: MLP, scalers, linear baseline, save/load, refusals."""

from __future__ import annotations

import json

import numpy as np
import pytest

from cablecal.errors import InputError
from cablecal.models.linear import fit_linear
from cablecal.models.mlp import ModelConfig, create_model, post_features
from cablecal.models.modeldir import (
    load_compensator,
    params_to_flat,
    save_model_dir,
    template_state,
)
from cablecal.models.scaler import Scaler


def _meta(cfg: ModelConfig, k: int) -> dict:
    rng = np.random.default_rng(0)
    x = rng.uniform(-1, 1, (30, 3))
    return {
        "architecture": cfg.to_dict(),
        "ensemble": k,
        "input_scaler": Scaler.fit(x).to_dict(),
        "output_scaler": Scaler.fit(0.01 * x).to_dict(),
        "linear": fit_linear(x, 0.01 * x).to_dict(),
        "units": "m",
        "frame": "robot",
    }


def test_mlp_shapes_and_seeded_init():
    cfg = ModelConfig((8, 5), "tanh")
    m = create_model(cfg, 3)
    assert m(np.zeros((4, 3), np.float32)).shape == (4, 3)
    a = params_to_flat(template_state(cfg)[1])
    b1 = params_to_flat(__import__("flax").nnx.split(create_model(cfg, 1))[1])
    b2 = params_to_flat(__import__("flax").nnx.split(create_model(cfg, 1))[1])
    assert set(a) == {f"layers/{i}/{w}" for i in range(3) for w in ("kernel", "bias")}
    assert all(np.array_equal(b1[k], b2[k]) for k in b1)


@pytest.mark.fast
def test_config_roundtrip_and_refusal():
    cfg = ModelConfig((64, 64), "relu")
    assert ModelConfig.from_dict(cfg.to_dict()) == cfg
    with pytest.raises(ValueError):
        ModelConfig((4,), "sigmoidish")


@pytest.mark.fast
def test_scaler_and_linear_baseline_exact_on_affine_data():
    rng = np.random.default_rng(1)
    x = rng.uniform([-1, -3, 0], [1, 3, 2], (50, 3))
    A = np.array([[0.01, 0.0, 0.002], [0.0, -0.003, 0.0], [0.001, 0.0, 0.02]])
    y = x @ A + np.array([0.001, -0.002, 0.03])
    lin = fit_linear(x, y)
    assert np.allclose(lin.error_m(x), y, atol=1e-9)
    sc = Scaler.fit(x)
    assert np.allclose(sc.inverse(sc.transform(x)), x)
    assert np.allclose(sc.transform(x).mean(0), 0, atol=1e-12)
    assert post_features(np.zeros((2, 3)), np.zeros((2, 3))).shape == (2, 7)


@pytest.mark.fast
def test_save_load_roundtrip_ensemble(tmp_path):
    cfg = ModelConfig((6,), "tanh")
    _, params = template_state(cfg, 2)
    post = np.zeros((2, 7, 3), np.float32)
    post[1, 6, 2] = 1.0  # member 1: +1 std offset in z
    d = save_model_dir(tmp_path / "m", _meta(cfg, 2), params, post, {"final": {}})
    c = load_compensator(d)
    p = np.random.default_rng(2).uniform(-1, 1, (5, 3))
    e = c.error_m(p)
    assert e.shape == (5, 3) and c.error_spread_m(p).shape == (5, 3)
    assert np.allclose(c.command_m(p), p + e)
    assert np.allclose(c.linear_command_m(p), p + c.linear_error_m(p))
    assert c.meta["format"].startswith("cablecal-model")
    assert (d / "history.json").is_file()


@pytest.mark.fast
def test_load_refusals(tmp_path):
    cfg = ModelConfig((6,), "tanh")
    _, params = template_state(cfg, 1)
    d = save_model_dir(tmp_path / "m", _meta(cfg, 1), params, np.zeros((1, 7, 3)), {})
    with pytest.raises(InputError, match="not found"):
        load_compensator(tmp_path / "nope")
    w = d / "weights.msgpack"
    raw = w.read_bytes()
    w.write_bytes(raw[:-10])
    with pytest.raises(InputError, match="corrupted"):
        load_compensator(d)
    w.unlink()
    with pytest.raises(InputError, match="missing"):
        load_compensator(d)
    w.write_bytes(raw)
    meta = json.loads((d / "model.json").read_text())
    meta["architecture"]["hidden"] = [7]
    (d / "model.json").write_text(json.dumps(meta))
    with pytest.raises(InputError, match="weights"):
        load_compensator(d)
    (d / "model.json").write_text("{not json")
    with pytest.raises(InputError, match="JSON"):
        load_compensator(d)
