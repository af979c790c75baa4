"""The final fit: a strategy with its chosen hyperparameters, fitted on all rows as an ensemble.

Members from scratch differ by their seeded initial weights; warm-started members start from
the source's members in turn (``i % source members``), and members beyond the source's count get
seeded bootstrap row weights (:func:`cablecal.learn.schedule.member_row_weights`).
"""

from __future__ import annotations

import dataclasses
from typing import TYPE_CHECKING, Any

import jax
import jax.numpy as jnp
import numpy as np

from cablecal.errors import NumericalError
from cablecal.learn.model import (
    ModelConfig,
    Scaler,
    head_features,
    member,
    members_error_m,
    n_post,
    output_layer,
    predict_members,
    stack_states,
    state_of,
)
from cablecal.learn.modeldir import Compensator
from cablecal.learn.schedule import member_row_weights
from cablecal.learn.strategies import SourceView, Strategy
from cablecal.learn.trainloop import run_loop
from cablecal.progress import ProgressFn

if TYPE_CHECKING:
    from cablecal.learn.cvplan import Setup

__all__ = ["FittedModel", "fit_members", "source_member", "source_view"]


@dataclasses.dataclass(frozen=True)
class FittedModel:
    """One strategy fitted on all training rows (what a model directory stores).

    Attributes:
      strategy: its name.  hyper: the hyperparameters used ({"l2", "steps"}, {"ridge"}, ...).
      config, graphdef: the architecture.
      params: (K, ...) stacked network weights.  post: (K, P, 3) post-corrections.
      in_scaler, out_scaler: the standardisation (m).
      history: the final training loop's {"step", "loss"} ({} for closed-form strategies).
    """

    strategy: str
    hyper: dict[str, Any]
    config: ModelConfig
    graphdef: Any
    params: Any
    post: np.ndarray
    in_scaler: Scaler
    out_scaler: Scaler
    history: dict[str, Any]

    def error_m(self, x_m: np.ndarray) -> np.ndarray:
        """(N, C) inputs (positions m, [payload kg]) -> (N, 3) ensemble-mean error (m)."""
        scalers = (self.in_scaler, self.out_scaler)
        return members_error_m(self.graphdef, self.params, self.post, scalers, x_m).mean(axis=0)


_head_features = jax.jit(head_features, static_argnums=0)


def source_member(src: Compensator, i: int) -> Any:
    """Weights of member ``i % K`` of the source model."""
    return member(src.params, i % src.ensemble)


def source_view(s: Setup, i: int, rows: np.ndarray) -> SourceView:
    """What closed-form strategies see of source member ``i`` on ``rows`` (standardised)."""
    xn = s.warm[0].transform(s.x_m[rows])
    p = source_member(s.src, i)
    k = i % s.src.ensemble
    one = jax.tree.map(lambda a: a[None], p)
    post = jnp.asarray(s.src.post[k : k + 1], jnp.float32)
    xj = jnp.asarray(xn, jnp.float32)
    fn = np.asarray(predict_members(s.graphdef, one, post, xj)[0], np.float64)
    h = np.asarray(_head_features(s.graphdef, p, xj), np.float64)
    return SourceView(xn, fn, h, output_layer(p))


def _closed_members(st: Strategy, hyper: dict[str, Any], s: Setup, w: np.ndarray):
    yn = s.warm[1].transform(s.e_m)
    rows = np.arange(len(s.x_m))
    value = float(hyper.get(st.hyper, 0.0)) if st.hyper else 0.0
    params, posts = [], []
    for i in range(s.ensemble):
        coef = st.solve(source_view(s, i, rows), yn, value, w[i])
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
        params0,
        anchor,
        jax.tree.map(lambda a: np.float32(1.0), member(params0, 0)),
        xn,
        yn,
        w,
        np.full(kk, float(hyper["l2"])),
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
    return FittedModel(st.name, dict(hyper), s.config, s.graphdef, params, post, sx, se, hist)
