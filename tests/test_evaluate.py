"""evaluate: units/frame compatibility, residual definitions, the error plot."""

from __future__ import annotations

import numpy as np
import pytest

from cablecal.data.dataset import Dataset
from cablecal.deploy.evaluate import check_compatible, plot_error_field, residuals
from cablecal.errors import InputError


def _ds(meta):
    t = np.array([[0.0, 0.0, 0.5], [1.0, 0.5, 1.0]])
    return Dataset(target_m=t, measured_m=t - [0.0, 0.0, 0.02], meta=meta, source="d.csv")


@pytest.mark.fast
@pytest.mark.parametrize(
    "key, model_val, data_val", [("units", "m", "mm"), ("frame", "robot", "tracker")]
)
def test_refuses_mismatched_units_or_frame(key, model_val, data_val):
    with pytest.raises(InputError, match=f"d.csv: {key}"):
        check_compatible({key: model_val}, _ds({key: data_val}))


@pytest.mark.fast
def test_accepts_plain_csv_and_warns_on_robot_or_payload():
    assert check_compatible({"units": "m", "frame": "robot"}, _ds({})) == []
    w = check_compatible(
        {"robot_config_hash": "a", "payload_kg": 17.0},
        _ds({"robot_config_hash": "b", "payload_kg": 33.0}),
    )
    assert len(w) == 2 and "robot config" in w[0] and "33.0 kg" in w[1]


class Perfect:
    """Predicts the true error field of _ds exactly; linear predicts nothing."""

    def error_m(self, p):
        return np.tile([0.0, 0.0, 0.02], (len(p), 1))

    def linear_error_m(self, p):
        return np.zeros((len(p), 3))


def test_residual_definitions(tmp_path):
    res = residuals(Perfect(), _ds({}))
    np.testing.assert_allclose(res["raw"], [[0, 0, 0.02]] * 2)
    np.testing.assert_allclose(res["linear"], res["raw"])
    np.testing.assert_allclose(res["model"], 0.0, atol=1e-15)
    png = plot_error_field(_ds({}), res, tmp_path / "e.png")
    assert png.read_bytes()[:4] == b"\x89PNG"
