"""The worst anchor error over tracker-noise draws: planned rows against uniform rows.

For a platform robot (the built-in config is the true robot, as ``plan_bench.py``): each pose
set is simulated with ``--seeds`` (``simulate --seed S``; a targets file's poses are the same
for every seed, so the seed draws the tracker's noise only, the config having no
``[randomize]``; uniform rows are another draw of poses too), identified (``identify --frame
none --folds 0``) and compared with the truth: each anchor's Euclidean error, the largest, and
the errors against the rows' predicted covariance at the nominal robot
(:func:`cablecal.identify.covariance.covariance`, :data:`MODELS`: ``rms``, one noise level for
every row, the information's inverse; ``per_row``, each row's own ``noise_base_m + noise_per_m
* distance`` under identify's one level, least squares; ``per_row_huber``, the same with
identify's Huber clip at its fitted level, the plan's ``expected``): the anchors' Mahalanobis
``e^T C^-1 e`` over their 3 x n coordinates (its mean is 3n where the covariance is right), the
predicted median / 90th percentile of the largest anchor error and share of draws within 0.5
mm, and the rows of the same kind for 90 % odds (:func:`rows_for`).

Pose sets: ``uniform`` (``simulate --samples N --rot-spread-mrad R``) and ``plan:NAME=CSV`` (a
targets file, ``simulate --targets CSV``); ``--fix GROUPS``: identify (and the prediction) with
those groups held, ``--loss l2`` identify's least squares (the same simulated files; the set's
label gets ``+GROUP`` / ``+l2``). Writes
``results_draws.json`` in ``--out``.

    python benchmarks/plan_draws_bench.py --out /tmp/draws --sets uniform plan:a=/tmp/plan.csv \
        --seeds 1 2 3 4 5 6
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from platform_identify_bench import USER_S, run, truth_errors  # noqa: E402

SPREAD_MRAD = {"cogiro": 400.0, "ipanema3": 300.0}
MODELS = {
    "rms": {"noise": "rms"},
    "per_row": {"noise": "per_row", "loss": "l2"},
    "per_row_huber": {"noise": "per_row", "loss": "huber"},
}
"""The predicted covariances compared (:func:`cablecal.identify.covariance.covariance`)."""


def predicted(robot_name: str, csv: Path, payload_kg: float = 17.0, fix: tuple = ()) -> dict:
    """The anchors' predicted covariance (m^2) of the rows of ``csv`` (a dataset or targets
    file) under both noise models, in the order of ``anchor_m`` (anchor by anchor, x y z)."""
    import cablecal.identify.design as design
    from cablecal.data.targets import read_targets
    from cablecal.identify.covariance import covariance
    from cablecal.sim.config import load_robot

    target, rot, _ = read_targets(csv)
    robot = load_robot(robot_name)
    pool = design.pool_of(
        robot, target, rot, payload_kg=payload_kg, frame="none", fix=fix,
        chunk_rows=design.chunk_rows_for(len(target)),
    )  # fmt: skip
    idx = np.flatnonzero(pool.reachable)
    sel = np.flatnonzero(np.asarray(pool.groups) == "anchor_m")
    out = {}
    for model, kw in MODELS.items():
        out[model] = covariance(pool, idx, **kw)[np.ix_(sel, sel)]
    return out


def odds(cov: np.ndarray, draws: int = 4000) -> dict:
    """The largest anchor error's predicted median / 90th percentile (mm) and share within
    0.5 mm, from ``draws`` seeded Gaussian draws of ``cov`` (m^2)."""
    w, v = np.linalg.eigh(0.5 * (cov + cov.T))
    rng = np.random.default_rng(0)
    e = rng.standard_normal((draws, len(w))) * np.sqrt(np.maximum(w, 0.0)) @ v.T
    largest = np.linalg.norm(e.reshape(draws, -1, 3), axis=2).max(axis=1) * 1e3
    return {
        "largest_p50_mm": float(np.median(largest)),
        "largest_p90_mm": float(np.percentile(largest, 90)),
        "within_0.5mm": float(np.mean(largest <= 0.5)),
        "se_max_mm": float(np.sqrt(np.max(np.diag(cov))) * 1e3),
    }


def rows_for(cov: np.ndarray, rows: int, share: float = 0.9) -> int:
    """The rows (of the same kind) at which the largest anchor error is within 0.5 mm with
    odds ``share``: the covariance ``cov`` of ``rows`` rows scaled by ``rows / n``."""
    for n in range(rows, 20 * rows, max(rows // 20, 1)):
        if odds(cov * rows / n, 2000)["within_0.5mm"] >= share:
            return n
    return -1


def one_draw(
    robot: str,
    d: Path,
    label: str,
    source: str,
    seed: int,
    rows: int,
    fix: tuple = (),
    loss: str = "huber",
) -> dict:
    from cablecal.data.targets import read_targets
    from cablecal.sim.config import load_robot

    spread = SPREAD_MRAD.get(robot, 0.0)
    prefix = f"{label.split('+')[0]}_s{seed}"  # a label's "+..." part: the identify options
    train = d / f"{prefix}_17kg.csv"
    if not train.exists():
        if source == "uniform":
            extra = ["--samples", str(rows), "--rot-spread-mrad", f"{spread:g}"]
        else:
            extra = ["--targets", source]
        _, sim_s = run(["simulate", "--config", robot, "--payload", "17", "--seed", str(seed),
                        "--out", str(d), "--prefix", prefix, *extra])  # fmt: skip
    out = d / f"id_{label}_s{seed}.toml"
    held = (["--fix", ",".join(fix)] if fix else []) + ["--loss", loss]
    ident, secs = run(["identify", str(train), "--config", robot, "--frame", "none",
                       "--folds", "0", "--out", str(out), *held])  # fmt: skip
    dev = ident["physics"]["deviations"]
    truth = load_robot(robot).errors.anchor_offset_m
    e = (np.asarray(dev["anchor_m"]) - np.asarray(truth)).ravel()
    res = {"label": label, "seed": seed, "identify_s": secs,
           "identify_user_s": USER_S[f"identify {train}"],
           "sigma_mm": ident.get("sigma_mm"),
           "anchor_err_mm": (np.linalg.norm(e.reshape(-1, 3), axis=1) * 1e3).tolist(),
           "anchor_err_xyz_mm": (e * 1e3).tolist()}  # fmt: skip
    res |= truth_errors(robot, dev, "orientation" not in ident)
    se = [r["se"] for r in ident["parameters"] if r["group"] == "anchor_m"]
    res["se_anchor_max_mm"] = float(max(se) * 1e3)
    pred = predicted(robot, train, fix=fix)
    for model, cov in pred.items():
        res[f"mahalanobis_{model}"] = float(e @ np.linalg.solve(cov, e))
        res[f"odds_{model}"] = odds(cov)
        res[f"z_max_{model}"] = float(np.max(np.abs(e) / np.sqrt(np.diag(cov))))
        res[f"rows_for_90_{model}"] = rows_for(cov, len(read_targets(train)[0]))
    return res


def summary(draws: list[dict]) -> dict:
    worst = np.array([r["anchor_max_mm"] for r in draws])
    out = {
        "draws": len(worst),
        "anchor_max_mm": worst.tolist(),
        "anchor_max_median_mm": float(np.median(worst)),
        "anchor_max_mean_mm": float(worst.mean()),
        "within_0.5mm": float(np.mean(worst <= 0.5)),
        "attachment_max_mm": max(r["attachment_max_mm"] for r in draws),
        "tool_max_mm": max(r["tool_mm"] for r in draws),
    }
    n = len(draws[0]["anchor_err_xyz_mm"])
    for model in MODELS:
        if f"mahalanobis_{model}" not in draws[0]:
            continue
        m = np.array([r[f"mahalanobis_{model}"] for r in draws])
        ratio = float(m.mean() / n)  # 1 where the covariance is right
        out[f"variance_ratio_{model}"] = ratio
        out[f"odds_{model}"] = draws[0][f"odds_{model}"]
        rows = [r.get(f"rows_for_90_{model}", -1) for r in draws]
        out[f"rows_for_90_{model}"] = rows[0]
        out[f"rows_for_90_{model}_calibrated"] = int(round(rows[0] * max(ratio, 1.0)))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", type=Path, default=Path("/tmp/plan_draws"))
    ap.add_argument("--robot", default="cogiro")
    ap.add_argument("--rows", type=int, default=300)
    ap.add_argument("--sets", nargs="+", default=["uniform"])
    ap.add_argument("--seeds", nargs="+", type=int, default=[1, 2, 3, 4, 5, 6])
    ap.add_argument("--fix", default="", help="identify --fix of every set (comma separated)")
    ap.add_argument("--loss", default="huber", help="identify --loss of every set")
    a = ap.parse_args()
    d = a.out / a.robot
    d.mkdir(parents=True, exist_ok=True)
    path = a.out / "results_draws.json"
    res = json.loads(path.read_text()) if path.exists() else {}
    fix = tuple(g for g in a.fix.split(",") if g)
    for spec in a.sets:
        label, source = ("uniform", "uniform") if spec == "uniform" else spec[5:].split("=", 1)
        label += "".join(f"+{g}" for g in fix) + ("" if a.loss == "huber" else f"+{a.loss}")
        entry = res.setdefault(label, {"source": source, "draws": []})
        done = {r["seed"] for r in entry["draws"]}
        for seed in a.seeds:
            if seed in done:
                continue
            entry["draws"].append(one_draw(a.robot, d, label, source, seed, a.rows, fix, a.loss))
            entry["summary"] = summary(entry["draws"])
            path.write_text(json.dumps(res, indent=1))
            print(label, seed, entry["draws"][-1]["anchor_max_mm"], flush=True)
    print(json.dumps({k: v["summary"] for k, v in res.items()}, indent=1))


if __name__ == "__main__":
    main()
