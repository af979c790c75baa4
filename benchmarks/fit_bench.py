"""Benchmark of ``cablecal fit``: the paper's training recipe vs cablecal's default, on CPU.

Speed (default): on the paper's simulated Mass1 file (robot frame, 20% train / 80% test, seed 0)
  - paper recipe: 3-8-3 tanh MLP, standardised input, output in metres, L1 loss, Adam lr 1e-3
    (eps 1e-7), batch 300, 9,990 epochs (one jitted lax.scan loop); Keras CPU took 554 s on a
    2-core machine (../shared/notes/paper-baselines.md);
  - cablecal default: ``fit_model`` with no options (64x64 tanh, L2 loss, L-BFGS, CV-chosen L2
    prior strength and iterations, final refit), wall time including CV and compilation.
  Each thread setting of ``--threads`` (default "0,1": all cores, then one) runs both recipes in
  a fresh child process with the compile cache off, so the wall times include compilation and
  the rows of the table are measured side by side in one run.
Accuracy (``--accuracy``): the accuracy targets with the paper's real data (tracker frame
registered by a similarity transform fitted on the training rows only):
  real 33 kg full (711/474 split), real 17 -> 33 kg at n = 20, sim Mass1 -> Mass2 at n = 20.

  python benchmarks/fit_bench.py --quick              # make bench: 999 paper epochs, fast fit
  python benchmarks/fit_bench.py --out benchmarks/out/fit_bench.json   # all cores and 1 thread
  python benchmarks/fit_bench.py --accuracy --seeds 5
Skips (exit 0) when ../shared/seed-data is absent. Never writes seed data into the repository.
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
SEED = ROOT.parent / "shared" / "seed-data" / "datasets" / "final"
KERAS_S = 554.0


def sim_file(i: int) -> tuple[np.ndarray, np.ndarray]:
    """(measured, target) (N, 3) m in the robot frame; Unity Y-up (x, y, z) -> (z, -x, y)."""
    a = np.genfromtxt(SEED / f"simulated_kinematicsMass{i}.csv", delimiter=",", names=True)
    conv = lambda x, y, z: np.stack([z, -x, y], 1)  # noqa: E731
    return conv(a["x"], a["y"], a["z"]), conv(a["tx"], a["ty"], a["tz"])


def real_file(kg: int) -> tuple[np.ndarray, np.ndarray]:
    """(measured in tracker frame, target in robot frame) (N, 3) m; files are mm, no header."""
    a = np.loadtxt(SEED / f"real_{kg}kg.csv", delimiter=",") / 1000.0
    return a[:, :3], a[:, 3:]


def split(n: int, frac: float, seed: int) -> tuple[np.ndarray, np.ndarray]:
    p = np.random.default_rng(seed).permutation(n)
    k = int(round(frac * n))
    return p[:k], p[k:]


def paper_recipe(x_tr, e_tr, x_te, e_te, epochs: int) -> dict:
    """3-8-3 tanh, Adam 1e-3, L1, batch 300: wall time (s, incl. compile) and test MAE (mm)."""
    import jax
    import jax.numpy as jnp
    from flax import nnx

    from cablecal.learn.trainloop import LoopSpec, Problem, run_loop
    from cablecal.models.mlp import ModelConfig, create_model
    from cablecal.models.modeldir import template_state
    from cablecal.models.scaler import Scaler

    cfg = ModelConfig((8,), "tanh")
    sc = Scaler.fit(x_tr)
    g, _ = template_state(cfg, 1)
    p0 = jax.tree.map(lambda a: a[None], nnx.split(create_model(cfg, 0))[1])
    zero = jax.tree.map(jnp.zeros_like, p0)
    mask = jax.tree.map(lambda a: jnp.float32(1.0), jax.tree.map(lambda a: a[0], p0))
    spec = LoopSpec(
        optimizer="adam",
        loss="l1",
        steps=epochs,
        chunk=max(1, epochs // 10),
        lr=1e-3,
        batch=300,
        decay=False,
    )
    w, lam = np.ones((1, len(x_tr))), np.zeros(1)
    t0 = time.perf_counter()
    p, _ = run_loop(g, Problem(p0, zero, mask, sc.transform(x_tr), e_tr, w, lam), spec)
    jax.block_until_ready(p)
    wall = time.perf_counter() - t0
    pred = np.asarray(
        nnx.merge(g, jax.tree.map(lambda a: a[0], p))(jnp.asarray(sc.transform(x_te), jnp.float32))
    )
    return {
        "seconds": wall,
        "epochs": epochs,
        "test_mae_mm": float(np.abs(e_te - pred).mean() * 1e3),
    }


def default_recipe(x_tr, t_tr, x_te, t_te, **kw) -> dict:
    from cablecal.data.dataset import Dataset
    from cablecal.learn.fit import fit_model
    from cablecal.models.modeldir import load_compensator

    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        r = fit_model(Dataset(t_tr, x_tr), out_dir=Path(tmp) / "m", **kw)
        wall = time.perf_counter() - t0
        c = load_compensator(Path(tmp) / "m")
        mae = float(np.abs((t_te - x_te) - c.error_m(x_te)).mean() * 1e3)
        lin = float(np.abs((t_te - x_te) - c.linear_error_m(x_te)).mean() * 1e3)
    return {
        "seconds": wall,
        "test_mae_mm": mae,
        "linear_test_mae_mm": lin,
        "strategy": r["strategy"],
        "cv_mm": r["cv"]["candidates_mm"],
        "options": kw,
    }


def speed_one(quick: bool) -> dict:
    """Both recipes in this process (its CPU threads are set before JAX starts)."""
    m, t = sim_file(1)
    tr, te = split(len(m), 0.2, 0)
    epochs = 999 if quick else 9990
    paper = paper_recipe(m[tr], t[tr] - m[tr], m[te], t[te] - m[te], epochs)
    kw = {"epochs": 200} if quick else {}
    ours = default_recipe(m[tr], t[tr], m[te], t[te], **kw)
    est = paper["seconds"] * (9990 / epochs)
    return {
        "rows_train": len(tr),
        "rows_test": len(te),
        "paper_recipe": paper,
        "cablecal_default": ours,
        "keras_reference_s": KERAS_S,
        "paper_recipe_speedup_vs_keras": KERAS_S / est,
        "quick": quick,
    }


def speed(quick: bool, threads: list[int]) -> dict:
    """``speed_one`` in one fresh child process per thread setting (0 = all cores), in turn."""
    out: dict = {}
    for th in threads:
        with tempfile.TemporaryDirectory() as tmp:
            res = Path(tmp) / "speed.json"
            cmd = [sys.executable, __file__, "--speed-child", str(res), "--threads", str(th)]
            if quick:
                cmd.append("--quick")
            env = dict(os.environ, CABLECAL_JAX_CACHE="0")
            subprocess.run(cmd, check=True, env=env)
            out[str(th)] = json.loads(res.read_text())
    return out


def accuracy(seeds: int) -> dict:
    from cablecal.data.registration import apply_transform, register
    from cablecal.learn.fit import select_rows

    out: dict = {}
    tr, te = split(1185, 0.6, 0)
    reg = {}
    with tempfile.TemporaryDirectory() as tmp:
        for kg in (17, 33):
            meas, targ = real_file(kg)
            T = register(targ[tr], meas[tr], mode="similarity")
            m = apply_transform(T, meas)
            reg[kg] = (meas, targ)
            r = default_recipe(m[tr], targ[tr], m[te], targ[te])
            out[f"real_{kg}kg_full"] = r
            print(f"real {kg} kg full: {r['test_mae_mm']:.3f} mm", file=sys.stderr, flush=True)
        from cablecal.data.dataset import Dataset
        from cablecal.learn.fit import fit_model

        meas17, targ17 = reg[17]
        T = register(targ17[tr], meas17[tr], mode="similarity")
        fit_model(Dataset(targ17[tr], apply_transform(T, meas17[tr])), out_dir=f"{tmp}/m17")
        m1, t1 = sim_file(1)
        s1, _ = split(len(m1), 0.2, 0)
        fit_model(Dataset(t1[s1], m1[s1]), out_dir=f"{tmp}/sim1")
        m2, t2 = sim_file(2)
        s2tr, s2te = split(len(m2), 0.2, 0)
        meas33, targ33 = reg[33]
        cases = {
            "real_17_to_33_n20": (f"{tmp}/m17", tr, te),
            "sim_mass1_to_mass2_n20": (f"{tmp}/sim1", s2tr, s2te),
        }
        for name, (src, pool, test) in cases.items():
            res: dict = {}
            for s in range(seeds):
                idx = pool[select_rows(len(pool), 20, s)]
                if name.startswith("real"):
                    T = register(targ33[idx], meas33[idx], mode="similarity")
                    mm, tt = apply_transform(T, meas33), targ33
                else:
                    mm, tt = m2, t2
                for strat in ("auto", "offset", "affine", "head", "full", "scratch"):
                    kw = {} if strat == "scratch" else {"init": src, "transfer": strat}
                    r = default_recipe(mm[idx], tt[idx], mm[test], tt[test], seed=s, **kw)
                    res.setdefault(strat, []).append(r["test_mae_mm"])
                    if strat == "auto":
                        res.setdefault("auto_choice", []).append(r["strategy"])
            out[name] = {
                k: (
                    v
                    if k == "auto_choice"
                    else {"mean": float(np.mean(v)), "std": float(np.std(v)), "per_seed": v}
                )
                for k, v in res.items()
            }
            print(name, json.dumps(out[name]), file=sys.stderr, flush=True)
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="999 paper epochs, short default fit")
    ap.add_argument("--accuracy", action="store_true", help="accuracy targets")
    ap.add_argument("--seeds", type=int, default=5, help="seeds for the n = 20 transfers")
    ap.add_argument(
        "--threads",
        default="0,1",
        help="CPU thread settings to time side by side (0 = all cores), e.g. 0,1",
    )
    ap.add_argument("--speed-child", type=Path, help=argparse.SUPPRESS)
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "out" / "fit_bench.json")
    args = ap.parse_args()
    if not SEED.is_dir():
        print(f"skipped: {SEED} not found (the paper's data is not shipped)")
        return 0
    os.environ.setdefault("JAX_PLATFORMS", "cpu")
    sys.path.insert(0, str(ROOT))
    from cablecal.threads import available_cpus, limit_cpu_threads

    if args.speed_child is not None:
        n = limit_cpu_threads(int(args.threads))
        r = speed_one(args.quick)
        r["cpus"] = n
        args.speed_child.write_text(json.dumps(r))
        return 0
    result = {
        "machine": f"{platform.node()} {platform.processor() or platform.machine()}, "
        f"{available_cpus()} CPUs",
        "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
    }
    if args.accuracy:
        result["accuracy"] = accuracy(args.seeds)
    else:
        threads = [int(v) for v in args.threads.split(",") if v.strip()]
        result["speed"] = runs = speed(args.quick, threads)
        print(f"{'recipe':<36}{'threads':>8}{'wall s':>10}{'x Keras':>9}{'test MAE mm':>13}")
        keras = "Keras 3-8-3 (reference, 9990 ep)"
        print(f"{keras:<36}{2:>8}{KERAS_S:>10.1f}{1:>9}{'0.76-0.85':>13}")
        for sp in runs.values():
            p = sp["paper_recipe"]
            label = f"paper 3-8-3 in JAX ({p['epochs']} ep)"
            print(
                f"{label:<36}{sp['cpus']:>8}{p['seconds']:>10.2f}"
                f"{sp['paper_recipe_speedup_vs_keras']:>9.0f}{p['test_mae_mm']:>13.3f}"
            )
        for sp in runs.values():
            d = sp["cablecal_default"]
            print(
                f"{'cablecal default (64x64 L-BFGS+CV)':<36}{sp['cpus']:>8}{d['seconds']:>10.2f}"
                f"{KERAS_S / d['seconds']:>9.0f}{d['test_mae_mm']:>13.3f}"
            )
        sp = next(iter(runs.values()))
        print(
            f"({sp['rows_train']} train rows, {sp['rows_test']} test rows; "
            "x Keras of a --quick run is extrapolated to 9,990 epochs)"
        )
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=2) + "\n")
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
