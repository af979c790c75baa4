"""fit_model: accuracy vs linear, warm starts, auto choice, determinism, refusals, divergence.

Small synthetic data: a smooth nonlinear error field plus a payload-dependent sag; small
networks and short budgets keep the whole file well under a minute or two on 2 CPU cores.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from cablecal.data.dataset import Dataset
from cablecal.errors import InputError, NumericalError
from cablecal.learn.fit import fit_model
from cablecal.models.modeldir import load_compensator, params_to_flat

SMALL = {"hidden": (16, 16)}


def field(p: np.ndarray, mass: float) -> np.ndarray:
    """(N, 3) error target - measured (m) of a made-up robot carrying ``mass`` (kg)."""
    x, y, z = p[:, 0], p[:, 1], p[:, 2]
    ex = 0.004 * np.sin(1.5 * x) * np.cos(y) + 0.001 * z
    ey = 0.003 * np.cos(1.2 * y + 0.5 * x) - 0.0005 * mass * y / 3
    ez = 0.002 * mass * (1 + 0.3 * np.cos(x) * np.cos(0.7 * y)) + 0.002 * x * y
    return np.stack([ex, ey, ez], 1)


def make(n: int, mass: float, seed: int, noise: float = 1e-4) -> Dataset:
    rng = np.random.default_rng(seed)
    meas = rng.uniform([-1.2, -3.5, 0.0], [1.2, 3.5, 2.0], (n, 3))
    err = field(meas, mass) + noise * rng.standard_normal((n, 3))
    return Dataset(target_m=meas + err, measured_m=meas, meta={"payload_kg": mass})


def test_mae(comp, ds: Dataset) -> float:
    return float(np.abs(ds.error_m - comp.error_m(ds.measured_m)).mean() * 1e3)


test_mae.__test__ = False  # a helper, not a test
TEST = make(500, 2.0, 99)


@pytest.fixture(scope="module")
def source(tmp_path_factory):
    d = tmp_path_factory.mktemp("src") / "m1"
    report = fit_model(make(300, 1.0, 0), out_dir=d, epochs=400, l2=1e-2, **SMALL)
    return d, report


def test_scratch_beats_linear_and_writes_model_dir(source):
    d, r = source
    tr = r["metrics"]["train"]
    assert tr["model"]["mae_mm"] < 0.3 * tr["linear"]["mae_mm"]
    assert r["metrics"]["val"]["model_mae_mm"] < 0.4 * r["metrics"]["val"]["linear_mae_mm"]
    meta = json.loads((d / "model.json").read_text())
    for key in (
        "architecture",
        "input_scaler",
        "output_scaler",
        "linear",
        "units",
        "frame",
        "robot_config_hash",
        "data_sha256",
        "payload_kg",
        "seed",
        "strategy",
        "source_model",
        "cv",
        "metrics",
        "cablecal_version",
        "train_lo_m",
        "train_hi_m",
    ):
        assert key in meta, key
    assert meta["units"] == "m" and meta["frame"] == "robot" and meta["payload_kg"] == 1.0
    assert (d / "history.json").is_file() and (d / "weights.msgpack").is_file()


def test_warm_start_beats_scratch_at_n20(source, tmp_path):
    d, _ = source
    tgt = make(400, 2.0, 1)
    warm, cold = [], []
    for seed in range(3):
        fit_model(tgt, out_dir=tmp_path / "w", init=d, transfer="affine", samples=20, seed=seed)
        warm.append(test_mae(load_compensator(tmp_path / "w"), TEST))
        fit_model(tgt, out_dir=tmp_path / "s", samples=20, seed=seed, epochs=300, **SMALL)
        cold.append(test_mae(load_compensator(tmp_path / "s"), TEST))
    assert np.mean(warm) < 0.6 * np.mean(cold), (warm, cold)


@pytest.mark.parametrize("strategy", ["offset", "affine"])
def test_offset_affine_keep_network_weights(source, tmp_path, strategy):
    d, _ = source
    r = fit_model(make(40, 2.0, 2), out_dir=tmp_path / "m", init=d, transfer=strategy)
    a, b = load_compensator(d), load_compensator(tmp_path / "m")
    fa, fb = params_to_flat(a.params), params_to_flat(b.params)
    assert all(np.array_equal(fa[k], fb[k]) for k in fa)
    assert np.any(b.post != 0) and r["strategy"] == strategy
    assert b.meta["input_scaler"] == a.meta["input_scaler"]
    assert b.meta["source_model"]["hash"] == a.meta["weights_sha256"]


def test_auto_picks_best_cv_candidate(source, tmp_path):
    d, _ = source
    r = fit_model(make(30, 2.0, 3), out_dir=tmp_path / "m", init=d, epochs=150)
    cands = r["cv"]["candidates_mm"]
    assert set(cands) == {"offset", "affine", "head", "full", "scratch"}
    assert r["strategy"] == min(cands, key=cands.get)
    meta = json.loads((tmp_path / "m" / "model.json").read_text())
    assert meta["cv"]["chosen"] == r["strategy"] and meta["cv"]["scores_mm"]


def test_same_seed_same_weights_and_ensemble(tmp_path):
    # the source fixture's sizes (rows, networks, architecture): its compiled programs
    ds = make(300, 1.0, 4)
    kw = dict(epochs=100, l2=1e-2, **SMALL)
    fit_model(ds, out_dir=tmp_path / "a", seed=5, **kw)
    fit_model(ds, out_dir=tmp_path / "b", seed=5, **kw)
    wa = (tmp_path / "a" / "weights.msgpack").read_bytes()
    assert wa == (tmp_path / "b" / "weights.msgpack").read_bytes()
    c = load_compensator(tmp_path / "a")
    assert c.ensemble == 5
    spread = c.error_spread_m(TEST.measured_m[:10])
    assert spread.shape == (10, 3) and np.all(spread > 0)


@pytest.mark.fast
def test_default_folds_and_ensemble_by_size():
    from cablecal.learn.schedule import cv_folds, default_ensemble

    assert [cv_folds(n) for n in (5, 10, 20, 50, 51, 200, 201, 5000)] == [5, 10, 10, 10, 5, 5, 3, 3]
    assert [default_ensemble(n, None) for n in (20, 711, 4000, 5000, 10000, 20000, 90000)] == [
        5,
        5,
        5,
        4,
        2,
        1,
        1,
    ]
    assert default_ensemble(20, 3) == 3  # a warm start fine-tunes each source member


def test_default_ensemble_scratch_then_warm(tmp_path):
    """No --ensemble: 5 distinct members from scratch (up to 4,000 rows); a warm start from them
    keeps 5 members, each fine-tuned from its own source member on every row (no bootstrap).
    The scratch fit has the source fixture's sizes: its compiled programs."""
    src = fit_model(make(300, 1.0, 6), out_dir=tmp_path / "s", epochs=60, l2=1e-2, **SMALL)
    c = load_compensator(tmp_path / "s")
    assert src["ensemble"] == c.ensemble == 5
    flat = params_to_flat(c.params)
    k0 = next(iter(flat))
    assert not np.array_equal(flat[k0][0], flat[k0][1])  # different initial weights
    r = fit_model(make(20, 2.0, 7), out_dir=tmp_path / "w", init=tmp_path / "s", transfer="full")
    assert r["ensemble"] == 5 and r["cv"]["method"] == "10-fold"
    w = load_compensator(tmp_path / "w")
    assert w.ensemble == 5 and np.all(w.error_spread_m(TEST.measured_m[:5]) > 0)


