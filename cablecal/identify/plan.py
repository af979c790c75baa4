"""``cablecal plan``: the poses to measure so that ``identify`` is best conditioned.

Greedy Bayesian D-optimal selection on the identification's own Jacobian. With ``J_c`` the
(3, P) Jacobian of candidate pose ``c``'s residual with respect to the free scaled unknowns
(:mod:`cablecal.identify.params`: unit-variance priors) at the nominal config, the information
of a set S of poses is

    M(S) = P0 + sum_{c in S} J_c^T J_c / sigma^2

(``P0``: 1 for each free unknown with a prior, a tiny floor for flat ones such as the tracker
frame; ``sigma``: the expected residual level per axis, m). Each step adds the candidate with
the largest gain ``log det(I + J_c M^{-1} J_c^T / sigma^2)`` (the exact change of
``log det M``), and ``M^{-1}`` follows by the Woodbury identity. The reported standard errors
are ``sqrt(diag M^{-1})`` in physical units, beside those of random sets of the same size drawn
from the same candidates.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from cablecal.atomic import atomic_write_json, atomic_write_text
from cablecal.data.dataset import (
    TARGET_COLUMNS,
    Dataset,
    make_meta,
    read_dataset,
    sidecar_path,
    write_dataset,
)
from cablecal.errors import InputError
from cablecal.identify.model import Nominal
from cablecal.identify.params import make_layout, parse_fix, parse_priors
from cablecal.identify.workflow import load_nominal, residual_jacobian
from cablecal.sim.robot import command_lengths
from cablecal.sim.sampling import sample_targets

__all__ = [
    "PRIOR_FLOOR",
    "PlanResult",
    "greedy_d_optimal",
    "plan_poses",
    "pose_jacobians",
    "run_plan",
    "write_plan",
]

PRIOR_FLOOR = 1e-6
"""Information of a flat-prior unknown before any pose (keeps ``M`` invertible)."""
RANDOM_DRAWS = 20
ProgressFn = Callable[[int, int, dict[str, Any]], None]


@dataclasses.dataclass(frozen=True)
class PlanResult:
    """What :func:`plan_poses` chose.

    Attributes:
      index: (N,) chosen candidate rows, in the order chosen.
      target_m: (N, 3) their targets (robot frame, m).  payload_kg: (N,) their payloads.
      logdet: ``log det M`` of the plan; logdet_random: mean over random sets of N candidates.
      se: parameter group -> largest posterior standard error in the group (physical units),
        for the plan; se_random: the same, mean over the random sets.
      candidates: number of candidate poses.  free: number of free unknowns.
    """

    index: np.ndarray
    target_m: np.ndarray
    payload_kg: np.ndarray
    logdet: float
    logdet_random: float
    se: dict[str, float]
    se_random: dict[str, float]
    candidates: int
    free: int


def pose_jacobians(robot, layout, target_m, payload_kg) -> np.ndarray:
    """(C, 3, F) Jacobians of each pose's residual w.r.t. the free scaled unknowns at the
    nominal config (robot frame; the measured point taken at the target)."""
    idx = np.flatnonzero(layout.free)
    t = np.asarray(target_m, np.float64)
    with jax.enable_x64(True):
        lengths = command_lengths(robot, jnp.asarray(t))
        rows = (jnp.asarray(t), jnp.asarray(t), lengths, jnp.asarray(payload_kg, jnp.float64))
        frame0 = (jnp.eye(3), jnp.zeros(3))
        j = residual_jacobian(
            jnp.zeros(len(idx)),
            jnp.zeros(len(layout.names)),
            jnp.asarray(idx),
            jnp.asarray(layout.scale[idx]),
            robot.n_cables,
            Nominal.of(robot),
            rows,
            frame0,
        )
    return np.asarray(j, np.float64).reshape(len(t), 3, len(idx))


def _prior_information(layout) -> np.ndarray:
    idx = np.flatnonzero(layout.free)
    return np.diag(np.where(np.isfinite(layout.prior[idx]), 1.0, PRIOR_FLOOR))


def greedy_d_optimal(jac: np.ndarray, m0: np.ndarray, samples: int, sigma: float) -> np.ndarray:
    """Indices of ``samples`` rows of ``jac`` (C, 3, F) chosen greedily for ``log det M``.

    Args:
      jac: per-candidate Jacobians (scaled unknowns).  m0: (F, F) prior information.
      samples: poses to choose (<= C).  sigma: residual level per axis (same units as ``jac``).

    Returns:
      (samples,) distinct candidate indices in the order chosen.
    """
    js = jac / sigma
    minv = np.linalg.inv(m0)
    taken = np.zeros(len(js), bool)
    out = []
    eye = np.eye(3)
    for _ in range(samples):
        a = np.einsum("cif,fg,cjg->cij", js, minv, js)  # (C, 3, 3)
        gain = np.linalg.slogdet(eye + a)[1]
        gain[taken] = -np.inf
        c = int(np.argmax(gain))
        taken[c] = True
        out.append(c)
        jc = js[c]  # Woodbury: (M + Jc^T Jc)^-1
        k = minv @ jc.T
        minv = minv - k @ np.linalg.solve(eye + jc @ k, k.T)
    return np.asarray(out)


def _information(jac, m0, sel, sigma) -> np.ndarray:
    js = jac[sel] / sigma
    return m0 + np.einsum("cif,cig->fg", js, js)


def _group_se(layout, m: np.ndarray) -> dict[str, float]:
    idx = np.flatnonzero(layout.free)
    se = np.sqrt(np.clip(np.diag(np.linalg.inv(m)), 0, None)) * layout.scale[idx]
    groups = np.asarray(layout.groups)[idx]
    return {g: float(se[groups == g].max()) for g in dict.fromkeys(groups)}


def _candidates(robot, candidates, pool, payload_kg, seed):
    if candidates is None:
        lo, hi = np.asarray(robot.workspace_lo_m), np.asarray(robot.workspace_hi_m)
        t = sample_targets(lo, hi, pool, "sobol", seed=seed)
        if payload_kg is None:
            raise InputError("payload: give the payload (kg) of the planned poses")
        return t, np.full(len(t), float(payload_kg)), None
    ds = read_dataset(candidates)
    if ds.payload_kg is not None:
        p = np.asarray(ds.payload_kg, np.float64)
    elif payload_kg is not None or ds.meta.get("payload_kg") is not None:
        p = np.full(len(ds), float(payload_kg if payload_kg is not None else ds.meta["payload_kg"]))
    else:
        raise InputError(f"{ds.source}: no payload: give --payload (kg)")
    lo = np.asarray(robot.workspace_lo_m) - 1e-3
    hi = np.asarray(robot.workspace_hi_m) + 1e-3
    inside = np.all((ds.target_m >= lo) & (ds.target_m <= hi), axis=1)
    if not inside.all():
        raise InputError(
            f"{ds.source}: {int((~inside).sum())} targets leave the robot's workspace "
            f"{robot.workspace_lo_m.tolist()}..{robot.workspace_hi_m.tolist()}"
        )
    return np.asarray(ds.target_m, np.float64), p, ds


def plan_poses(
    config: str | Path,
    *,
    samples: int,
    payload_kg: float | None = None,
    candidates: str | Path | None = None,
    pool: int = 4096,
    fix: tuple[str, ...] | list[str] = (),
    priors: Any = None,
    frame: str = "fit",
    sigma_mm: float = 1.0,
    seed: int = 0,
) -> tuple[PlanResult, Dataset | None]:
    """Choose ``samples`` poses for identifying ``config``'s parameters (module docstring).

    Args:
      config: nominal (or identified) robot config.  samples: poses to choose.
      payload_kg: payload of the poses (required without ``candidates`` or a payload in it).
      candidates: a dataset whose targets are the candidates (e.g. poses already measured,
        or the poses a grid allows); None: ``pool`` Sobol targets in the workspace.
      fix, priors, frame: as ``cablecal identify`` (``frame="fit"``: the tracker frame is
        identified too).  sigma_mm: expected residual level per axis (mm).  seed: Sobol and
        random-set seed.

    Returns:
      ``(plan, candidates dataset or None)``.

    Raises:
      InputError: too few candidates, no payload, targets outside the workspace, bad options.
    """
    if samples < 1:
        raise InputError(f"samples: must be >= 1, got {samples}")
    if sigma_mm <= 0:
        raise InputError(f"sigma: must be > 0 mm, got {sigma_mm}")
    if frame not in ("fit", "none"):
        raise InputError(f"frame: use 'fit' or 'none', got {frame!r}")
    robot = load_nominal(config)
    fixed = parse_fix(fix)
    layout = make_layout(
        robot.n_cables, (*fixed, "frame") if frame == "none" else fixed, parse_priors(priors)
    )
    target, payload, ds = _candidates(robot, candidates, pool, payload_kg, seed)
    if len(target) < samples:
        raise InputError(f"candidates: {len(target)} poses, fewer than the {samples} asked for")
    jac = pose_jacobians(robot, layout, target, payload)
    m0 = _prior_information(layout)
    sigma = sigma_mm * 1e-3
    sel = greedy_d_optimal(jac, m0, samples, sigma)
    rng = np.random.default_rng([seed, 7])
    draws = [rng.choice(len(target), samples, replace=False) for _ in range(RANDOM_DRAWS)]
    m_plan = _information(jac, m0, sel, sigma)
    rand = [_information(jac, m0, d, sigma) for d in draws]
    se_r = [_group_se(layout, m) for m in rand]
    plan = PlanResult(
        index=sel,
        target_m=target[sel],
        payload_kg=payload[sel],
        logdet=float(np.linalg.slogdet(m_plan)[1]),
        logdet_random=float(np.mean([np.linalg.slogdet(m)[1] for m in rand])),
        se=_group_se(layout, m_plan),
        se_random={g: float(np.mean([s[g] for s in se_r])) for g in se_r[0]},
        candidates=len(target),
        free=layout.n_free,
    )
    return plan, ds


def write_plan(path: str | Path, plan: PlanResult, ds: Dataset | None, meta: dict) -> Path:
    """Write the planned poses atomically: the chosen rows of the candidates dataset (a dataset
    ``identify`` reads) when there was one, else a CSV of targets (m) and payloads (kg); the
    plan's report goes to the ``.json`` sidecar."""
    side = make_meta(kind="plan", **meta, rows_chosen=[int(i) for i in plan.index])
    if ds is not None:
        sub = Dataset(
            ds.target_m[plan.index],
            ds.measured_m[plan.index],
            None if ds.payload_kg is None else np.asarray(ds.payload_kg)[plan.index],
            None if ds.cables_m is None else ds.cables_m[plan.index],
            dict(ds.meta),
        )
        return write_dataset(path, sub, {**ds.meta, **side})
    lines = [",".join([*TARGET_COLUMNS, "payload_kg"])]
    for t, p in zip(plan.target_m, plan.payload_kg, strict=True):
        lines.append(",".join(f"{v:.10g}" for v in (*t, p)))
    out = atomic_write_text(path, "\n".join(lines) + "\n")
    atomic_write_json(sidecar_path(path), side)
    return out


