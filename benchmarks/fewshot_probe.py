"""Few-shot probe: what the ledger's small-data cases leave, and candidates the fit does not have.

Measured with library calls on top of CLI fits (the ledger's data, names and seeds, so a
``--work`` folder of ``ledger.py`` is reused). Nothing here is a cablecal feature; the figures
say which ideas are worth building into ``fit``.

``new``: cold fits of few rows (``fit --samples N --seed S``, default flags) beside a kernel
ridge regression on the same rows (:mod:`cablecal.models.kernel`: RBF + a small linear kernel
on standardised positions, length scale and ridge chosen by exact leave-one-out) and the plain
average of the two models; ``fit``: the fitted model as it is (``fit`` blends the two itself on
up to 50 rows when its CV says so; a model fitted before that is the network alone).

``transfer``: the paper's real 17 -> 33 kg at 20 rows (the ledger case ``real 17->33kg warm
n=20``): the default warm start, each transfer strategy forced (``--transfer head / full /
affine``) and their averages, and fields fitted on what the 17 kg network leaves on the 20 rows
(a constant, ridge polynomials of degree 1 / 2 and kernel ridge, choices by leave-one-out; the
nominal robot's 17 -> 33 kg displacement with a scale and offset per axis). ``oracle_*``: the
same fields fitted on all 711 training rows of the split (a bound on the field's form, not a
few-shot result).

  python benchmarks/fewshot_probe.py --work /tmp/lw     # -> benchmarks/out/fewshot_probe.json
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
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))
from ledger import SEED_DATA, Runner  # noqa: E402

from cablecal.data.dataset import read_dataset  # noqa: E402
from cablecal.learn.fit import select_rows  # noqa: E402
from cablecal.metrics import error_metrics  # noqa: E402
from cablecal.models.kernel import fit_kernel  # noqa: E402
from cablecal.models.modeldir import load_compensator  # noqa: E402

NEW_CASES = (  # (robot, payload kg, rows, seeds); "real": the real 33 kg splits (split = seed)
    ("default", 33.0, 10, (0, 1, 2)),
    ("default", 33.0, 20, (0, 1, 2)),
    ("default", 33.0, 50, (0, 1, 2)),
    ("wide", 25.0, 30, (0, 1, 2)),
    ("soft", 20.0, 20, (0, 1, 2)),
    ("real", 33.0, 20, (0, 1, 2)),
    ("real", 33.0, 50, (0, 1, 2)),
)


def mae_mm(residual_m: np.ndarray) -> float:
    """Per-axis MAE (mm), as ``evaluate`` reports it."""
    return error_metrics(residual_m)["mae_mm"]


def kernel_ridge(p: np.ndarray, y: np.ndarray):
    """A predictor (M, 3) -> (M, 3): ``fit`` 's kernel ridge field (:mod:`cablecal.models.kernel`)
    on (N, 3) positions p and targets y."""
    return fit_kernel(p, y).error_m


def _poly(p: np.ndarray, deg: int, c: np.ndarray, s: np.ndarray) -> np.ndarray:
    x = (p - c) / s
    cols = [np.ones(len(p))]
    cols += [x[:, i] for i in range(3)] if deg >= 1 else []
    cols += [x[:, i] * x[:, j] for i in range(3) for j in range(i, 3)] if deg >= 2 else []
    cols += (
        [x[:, i] * x[:, j] * x[:, k] for i in range(3) for j in range(i, 3) for k in range(j, 3)]
        if deg >= 3
        else []
    )
    return np.stack(cols, 1)


def _ridge(f: np.ndarray, y: np.ndarray, lam: float) -> np.ndarray:
    a = f.T @ f + lam * np.eye(f.shape[1])
    a[0, 0] -= lam  # the intercept is not shrunk
    return np.linalg.solve(a, f.T @ y)


def ridge_poly(p: np.ndarray, y: np.ndarray, deg: int):
    """A ridge polynomial of degree ``deg`` per axis, the ridge chosen by leave-one-out."""
    c, s = p.mean(0), p.std(0) + 1e-12
    f = _poly(p, deg, c, s)

    def loo(lam: float) -> float:
        keep = lambda i: np.arange(len(f)) != i  # noqa: E731
        errs = [
            np.abs(f[i] @ _ridge(f[keep(i)], y[keep(i)], lam) - y[i]).mean() for i in range(len(f))
        ]
        return float(np.mean(errs))

    lam = min((0.01, 0.1, 0.3, 1.0, 3.0, 10.0, 30.0, 100.0), key=loo)
    b = _ridge(f, y, lam)
    return lambda q: _poly(q, deg, c, s) @ b


def probe_new(runner: Runner, log) -> dict:
    out = {}
    for robot, kg, n, seeds in NEW_CASES:
        if robot == "real" and not SEED_DATA.is_dir():
            continue
        rows = {"network": [], "kernel": [], "average": [], "fit": []}
        for seed in seeds:
            if robot == "real":
                pool, test = runner.real(int(kg), seed)
                name = f"real_{kg:g}kg_split{seed}_n{n}"
            else:
                pool, test = runner.sim(robot, kg, "pool"), runner.sim(robot, kg, "test")
                name = f"{robot}_{kg:g}kg_n{n}_s{seed}"
            model = runner.fit(name, [pool], "--samples", n, "--seed", seed)
            tr, te = read_dataset(pool), read_dataset(test)
            idx = select_rows(len(tr), n, seed)
            comp = load_compensator(model)
            net = comp.network.error_m(te.measured_m)
            kr = kernel_ridge(tr.measured_m[idx], tr.error_m[idx])(te.measured_m)
            rows["network"].append(mae_mm(te.error_m - net))
            rows["fit"].append(mae_mm(te.error_m - comp.error_m(te.measured_m)))
            rows["kernel"].append(mae_mm(te.error_m - kr))
            rows["average"].append(mae_mm(te.error_m - 0.5 * (net + kr)))
        key = f"{robot} {kg:g}kg n={n}"
        out[key] = rows
        log(f"{key:24s} " + "  ".join(f"{k} {np.mean(v):.3f}" for k, v in rows.items()))
    return out


def probe_transfer(runner: Runner, log, splits=(0, 1, 2, 3, 4)) -> dict:
    from cablecal.sim.config import load_robot
    from cablecal.sim.statics import oracle_reach

    if not SEED_DATA.is_dir():
        return {}
    nominal = load_robot(ROOT / "configs" / "default.toml")
    src = runner.fit("real_17kg_all", [runner.real(17, None)], "--seed", 0)
    m17 = load_compensator(src).model
    keys = ["m17 alone", "auto", "head", "full", "affine", "head+full", "head+full+affine"]
    keys += ["+offset", "+poly1", "+poly2", "+kernel", "auto & +poly2", "auto & +kernel"]
    keys += ["+nominal 17->33 kg displacement", "oracle +poly2", "oracle +poly3"]
    res = {k: [] for k in keys}
    for split in splits:
        pool, test = runner.real(33, split)
        tr, te = read_dataset(pool), read_dataset(test)
        idx = select_rows(len(tr), 20, split)
        p, e, pt, et = tr.measured_m[idx], tr.error_m[idx], te.measured_m, te.error_m
        r, f17t = e - m17.error_m(p), m17.error_m(pt)
        pred = {"m17 alone": f17t}
        base = f"real_17to33kg_split{split}_n20"
        pred["auto"] = load_compensator(
            runner.fit(base, [pool], "--init", src, "--samples", 20, "--seed", split)
        ).model.error_m(pt)
        for t in ("head", "full", "affine"):
            m = runner.fit(
                f"{base}_{t}",
                [pool],
                "--init",
                src,
                "--samples",
                20,
                "--seed",
                split,
                "--transfer",
                t,
            )
            pred[t] = load_compensator(m).model.error_m(pt)
        pred["head+full"] = 0.5 * (pred["head"] + pred["full"])
        pred["head+full+affine"] = (pred["head"] + pred["full"] + pred["affine"]) / 3
        pred["+offset"] = f17t + r.mean(0)
        pred["+poly1"] = f17t + ridge_poly(p, r, 1)(pt)
        pred["+poly2"] = f17t + ridge_poly(p, r, 2)(pt)
        pred["+kernel"] = f17t + kernel_ridge(p, r)(pt)
        pred["auto & +poly2"] = 0.5 * (pred["auto"] + pred["+poly2"])
        pred["auto & +kernel"] = 0.5 * (pred["auto"] + pred["+kernel"])

        # e = command - reached: a point that sinks by d under the heavier payload errs by -d
        def disp(cmd):
            return oracle_reach(nominal, cmd, 33.0, randomize_worlds=False) - oracle_reach(
                nominal, cmd, 17.0, randomize_worlds=False
            )

        d, dt = disp(tr.target_m[idx]), disp(te.target_m)
        coef = [
            np.linalg.lstsq(np.c_[np.ones(20), -d[:, a]], r[:, a], rcond=None)[0] for a in range(3)
        ]
        pred["+nominal 17->33 kg displacement"] = f17t + np.stack(
            [c[0] - c[1] * dt[:, a] for a, c in enumerate(coef)], 1
        )
        rall = tr.error_m - m17.error_m(tr.measured_m)
        c, s = tr.measured_m.mean(0), tr.measured_m.std(0)
        for deg in (2, 3):
            b = _ridge(_poly(tr.measured_m, deg, c, s), rall, 1e-6)
            pred[f"oracle +poly{deg}"] = f17t + _poly(pt, deg, c, s) @ b
        for k in keys:
            res[k].append(mae_mm(et - pred[k]))
        log(f"split {split}: auto {res['auto'][-1]:.3f}, +poly2 {res['+poly2'][-1]:.3f}")
    for k in keys:
        log(f"  {k:34s} {np.mean(res[k]):.3f}  ({', '.join(f'{v:.3f}' for v in res[k])})")
    return res


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--work", type=Path, default=None, help="models folder (ledger.py --work)")
    ap.add_argument("--only", choices=("new", "transfer"), default=None)
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "out" / "fewshot_probe.json")
    args = ap.parse_args(argv)
    log = lambda msg: print(msg, flush=True)  # noqa: E731
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="fewshot-") as tmp:
        work = (args.work or Path(tmp)).resolve()
        runner = Runner(ROOT, work, log, resume=True)
        doc = {
            "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
            "metric": "per-axis MAE, mm",
        }
        if args.only in (None, "new"):
            doc["new"] = probe_new(runner, log)
        if args.only in (None, "transfer"):
            doc["transfer"] = probe_transfer(runner, log)
    doc["wall_s"] = round(time.perf_counter() - t0, 1)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(doc, indent=1) + "\n")
    log(f"wrote {args.out} ({doc['wall_s']:.0f} s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
