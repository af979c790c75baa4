"""Regions on the paper's real data: ``identify --regions auto`` against one frame.

For each payload and random 60/40 split of the paper's real file (``../shared/seed-data``, read
in place; imported with the ``paper-real`` layout, tracker frame), identify the training rows
(default flags: 5-fold CV, Huber) with ``--regions none`` and ``--regions auto`` and score the
identified physics alone on the held-out 40 % (``evaluate``'s ``physics`` MAE, mm). Prints one
table and writes ``benchmarks/out/regions_bench.json``: per case the plane, the CV with one frame
and with the regions, whether the split was kept, test MAE of both and wall times.

    python benchmarks/regions_bench.py [--kg 33 17] [--splits 3 | --split 2 ...]
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
SEED_DATA = ROOT.parent / "shared" / "seed-data" / "datasets" / "final"
sys.path.insert(0, str(ROOT))


def split_files(kg: int, split: int, work: Path) -> tuple[Path, Path] | None:
    """The 60 % training and 40 % test files of one seeded split, or None without the data."""
    from cablecal.data.dataset import write_dataset
    from cablecal.data.importing import ImportOptions, read_external

    src = SEED_DATA / f"real_{kg}kg.csv"
    if not src.is_file():
        return None
    ds = read_external(src, ImportOptions(layout="paper-real", register="none", payload_kg=kg))
    perm = np.random.default_rng(split).permutation(len(ds))
    k = int(round(0.6 * len(ds)))
    train, test = work / f"real{kg}_s{split}_train.csv", work / f"real{kg}_s{split}_test.csv"
    write_dataset(train, ds.subset(np.sort(perm[:k])), ds.meta)
    write_dataset(test, ds.subset(np.sort(perm[k:])), ds.meta)
    return train, test


def case(train: Path, test: Path, work: Path) -> dict:
    from cablecal.deploy.evaluate import evaluate_robot
    from cablecal.identify.run import identify_robot

    out: dict = {"rows": None}
    for mode in ("none", "auto"):
        toml = work / f"{train.stem}_{mode}.toml"
        t0 = time.time()
        rep = identify_robot([str(train)], config="default", out=toml, regions=mode)
        wall = time.time() - t0
        ev = evaluate_robot(toml, test)
        out["rows"] = rep["rows"]
        out[mode] = {
            "cv_physics_mae_mm": rep["metrics"]["cv"]["physics"]["mae_mm"],
            "test_physics_mae_mm": ev["physics"]["mae_mm"],
            "wall_s": round(wall, 1),
        }
        if mode == "auto":
            reg = rep["regions"]
            out["regions"] = {k: reg[k] for k in ("kept", "plane", "rows", "cv_paired")}
            out["regions"]["station_frame"] = reg["station_frame"]
            out["regions"]["search_s"] = reg["search"]["seconds"]
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--kg", type=int, nargs="+", default=[33, 17])
    ap.add_argument("--splits", type=int, default=3)
    ap.add_argument("--split", type=int, nargs="+", default=None, help="these split seeds only")
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "out" / "regions_bench.json"))
    args = ap.parse_args()
    res = {}
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        for kg in args.kg:
            for split in args.split if args.split is not None else range(args.splits):
                files = split_files(kg, split, work)
                if files is None:
                    print(f"no {SEED_DATA}/real_{kg}kg.csv: skipped")
                    continue
                name = f"real {kg} kg split {split}"
                res[name] = case(*files, work)
                print(name, json.dumps(res[name]), flush=True)
    head = "case | rows | CV one frame | CV regions | kept | test one frame | test regions"
    head += " | plane | s"
    print("\n" + head)
    for name, r in res.items():
        n, a = r["none"], r["auto"]
        print(
            f"{name} | {r['rows']} | {n['cv_physics_mae_mm']:.3f} | {a['cv_physics_mae_mm']:.3f}"
            f" | {r['regions']['kept']} | {n['test_physics_mae_mm']:.3f}"
            f" | {a['test_physics_mae_mm']:.3f} | {r['regions']['plane']['equation']}"
            f" | {n['wall_s']:.0f} + {a['wall_s']:.0f}"
        )
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(res, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
