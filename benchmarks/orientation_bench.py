"""The orientation error model on simulated platform robots: fit, evaluate, export, verify.

For each robot (``cogiro``: 8 cables, orientation commanded; ``platform4``: 4 cables, the
statics decide the tilt, both with their built-in ``[errors]``): a training set with the
tracker's noise (full size and a few-row subset of it, ``fit --samples``), a noise-free test
set of the same robot (the config with ``[measurement]`` noise 0: the figures are the model's
own error, not the tracker's, ~0.1-0.2 mrad of mean angle on these reflector sets), ``fit``,
``evaluate`` (orientation figures for the model and the linear baseline), ``export`` (a table
with the orientation columns) and ``verify`` (closed loop; cogiro commands ``exp(-w) R_cmd``).

Usage: python benchmarks/orientation_bench.py [--full 1000] [--few 30] [--test 300]
       [--verify 200] [--robots cogiro,platform4] [--out benchmarks/orientation_results.json]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path
from tempfile import TemporaryDirectory

ROOT = Path(__file__).resolve().parents[1]
CLI = [sys.executable, "-m", "cablecal.cli"]
PAYLOAD = {"cogiro": 20.0, "platform4": 17.0}


def run(*args: str) -> dict:
    """One cablecal command with ``--json``; its result."""
    t0 = time.time()
    out = subprocess.run([*CLI, *args, "--json"], capture_output=True, text=True, cwd=ROOT)
    if out.returncode != 0:
        raise SystemExit(f"{' '.join(args)}: {out.stderr.strip()}")
    res = json.loads(out.stdout)
    res["_seconds"] = round(time.time() - t0, 1)
    return res


def noise_free(robot: str, d: Path) -> Path:
    """The built-in config with the tracker's noise set to zero (the test sets' robot)."""
    text = (ROOT / "cablecal" / "robots" / f"{robot}.toml").read_text()
    lines = [
        "noise_base_m = 0.0" if ln.startswith("noise_base_m") else ln for ln in text.splitlines()
    ]
    lines = ["noise_per_m = 0.0" if ln.startswith("noise_per_m") else ln for ln in lines]
    path = d / f"{robot}_exact.toml"
    path.write_text("\n".join(lines) + "\n")
    return path


def figures(ev: dict) -> dict:
    keys = ("mae_mm", "mae_rot_mrad", "mae_rot_x_mrad", "mae_rot_y_mrad", "mae_rot_z_mrad")
    return {m: {k: ev[m].get(k) for k in keys} for m in ("raw", "linear", "model")}


def one_robot(robot: str, a: argparse.Namespace, d: Path) -> dict:
    kg = PAYLOAD[robot]
    sim = ["simulate", "--payload", str(kg)]
    run(*sim, "--config", robot, "--samples", str(a.full), "--seed", "1", "--out", str(d),
        "--prefix", f"{robot}_train")  # fmt: skip
    exact = noise_free(robot, d)
    run(*sim, "--config", str(exact), "--samples", str(a.test), "--seed", "2", "--out", str(d),
        "--prefix", f"{robot}_test")  # fmt: skip
    train, test = d / f"{robot}_train_{kg:g}kg.csv", d / f"{robot}_test_{kg:g}kg.csv"
    out: dict = {"payload_kg": kg}
    for label, extra in (("full", []), ("few", ["--samples", str(a.few)])):
        model = d / f"{robot}_{label}"
        fit = run("fit", str(train), "--out", str(model), *extra)
        ev = run("evaluate", str(model), str(test))
        out[label] = {
            "rows": fit["rows_train"],
            "fit_seconds": fit["_seconds"],
            "strategy": fit["strategy"],
            "orientation_strategy": fit["orientation"]["strategy"],
            "evaluate": figures(ev),
        }
    model, table = d / f"{robot}_full", d / f"{robot}_table.csv"
    ex = run("export", str(model), "--config", robot, "--out", str(table), "--grid", a.grid)
    out["export"] = {
        k: ex.get(k)
        for k in ("grid", "interp_max_mm", "interp_rot_mean_mrad", "interp_rot_max_mrad")
    }
    ver = run("verify", str(table), "--config", robot, "--payload", str(kg), "--model",
              str(model), "--samples", str(a.verify))  # fmt: skip
    out["verify"] = {
        "orientation_reference": ver.get("orientation_reference"),
        **{
            m: {k: ver[m].get(k) for k in ("mae_mm", "mae_rot_mrad")}
            for m in ("uncompensated", "linear", "model", "table")
        },  # fmt: skip
        "seconds": ver["_seconds"],
    }
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--full", type=int, default=1000)
    p.add_argument("--few", type=int, default=30)
    p.add_argument("--test", type=int, default=300)
    p.add_argument("--verify", type=int, default=200)
    p.add_argument("--grid", default="17,13,9")
    p.add_argument("--robots", default="cogiro,platform4")
    p.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "orientation_results.json")
    a = p.parse_args()
    results = {"args": {k: str(v) for k, v in vars(a).items()}, "robots": {}}
    with TemporaryDirectory() as tmp:
        for robot in a.robots.split(","):
            results["robots"][robot] = one_robot(robot, a, Path(tmp))
    a.out.write_text(json.dumps(results, indent=1) + "\n")
    print(f"{'robot':10} {'case':8} {'rows':>5} {'model mm':>9} {'model mrad':>10} "
          f"{'linear mrad':>11} {'raw mrad':>9}")  # fmt: skip
    for robot, r in results["robots"].items():
        for label in ("full", "few"):
            ev = r[label]["evaluate"]
            print(f"{robot:10} {label:8} {r[label]['rows']:5d} {ev['model']['mae_mm']:9.3f} "
                  f"{ev['model']['mae_rot_mrad']:10.3f} {ev['linear']['mae_rot_mrad']:11.3f} "
                  f"{ev['raw']['mae_rot_mrad']:9.3f}")  # fmt: skip
        v = r["verify"]
        print(f"{robot:10} verify   table {v['table']['mae_mm']:.3f} mm "
              f"{v['table']['mae_rot_mrad']:.3f} mrad, model {v['model']['mae_mm']:.3f} mm "
              f"{v['model']['mae_rot_mrad']:.3f} mrad ({v['orientation_reference']})")  # fmt: skip


if __name__ == "__main__":
    main()
