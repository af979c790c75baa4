"""The physics prior earns its place (``cablecal.learn.gate``): the paired CV gain and its
standard error, and which candidate the gate keeps."""

from __future__ import annotations

import math

import numpy as np
import pytest

from cablecal.learn.gate import GATE_SE, PriorGate, gate_prior, paired_gain
from cablecal.learn.strategies import Candidate

PLAIN, ON_PRIOR, ALONE = (
    Candidate("scratch", False),
    Candidate("scratch", True),
    Candidate(None, True),
)


@pytest.mark.fast
def test_paired_gain_is_the_mean_difference_and_its_standard_error():
    rng = np.random.default_rng(0)
    plain, prior = rng.uniform(4, 8, 10), rng.uniform(4, 8, 10)
    gain, se = paired_gain(plain, prior, np.full(10, 0.1))
    d = plain - prior
    assert gain == pytest.approx(d.mean())
    assert se == pytest.approx(d.std(ddof=1) / math.sqrt(10))
    # folds of weight 0 do not count; a single fold has no standard error
    w = np.array([0.5, 0.5, 0.0])
    g2, se2 = paired_gain([3.0, 5.0, 99.0], [2.0, 2.0, 0.0], w)
    assert g2 == pytest.approx(2.0) and se2 == pytest.approx(1.0)
    assert all(map(math.isnan, paired_gain([3.0, 1.0], [1.0, 0.0], np.array([1.0, 0.0]))))


@pytest.mark.fast
def test_a_gain_within_the_noise_keeps_the_plain_network():
    """The measured case, in numbers of its kind: physics 0.23 mm ahead, folds scattered."""
    w = np.full(10, 0.1)
    plain = np.array([4.0, 9.0, 5.5, 7.0, 3.0, 8.5, 6.0, 5.0, 7.5, 6.2])
    alone = plain - np.array([2.0, -1.5, 1.0, -2.0, 1.5, 0.5, -1.0, 2.0, -0.2, 0.0])
    scores = {PLAIN: float(w @ plain), ALONE: float(w @ alone), ON_PRIOR: 99.0}
    folds = {PLAIN: plain, ALONE: alone, ON_PRIOR: np.full(10, 99.0)}
    chosen, gate = gate_prior(ALONE, scores, folds, w)
    assert chosen == PLAIN and isinstance(gate, PriorGate) and not gate.kept_prior
    assert gate.gain_mm == pytest.approx(0.23) and gate.gain_mm < GATE_SE * gate.se_mm
    assert gate.prior == "physics" and gate.plain == "scratch"
    assert "scratch is kept" in gate.note()


@pytest.mark.fast
def test_a_consistent_gain_keeps_the_prior_and_a_plain_choice_is_not_gated():
    w = np.full(5, 0.2)
    plain = np.array([6.0, 5.0, 7.0, 6.5, 5.5])
    on_prior = plain - 0.8 + np.array([0.1, -0.1, 0.05, 0.0, -0.05])  # ahead on every fold
    scores = {PLAIN: float(w @ plain), ON_PRIOR: float(w @ on_prior)}
    folds = {PLAIN: plain, ON_PRIOR: on_prior}
    chosen, gate = gate_prior(ON_PRIOR, scores, folds, w)
    assert chosen == ON_PRIOR and gate.kept_prior and gate.note() is None
    assert gate.prior == "physics+scratch"
    assert gate_prior(PLAIN, scores, folds, w) == (PLAIN, None)
    # no plain candidate with per-fold scores: nothing to compare
    assert gate_prior(ON_PRIOR, {ON_PRIOR: 1.0}, {ON_PRIOR: on_prior}, w) == (ON_PRIOR, None)


@pytest.mark.fast
def test_the_next_candidate_on_the_prior_may_clear_the_gate():
    """The physics alone leads within the noise (scored by its identification's own CV), the
    network on its residual leads on every fold: the residual network is kept; the gain is
    the difference of the scores the choice read."""
    w = np.full(5, 0.2)
    plain = np.array([6.0, 5.0, 7.0, 6.5, 5.5])
    alone = plain - np.array([3.0, -2.0, 2.5, -1.5, 0.5])  # 0.5 ahead on average, scattered
    on_prior = plain - 0.4 + np.array([0.05, -0.05, 0.0, 0.02, -0.02])
    scores = {PLAIN: float(w @ plain), ALONE: float(w @ alone) - 0.1, ON_PRIOR: float(w @ on_prior)}
    folds = {PLAIN: plain, ALONE: alone, ON_PRIOR: on_prior}
    chosen, gate = gate_prior(ALONE, scores, folds, w)
    assert chosen == ON_PRIOR and gate.kept_prior and gate.prior == "physics+scratch"
    assert gate.gain_mm == pytest.approx(scores[PLAIN] - scores[ON_PRIOR])
    # neither clears it: the plain candidate, and the report names the best on the prior
    folds[ON_PRIOR] = plain - np.array([1.0, -0.5, 0.9, -0.6, 0.2])
    scores[ON_PRIOR] = float(w @ folds[ON_PRIOR])
    chosen, gate = gate_prior(ALONE, scores, folds, w)
    assert chosen == PLAIN and not gate.kept_prior and gate.prior == "physics"
    assert gate.gain_mm == pytest.approx(scores[PLAIN] - scores[ALONE])


@pytest.mark.fast
def test_the_report_says_what_the_gate_kept():
    from cablecal.report.page import _provenance

    gate = PriorGate("physics", "scratch", 0.23, 0.728, False).to_dict()
    cv = {"method": "10-fold", "chosen": "scratch", "best_mm": 6.166, "prior_gate": gate}
    cv["scores_mm"] = {"scratch[l2=0.1]": 6.166, "physics": 5.936}
    model = {"label": "m", "cv": cv}
    doc = {"created_at": "t", "cablecal_version": "v", "robot_config_hashes": []}
    page = _provenance({**doc, "models": [model], "robots": [], "datasets": []})
    assert "physics scored 0.230 mm better than scratch (standard error 0.728 mm)" in page
    assert "so scratch was kept" in page
