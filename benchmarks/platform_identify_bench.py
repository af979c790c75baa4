"""identify and fit --physics on simulated platform robots (cogiro: 8 cables, platform4: 4).

For each robot (the built-in config: its [errors] and [platform] offsets are the true robot):
simulate a training file and a fresh test file (17 kg, seeds 1 and 2), identify on ``--rows``
rows, compare the identified anchors, attachment points and tool point with the truth (the
truth's attachment and tool offsets taken into the identification's gauge: their attachment
points' rigid motion projected out), evaluate the physics alone on the test file; then a new
robot from 30 rows: identify + fit --physics on 30 rows, evaluated on the test file; and the
time of identify on a third file of ``--timing-rows`` rows (seed 7). Every identify runs with
the default options (5 CV folds) but ``--frame none`` (simulated data is in the robot frame);
the true robot's own physics on the test file gives the tracker noise's floor. Every step
through the CLI; prints a table and writes JSON.

    python benchmarks/platform_identify_bench.py --out /tmp/pib [--robots cogiro platform4]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

CLI = [sys.executable, "-m", "cablecal.cli"]


def run(args: list[str]) -> tuple[dict, float]:
    t0 = time.perf_counter()
    res = subprocess.run([*CLI, *args, "--json"], capture_output=True, text=True)
    if res.returncode != 0:
        raise SystemExit(f"{' '.join(args)}: {res.stderr.strip()[-400:]}")
    return json.loads(res.stdout), time.perf_counter() - t0


def simulate(robot: str, rows: int, seed: int, out: Path, prefix: str) -> Path:
    path = out / f"{prefix}_17kg.csv"
    if not path.exists():
        run(["simulate", "--config", robot, "--payload", "17", "--samples", str(rows),
             "--seed", str(seed), "--out", str(out), "--prefix", prefix])  # fmt: skip
    return path


def truth_errors(robot_name: str, dev: dict) -> dict[str, float]:
    """Largest errors (mm) of the identified anchors, attachment points and tool point."""
    from cablecal.models.platform_physics import gauge_projector
    from cablecal.sim.config import load_robot

    robot = load_robot(robot_name)
    p = robot.platform
    raw = np.concatenate([np.asarray(p.errors.attachment_offset_m).ravel(), p.errors.tool_offset_m])
    g = gauge_projector(np.asarray(p.attachments_m), np.asarray(p.tool_m)) @ raw
    anchors = np.linalg.norm(np.asarray(dev["anchor_m"]) - robot.errors.anchor_offset_m, axis=1)
    att = np.linalg.norm(np.asarray(dev["attachment_m"]) - g[:-3].reshape(-1, 3), axis=1)
    return {
        "anchor_max_mm": float(anchors.max() * 1e3),
        "attachment_max_mm": float(att.max() * 1e3),
        "tool_mm": float(np.linalg.norm(np.asarray(dev["tool_m"]) - g[-3:]) * 1e3),
    }


def noise_floor_mm(robot_name: str, test: Path) -> float:
    """MAE (mm) of the true robot's own physics on the test file: the tracker noise's floor."""
    from cablecal.data.dataset import read_dataset
    from cablecal.metrics import error_metrics
    from cablecal.models.physics import Physics, commands_for
    from cablecal.sim.config import load_robot

    ds = read_dataset(test)
    physics = Physics.of_config(load_robot(robot_name))  # nominal + [errors] + offsets
    cmd = commands_for(physics, ds.measured_m, np.full(len(ds), 17.0))
    return float(error_metrics(ds.target_m - cmd)["mae_mm"])


def one_robot(robot: str, out: Path, rows: int, timing_rows: int, frame: str) -> dict:
    d = out / robot
    train = simulate(robot, rows, 1, d, "train")
    test = simulate(robot, 200, 2, d, "test")
    res: dict = {"robot": robot, "rows": rows, "frame": frame}
    common = ["--config", robot, "--frame", frame]
    ident, secs = run(["identify", str(train), *common, "--out", str(d / "id.toml")])
    res["identify_s"] = secs
    res["fit_physics_mm"] = ident["metrics"]["fit"]["physics"]["mae_mm"]
    res["cv_physics_mm"] = ident["metrics"]["cv"]["physics"]["mae_mm"]
    res |= truth_errors(robot, ident["physics"]["deviations"])
    ev, _ = run(["evaluate", str(d / "id.toml"), str(test)])
    res["test_raw_mm"] = ev["raw"]["mae_mm"]
    res["test_physics_mm"] = ev["physics"]["mae_mm"]
    res["test_true_physics_mm"] = noise_floor_mm(robot, test)
    id30, secs30 = run(["identify", str(train), *common, "--samples", "30",
                        "--out", str(d / "id30.toml")])  # fmt: skip
    fit30, fsecs = run(["fit", str(train), "--samples", "30", "--physics", str(d / "id30.toml"),
                        "--out", str(d / "model30")])  # fmt: skip
    ev30, _ = run(["evaluate", str(d / "model30"), str(test)])
    res["n30_identify_s"], res["n30_fit_s"] = secs30, fsecs
    res["n30_physics_only_mm"] = ev30.get("physics", {}).get("mae_mm")
    res["n30_model_mm"] = ev30["model"]["mae_mm"]
    res["n30_chosen"] = fit30.get("strategy") or fit30.get("chosen")
    if timing_rows:
        big = simulate(robot, timing_rows, 7, d, "big")
        _, tsecs = run(["identify", str(big), *common, "--out", str(d / "id_big.toml")])
        res["identify_timing_rows"], res["identify_timing_s"] = timing_rows, tsecs
    return res


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", type=Path, default=Path("/tmp/platform_identify_bench"))
    ap.add_argument("--robots", nargs="+", default=["cogiro", "platform4"])
    ap.add_argument("--rows", type=int, default=300)
    ap.add_argument("--timing-rows", type=int, default=1200)
    ap.add_argument("--frame", default="none", help="identify --frame (simulated: robot frame)")
    a = ap.parse_args()
    a.out.mkdir(parents=True, exist_ok=True)
    results = []
    for robot in a.robots:
        results.append(one_robot(robot, a.out, a.rows, a.timing_rows, a.frame))
        (a.out / "results.json").write_text(json.dumps(results, indent=1))
    keys = [k for k in results[0] if k not in ("robot",)]
    print(f"{'':28s}" + "".join(f"{r['robot']:>14s}" for r in results))
    for k in keys:
        cells = "".join(
            f"{r.get(k):>14.4f}" if isinstance(r.get(k), float) else f"{r.get(k)!s:>14s}"
            for r in results
        )
        print(f"{k:28s}{cells}")
    print(f"wrote {a.out / 'results.json'}")


if __name__ == "__main__":
    main()
