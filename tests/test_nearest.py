"""A payload-aware model read at one payload (learn/nearest.py) and the warm start that uses it."""

from __future__ import annotations

import json

import numpy as np
import pytest
from typer.testing import CliRunner

from cablecal.cli import app
from cablecal.data.dataset import Dataset, make_meta, write_dataset
from cablecal.learn.nearest import nearest_payload_kg, single_payload
from cablecal.models.modeldir import load_compensator

FAST = ["--hidden", "16,16", "--epochs", "100", "--ensemble", "2"]


def _write(path, kg: float, seed: int, n: int = 60) -> str:
    """Rows in the default robot's workspace whose error grows with the payload (m)."""
    rng = np.random.default_rng(seed)
    meas = rng.uniform([-3.3, -1.4, 0.05], [3.3, 1.4, 1.15], (n, 3))
    s = kg / 17.0
    err = np.stack(
        [
            0.002 * s * np.sin(meas[:, 0]),
            0.0015 * np.cos(meas[:, 1]),
            0.003 * s * (1 + 0.2 * np.cos(meas[:, 0])),
        ],
        1,
    )
    write_dataset(path, Dataset(meas + err, meas), make_meta(payload_kg=kg))
    return str(path)


def _ok(args) -> str:
    res = CliRunner().invoke(app, args)
    assert res.exit_code == 0, res.output
    return res.stdout


@pytest.fixture(scope="module")
def aware_model(tmp_path_factory):
    """A small payload-aware model of 5, 11, 17 and 33 kg, 60 rows each (the payloads, rows and
    options of test_payload's model: its compiled programs), and a 40 kg file to warm-start on."""
    d = tmp_path_factory.mktemp("nearest")
    files = [_write(d / f"p{kg}.csv", kg, i) for i, kg in enumerate((5, 11, 17, 33, 40))]
    _ok(["fit", *files[:4], "--out", str(d / "m"), "--l2", "0.01", *FAST])
    return d


def test_nearest_payload_clips_to_the_trained_range():
    assert nearest_payload_kg([4.0, 12.0], 25.0) == 12.0
    assert nearest_payload_kg([4.0, 12.0], 1.0) == 4.0
    assert nearest_payload_kg([4.0, 12.0], 8.0) == 8.0


@pytest.mark.parametrize("kg", [5.0, 11.0, 17.0, 33.0, 2.0])
def test_single_payload_equals_the_aware_model_at_that_payload(aware_model, kg):
    src = load_compensator(aware_model / "m")
    one = single_payload(src, kg)
    assert not one.payload_aware and one.config.n_in == 3
    p = np.random.default_rng(1).uniform([-3, -1.4, 0.1], [3, 1.4, 1.1], (64, 3))
    want = src.members_error_m(p, kg)
    got = one.members_error_m(p)
    assert np.abs(got - want).max() < 1e-6  # float32 network, errors of ~1e-2 m
    np.testing.assert_allclose(one.linear_error_m(p), src.linear_error_m(p, kg), atol=1e-12)
    assert one.meta["payload_kg"] == kg and one.meta["read_at_payload_kg"] == kg


def test_single_payload_refuses_a_payload_free_model(aware_model):
    one = single_payload(load_compensator(aware_model / "m"), 17.0)
    with pytest.raises(ValueError, match="payload-aware"):
        single_payload(one, 17.0)


def test_warm_start_from_an_aware_source_scores_the_nearest_payload(aware_model):
    d = aware_model
    args = ["fit", str(d / "p40.csv"), "--out", str(d / "w"), "--init", str(d / "m")]
    doc = json.loads(_ok([*args, "--samples", "20", "--seed", "0", "--json"]))
    scores = doc["cv"]["candidates_mm"]
    near = [k for k in scores if k.startswith("at 33kg:")]
    aware = [k for k in scores if ":" not in k]
    assert near and aware  # both readings of the source were scored on the same folds
    best = min(scores.values())
    assert doc["cv"]["best_mm"] == pytest.approx(best)
    meta = json.loads((d / "w" / "model.json").read_text())
    if doc["cv"]["chosen"].startswith("at 33kg:"):
        assert meta["payload_aware"] is False and meta["source_read_at_payload_kg"] == 33.0
    else:
        assert meta["payload_aware"] is True
