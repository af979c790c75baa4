"""Wall time of ``cablecal fit`` at every data size, against what a user would write instead.

Reference (scikit-learn, the ``bench`` extra): a 64x64 tanh ``MLPRegressor`` on standardised
inputs and outputs, L-BFGS, ``alpha`` chosen from (1e-4, 1e-3, 1e-2, 1e-1) by cross-validation
(leave-one-out up to 50 rows, 5 folds above), then a 5-member ensemble (5 random states)
refitted on all rows.

Data: the paper's simulated files (robot frame; not shipped, read from ../shared/seed-data):
the train pool is 20 % of Mass2 and the test set the other 80 %; the warm start's source is a
default fit on 20 % of Mass1. Every timing is the wall time of a fresh process (Python and JAX
start included), run back to back on one machine: ``cablecal fit DATA --samples N`` with the
persistent compile cache off ("cold") and with a cache filled by an earlier run ("warm"). The
table's ``cold x`` and ``warm x`` are those wall times over scikit-learn's (the speed goals,
<= 0.3x at 20 rows and <= 0.1x at 1,200, read ``warm x``).

  python benchmarks/fit_sizes.py                       # n = 20 (scratch, auto), 1200, 2000
  python benchmarks/fit_sizes.py --sizes 20 --seeds 5  # accuracy over more seeds
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))
from fit_bench import SEED, sim_file, split  # noqa: E402

ALPHAS = (1e-4, 1e-3, 1e-2, 1e-1)


def _folds(n: int) -> int:
    return n if n <= 50 else 5  # leave-one-out on small data, else GridSearchCV's default 5


def sklearn_child(data: Path, test: Path, n: int, seed: int, out: Path) -> None:
    """The reference fit, timed inside a fresh process (imports included by the parent)."""
    import warnings

    warnings.filterwarnings("ignore")  # L-BFGS convergence warnings at max_iter
    from sklearn.model_selection import GridSearchCV, KFold
    from sklearn.neural_network import MLPRegressor
    from sklearn.preprocessing import StandardScaler

    from cablecal.data.dataset import read_dataset
    from cablecal.learn.fit import select_rows

    ds = read_dataset(data)
    rows = select_rows(len(ds), n, seed)
    x, e = ds.measured_m[rows], ds.error_m[rows]
    sx, se = StandardScaler().fit(x), StandardScaler().fit(e)
    kw = {"hidden_layer_sizes": (64, 64), "activation": "tanh", "solver": "lbfgs", "max_iter": 500}
    net = MLPRegressor(**kw)
    cv = KFold(_folds(n), shuffle=True, random_state=seed)
    grid = GridSearchCV(net, {"alpha": list(ALPHAS)}, cv=cv, scoring="neg_mean_absolute_error")
    grid.fit(sx.transform(x), se.transform(e))
    alpha = grid.best_params_["alpha"]
    te = read_dataset(test)
    preds = []
    for k in range(5):
        m = MLPRegressor(**kw, alpha=alpha, random_state=seed * 10 + k)
        m.fit(sx.transform(x), se.transform(e))
        preds.append(se.inverse_transform(m.predict(sx.transform(te.measured_m))))
    mae = float(np.abs(te.error_m - np.mean(preds, axis=0)).mean() * 1e3)
    out.write_text(json.dumps({"alpha": alpha, "test_mae_mm": mae}))


def _timed(cmd: list[str], env: dict[str, str]) -> float:
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True, env=env, stdout=subprocess.DEVNULL)
    return time.perf_counter() - t0


def _test_mae(model: Path, test: Path) -> float:
    from cablecal.data.dataset import read_dataset
    from cablecal.models.modeldir import load_compensator

    te = read_dataset(test)
    return float(np.abs(te.error_m - load_compensator(model).error_m(te.measured_m)).mean() * 1e3)


def run_case(tmp: Path, data: Path, test: Path, n: int, seed: int, init: Path | None) -> dict:
    """cablecal cold, cablecal warm and the reference on the same rows, back to back."""
    cli = [sys.executable, "-m", "cablecal.cli", "fit", str(data), "--samples", str(n)]
    cli += ["--seed", str(seed), "--json"] + (["--init", str(init)] if init else [])
    base = dict(os.environ, JAX_PLATFORMS="cpu", PYTHONPATH=str(ROOT))
    cache = tmp / f"cache-{n}-{init is not None}"
    out = tmp / f"m-{n}-{seed}"
    res = {"n": n, "seed": seed, "warm_start": init is not None}
    if seed == 0:
        res["cablecal_cold_s"] = _timed(
            [*cli, "--out", str(out)], dict(base, CABLECAL_JAX_CACHE="0")
        )
        _timed([*cli, "--out", str(out)], dict(base, CABLECAL_JAX_CACHE=str(cache)))  # fill
    res["cablecal_warm_s"] = _timed(
        [*cli, "--out", str(out)], dict(base, CABLECAL_JAX_CACHE=str(cache))
    )
    res["cablecal_test_mae_mm"] = _test_mae(out, test)
    if init is None:
        sk = tmp / f"sk-{n}-{seed}.json"
        cmd = [
            sys.executable,
            __file__,
            "--sk-child",
            str(data),
            str(test),
            str(n),
            str(seed),
            str(sk),
        ]
        res["sklearn_s"] = _timed(cmd, base)
        res["sklearn_test_mae_mm"] = json.loads(sk.read_text())["test_mae_mm"]
    return res


def _datasets(tmp: Path) -> tuple[Path, Path, Path]:
    from cablecal.data.dataset import Dataset, write_dataset

    m1, t1 = sim_file(1)
    m2, t2 = sim_file(2)
    s1, _ = split(len(m1), 0.2, 0)
    pool, test = split(len(m2), 0.2, 0)
    paths = tmp / "mass1.csv", tmp / "mass2_pool.csv", tmp / "mass2_test.csv"
    for p, (t, m) in zip(
        paths, ((t1[s1], m1[s1]), (t2[pool], m2[pool]), (t2[test], m2[test])), strict=True
    ):
        write_dataset(p, Dataset(t, m))
    return paths


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="20,1200,2000", help="training sizes")
    ap.add_argument("--seeds", type=int, default=3, help="seeds at n <= 50 (1 above)")
    ap.add_argument("--sk-child", nargs=5, help=argparse.SUPPRESS)
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "out" / "fit_sizes.json")
    args = ap.parse_args()
    sys.path.insert(0, str(ROOT))
    if args.sk_child:
        d, t, n, s, o = args.sk_child
        sklearn_child(Path(d), Path(t), int(n), int(s), Path(o))
        return 0
    if not SEED.is_dir():
        print(f"skipped: {SEED} not found (the paper's data is not shipped)")
        return 0
    rows = []
    with tempfile.TemporaryDirectory() as tmpd:
        tmp = Path(tmpd)
        src_data, pool, test = _datasets(tmp)
        env = dict(os.environ, JAX_PLATFORMS="cpu", PYTHONPATH=str(ROOT))
        src = tmp / "src_mass1"
        subprocess.run(
            [
                sys.executable,
                "-m",
                "cablecal.cli",
                "fit",
                str(src_data),
                "--out",
                str(src),
                "--json",
            ],
            check=True,
            env=env,
            stdout=subprocess.DEVNULL,
        )
        for n in (int(v) for v in args.sizes.split(",")):
            for init in (None, src) if n <= 50 else (None,):
                for seed in range(args.seeds if n <= 50 else 1):
                    r = run_case(tmp, pool, test, n, seed, init)
                    rows.append(r)
                    print(json.dumps(r), file=sys.stderr, flush=True)
    print(
        f"{'case':<22}{'seeds':>6}{'cold s':>9}{'warm s':>9}{'sklearn s':>11}{'cold x':>8}"
        f"{'warm x':>8}{'MAE mm':>9}{'sk MAE':>9}"
    )
    for n in sorted({r["n"] for r in rows}):
        ref = [r["sklearn_s"] for r in rows if r["n"] == n and "sklearn_s" in r]
        for warm in (False, True):
            rs = [r for r in rows if r["n"] == n and r["warm_start"] == warm]
            if not rs:
                continue
            cold = rs[0]["cablecal_cold_s"]
            wt = float(np.mean([r["cablecal_warm_s"] for r in rs]))
            sk = [r["sklearn_s"] for r in rs if "sklearn_s" in r]
            skm = [r["sklearn_test_mae_mm"] for r in rs if "sklearn_test_mae_mm" in r]
            sks = float(np.mean(sk or ref))  # a warm start is compared with the scratch reference
            label = f"n={n} {'auto --init' if warm else 'scratch'}"
            print(
                f"{label:<22}{len(rs):>6}{cold:>9.1f}{wt:>9.1f}{sks:>11.1f}{cold / sks:>8.2f}"
                f"{wt / sks:>8.2f}"
                f"{np.mean([r['cablecal_test_mae_mm'] for r in rs]):>9.3f}"
                f"{np.mean(skm) if skm else float('nan'):>9.3f}"
            )
    result = {
        "machine": f"{platform.node()}, {os.cpu_count()} CPUs",
        "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
        "rows": rows,
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=2) + "\n")
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
