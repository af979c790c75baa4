"""The identified physics under the network, on the paper's real data (20 measurements).

Reads ``../shared/seed-data`` (skips, exit 0, when absent; never copies it). The real files are
imported with cablecal's ``paper-real`` preset in the tracker frame as recorded (as
``paper_repro.py`` does) with their payload; 33 kg is split 60/40 as ``paper_repro.py``'s split 0
(711-row pool, 474 test rows). Per-axis MAE on the 474 test rows, mm, for seeds 0..S-1:

  A. new robot, no other payload: ``identify`` on 20 rows of 33 kg (``--samples 20 --seed s``,
     tracker frame fitted, 5-fold CV) and ``fit --physics`` on the same 20 rows; beside
     ``fit`` from scratch on them, and the physics alone. ``--n 20 30 50 100`` repeats it at
     each size, ``--regions none auto`` with each ``identify --regions`` mode (a mode that
     refuses so few rows is reported as refused).
  B. 17 -> 33 kg: ``identify`` on all 1,185 rows of 17 kg, ``fit --physics`` on them (the
     source), then ``fit --init SOURCE --physics ROBOT17`` on 20 rows of 33 kg; beside today's
     ``fit --init`` from a plain 17 kg model. Also the 17 kg physics alone on the 33 kg test
     rows (``evaluate ROBOT17``: how well one payload's identification predicts another), and
     the source's chosen strategy.
  J. (``--only J``) one robot identified on both payloads (all 1,185 rows of 17 kg and the
     711-row 33 kg pool): its physics on the 33 kg test rows and on the 17 kg rows, EA.

  python benchmarks/physics_prior_bench.py [--seeds 3] [--n 20 ...] [--regions none ...]
      [--out benchmarks/out/physics_prior.json]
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


def split(n: int, train_fraction: float, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """paper_repro.py's split."""
    perm = np.random.default_rng(seed).permutation(n)
    k = int(round(train_fraction * n))
    return np.sort(perm[:k]), np.sort(perm[k:])


