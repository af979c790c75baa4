"""Measurement-pose planning against uniform rows: plan -> simulate --targets -> identify.

For each robot (the built-in config is the true robot, as ``platform_identify_bench.py``):
``cablecal plan`` of ``--rows`` rows (``--candidates`` x rows candidates from simulate's
sampler, seed 1, 17 kg, the robot's orientation spread), ``simulate --targets`` of the plan
(seed 1: the same world draws and tracker noise as the uniform file), ``identify --frame none``
(``--folds``, default 0: the parameters do not depend on the CV), the largest anchor /
attachment point / tool point errors against the truth (in the identification's gauge) and
their standard errors from the sidecar, and the physics alone on fresh noise-free rows (seed
2, 200 rows, at the platform's own orientation and at the spread). The same for the uniform
rows (``simulate --samples N --seed 1 [--rot-spread-mrad R]``), and the plan's predicted
standard errors (its sidecar), and the largest anchor / attachment point error that the rows'
linearised covariance predicts (:func:`largest_error_odds`: its median, 90th percentile and the
share of draws within 0.5 mm). ``--sim-seed S``: the uniform and planned rows simulated with
another seed (other world draws and tracker noise; the plan itself reused). Every step through
the CLI but that; writes JSON.

    python benchmarks/plan_bench.py --out /tmp/plan_bench
    python benchmarks/plan_bench.py --out /tmp/plan_bench --robots cogiro --criteria a-anchors \
        --candidates 30 --sim-seed 3
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from platform_identify_bench import (  # noqa: E402
    USER_S,
    noise_free,
    run,
    standard_errors,
    truth_errors,
)

SPREAD_MRAD = {"cogiro": 400.0, "ipanema3": 300.0}
"""The orientation spread of each robot's rows (the "Rows commanded at several orientations"
section's): 0 for the others."""


def anchor_errors(robot_name: str, dev: dict) -> dict[str, float]:
    """The largest anchor error (mm) of a point-mass robot's identification."""
    from cablecal.sim.config import load_robot

    robot = load_robot(robot_name)
    err = np.linalg.norm(np.asarray(dev["anchor_m"]) - robot.errors.anchor_offset_m, axis=1)
    return {"anchor_max_mm": float(err.max() * 1e3)}


def simulate(robot: str, d: Path, prefix: str, seed: int, extra: list[str]) -> Path:
    path = d / f"{prefix}_17kg.csv"
    if not path.exists():
        run(["simulate", "--config", robot, "--payload", "17", "--seed", str(seed),
             "--out", str(d), "--prefix", prefix, *extra])  # fmt: skip
    return path


def identify(robot: str, d: Path, train: Path, label: str, tests: dict, folds: int) -> dict:
    out = d / f"id_{label}.toml"
    ident, secs = run(["identify", str(train), "--config", robot, "--frame", "none",
                       "--folds", str(folds), "--out", str(out)])  # fmt: skip
    res: dict = {"identify_s": secs, "identify_user_s": USER_S[f"identify {train}"]}
    dev = ident["physics"]["deviations"]
    if "attachment_m" in dev:
        res |= truth_errors(robot, dev, "orientation" not in ident)
        res |= standard_errors(ident)
    else:
        res |= anchor_errors(robot, dev)
        se = [r["se"] for r in ident["parameters"] if r["group"] == "anchor_m"]
        res["se_anchor_max_mm"] = float(max(se) * 1e3)
    res["fit_physics_mm"] = ident["metrics"]["fit"]["physics"]["mae_mm"]
    for name, path in tests.items():
        ev, _ = run(["evaluate", str(out), str(path)])
        res[f"{name}_physics_mm"] = ev["physics"]["mae_mm"]
    return res


