"""Reproduce (and beat) Akhmetzyanov et al. (ICINCO 2020) on their own data, with cablecal.

Reads ``../shared/seed-data`` (skips politely, exit 0, when it is absent; never copies it), loads
the files through cablecal's own importer (``read_external`` with the ``paper-sim`` /
``paper-real`` presets), fits with ``fit_model`` defaults (no flags beyond data, ``--init``,
``--samples``, ``--seed``) and sweeps learning curves with ``learning_curve``. Prints a table
beside the paper's figures and the independent reproduction of its recipe
(``../shared/notes/paper-baselines.md``) and writes JSON (+ PNG curves).

Frames: like the paper, the real files are used in the tracker frame as recorded (no
registration): the offset between tracker and robot frame is a constant the models learn, and
both payload files share the tracker set-up, so transfer keeps their payload-dependent offsets.

Experiments (per-axis MAE on held-out rows, mm):
  A. sim Mass1, full data: 20 % train / 80 % test (paper split), ``--splits`` random splits.
  B. sim Mass1 -> Mass2 transfer curve: source = A's model (split 0); Mass2: 20 % pool, fixed
     80 % test; sizes x seeds.
  C. real 17 kg and 33 kg, full data: 60/40 split (711 train / 474 test), ``--splits`` splits.
  D. real 17 -> 33 kg transfer curve: source fitted on all 1,185 rows of 17 kg; 33 kg: 711-row
     pool, fixed 474-row test set (split 0 of C); sizes x seeds.

  python benchmarks/paper_repro.py                   # full run (CPU: tens of minutes)
  python benchmarks/paper_repro.py --quick           # 1 split, 3 seeds, sizes 10,20,50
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

PAPER = {  # (paper, independent reproduction of the paper's recipe), mm, from paper-baselines.md
    "A sim Mass1 full": (0.8, 0.85),
    "C real 17 kg full": (None, 3.94),
    "C real 33 kg full": (None, 3.88),
    "B sim Mass1->Mass2 n=10": (None, 4.60),
    "B sim Mass1->Mass2 n=20": (None, 3.59),
    "B sim Mass1->Mass2 n=50": (None, 2.85),
    "B sim Mass1->Mass2 n=100": (None, 2.69),
    "B sim Mass1->Mass2 n=200": (None, 2.24),
    "D real 17->33 kg n=10": (None, 6.24),
    "D real 17->33 kg n=20": (None, 5.51),
    "D real 17->33 kg n=50": (None, 4.86),
    "D real 17->33 kg n=100": (None, 4.75),
    "D real 17->33 kg n=200": (None, 4.54),
}
TARGETS = {"D real 17->33 kg n=20": 2.0, "C real 33 kg full": 1.0, "B sim Mass1->Mass2 n=20": 2.0}


def split(n: int, train_fraction: float, seed: int) -> tuple[np.ndarray, np.ndarray]:
    perm = np.random.default_rng(seed).permutation(n)
    k = int(round(train_fraction * n))
    return np.sort(perm[:k]), np.sort(perm[k:])


def full_fit(ds, test, out: Path, seed: int) -> float:
    """Default fit on ``ds``, per-axis MAE (mm) of the model on ``test``."""
    from cablecal.deploy.evaluate import residuals
    from cablecal.learn.fit import fit_model
    from cablecal.metrics import error_metrics
    from cablecal.models.modeldir import load_compensator

    fit_model(ds, out_dir=out, seed=seed)
    return error_metrics(residuals(load_compensator(out), test)["model"])["mae_mm"]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="1 split, 3 seeds, sizes 10,20,50")
    ap.add_argument("--splits", type=int, default=3)
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--sizes", default="10,20,50,100,200")
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "out" / "paper_repro.json"))
    args = ap.parse_args()
    if not SEED_DATA.is_dir():
        print(f"skipped: {SEED_DATA} not found (the paper's data is not shipped with cablecal)")
        return 0
    from cablecal.data.importing import ImportOptions, read_external
    from cablecal.learn.curve import learning_curve, plot_curve

    splits = 1 if args.quick else args.splits
    seeds = 3 if args.quick else args.seeds
    sizes = [10, 20, 50] if args.quick else [int(s) for s in args.sizes.split(",")]
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    t0 = time.time()
    rows: dict[str, dict] = {}
    curves: dict[str, dict] = {}

    def record(name: str, values: list[float]) -> None:
        rows[name] = {"mean": float(np.mean(values)), "std": float(np.std(values)), "n": values}
        print(
            f"  {name}: {np.mean(values):.3f} ± {np.std(values):.3f} mm ({time.time() - t0:.0f} s)",
            flush=True,
        )

    sim1 = read_external(
        SEED_DATA / "simulated_kinematicsMass1.csv", ImportOptions(layout="paper-sim")
    )
    sim2 = read_external(
        SEED_DATA / "simulated_kinematicsMass2.csv", ImportOptions(layout="paper-sim")
    )
    real = {
        kg: read_external(
            SEED_DATA / f"real_{kg}kg.csv", ImportOptions(layout="paper-real", register="none")
        )
        for kg in (17, 33)
    }
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        print("A. sim Mass1, full data (20 % train / 80 % test)", flush=True)
        vals = []
        for s in range(splits):
            tr, te = split(len(sim1), 0.2, s)
            vals.append(full_fit(sim1.subset(tr), sim1.subset(te), tmp / f"sim1_{s}", s))
        record("A sim Mass1 full", vals)

        print("B. sim Mass1 -> Mass2 transfer curve", flush=True)
        pool, te = split(len(sim2), 0.2, 0)
        curves["B"] = learning_curve(
            sim2.subset(pool), test=sim2.subset(te), init=tmp / "sim1_0", sizes=sizes, seeds=seeds
        )
        plot_curve(
            curves["B"], out.with_name("paper_repro_B.png"), title="sim Mass1 -> Mass2 (paper data)"
        )

        print("C. real 17 kg and 33 kg, full data (60/40)", flush=True)
        for kg in (17, 33):
            vals = []
            for s in range(splits):
                tr, te = split(len(real[kg]), 0.6, s)
                vals.append(
                    full_fit(real[kg].subset(tr), real[kg].subset(te), tmp / f"real{kg}_{s}", s)
                )
            record(f"C real {kg} kg full", vals)

        print("D. real 17 -> 33 kg transfer curve (fixed 474-row test set)", flush=True)
        from cablecal.learn.fit import fit_model

        fit_model(real[17], out_dir=tmp / "real17_all", seed=0)
        pool, te = split(len(real[33]), 0.6, 0)
        curves["D"] = learning_curve(
            real[33].subset(pool),
            test=real[33].subset(te),
            init=tmp / "real17_all",
            sizes=sizes,
            seeds=seeds,
        )
        plot_curve(
            curves["D"],
            out.with_name("paper_repro_D.png"),
            title="real 17 kg -> 33 kg (paper data)",
        )

    for key, label in (("B", "B sim Mass1->Mass2"), ("D", "D real 17->33 kg")):
        for n in sizes:
            m = curves[key]["methods"]
            rows[f"{label} n={n}"] = {
                meth: m[meth][str(n)]["mean"] for meth in m if str(n) in m[meth]
            }
    print(
        f"\n{'experiment':32s} {'paper':>6s} {'repro':>6s} {'cablecal':>9s} {'target':>7s}  "
        "(per-axis MAE, mm; cablecal = default fit / transfer 'auto')"
    )
    for name, val in rows.items():
        ours = val["mean"] if "mean" in val else val.get("auto")
        paper, repro = PAPER.get(name, (None, None))
        fmt = lambda v: f"{v:6.2f}" if v is not None else "     -"  # noqa: E731
        tgt = TARGETS.get(name)
        flag = "" if tgt is None else (" ok" if ours <= tgt else " MISSED")
        extra = ""
        if "mean" not in val:
            extra = "  " + ", ".join(f"{k} {v:.2f}" for k, v in sorted(val.items()))
        print(f"{name:32s} {fmt(paper)} {fmt(repro)} {ours:9.2f} {fmt(tgt):>7s}{flag}{extra}")
    doc = {
        "rows": rows,
        "curves": curves,
        "paper": PAPER,
        "targets": TARGETS,
        "splits": splits,
        "seeds": seeds,
        "sizes": sizes,
        "wall_s": time.time() - t0,
    }
    out.write_text(json.dumps(doc, indent=1, default=float) + "\n")
    print(f"\nwrote {out} ({time.time() - t0:.0f} s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
