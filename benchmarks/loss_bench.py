"""Least squares against Huber in ``identify``: which loss should be the default?

Each case identifies the physics with ``--loss l2`` and ``--loss huber`` (everything else the
defaults of the library call, ``folds 0``: the test rows are the hold-out) and scores the
physics alone on held-out rows (``evaluate ROBOT.toml TEST``: per-axis MAE, mm).

A. The paper's real files (``../shared/seed-data``, read in place; skipped when absent): 33 and
   17 kg, imported with the ``paper-real`` layout in the tracker frame (``--frame fit``), three
   random 60/40 splits each (711 / 474 rows).
B. Simulated robots (the ledger's ``wide`` and ``soft`` robots, ``simulate``: 300 Sobol training
   rows, 500 uniform test rows, tracker noise of the config) identified in the robot frame
   (``--frame none``), once on the clean training rows and once with tracker outliers added to
   5 % of them (a random direction, 1-4 mm; seeded); the test rows stay clean.

  python benchmarks/loss_bench.py                 # -> benchmarks/out/loss_bench.json
  python benchmarks/loss_bench.py --quick         # one split, one robot
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
SEED_DATA = ROOT.parent / "shared" / "seed-data" / "datasets" / "final"
ROBOTS = {"wide": 25.0, "soft": 20.0}
OUTLIER_SHARE = 0.05
OUTLIER_MM = (1.0, 4.0)
sys.path.insert(0, str(ROOT))


def with_outliers(ds, seed: int):
    """``ds`` with OUTLIER_SHARE of its measured rows moved by 1-4 mm in a random direction."""
    rng = np.random.default_rng(seed)
    n = len(ds)
    hit = rng.random(n) < OUTLIER_SHARE
    d = rng.normal(size=(n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    size_m = rng.uniform(*OUTLIER_MM, (n, 1)) * 1e-3
    return dataclasses.replace(ds, measured_m=ds.measured_m + hit[:, None] * d * size_m), hit


def score(train: Path, test: Path, config: str, frame: str, work: Path) -> dict:
    """Physics-only test MAE (mm) and wall time of identify with each loss."""
    from cablecal.deploy.evaluate import evaluate_robot
    from cablecal.identify.run import identify_robot

    out = {}
    for loss in ("l2", "huber"):
        toml = work / f"{train.stem}_{loss}.toml"
        t0 = time.time()
        identify_robot([str(train)], config=config, out=toml, folds=0, frame=frame, loss=loss)
        wall = time.time() - t0
        ev = evaluate_robot(toml, test)
        out[loss] = {"physics_mae_mm": ev["physics"]["mae_mm"], "wall_s": round(wall, 1)}
    return out


def real_cases(work: Path, splits: int) -> dict:
    from cablecal.data.dataset import write_dataset
    from cablecal.data.importing import ImportOptions, read_external

    res = {}
    for kg in (33, 17):
        src = SEED_DATA / f"real_{kg}kg.csv"
        if not src.is_file():
            return res
        opts = ImportOptions(layout="paper-real", register="none", payload_kg=float(kg))
        ds = read_external(src, opts)
        for split in range(splits):
            perm = np.random.default_rng(split).permutation(len(ds))
            k = int(round(0.6 * len(ds)))
            train, test = (
                work / f"real{kg}_s{split}_train.csv",
                work / f"real{kg}_s{split}_test.csv",
            )
            write_dataset(train, ds.subset(np.sort(perm[:k])), ds.meta)
            write_dataset(test, ds.subset(np.sort(perm[k:])), ds.meta)
            name = f"real {kg} kg split {split}"
            res[name] = score(train, test, "default", "fit", work)
            print(name, json.dumps(res[name]), flush=True)
    return res


def sim_cases(work: Path, robots: list[str]) -> dict:
    from cablecal.data.dataset import read_dataset, write_dataset
    from cablecal.sim.simulate import simulate_datasets

    res = {}
    for name in robots:
        kg = ROBOTS[name]
        config = str(ROOT / "benchmarks" / "ledger_robots" / f"{name}.toml")
        paths = {}
        for part, n, sampling, seed in (("train", 300, "sobol", 0), ("test", 500, "uniform", 1)):
            d = work / f"{name}_{part}"
            simulate_datasets(
                config,
                out_dir=d,
                payloads_kg=[kg],
                samples=n,
                sampling=sampling,
                seed=seed,
                prefix=part,
            )
            paths[part] = next(d.glob("*.csv"))
        clean = read_dataset(paths["train"])
        noisy, hit = with_outliers(clean, seed=7)
        noisy_path = write_dataset(work / f"{name}_outliers.csv", noisy, {"payload_kg": kg})
        for label, train in (("clean", paths["train"]), ("5 % outliers", noisy_path)):
            case = f"sim {name} {kg:g} kg, {label}"
            res[case] = score(Path(train), paths["test"], config, "none", work)
            if label != "clean":
                res[case]["outlier_rows"] = int(hit.sum())
            print(case, json.dumps(res[case]), flush=True)
    return res


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "out" / "loss_bench.json"))
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        res = {
            **real_cases(work, 1 if args.quick else 3),
            **sim_cases(work, ["wide"] if args.quick else list(ROBOTS)),
        }
    print(f"\n{'case':<34}{'l2 mm':>9}{'huber mm':>10}{'huber/l2':>10}")
    for case, r in res.items():
        a, b = r["l2"]["physics_mae_mm"], r["huber"]["physics_mae_mm"]
        print(f"{case:<34}{a:>9.3f}{b:>10.3f}{b / a:>10.3f}")
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(res, indent=2))
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