def one_robot(
    robot: str, out: Path, rows: int, candidates: int, criteria, folds: int, sim_seed: int = 1
) -> dict:
    d = out / robot
    tag = "" if sim_seed == 1 else f"_s{sim_seed}"
    d.mkdir(parents=True, exist_ok=True)
    spread = SPREAD_MRAD.get(robot, 0.0)
    posed = ["--rot-spread-mrad", f"{spread:g}"] if spread else []
    exact_cfg = str(noise_free(robot, d))
    tests = {"exact": simulate(exact_cfg, d, "exact", 2, ["--samples", "200"])}
    if spread:
        tests["exact_spread"] = simulate(exact_cfg, d, "exact_spread", 2, ["--samples", "200",
                                                                             *posed])  # fmt: skip
    res: dict = {"robot": robot, "rows": rows, "rot_spread_mrad": spread, "sim_seed": sim_seed}
    uni = simulate(robot, d, f"uniform{tag}", sim_seed, ["--samples", str(rows), *posed])
    res["uniform"] = identify(robot, d, uni, f"uniform{tag}", tests, folds)
    res["uniform"]["odds"] = largest_error_odds(robot, uni)
    for crit in criteria:
        plan = d / f"plan_{crit}.csv"
        entry: dict = {}
        if plan.exists():  # planned before (another --sim-seed): its sidecar
            p = json.loads(plan.with_suffix(".json").read_text())
        else:
            p, secs = run(["plan", "--config", robot, "--samples", str(rows), "--candidates",
                           str(candidates), "--payload", "17", "--seed", "1", "--frame", "none",
                           "--criterion", crit, "--out", str(plan), *posed])  # fmt: skip
            entry = {"plan_s": secs, "plan_user_s": USER_S["plan --config"]}
        entry["predicted"] = p["predicted"]
        train = simulate(robot, d, f"plan_{crit}{tag}", sim_seed, ["--targets", str(plan)])
        entry |= identify(robot, d, train, f"plan_{crit}{tag}", tests, folds)
        entry["odds"] = largest_error_odds(robot, plan)
        res[f"plan_{crit}"] = entry
        (out / f"results_{robot}{tag}.json").write_text(json.dumps(res, indent=1))
    return res


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", type=Path, default=Path("/tmp/plan_bench"))
    ap.add_argument("--robots", nargs="+", default=["cogiro", "ipanema3", "default"])
    ap.add_argument("--rows", type=int, default=300, help="rows of the platform robots")
    ap.add_argument("--point-mass-rows", type=int, default=30, help="rows of the others")
    ap.add_argument("--candidates", type=int, default=10)
    ap.add_argument("--criteria", nargs="+", default=["d", "a-anchors"])
    ap.add_argument("--folds", type=int, default=0)
    ap.add_argument("--sim-seed", type=int, default=1, help="simulate's seed of the rows")
    a = ap.parse_args()
    a.out.mkdir(parents=True, exist_ok=True)
    for robot in a.robots:
        rows = a.rows if robot in SPREAD_MRAD else a.point_mass_rows
        res = one_robot(robot, a.out, rows, a.candidates, a.criteria, a.folds, a.sim_seed)
        tag = "" if a.sim_seed == 1 else f"_s{a.sim_seed}"
        (a.out / f"results_{robot}{tag}.json").write_text(json.dumps(res, indent=1))
        print(json.dumps(res, indent=1))


def largest_error_odds(robot_name: str, targets_csv: Path, payload_kg: float = 17.0) -> dict:
    """The largest anchor (and attachment point) error's distribution that the rows of
    ``targets_csv`` (a plan, or a dataset's targets) predict: errors drawn from the
    covariance ``A^-1`` of identify's linearisation at the nominal robot (the plan's own
    :mod:`cablecal.identify.design`, the attachment points in the identification's gauge),
    4,000 draws, seeded: the median and 90th percentile of the largest point's Euclidean error
    and the share of draws with every point within 0.5 mm."""
    import cablecal.identify.design as design
    from cablecal.data.targets import read_targets
    from cablecal.sim.config import load_robot

    target, rot, _ = read_targets(targets_csv)
    robot = load_robot(robot_name)
    saved = design.sample_targets, design.sample_orientations
    design.sample_targets = lambda *a, **k: target  # the pool is the file's rows
    design.sample_orientations = lambda *a, **k: rot
    try:
        spread = 1.0 if rot is not None else 0.0  # > 0: the orientations are used
        pool = design.candidates(
            robot, len(target), payload_kg=payload_kg, rot_spread_mrad=spread, frame="none",
            chunk_rows=design.chunk_rows_for(len(target)),
        )  # fmt: skip
    finally:
        design.sample_targets, design.sample_orientations = saved
    idx = np.flatnonzero(pool.reachable)
    cov = np.linalg.inv(design.information(pool, idx)) * np.outer(pool.scale, pool.scale)
    groups = np.asarray(pool.groups)
    out: dict = {"rows": int(len(idx))}
    rng = np.random.default_rng(0)
    for grp in ("anchor_m", "attachment_m"):
        sel = np.flatnonzero(groups == grp)
        if not len(sel):
            continue
        c = cov[np.ix_(sel, sel)]
        if grp == "attachment_m" and pool.gauge is not None:
            at, proj = pool.gauge
            full = proj @ cov[np.ix_(at, at)] @ proj.T
            c = full[: len(sel), : len(sel)]
        w, v = np.linalg.eigh(0.5 * (c + c.T))
        draws = rng.standard_normal((4000, len(sel))) * np.sqrt(np.maximum(w, 0.0)) @ v.T
        largest = np.linalg.norm(draws.reshape(4000, -1, 3), axis=2).max(axis=1) * 1e3
        out[grp] = {
            "largest_p50_mm": float(np.median(largest)),
            "largest_p90_mm": float(np.percentile(largest, 90)),
            "within_0.5mm": float(np.mean(largest <= 0.5)),
        }
    return out


if __name__ == "__main__":
    main()
