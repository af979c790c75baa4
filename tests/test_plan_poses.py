"""``cablecal plan``: greedy D-optimal poses for ``identify`` (the greedy step checked against
direct determinants and a one-parameter oracle; the CLI end to end; refusals)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from cablecal.cli import app
from cablecal.data.dataset import Dataset, make_meta, read_dataset, write_dataset
from cablecal.identify.plan import greedy_d_optimal


def _logdet(jac, m0, sel, sigma):
    js = jac[sel] / sigma
    return np.linalg.slogdet(m0 + np.einsum("cif,cig->fg", js, js))[1]


def test_greedy_steps_are_the_best_single_additions():
    """Every greedy step adds the candidate that raises log det M most (computed directly,
    without the Woodbury update), and the plan beats random sets of its size."""
    rng = np.random.default_rng(0)
    jac = rng.normal(size=(60, 3, 7)) * rng.uniform(0.1, 2.0, size=(60, 1, 1))
    m0 = np.eye(7)
    sel = greedy_d_optimal(jac, m0, 6, 0.5)
    assert len(set(sel.tolist())) == 6
    for k in range(6):
        best = max(
            (c for c in range(60) if c not in sel[:k]),
            key=lambda c: _logdet(jac, m0, [*sel[:k], c], 0.5),
        )
        assert sel[k] == best
    rand = [_logdet(jac, m0, rng.choice(60, 6, replace=False), 0.5) for _ in range(50)]
    assert _logdet(jac, m0, sel, 0.5) > max(rand)


def test_one_parameter_picks_the_largest_sensitivities():
    """With one unknown, log det M is 1 + sum |J_c|^2 / sigma^2: the plan is the rows of
    largest |J_c|."""
    rng = np.random.default_rng(1)
    jac = rng.normal(size=(40, 3, 1))
    sel = greedy_d_optimal(jac, np.eye(1), 5, 1.0)
    norm = np.linalg.norm(jac[:, :, 0], axis=1)
    assert set(sel.tolist()) == set(np.argsort(norm)[-5:].tolist())


def test_plan_cli_sobol_and_candidates(runner, tmp_path, robot):
    out = tmp_path / "poses.csv"
    res = runner.invoke(
        app,
        [
            "plan",
            "--config",
            "default",
            "--payload",
            "33",
            "--samples",
            "12",
            "--pool",
            "256",
            "--out",
            str(out),
            "--json",
        ],
    )
    assert res.exit_code == 0, res.output
    rep = json.loads(res.stdout)
    assert rep["logdet"] > rep["logdet_random"]
    assert len(rep["poses"]) == 12 and rep["candidates"] == 256
    assert rep["se"]["winch_scale"] < rep["se_random"]["winch_scale"]
    lines = out.read_text().splitlines()
    assert lines[0] == "target_x,target_y,target_z,payload_kg" and len(lines) == 13
    assert json.loads((tmp_path / "poses.json").read_text())["kind"] == "plan"
    # choose among a measured dataset: the chosen rows come back as a dataset
    rng = np.random.default_rng(2)
    lo, hi = np.asarray(robot.workspace_lo_m), np.asarray(robot.workspace_hi_m)
    t = lo + rng.random((80, 3)) * (hi - lo)
    cand = tmp_path / "measured.csv"
    write_dataset(cand, Dataset(t, t + 1e-3, np.full(80, 17.0)), make_meta())
    sub = tmp_path / "sub.csv"
    res = runner.invoke(
        app,
        ["plan", "--candidates", str(cand), "--samples", "10", "--out", str(sub), "--json"],
    )
    assert res.exit_code == 0, res.output
    rep = json.loads(res.stdout)
    ds = read_dataset(sub)
    assert len(ds) == 10
    np.testing.assert_allclose(ds.target_m, t[[p["row"] for p in rep["poses"]]], atol=1e-9)
    np.testing.assert_allclose(ds.payload_kg, 17.0)


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["--samples", "5"], "payload"),
        (["--payload", "33", "--samples", "50", "--pool", "20"], "fewer than the 50"),
        (["--payload", "33", "--samples", "5", "--sigma-mm", "0"], "sigma"),
    ],
)
def test_plan_refusals(runner, tmp_path, args, needle):
    out = tmp_path / "p.csv"
    res = runner.invoke(app, ["plan", *args, "--out", str(out)])
    assert res.exit_code != 0
    lines = [ln for ln in res.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("error:") and needle in lines[0], res.stderr
    assert not out.exists()