@pytest.mark.fast
def test_bootstrap_only_for_repeated_source_members():
    from cablecal.learn.schedule import member_row_weights

    w = member_row_weights(30, 4, seed=0, distinct=2)
    assert np.all(w[:2] == 1) and w.sum(axis=1).tolist() == [30, 30, 30, 30]
    assert not np.all(w[2] == 1) and not np.all(w[3] == 1)


def test_refusals(source, tmp_path):
    d, _ = source
    ds = make(30, 2.0, 5)
    with pytest.raises(InputError, match="^samples: 31 is out of range") as exc:
        fit_model(ds, out_dir=tmp_path / "m", samples=31)
    assert exc.value.param == "samples" and "--" not in exc.value.message
    with pytest.raises(InputError, match="^samples:"):
        fit_model(ds, out_dir=tmp_path / "m", samples=0)
    with pytest.raises(InputError, match="^transfer: unknown transfer 'magic'"):
        fit_model(ds, out_dir=tmp_path / "m", init=d, transfer="magic")
    with pytest.raises(InputError, match="unknown fit option"):
        fit_model(ds, out_dir=tmp_path / "m", sampels=3)
    with pytest.raises(InputError, match="architecture"):
        fit_model(ds, out_dir=tmp_path / "m", init=d, hidden=(64, 64))
    with pytest.raises(InputError, match="not found"):
        fit_model(ds, out_dir=tmp_path / "m", init=tmp_path / "missing")
    (tmp_path / "bad").mkdir()
    (tmp_path / "bad" / "model.json").write_text("[]")
    with pytest.raises(InputError, match="model.json"):
        fit_model(ds, out_dir=tmp_path / "m", init=tmp_path / "bad")
    assert not (tmp_path / "m").exists()


def test_divergence_raises_and_writes_nothing(tmp_path):
    ds = make(40, 1.0, 6)
    with pytest.raises(NumericalError):
        fit_model(ds, out_dir=tmp_path / "m", optimizer="adam", lr=1e30, epochs=20, l2=1.0, **SMALL)
    assert not (tmp_path / "m").exists()
    assert not list(tmp_path.iterdir())
