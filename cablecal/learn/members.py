"""The final fit: a strategy with its chosen hyperparameters, fitted on all rows as an ensemble.

Members from scratch differ by their seeded initial weights; warm-started members start from
the source's members in turn (``i % source members``), and members beyond the source's count get
seeded bootstrap row weights (:func:`cablecal.learn.schedule.member_row_weights`).
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import numpy as np

from cablecal.errors import NumericalError
from cablecal.learn.problem import Problem
from cablecal.learn.schedule import member_row_weights
from cablecal.learn.setup import Setup
from cablecal.learn.source import source_member
from cablecal.learn.strategies import Candidate, Strategy
from cablecal.learn.trainloop import run_loop
from cablecal.models.ensemble import Network
from cablecal.models.mlp import member, n_post, stack_states, state_of
from cablecal.progress import ProgressFn

__all__ = ["FittedModel", "fit_members"]


@dataclasses.dataclass(frozen=True)
class FittedModel:
    """One strategy fitted on all training rows: the network and how it was trained.

    Attributes:
      candidate: what was fitted (a strategy, on the physics prior or not).
      hyper: the hyperparameters used ({"l2", "steps"}, {"ridge"}, ...).
      network: the fitted error model (what a model directory stores).
      history: the final training loop's {"step", "loss"} ({} for closed-form strategies).
    """

    candidate: Candidate
    hyper: dict[str, Any]
    network: Network
    history: dict[str, Any]

    @property
    def strategy(self) -> str:
        """The candidate's label ("scratch", "physics+head", "physics", ...)."""
        return self.candidate.label

    def error_m(self, x_m: np.ndarray) -> np.ndarray:
        """(N, C) inputs (positions m, [payload kg]) -> (N, 3) ensemble-mean error (m)."""
        return self.network.error_m(x_m)


def _closed_members(st: Strategy, hyper: dict[str, Any], s: Setup, w: np.ndarray):
    yn = s.warm[1].transform(s.e_m)
    rows = np.arange(len(s.x_m))
    value = float(hyper.get(st.hyper, 0.0)) if st.hyper else 0.0
    params, posts = [], []
    for i in range(s.ensemble):
        coef = st.solve(s.source_view(i, rows), yn, value, w[i])
        p, post = st.install(source_member(s.src, i), s.src.post[i % s.src.ensemble], coef)
        params.append(p)
        posts.append(post)
    return stack_states(params), np.stack(posts), {}


def _loop_members(st: Strategy, hyper: dict[str, Any], s: Setup, w, progress):
    kk, o = s.ensemble, s.options
    if st.from_source:
        params0 = stack_states([source_member(s.src, i) for i in range(kk)])
        anchor = params0
    else:
        params0 = stack_states([state_of(s.config, o.seed + i) for i in range(kk)])
        anchor = jax.tree.map(np.zeros_like, params0)
    post = np.zeros((kk, n_post(s.config.n_in), 3))
    steps = int(hyper["steps"])
    if steps <= 0:
        return params0, post, {}
    xn, yn = s.standardised(st)
    params, h = run_loop(
        s.graphdef,
        Problem(
            params0,
            anchor,
            jax.tree.map(lambda a: np.float32(1.0), member(params0, 0)),
            xn,
            yn,
            w,
            np.full(kk, float(hyper["l2"])),
        ),
        s.spec(steps),
        seed=o.seed,
        progress=progress,
        phase="fit",
    )
    if not np.all(np.isfinite(h["loss"])):
        raise NumericalError(
            "fit diverged (NaN/inf loss); nothing was written. Try the default "
            "optimizer (lbfgs), a smaller learning rate or check the data for outliers"
        )
    return params, post, {"step": h["step"].tolist(), "loss": h["loss"].tolist()}


def fit_members(
    st: Strategy, hyper: dict[str, Any], s: Setup, progress: ProgressFn | None
) -> FittedModel:
    """Fit strategy ``st`` with ``hyper`` on all rows of ``s`` as a ``s.ensemble``-member model.

    Raises:
      NumericalError: the training diverged.
    """
    n = len(s.x_m)
    if st.warm:
        w = member_row_weights(n, s.ensemble, s.options.seed, s.distinct)
    else:
        w = np.ones((s.ensemble, n))
    if st.closed_form:
        params, post, hist = _closed_members(st, hyper, s, w)
    else:
        params, post, hist = _loop_members(st, hyper, s, w, progress)
    if not all(np.all(np.isfinite(np.asarray(a))) for a in jax.tree.leaves(params)):
        raise NumericalError("fit diverged (NaN/inf weights); nothing was written")
    sx, se = s.scalers(st)
    network = Network(s.config, s.graphdef, params, post, sx, se)
    return FittedModel(Candidate(st.name), dict(hyper), network, hist)