def run_plan(config: str | Path, out: str | Path, *, samples: int, **options: Any) -> dict:
    """``cablecal plan``: choose the poses (:func:`plan_poses`, same options) and write them to
    ``out`` (:func:`write_plan`). Returns the report (``--json``): the poses, ``logdet`` beside
    ``logdet_random``, and each group's largest standard error (``se``, ``se_random``)."""
    plan, ds = plan_poses(config, samples=samples, **options)
    report = {
        "config": str(config),
        "samples": samples,
        "candidates": plan.candidates,
        "candidates_file": str(options["candidates"]) if options.get("candidates") else None,
        "free_parameters": plan.free,
        "options": {
            k: (list(v) if isinstance(v, tuple) else v)
            for k, v in options.items()
            if k != "candidates"
        },
        "logdet": plan.logdet,
        "logdet_random": plan.logdet_random,
        "random_draws": RANDOM_DRAWS,
        "se": plan.se,
        "se_random": plan.se_random,
        "poses": [
            {"row": int(i), "target_m": [float(v) for v in t], "payload_kg": float(p)}
            for i, t, p in zip(plan.index, plan.target_m, plan.payload_kg, strict=True)
        ],
    }
    sidecar = {k: v for k, v in report.items() if k != "poses"}
    path = write_plan(out, plan, ds, sidecar)
    return {**report, "out": str(path), "sidecar": str(sidecar_path(path))}
