"""The few-row blend of a network and a kernel ridge field (``cablecal.learn.blend``): the
kernel's leave-one-out is exact, the blend is scored on the fit's folds and kept only when
they say so, it travels in model.json to evaluate and export, and large or warm fits never
blend."""

from __future__ import annotations

import json

import numpy as np
import pytest

from cablecal.cli import app
from cablecal.data.dataset import Dataset, make_meta, write_dataset
from cablecal.learn.blend import BLEND_MAX_ROWS, BLEND_WEIGHTS
from cablecal.models.compose import Blend
from cablecal.models.kernel import LINEAR_WEIGHT, KernelField, _gram, fit_kernel, loo_mae
from cablecal.models.modeldir import load_compensator


def _rows(n: int, seed: int) -> Dataset:
    """Two smooth bumps and 0.2 mm of noise: a field few rows of a network read poorly (m)."""
    rng = np.random.default_rng(seed)
    meas = rng.uniform([-3.0, -1.3, 0.1], [3.0, 1.3, 1.1], (n, 3))
    b1 = np.exp(-0.5 * (((meas[:, 0] - 1.5) / 0.8) ** 2 + (meas[:, 1] / 0.7) ** 2))
    b2 = np.exp(-0.5 * (((meas[:, 0] + 1.5) / 0.8) ** 2 + ((meas[:, 1] - 0.5) / 0.7) ** 2))
    err = np.stack([0.005 * b1 - 0.004 * b2, 0.003 * b2, 0.006 * b1 + 0.004 * b2], 1)
    return Dataset(meas + err + rng.normal(0.0, 2e-4, err.shape), meas)


@pytest.mark.fast
def test_kernel_leave_one_out_is_exact():
    rng = np.random.default_rng(0)
    q, y = rng.normal(size=(12, 3)), rng.normal(size=(12, 3))
    k = _gram(q, q, 0.8, LINEAR_WEIGHT)
    brute = []
    for i in range(12):
        keep = np.arange(12) != i
        a = np.linalg.solve(k[np.ix_(keep, keep)] + 0.1 * np.eye(11), y[keep])
        brute.append(np.abs(k[i, keep] @ a - y[i]).mean())
    assert loo_mae(k, y, 0.1) == pytest.approx(np.mean(brute), rel=1e-9)


@pytest.mark.fast
def test_kernel_field_fits_and_round_trips():
    ds = _rows(40, 1)
    field = fit_kernel(ds.measured_m, ds.error_m)
    raw = np.abs(ds.error_m - ds.error_m.mean(0)).mean()
    assert np.abs(field.error_m(ds.measured_m) - ds.error_m).mean() < 0.3 * raw
    again = KernelField.from_dict(json.loads(json.dumps(field.to_dict())))
    p = _rows(7, 2).measured_m
    np.testing.assert_allclose(again.error_m(p), field.error_m(p), rtol=0, atol=1e-15)
    blend = Blend(field, again, 0.25)
    np.testing.assert_allclose(blend.error_m(p), field.error_m(p), atol=1e-15)
    with pytest.raises(ValueError):
        KernelField.from_dict({**field.to_dict(), "alpha_m": []})


def test_few_rows_blend_by_cv_and_evaluate_reads_it(runner, tmp_path):
    data = write_dataset(tmp_path / "d.csv", _rows(30, 5), make_meta())
    test = write_dataset(tmp_path / "t.csv", _rows(300, 105), make_meta())
    out = tmp_path / "m"
    res = runner.invoke(app, ["fit", str(data), "--out", str(out), "--json"])
    assert res.exit_code == 0, res.output
    meta = json.loads((out / "model.json").read_text())
    blend = meta["kernel_blend"]
    assert blend is not None, meta["cv"]
    assert json.loads(res.stdout)["kernel_weight"] == blend["weight"] > 0
    assert set(blend["cv_mm"]) == {f"{w:g}" for w in BLEND_WEIGHTS}
    chosen = blend["cv_mm"][f"{blend['weight']:g}"]
    assert chosen == min(blend["cv_mm"].values()) < blend["cv_mm"]["0"]
    comp = load_compensator(out)
    t = _rows(300, 105)
    net = np.abs(t.error_m - comp.network.error_m(t.measured_m)).mean() * 1e3
    both = np.abs(t.error_m - comp.error_m(t.measured_m)).mean() * 1e3
    ev = runner.invoke(app, ["evaluate", str(out), str(test), "--json"])
    assert ev.exit_code == 0, ev.output
    assert json.loads(ev.stdout)["model"]["mae_mm"] == pytest.approx(both, rel=1e-6)
    assert both < net  # on this field the kernel helps on held-out rows too
    from cablecal.report.provenance import _model
    from cablecal.report.sources import ModelInput

    shown = _model(ModelInput(out, comp, "h", "t"), "m")["kernel_blend"]
    assert shown == {"weight": blend["weight"], "cv_mm": blend["cv_mm"]}  # the report's view
    table = tmp_path / "table.csv"
    ex = runner.invoke(app, ["export", str(out), "--out", str(table), "--grid", "3,3,2"])
    assert ex.exit_code == 0, ex.output
    rows = np.loadtxt(table, delimiter=",", skiprows=1)
    np.testing.assert_allclose(rows[:, 3:6], comp.command_m(rows[:, :3]), atol=1e-6)


def test_large_and_warm_fits_do_not_blend(runner, tmp_path):
    from cablecal.learn.fit import train_model

    # 60 rows, 8-8, the default 5 networks: test_curve's source fit, whose compiled programs
    # (5 folds of 64 bucketed rows, the networks in groups of 3) serve this one
    big = _rows(60, 5)
    assert len(big) > BLEND_MAX_ROWS
    assert train_model(big, hidden=(8, 8), epochs=40, l2=0.01).meta["kernel_blend"] is None
    src = tmp_path / "src"
    data = write_dataset(tmp_path / "d.csv", _rows(30, 3), make_meta())
    res = runner.invoke(app, ["fit", str(data), "--out", str(src), "--hidden", "8,8"])
    assert res.exit_code == 0, res.output
    out = tmp_path / "w"
    res = runner.invoke(app, ["fit", str(data), "--out", str(out), "--init", str(src)])
    assert res.exit_code == 0, res.output
    assert json.loads((out / "model.json").read_text())["kernel_blend"] is None
