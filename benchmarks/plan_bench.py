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
standard errors (its sidecar). Every step through the CLI; prints a table, writes JSON.

    python benchmarks/plan_bench.py --out /tmp/plan_bench
    python benchmarks/plan_bench.py --out /tmp/plan_bench --robots default --rows 30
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


def one_robot(robot: str, out: Path, rows: int, candidates: int, criteria, folds: int) -> dict:
    d = out / robot
    d.mkdir(parents=True, exist_ok=True)
    spread = SPREAD_MRAD.get(robot, 0.0)
    posed = ["--rot-spread-mrad", f"{spread:g}"] if spread else []
    exact_cfg = str(noise_free(robot, d))
    tests = {"exact": simulate(exact_cfg, d, "exact", 2, ["--samples", "200"])}
    if spread:
        tests["exact_spread"] = simulate(exact_cfg, d, "exact_spread", 2, ["--samples", "200",
                                                                             *posed])  # fmt: skip
    res: dict = {"robot": robot, "rows": rows, "rot_spread_mrad": spread}
    uni = simulate(robot, d, "uniform", 1, ["--samples", str(rows), *posed])
    res["uniform"] = identify(robot, d, uni, "uniform", tests, folds)
    for crit in criteria:
        plan = d / f"plan_{crit}.csv"
        p, secs = run(["plan", "--config", robot, "--samples", str(rows), "--candidates",
                       str(candidates), "--payload", "17", "--seed", "1", "--frame", "none",
                       "--criterion", crit, "--out", str(plan), *posed])  # fmt: skip
        entry = {"plan_s": secs, "plan_user_s": USER_S["plan --config"]}
        entry["predicted"] = p["predicted"]
        train = simulate(robot, d, f"plan_{crit}", 1, ["--targets", str(plan)])
        entry |= identify(robot, d, train, f"plan_{crit}", tests, folds)
        res[f"plan_{crit}"] = entry
        (out / f"results_{robot}.json").write_text(json.dumps(res, indent=1))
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
    a = ap.parse_args()
    a.out.mkdir(parents=True, exist_ok=True)
    for robot in a.robots:
        rows = a.rows if robot in SPREAD_MRAD else a.point_mass_rows
        res = one_robot(robot, a.out, rows, a.candidates, a.criteria, a.folds)
        (a.out / f"results_{robot}.json").write_text(json.dumps(res, indent=1))
        print(json.dumps(res, indent=1))


if __name__ == "__main__":
    main()