def test_mae(model: Path, test: Path) -> dict[str, float]:
    """Per-axis MAE (mm) of raw / linear / model / physics on ``test`` (tracker-frame rows, as
    the model was trained: ``residuals`` directly, as paper_repro.py does)."""
    from cablecal.data.dataset import read_dataset
    from cablecal.deploy.evaluate import residuals
    from cablecal.metrics import error_metrics
    from cablecal.models.modeldir import load_compensator

    res = residuals(load_compensator(model), read_dataset(test))
    return {k: error_metrics(v)["mae_mm"] for k, v in res.items()}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--n", type=int, nargs="+", default=[20], help="rows (B: the first)")
    ap.add_argument("--regions", nargs="+", default=["none"], help="A: identify --regions modes")
    ap.add_argument("--max-iterations", type=int, default=100, help="identify's LM iterations")
    ap.add_argument("--only", choices=("A", "B", "J"), default=None, help="run one experiment")
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "out" / "physics_prior.json"))
    args = ap.parse_args()
    if not SEED_DATA.is_dir():
        print(f"skipped: {SEED_DATA} not found (the paper's data is not shipped with cablecal)")
        return 0
    from cablecal.data.dataset import read_dataset, write_dataset
    from cablecal.data.importing import ImportOptions, read_external
    from cablecal.deploy.evaluate import evaluate_robot
    from cablecal.errors import InputError, NumericalError
    from cablecal.identify.run import identify_robot
    from cablecal.learn.fit import fit_model

    t0 = time.time()

    def log(msg: str) -> None:
        print(f"[{time.time() - t0:6.0f} s] {msg}", flush=True)

    res: dict = {"A": [], "B": [], "J": [], "n": args.n}
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        files = {}
        for kg in (17, 33):
            ds = read_external(
                SEED_DATA / f"real_{kg}kg.csv",
                ImportOptions(layout="paper-real", register="none", payload_kg=float(kg)),
            )
            if kg == 33:
                tr, te = split(len(ds), 0.6, 0)
                for name, idx in (("pool", tr), ("test", te)):
                    files[name] = tmp / f"real33_{name}.csv"
                    write_dataset(files[name], ds.subset(idx), ds.meta)
            else:
                files[17] = tmp / "real17.csv"
                write_dataset(files[17], ds, ds.meta)
        pool, test = files["pool"], files["test"]
        log("imported")
        seeds_a = range(args.seeds if args.only in (None, "A") else 0)
        for n, mode, s in ((n, m, s) for n in args.n for m in args.regions for s in seeds_a):
            robot = tmp / f"robot33_n{n}_{mode}_s{s}.toml"
            key = {"n": n, "regions": mode, "seed": s}
            try:
                rep = identify_robot(
                    [pool], config="default", out=robot, samples=n, seed=s, folds=5, regions=mode
                )
            except (NumericalError, InputError) as exc:
                res["A"].append({**key, "identify_failed": str(exc)})
                log(f"A n={n} {mode} seed {s}: {exc}")
                continue
            fit_model_path = tmp / f"m33p_n{n}_{mode}_s{s}"
            data = read_dataset(pool)
            r = fit_model(data, out_dir=fit_model_path, samples=n, seed=s, physics=str(robot))
            phys = test_mae(fit_model_path, test)
            scratch_path = tmp / f"m33s_n{n}_s{s}"
            if not (scratch_path / "model.json").is_file():
                fit_model(data, out_dir=scratch_path, samples=n, seed=s)
            scratch = test_mae(scratch_path, test)
            reg = rep.get("regions") or {}
            row = {
                **key,
                "identify_cv_physics_mm": (rep["metrics"]["cv"] or {})
                .get("physics", {})
                .get("mae_mm"),
                "regions_kept": reg.get("kept"),
                "physics_only": evaluate_robot(robot, test)["physics"]["mae_mm"],
                "physics_fit": phys["model"],
                "strategy": r["strategy"],
                "scratch": scratch["model"],
                "linear": scratch["linear"],
                "raw": scratch["raw"],
            }
            res["A"].append(row)
            log(f"A: {row}")
        if args.only in (None, "B"):  # B: 17 -> 33 kg
            robot17 = tmp / "robot17.toml"
            rep17 = identify_robot(
                [files[17]],
                config="default",
                out=robot17,
                folds=0,
                max_iterations=args.max_iterations,
            )
            log(
                "identified 17 kg: fit physics "
                f"{rep17['metrics']['fit']['physics']['mae_mm']:.3f} mm"
            )
            zero = evaluate_robot(robot17, test)["physics"]["mae_mm"]
            log(f"17 kg physics alone on the 33 kg test rows: {zero:.3f} mm")
            data17 = read_dataset(files[17])
            src = fit_model(data17, out_dir=tmp / "m17p", physics=str(robot17))
            fit_model(data17, out_dir=tmp / "m17")
            log(f"17 kg sources fitted (with --physics, auto chose {src['strategy']})")
            data33 = read_dataset(pool)
            for s in range(args.seeds):  # B: 17 -> 33 kg
                r = fit_model(
                    data33,
                    out_dir=tmp / f"t_p{s}",
                    init=tmp / "m17p",
                    samples=args.n[0],
                    seed=s,
                    physics=str(robot17),
                )
                with_phys = test_mae(tmp / f"t_p{s}", test)
                fit_model(
                    data33, out_dir=tmp / f"t_{s}", init=tmp / "m17", samples=args.n[0], seed=s
                )
                plain = test_mae(tmp / f"t_{s}", test)
                row = {
                    "seed": s,
                    "physics_transfer": with_phys["model"],
                    "physics17_only": zero,
                    "strategy": r["strategy"],
                    "transfer": plain["model"],
                }
                res["B"].append(row)
                log(f"B seed {s}: {row}")
        if args.only == "J":  # one robot from both payloads
            robot = tmp / "robot_both.toml"
            rep = identify_robot([files[17], pool], config="default", out=robot, folds=0)
            est = {p["name"]: p["estimate"] for p in rep["parameters"]}
            row = {
                "physics_33_test": evaluate_robot(robot, test)["physics"]["mae_mm"],
                "physics_17": evaluate_robot(robot, files[17])["physics"]["mae_mm"],
                "ea_n": est["ea_n"],
            }
            res["J"].append(row)
            log(f"J: {row}")
    print()
    print(f"per-axis MAE on 474 held-out real 33 kg rows, mm, {args.seeds} seeds")
    print("| experiment | rows | regions | method | mean | per seed |")
    print("|---|---:|---|---|---:|---|")
    groups = [("A", n, m) for n in args.n for m in args.regions] + [("B", args.n[0], "none")]
    names = {"A": ("physics_fit", "physics_only", "scratch", "linear")}
    names["B"] = ("physics_transfer", "physics17_only", "transfer")
    for key, n, mode in groups:
        rows = [r for r in res[key] if key == "B" or (r["n"], r["regions"]) == (n, mode)]
        for name in names[key]:
            vals = [r[name] for r in rows if r.get(name) is not None]
            if vals:
                each = ", ".join(f"{v:.2f}" for v in vals)
                print(f"| {key} | {n} | {mode} | {name} | {np.mean(vals):.3f} | {each} |")
        if key == "A" and any("identify_failed" in r for r in rows):
            print(f"| {key} | {n} | {mode} | identify refused | - | {len(rows)} seeds |")
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(res, indent=2) + "\n")
    print(f"wrote {out} ({time.time() - t0:.0f} s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
