"""The plan's predicted covariance against draws of the noise it models, and the worst-anchor
criterion (synthetic pools: no robot, no compiled program)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from cablecal.identify.covariance import covariance, fitted_level_m, huber_moments
from cablecal.identify.design import Candidates, greedy_pick, information, standard_errors
from cablecal.identify.solve import HUBER_K

pytestmark = pytest.mark.fast


def _pool(m: int = 300, anchors: int = 4, seed: int = 0) -> Candidates:
    """A synthetic pool of ``anchors`` anchors (3 unknowns each) and as many homings: a few
    rows see one anchor strongly, the rest all of them weakly; rows' noise 20-80 um."""
    rng = np.random.default_rng(seed)
    p = 4 * anchors
    jac = rng.standard_normal((m, 3, p)) * 0.2
    for a in range(anchors):  # anchor a is seen well by a few rows only, fewer for later ones
        strong = rng.choice(m, max(2, 12 // (a + 1)), replace=False)
        jac[strong, :, 3 * a : 3 * a + 3] += rng.standard_normal((len(strong), 3, 3)) * 3.0
    groups = tuple(["anchor_m"] * (3 * anchors) + ["winch_homing_m"] * anchors)
    return Candidates(
        target_m=rng.random((m, 3)),
        rot_rad=None,
        jacobian=jac,
        reachable=np.ones(m, bool),
        names=tuple(f"u{i}" for i in range(p)),
        groups=groups,
        scale=np.full(p, 0.01),
        prior=np.ones(p),
        sigma_m=5e-5,
        gauge=None,
        orientation=False,
        sigma_row_m=rng.uniform(2e-5, 8e-5, m),
    )


def test_per_row_covariance_is_that_of_the_estimate_at_one_noise_level():
    """identify's estimate at one noise level ``s`` (the rows' RMS) from rows of their own
    noise: the empirical covariance of 4,000 draws is ``per_row``'s, not ``rms``'s."""
    pool = _pool(m=120, anchors=2)
    idx = np.arange(120)
    sig = pool.sigma_row_m[idx]
    s = float(np.sqrt(np.mean(sig**2)))
    j = pool.jacobian[idx] * pool.sigma_m  # the unscaled Jacobian (m per scaled unit)
    a = np.diag(pool.prior) + np.einsum("ikp,ikq->pq", j, j) / s**2
    rng = np.random.default_rng(1)
    noise = rng.standard_normal((4000, 120, 3)) * sig[None, :, None]
    z = np.linalg.solve(a, np.einsum("ikp,nik->pn", j, noise) / s**2).T  # (draws, P)
    # the prior's part, the truth drawn from the prior: -A^-1 P z_true
    prior_part = rng.standard_normal((4000, len(pool.prior))) @ np.linalg.inv(a).T
    emp = np.cov((z + prior_part).T) * 1e-4  # scale 0.01 m
    per_row = covariance(pool, idx, noise="per_row")
    rms = covariance(pool, idx, noise="rms")
    d = np.sqrt(np.diag(emp))
    assert np.allclose(np.sqrt(np.diag(per_row)), d, rtol=0.05)
    assert np.max(np.abs(np.sqrt(np.diag(rms)) / d - 1)) > 0.1  # the rms model is off here


def test_huber_moments_and_fitted_level_against_draws():
    rng = np.random.default_rng(2)
    u = rng.standard_normal(400_000)
    c = np.array([0.7, 1.345, 2.5])
    wr2, psi2, slope = huber_moments(c)
    for i, ci in enumerate(c):
        w = np.minimum(1.0, ci / np.abs(u))
        assert wr2[i] == pytest.approx(np.mean(w * u * u), rel=0.01)
        assert psi2[i] == pytest.approx(np.mean(np.clip(u, -ci, ci) ** 2), rel=0.01)
        assert slope[i] == pytest.approx(np.mean(np.abs(u) < ci), rel=0.01)
    sig = np.linspace(2e-5, 8e-5, 50)
    s = fitted_level_m(sig, "huber")  # s^2 = mean of the clipped residuals' w r^2 at HUBER_K s
    r = rng.standard_normal((4000, 50)) * sig
    w = np.minimum(1.0, HUBER_K * s / np.abs(r))
    assert np.sqrt(np.mean(w * r * r)) == pytest.approx(s, rel=0.01)
    assert s < np.sqrt(np.mean(sig**2)) * 0.9 and fitted_level_m(sig, "l2") == pytest.approx(
        np.sqrt(np.mean(sig**2))
    )


def test_per_row_huber_covariance_is_that_of_the_huber_estimate():
    """The Huber M-estimate at the fitted level (IRLS on a linear model, 1,500 draws): its
    empirical spread is per_row's with loss huber, closer than the least-squares one's."""
    pool = _pool(m=100, anchors=2)
    idx = np.arange(100)
    sig = pool.sigma_row_m[idx]
    s = fitted_level_m(sig, "huber")
    j = (pool.jacobian[idx] * pool.sigma_m).reshape(-1, len(pool.prior))  # (3m, P), m/unit
    sig3 = np.repeat(sig, 3)
    rng = np.random.default_rng(3)
    y = rng.standard_normal((1500, len(sig3))) * sig3  # the truth at 0, the prior at 0 too
    z = np.zeros((1500, len(pool.prior)))
    for _ in range(40):  # IRLS: w = min(1, k s / |r|)
        r = y - z @ j.T
        w = np.minimum(1.0, HUBER_K * s / np.maximum(np.abs(r), 1e-30))
        jw = w[:, :, None] * j[None]  # (draws, 3m, P)
        a = np.swapaxes(jw, 1, 2) @ j / s**2 + np.eye(len(pool.prior))
        z = np.linalg.solve(a, (np.swapaxes(jw, 1, 2) @ y[..., None]) / s**2)[..., 0]
    emp = np.sqrt(np.var(z, axis=0)) * 0.01  # scale 0.01 m
    huber = np.sqrt(np.diag(covariance(pool, idx, noise="per_row", loss="huber")))
    l2 = np.sqrt(np.diag(covariance(pool, idx, noise="per_row")))
    # the prior's own part (A^-1 P A^-1: the truth drawn from the prior) is not in these draws
    a0 = np.linalg.inv(information(pool, idx))
    prior_sd = np.sqrt(np.diag(a0 @ a0)) * 0.01
    got = np.sqrt(emp**2 + prior_sd**2)
    assert np.allclose(got, huber, rtol=0.06)
    assert np.max(np.abs(huber / got - 1)) < np.max(np.abs(l2 / got - 1))


def test_per_row_equals_rms_where_every_row_has_the_pool_noise():
    pool = dataclasses.replace(_pool(m=60, anchors=2), sigma_row_m=None)
    idx = np.arange(0, 60, 2)
    assert np.allclose(covariance(pool, idx, noise="per_row"), covariance(pool, idx), rtol=1e-9)
    inv = np.linalg.inv(information(pool, idx)) * 1e-4
    assert np.allclose(covariance(pool, idx), inv, rtol=1e-12)
    with pytest.raises(ValueError, match="unknown noise model 'tracker'"):
        covariance(pool, idx, noise="tracker")
    with pytest.raises(ValueError, match="unknown loss 'cauchy'"):
        covariance(pool, idx, noise="per_row", loss="cauchy")


def test_worst_anchor_lowers_the_largest_anchor_spread():
    """The worst-anchor pick leaves the largest anchor's 3-D spread below a-anchors' (which
    lowers their sum) and below uniform rows'."""
    for seed in (0, 1, 2):
        pool = _pool(seed=seed)
        worst, logdet = greedy_pick(pool, 20, criterion="worst-anchor")
        assert len(set(worst.tolist())) == 20 and np.all(np.diff(logdet) >= 0)
        summed, _ = greedy_pick(pool, 20, criterion="a-anchors")
        w = standard_errors(pool, worst)["anchor_m"]
        s = standard_errors(pool, summed)["anchor_m"]
        u = standard_errors(pool, np.arange(20))["anchor_m"]
        assert w["point_max_mm"] <= s["point_max_mm"] * 1.001
        assert w["point_max_mm"] < u["point_max_mm"]


def test_expected_block_and_its_rendering(capsys):
    """plan's ``expected`` block (per-row noise, Huber) and the table and odds lines it prints."""
    from cablecal.cli.plan import _render
    from cablecal.identify.plan import _expected

    pool = _pool(anchors=2)
    chosen, _ = greedy_pick(pool, 30, criterion="worst-anchor")
    exp = {"plan": _expected(pool, chosen), "uniform": _expected(pool, np.arange(30))}
    a = exp["plan"]["anchor_m"]
    assert a["largest_p50_mm"] <= a["largest_p90_mm"] and 0.0 <= a["within_0.5mm"] <= 1.0
    assert exp["plan"]["anchor_m"]["max_mm"] < exp["uniform"]["anchor_m"]["max_mm"]
    pred = {"plan": standard_errors(pool, chosen), "uniform": standard_errors(pool, np.arange(30))}
    r = {"predicted": pred, "expected": exp, "samples": 30, "criterion": "worst-anchor",
         "reachable": 300, "pool": 300, "out": "p.csv", "sidecar": "p.json"}  # fmt: skip
    _render(r)
    text = capsys.readouterr().out
    assert "plan expected" in text and "all within 0.5 mm" in text and "wrote 30 poses" in text


def test_plan_refuses_an_unknown_fix_group(runner, tmp_path):
    from cablecal.cli import app

    out = tmp_path / "poses.csv"
    args = ["plan", "--config", "cogiro", "--fix", "anchors_typo", "--out", str(out)]
    r = runner.invoke(app, args)
    lines = [ln for ln in r.output.strip().splitlines() if ln.strip()]
    assert r.exit_code != 0 and len(lines) == 1 and "anchors_typo" in lines[0], r.output
    assert not out.exists() and list(tmp_path.iterdir()) == []
