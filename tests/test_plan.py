"""The fit plan: the batched CV run agrees with scoring each candidate on its own; the
strategy table drives the candidates; the closed-form head is the loop's minimiser."""

from __future__ import annotations

import numpy as np
import pytest

from cablecal.learn.cvplan import Setup, cv_loops
from cablecal.learn.fit import fit_model
from cablecal.learn.options import FitOptions
from cablecal.learn.strategies import AUTO_ORDER, STRATEGY_TABLE, candidates
from cablecal.models.modeldir import load_compensator

from .test_train import SMALL, make


@pytest.fixture(scope="module")
def source(tmp_path_factory):
    d = tmp_path_factory.mktemp("plan") / "src"
    fit_model(make(120, 1.0, 0), out_dir=d, epochs=150, l2=1e-2, ensemble=2, **SMALL)
    return load_compensator(d)


def test_batched_cv_picks_what_each_candidate_alone_picks(source):
    """All iterative candidates in one run_loop call choose the same L2 and the same strategy
    as one call per candidate (the sequential path), on a fixed small dataset."""
    ds = make(24, 2.0, 4)
    x, e = ds.measured_m, ds.error_m
    s = Setup.make(x, e, source, FitOptions(seed=1, hidden=SMALL["hidden"]))
    loops = [STRATEGY_TABLE["full"], STRATEGY_TABLE["scratch"]]
    together, scores_t, *_ = cv_loops(loops, s, None)
    alone, scores_a = {}, {}
    for st in loops:
        b, sc, *_ = cv_loops([st], s, None)
        alone.update(b)
        scores_a.update(sc)
    assert {k: v[1]["l2"] for k, v in together.items()} == {k: v[1]["l2"] for k, v in alone.items()}
    assert min(together, key=lambda k: together[k][0]) == min(alone, key=lambda k: alone[k][0])
    for key in scores_a:
        assert scores_t[key] == pytest.approx(scores_a[key], rel=0.02)


@pytest.mark.fast
def test_candidates_come_from_the_table():
    assert [c.name for c in candidates("auto", True)] == list(AUTO_ORDER)
    assert [c.name for c in candidates("affine", True)] == ["affine"]
    assert [c.name for c in candidates("auto", False)] == ["scratch"]
    for name, st in STRATEGY_TABLE.items():
        assert st.name == name
        assert st.closed_form == (st.solve is not None) == (st.install is not None)
        # the value used without CV (too few rows) is one the CV could have picked; a strategy
        # without a hyperparameter has that one value as its whole grid
        assert st.default is not None and st.default in st.grid, name
        assert st.hyper or st.grid == (st.default,), name


@pytest.mark.fast
def test_closed_form_head_is_the_minimiser_of_the_head_objective():
    """fit_head solves the last-layer-only training objective exactly (gradient zero)."""
    from cablecal.learn.closedform import fit_head

    rng = np.random.default_rng(0)
    h, y = rng.normal(size=(30, 6)), rng.normal(size=(30, 3))
    b0, w, lam = rng.normal(size=(7, 3)), rng.integers(0, 3, 30).astype(float), 0.3
    phi = np.concatenate([h, np.ones((30, 1))], 1)  # the head features [h, 1]
    b = fit_head(phi, y, b0, lam, w)
    grad = 2 * phi.T @ (w[:, None] * (phi @ b - y)) / (3 * w.sum()) + 2 * lam * (b - b0) / w.sum()
    assert np.abs(grad).max() < 1e-10


def test_large_files_train_on_a_bounded_subset(tmp_path):
    """Without --samples a fit of more than FIT_MAX_ROWS rows trains on a seeded subset."""
    from cablecal.data.dataset import Dataset
    from cablecal.learn import fit as fit_mod

    rng = np.random.default_rng(0)
    x = rng.uniform(-1, 1, (40, 3))
    data = Dataset(x + 0.001 * x**2, x)
    old = fit_mod.FIT_MAX_ROWS
    fit_mod.FIT_MAX_ROWS = 30
    try:
        rep = fit_mod.fit_model(data, out_dir=tmp_path / "m", epochs=5, ensemble=1)
    finally:
        fit_mod.FIT_MAX_ROWS = old
    assert rep["rows_train"] == 30 and rep["rows"] == 40
    assert any("subset of 30" in w for w in rep["warnings"])


def test_validation_errors_score_held_out_rows_only(source):
    """``e_val_m`` (a physics prior's held-out residuals) replaces the targets of each fold's
    held-out rows only: the folds train on ``e_m`` as before, and every score moves."""
    import dataclasses

    from cablecal.learn.cvplan import cv_closed

    ds = make(24, 2.0, 4)
    x, e = ds.measured_m, ds.error_m
    s = Setup.make(x, e, source, FitOptions(seed=1, hidden=SMALL["hidden"]))
    worse = dataclasses.replace(s, e_val_m=e + 0.005)  # 5 mm the training rows never show
    st = STRATEGY_TABLE["scratch"]
    y, yv = s.fold_targets(st), worse.fold_targets(st)
    train = ~s.folds
    np.testing.assert_array_equal(yv[train], y[train])
    assert np.all(yv[s.folds] != y[s.folds])
    same = dataclasses.replace(s, e_val_m=e.copy())
    _, base, *_ = cv_loops([st], s, None)
    _, moved, *_ = cv_loops([st], worse, None)
    _, equal, *_ = cv_loops([st], same, None)
    assert equal == base
    assert all(moved[k] > base[k] + 2.0 for k in base)  # mm: shifted by 5 mm per axis
    head = STRATEGY_TABLE["head"]
    assert cv_closed(head, worse)[0][0] > cv_closed(head, s)[0][0] + 2.0
