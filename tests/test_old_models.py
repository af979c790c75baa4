"""Model directories written by cablecal 0.1.0 still load and predict the same numbers.

The fixtures (tests/fixtures/models_0_1_0, see its README) are a payload-free network, a
payload-aware one and a model on the physics prior, each with what 0.1.0 predicted.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from cablecal.cli import app
from cablecal.models.compose import Sum
from cablecal.models.ensemble import Network
from cablecal.models.modeldir import load_compensator
from cablecal.models.protocol import ErrorModel

ROOT = Path(__file__).resolve().parents[1]
FIX = ROOT / "tests" / "fixtures" / "models_0_1_0"
EXPECTED = json.loads((FIX / "expected.json").read_text())
F32_ATOL_M = 1e-8
DATA = {
    "plain": ROOT / "datasets" / "example_17kg.csv",
    "physics": ROOT / "datasets" / "example_17kg.csv",
    "aware": FIX / "test_33kg.csv",
}


@pytest.mark.parametrize("name", ["plain", "aware", "physics"])
def test_old_model_predicts_as_it_did(name):
    want = EXPECTED[name]
    comp = load_compensator(FIX / name)
    assert isinstance(comp.model, ErrorModel)
    assert isinstance(comp.model, Sum if name == "physics" else Network)
    p, kg = np.asarray(want["position_m"]), want["payload_kg"]
    # The networks run in float32: an output of ~30 mm carries ~4 nm per ulp, and the rounding
    # of XLA's float32 sums changes with the CPU (an AMD EPYC without AVX-512 gave 1.7 nm off
    # the fixture's figures). 10 nm (1e-5 mm) stays far below any figure the tool reports.
    np.testing.assert_allclose(comp.error_m(p, kg), want["error_m"], rtol=0, atol=F32_ATOL_M)
    np.testing.assert_allclose(comp.linear_error_m(p, kg), want["linear_error_m"], atol=1e-12)
    spread = comp.error_spread_m(p, kg)
    if want["spread_m"] is None:  # one network (physics only)
        assert spread is None
    else:
        np.testing.assert_allclose(spread, want["spread_m"], rtol=0, atol=F32_ATOL_M)


@pytest.mark.parametrize("name", ["plain", "aware", "physics"])
def test_old_model_evaluates_as_it_did(name):
    out = CliRunner().invoke(app, ["evaluate", str(FIX / name), str(DATA[name]), "--json"])
    assert out.exit_code == 0, out.output
    got = json.loads(out.stdout)
    for method, metrics in EXPECTED[name]["evaluate"].items():
        for key in ("mae_mm", "rmse_mm", "max_mm"):
            if key in metrics:
                assert got[method][key] == pytest.approx(metrics[key], abs=1e-6), (method, key)
