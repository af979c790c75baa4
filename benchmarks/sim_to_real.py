"""Sim-to-real: does pretraining on simulated data of the default robot help on real data?

Runs cablecal's own commands (each printed before it runs) on the paper's real measurements
(``../shared/seed-data``, 17 and 33 kg; skips politely when absent):

  1. ``cablecal import`` both real files with ``--layout paper-real``; the tracker -> robot
     transform is fitted (rigid) on the *other* payload's file and applied with
     ``--transform`` (no test row of a file is used to register that file);
  2. ``cablecal simulate`` the default robot, the randomised family and the robot
     ``cablecal identify`` found in the *other* payload's real file (``identified``: nominal
     config ``default``, tracker frame fitted, Huber loss) at that payload;
  3. ``cablecal fit`` a source model on the simulated data;
  4. ``cablecal curve`` on the real file with ``--init`` the simulated model: linear, scratch
     and every transfer strategy, over training sizes x seeds, fixed 40 % test set.

Prints one table (per-axis MAE on the held-out real rows, mm) and writes JSON (+ PNG curves).

  python benchmarks/sim_to_real.py [--quick] [--configs default,family,identified]
      [--out benchmarks/out/sim_to_real.json]
"""

from __future__ import annotations

import argparse
import json
import shlex
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SEED_DATA = ROOT.parent / "shared" / "seed-data" / "datasets" / "final"
CABLECAL = [sys.executable, "-m", "cablecal.cli"]


def run(args: list[str]) -> dict:
    print("$ cablecal " + " ".join(shlex.quote(a) for a in args), flush=True)
    proc = subprocess.run([*CABLECAL, *args, "--json"], capture_output=True, text=True, cwd=ROOT)
    if proc.returncode != 0:
        raise SystemExit(f"failed ({proc.returncode}): {proc.stderr.strip()}")
    return json.loads(proc.stdout)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="sizes 10,20,50, 3 seeds, 33 kg only")
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--sizes", default="10,20,50,100,200")
    ap.add_argument("--sim-samples", type=int, default=3000)
    ap.add_argument(
        "--configs", default="default,family,identified", help="simulated robots to pretrain on"
    )
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "out" / "sim_to_real.json"))
    args = ap.parse_args()
    if not SEED_DATA.is_dir():
        print(f"skipped: {SEED_DATA} not found (the paper's data is not shipped with cablecal)")
        return 0
    seeds = 3 if args.quick else args.seeds
    sizes = "10,20,50" if args.quick else args.sizes
    payloads = (33,) if args.quick else (17, 33)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    t0 = time.time()
    results: dict = {}
    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp)
        for kg, other in ((17, 33), (33, 17)):
            run(
                [
                    "import",
                    str(SEED_DATA / f"real_{other}kg.csv"),
                    "--layout",
                    "paper-real",
                    "--register",
                    "rigid",
                    "--save-transform",
                    str(d / f"T{other}.json"),
                    "--out",
                    str(d / f"reg_{other}.csv"),
                ]
            )
            run(
                [
                    "import",
                    str(SEED_DATA / f"real_{kg}kg.csv"),
                    "--layout",
                    "paper-real",
                    "--transform",
                    str(d / f"T{other}.json"),
                    "--payload-kg",
                    str(kg),
                    "--out",
                    str(d / f"real_{kg}kg.csv"),
                ]
            )
        for kg in payloads:
            for config in args.configs.split(","):
                cfg = str(ROOT / "configs" / f"{config}.toml")
                if config == "identified":  # the robot of the other payload's real file
                    other = 17 if kg == 33 else 33
                    cfg = str(d / f"robot_{other}kg.toml")
                    rep = run(
                        [
                            "identify",
                            str(d / f"real_{other}kg.csv"),
                            "--config",
                            "default",
                            "--loss",
                            "huber",
                            "--folds",
                            "0",
                            "--out",
                            cfg,
                        ]
                    )
                    results[f"identify on real {other} kg"] = {
                        k: rep[k] for k in ("metrics", "iterations", "warnings") if k in rep
                    }
                run(
                    [
                        "simulate",
                        "--config",
                        cfg,
                        "--payload",
                        str(kg),
                        "--samples",
                        str(args.sim_samples),
                        "--sampling",
                        "sobol",
                        "--seed",
                        "0",
                        "--out",
                        str(d / f"sim_{config}"),
                    ]
                )
                run(
                    [
                        "fit",
                        str(d / f"sim_{config}" / f"sim_{kg}kg.csv"),
                        "--out",
                        str(d / f"m_{config}_{kg}"),
                    ]
                )
                res = run(
                    [
                        "curve",
                        str(d / f"real_{kg}kg.csv"),
                        "--init",
                        str(d / f"m_{config}_{kg}"),
                        "--test-fraction",
                        "0.4",
                        "--sizes",
                        sizes,
                        "--seeds",
                        str(seeds),
                        "--out",
                        str(d / f"curve_{config}_{kg}.json"),
                        "--plot",
                        str(out.with_name(f"sim_to_real_{config}_{kg}kg.png")),
                    ]
                )
                results[f"{config} -> real {kg} kg"] = res
                print(f"  done in {time.time() - t0:.0f} s", flush=True)
    print(
        "\nper-axis MAE on held-out real rows (mm), mean over seeds; "
        "transfer = source pretrained on simulation"
    )
    for name, res in results.items():
        if "methods" not in res:
            print(f"\n{name}: {json.dumps(res)}")
            continue
        methods = res["methods"]
        print(f"\n{name} (test rows {res['test_rows']}, raw {res['raw_test_mae_mm']:.1f} mm)")
        print(f"{'n':>5s} " + " ".join(f"{m:>8s}" for m in methods))
        for n in res["sizes"]:
            cells = [methods[m].get(str(n), {}).get("mean") for m in methods]
            print(
                f"{n:5d} " + " ".join(f"{c:8.2f}" if c is not None else "       -" for c in cells)
            )
    out.write_text(json.dumps({"results": results, "wall_s": time.time() - t0}, indent=1) + "\n")
    print(f"\nwrote {out} ({time.time() - t0:.0f} s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
