"""Planned poses (``cablecal plan``) against random ones, for identifying a simulated robot.

The true robot is identify_bench.py's: the default robot with its ``[errors]`` and sagging
cables (0.34 N/m); ``identify`` starts from the same nominal (no errors, EA 10 % low, weight
40 % low), every group free, ``frame none``. Candidates: 1,000 uniform 33 kg targets simulated
on the true robot (MJX settle with the catenary force, the config's tracker noise). From them
N rows are chosen by ``plan --candidates`` (greedy D-optimal on the nominal's Jacobian) or at
random (``identify --samples N --seed s``). Reported per choice: the largest anchor and homing
errors against the truth and the physics-only MAE on 500 fresh 33 kg targets.

  python benchmarks/plan_bench.py [--n 20] [--seeds 3] [--out benchmarks/out/plan_bench.json]
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))
from identify_bench import (  # noqa: E402
    EA_GUESS_REL,
    WEIGHT_GUESS_N_PER_M,
    WEIGHT_N_PER_M,
    by_name,
    changed,
    write_config,
)


def errors_mm(rep: dict, truth) -> tuple[float, float]:
    """Largest anchor position and winch homing errors (mm) of an identify report."""
    est = by_name(rep)
    anchors = np.asarray(truth.anchors_m) + np.asarray(truth.errors.anchor_offset_m)
    n = truth.n_cables
    a = max(
        math.dist(anchors[i], [est[f"anchor_m[{i}].{ax}"]["estimate"] for ax in "xyz"])
        for i in range(n)
    )
    h = max(
        abs(est[f"winch_homing_m[{i}]"]["estimate"] - float(truth.errors.winch_homing_m[i]))
        for i in range(n)
    )
    return a * 1e3, h * 1e3


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--n", type=int, default=20)
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "out" / "plan_bench.json"))
    args = ap.parse_args()
    from cablecal.deploy.evaluate import evaluate_robot
    from cablecal.errors import NumericalError
    from cablecal.identify.plan import run_plan
    from cablecal.identify.run import identify_robot
    from cablecal.sim.config import load_robot
    from cablecal.sim.simulate import dataset_name, simulate_datasets

    t0 = time.time()
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        base = load_robot(ROOT / "configs" / "default.toml").config
        truth_cfg = changed(base, {"cable": {"weight_n_per_m": WEIGHT_N_PER_M}}, "default-sag")
        truth_path = write_config(truth_cfg, work / "sag.toml", "default robot, sagging cables")
        cable = {"ea_n": base["cable"]["ea_n"] * EA_GUESS_REL}
        cable["weight_n_per_m"] = WEIGHT_GUESS_N_PER_M
        nominal_cfg = changed(base, {"cable": cable}, "default-sag-nominal")
        nominal_cfg.pop("errors", None)
        nominal = write_config(nominal_cfg, work / "nominal.toml", "nominal (no errors)")
        truth = load_robot(truth_path)
        simulate_datasets(truth, out_dir=work / "pool", payloads_kg=[33.0], samples=1000, seed=1)
        simulate_datasets(truth, out_dir=work / "test", payloads_kg=[33.0], samples=500, seed=2)
        pool = work / "pool" / dataset_name("sim", 33.0)
        test = work / "test" / dataset_name("sim", 33.0)
        print(f"[{time.time() - t0:5.0f} s] simulated", flush=True)
        planned = work / "planned.csv"
        rp = run_plan(nominal, planned, samples=args.n, candidates=pool, frame="none")
        choices = [("plan", [planned], {})]
        choices += [
            (f"random s{s}", [pool], {"samples": args.n, "seed": s}) for s in range(args.seeds)
        ]
        for name, data, kw in choices:
            robot = work / f"robot_{name.replace(' ', '_')}.toml"
            try:
                rep = identify_robot(
                    [str(d) for d in data], config=nominal, out=robot, folds=0, frame="none", **kw
                )
            except NumericalError as exc:
                rows.append({"choice": name, "failed": str(exc)})
                continue
            a, h = errors_mm(rep, truth)
            ev = evaluate_robot(robot, test)
            rows.append(
                {
                    "choice": name,
                    "anchor_max_error_mm": a,
                    "homing_max_error_mm": h,
                    "physics_test_mae_mm": ev["physics"]["mae_mm"],
                    "iterations": rep["iterations"],
                }
            )
            print(f"[{time.time() - t0:5.0f} s] {rows[-1]}", flush=True)
    print(
        f"\nidentify from {args.n} of 1,000 simulated 33 kg rows (log det plan "
        f"{rp['logdet']:.1f}, random {rp['logdet_random']:.1f})"
    )
    print("| rows | anchor max error mm | homing max error mm | physics test MAE mm |")
    print("|---|---:|---:|---:|")
    for r in rows:
        if "failed" in r:
            print(f"| {r['choice']} | failed: {r['failed']} | | |")
            continue
        print(
            f"| {r['choice']} | {r['anchor_max_error_mm']:.3f} | {r['homing_max_error_mm']:.3f} "
            f"| {r['physics_test_mae_mm']:.4f} |"
        )
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({"n": args.n, "plan": rp, "rows": rows}, indent=1) + "\n")
    print(f"wrote {out} ({time.time() - t0:.0f} s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
