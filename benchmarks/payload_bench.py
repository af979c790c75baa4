"""Payload-aware models: zero-shot accuracy at payloads never measured, and warm starts.

Simulated default robot (``simulate --config default``): training payloads 5, 17, 33 kg
(``--rows`` each, seed 0), fresh test sets (seed 1). Per-axis MAE on the test rows, mm:

  zero-shot      the payload-aware model of 5/17/33 kg at 11 and 25 kg (no rows of those)
  own fit        a payload-free model fitted on ``--rows`` rows of that payload itself
  blend          the mass-weighted blend of the two neighbouring single-payload models,
                 e(p) = w e_lo(p) + (1 - w) e_hi(p), w = (m_hi - m) / (m_hi - m_lo)
  node blend     the single-payload models of 5, 17 and 33 kg combined with the weights the
                 payload-aware network uses (``payload_basis``, family 1, m, 1/m through
                 those nodes): what the network's payload curve gives with its node fields
                 fitted separately, so zero-shot minus node blend is the cost of the shared fit
  warm 40 kg     20 rows of 40 kg (outside the range): the payload-aware model warm-started
                 (auto) vs single-payload transfer from the nearest payload (33 kg, auto)

With ``--physics``, the same comparisons on the identified physics: ``identify`` of the 5 / 17 /
33 kg files jointly (``--identify-rows`` of them, robot frame) from the default config, then

  physics only   the identified robot's own correction (``evaluate ROBOT.toml``)
  zero-shot      ``fit 5 17 33 --physics ROBOT.toml``: a payload-aware residual on the physics
  own fit        ``fit OWN --physics ROBOT.toml`` on 2,000 rows of that payload
  blend          the mass-weighted blend of the neighbours' ``--physics`` models

The simulator's physics is the identified model's own class (straight or sagging elastic cables,
pulleys, winch scale and homing), so this is the best case for the physics.

Paper's real robot (``../shared/seed-data``, skipped when absent): 5 kg (the 343 rows copied
from the 33 kg file dropped), 17 and 33 kg, each file registered to the robot frame by its own
similarity transform (``--frames per-file``) or all by the one fitted on 33 kg (``shared``).
17 kg zero-shot from a payload-aware model of 5 + 33 kg, beside the blend of the 5 and 33 kg
models and n = 20 transfers to 17 kg; test = the 474 rows of paper_repro's split 0. With
``--physics``, also the physics identified on the 5 and 33 kg files (registered, Huber loss)
under a payload-aware residual, beside the blend of the two single-payload ``--physics`` models.

  python benchmarks/payload_bench.py                      # 2,000 rows per payload, 3 seeds
  python benchmarks/payload_bench.py --rows 500 --seeds 1 # quicker
  python benchmarks/payload_bench.py --physics --skip-plain --skip-real  # the physics part only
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

TRAIN_KG = (5.0, 17.0, 33.0)
ZERO_SHOT_KG = (11.0, 25.0)
OUTSIDE_KG = 40.0
REAL_IDENTIFY_ROWS = 600


def mae_mm(ds, pred_m: np.ndarray) -> float:
    return float(np.abs(ds.error_m - pred_m).mean() * 1e3)


def blend_weight(kg: float, lo: float, hi: float) -> float:
    """Weight of the lighter neighbour in the mass-weighted blend at ``kg``."""
    return (hi - kg) / (hi - lo)


def node_weights(kg: float) -> np.ndarray:
    """(3,) weights of the payload-aware network's curve through ``TRAIN_KG`` at ``kg``."""
    import jax.numpy as jnp

    from cablecal.models.mlp import payload_basis

    # the family 1, q, 1/q is closed under q -> c q: nodes in kg give the weights of q = m/m_ref
    return np.asarray(payload_basis(jnp.asarray([kg]), "inverse", TRAIN_KG), np.float64)[0]


def simulate(work: Path, rows: int, test_rows: int) -> dict:
    from cablecal.data.dataset import read_dataset
    from cablecal.sim.config import load_robot
    from cablecal.sim.simulate import simulate_datasets

    robot = load_robot("default")
    simulate_datasets(robot, out_dir=work / "train", payloads_kg=list(TRAIN_KG), samples=rows)
    other = [*ZERO_SHOT_KG, OUTSIDE_KG]
    simulate_datasets(robot, out_dir=work / "train", payloads_kg=other, samples=rows, seed=0)
    test_kg = [*ZERO_SHOT_KG, 17.0, OUTSIDE_KG]
    simulate_datasets(
        robot, out_dir=work / "test", payloads_kg=test_kg, samples=test_rows, seed=1, prefix="test"
    )
    name = lambda kg: f"{kg:g}kg.csv"  # noqa: E731
    return {
        "train": {kg: work / "train" / f"sim_{name(kg)}" for kg in [*TRAIN_KG, *other]},
        "test": {kg: read_dataset(work / "test" / f"test_{name(kg)}") for kg in test_kg},
    }


def warm_starts(pool, test, init_aware, init_single, seeds: int, work: Path) -> dict:
    """Test MAE (mm) of 20-row warm starts (auto) from each source, per seed, with the chosen
    strategy and its hyperparameters."""
    from cablecal.learn.fit import fit_model
    from cablecal.models.modeldir import load_compensator

    out = {"payload-aware": [], "single": [], "choice": [], "hyper": []}
    for s in range(seeds):
        for key, init in (("payload-aware", init_aware), ("single", init_single)):
            d = work / f"warm_{key}_{s}"
            fit_model(pool, out_dir=d, init=init, samples=20, seed=s)
            comp = load_compensator(d)
            kg = test.payload_kg if comp.payload_aware else None
            out[key].append(mae_mm(test, comp.error_m(test.measured_m, kg)))
            out["choice"].append(f"{key}:{comp.meta['strategy']}")
            out["hyper"].append(comp.meta["hyper"])  # steps 0: the source unchanged
    return out


def fit_singles(data: dict, work: Path, prefix: str, fit_s: dict, log, options=None) -> dict:
    """Single-payload models of the training and zero-shot payloads (their wall times in
    ``fit_s``), by payload."""
    from cablecal.data.dataset import read_dataset
    from cablecal.learn.fit import fit_model
    from cablecal.models.modeldir import load_compensator

    single = {}
    for kg in [*TRAIN_KG, *ZERO_SHOT_KG]:
        t1 = time.time()
        out = work / f"{prefix}_{kg:g}"
        fit_model(read_dataset(data["train"][kg]), out_dir=out, options=options)
        single[kg] = load_compensator(out)
        fit_s[f"single {kg:g} kg"] = time.time() - t1
        log(f"single {kg:g} kg fit ({prefix}): {time.time() - t1:.0f} s")
    return single


def sim_part(work: Path, data: dict, seeds: int, log) -> dict:
    from cablecal.data.dataset import read_dataset
    from cablecal.learn.fit import fit_files
    from cablecal.models.modeldir import load_compensator

    t1 = time.time()
    rep = fit_files([data["train"][kg] for kg in TRAIN_KG], out_dir=work / "m_aware")
    aware = load_compensator(work / "m_aware")
    res: dict = {"fit_s": {"payload-aware": time.time() - t1}, "cv": rep["cv"]["method"]}
    log(f"payload-aware fit: {res['fit_s']['payload-aware']:.0f} s, {res['cv']}")
    single = fit_singles(data, work, "m", res["fit_s"], log)
    res["zero_shot"] = {}
    for kg in [*ZERO_SHOT_KG, 17.0, OUTSIDE_KG]:
        te = data["test"][kg]
        row = {"payload-aware": mae_mm(te, aware.error_m(te.measured_m, kg))}
        if kg in single:
            row["own fit"] = mae_mm(te, single[kg].error_m(te.measured_m))
        if kg in ZERO_SHOT_KG:
            i = int(np.searchsorted(TRAIN_KG, kg))
            lo, hi = TRAIN_KG[i - 1], TRAIN_KG[i]
            w = blend_weight(kg, lo, hi)
            pred = w * single[lo].error_m(te.measured_m) + (1 - w) * single[hi].error_m(
                te.measured_m
            )
            row["blend"] = mae_mm(te, pred)
            row["blend_of"] = [lo, hi, w]
        if kg not in TRAIN_KG:
            wn = node_weights(kg)
            pred = sum(
                wj * single[n].error_m(te.measured_m) for wj, n in zip(wn, TRAIN_KG, strict=True)
            )
            row["node blend"] = mae_mm(te, pred)
            row["node_weights"] = [float(v) for v in wn]
        row["raw"] = float(np.abs(te.error_m).mean() * 1e3)
        res["zero_shot"][f"{kg:g}"] = row
        log(f"{kg:g} kg: {row}")
    pool = read_dataset(data["train"][OUTSIDE_KG])
    res["warm_40kg_n20"] = warm_starts(
        pool, data["test"][OUTSIDE_KG], work / "m_aware", work / "m_33", seeds, work
    )
    log(f"warm 40 kg: {res['warm_40kg_n20']}")
    return res


def physics_part(work: Path, data: dict, identify_rows: int, log) -> dict:
    """Zero-shot, own fit and blend with the jointly identified physics underneath."""
    from cablecal.identify.run import identify_robot
    from cablecal.learn.fit import fit_files
    from cablecal.learn.options import FitOptions
    from cablecal.models.modeldir import load_compensator
    from cablecal.models.prior import load_prior

    t0 = time.time()
    robot = work / "robot.toml"
    rep = identify_robot(
        [data["train"][kg] for kg in TRAIN_KG],
        config="default",
        out=robot,
        frame="none",
        folds=0,
        samples=identify_rows,
    )
    res: dict = {
        "identify_s": time.time() - t0,
        "identify_rows": identify_rows,
        "identify_fit_physics_mm": rep["metrics"]["fit"]["physics"]["mae_mm"],
        "fit_s": {},
    }
    log(f"identified ({res['identify_s']:.0f} s): {res['identify_fit_physics_mm']:.4f} mm")
    prior = load_prior(robot, "robot")
    opts = FitOptions(physics=str(robot))
    t1 = time.time()
    rep = fit_files([data["train"][kg] for kg in TRAIN_KG], out_dir=work / "p_aware", options=opts)
    aware = load_compensator(work / "p_aware")
    res["fit_s"]["payload-aware"] = time.time() - t1
    res["cv"] = rep["cv"]["method"]
    log(f"payload-aware physics fit: {res['fit_s']['payload-aware']:.0f} s, {res['cv']}")
    single = fit_singles(data, work, "p", res["fit_s"], log, opts)
    res["zero_shot"] = {}
    for kg in [*ZERO_SHOT_KG, 17.0, OUTSIDE_KG]:
        te = data["test"][kg]
        x = te.measured_m
        row = {
            "raw": float(np.abs(te.error_m).mean() * 1e3),
            "physics only": mae_mm(te, prior.error_m(x, kg)),
            "payload-aware": mae_mm(te, aware.error_m(x, kg)),
        }
        if kg in single:
            row["own fit"] = mae_mm(te, single[kg].error_m(x))
        if kg in ZERO_SHOT_KG:
            i = int(np.searchsorted(TRAIN_KG, kg))
            lo, hi = TRAIN_KG[i - 1], TRAIN_KG[i]
            w = blend_weight(kg, lo, hi)
            row["blend"] = mae_mm(te, w * single[lo].error_m(x) + (1 - w) * single[hi].error_m(x))
        res["zero_shot"][f"{kg:g}"] = row
        log(f"{kg:g} kg (physics): {row}")
    return res


def read_real(work: Path, frames: str) -> dict:
    """The three real files in the robot frame (m), 5 kg without the copied rows."""
    from cablecal.data.importing import ImportOptions, import_file, read_external

    lines33 = set((SEED_DATA / "real_33kg.csv").read_text().splitlines())
    lines5 = (SEED_DATA / "real_5kg.csv").read_text().splitlines()
    kept = [ln for ln in lines5 if ln not in lines33]
    clean5 = work / "real_5kg_clean.csv"
    clean5.write_text("\n".join(kept) + "\n")
    src = {5.0: clean5, 17.0: SEED_DATA / "real_17kg.csv", 33.0: SEED_DATA / "real_33kg.csv"}
    shared = None
    if frames == "shared":
        shared = work / "T33.json"
        opts = ImportOptions(layout="paper-real", register="similarity", save_transform=shared)
        import_file(src[33.0], out=work / "real33_robot.csv", options=opts)
    out = {}
    for kg, path in src.items():
        opts = ImportOptions(
            layout="paper-real",
            payload_kg=kg,
            register="similarity" if shared is None else None,
            transform=shared,
        )
        out[kg] = read_external(path, opts)
    return {"data": out, "dropped_5kg_rows": len(lines5) - len(kept)}


def real_physics(work: Path, paths: list[Path], data: dict, test, log) -> dict:
    """17 kg zero-shot with physics identified on the 5 and 33 kg files (robot frame as
    registered, Huber loss, ``REAL_IDENTIFY_ROWS`` rows), beside the blend of the two
    single-payload ``--physics`` models and the physics alone."""
    from cablecal.identify.run import identify_robot
    from cablecal.learn.fit import fit_files, fit_model
    from cablecal.learn.options import FitOptions
    from cablecal.models.modeldir import load_compensator
    from cablecal.models.prior import load_prior

    robot = work / "robot_5_33.toml"
    t0 = time.time()
    rep = identify_robot(
        paths,
        config="default",
        out=robot,
        frame="none",
        folds=0,
        samples=REAL_IDENTIFY_ROWS,
        loss="huber",
        max_iterations=200,
    )
    opts = FitOptions(physics=str(robot))
    fit_files(paths, out_dir=work / "rp_aware", options=opts)
    for kg in (5.0, 33.0):
        fit_model(data[kg], out_dir=work / f"rp_{kg:g}", options=opts)
    aware = load_compensator(work / "rp_aware")
    m5, m33 = load_compensator(work / "rp_5"), load_compensator(work / "rp_33")
    w, x = blend_weight(17.0, 5.0, 33.0), test.measured_m
    res = {
        "identify_fit_physics_mm": rep["metrics"]["fit"]["physics"]["mae_mm"],
        "physics_only": mae_mm(test, load_prior(robot, "robot").error_m(x, 17.0)),
        "zero_shot": mae_mm(test, aware.error_m(x, 17.0)),
        "zero_shot_strategy": aware.meta["strategy"],
        "blend": mae_mm(test, w * m5.error_m(x) + (1 - w) * m33.error_m(x)),
        "blend_strategies": [m5.meta["strategy"], m33.meta["strategy"]],
        "wall_s": time.time() - t0,
    }
    log(f"real physics: {res}")
    return res


def real_part(work: Path, seeds: int, frames: str, log, physics: bool = False) -> dict:
    from cablecal.data.dataset import write_dataset
    from cablecal.learn.fit import fit_files, fit_model
    from cablecal.models.modeldir import load_compensator

    real = read_real(work, frames)
    data = real["data"]
    perm = np.random.default_rng(0).permutation(len(data[17.0]))  # paper_repro's split 0
    pool, test = data[17.0].subset(np.sort(perm[:711])), data[17.0].subset(np.sort(perm[711:]))
    paths = []
    for kg in (5.0, 33.0):
        paths.append(write_dataset(work / f"real_{kg:g}.csv", data[kg]))
        fit_model(data[kg], out_dir=work / f"r_{kg:g}")
    fit_files(paths, out_dir=work / "r_aware")
    aware = load_compensator(work / "r_aware")
    m5, m33 = load_compensator(work / "r_5"), load_compensator(work / "r_33")
    w = blend_weight(17.0, 5.0, 33.0)
    x = test.measured_m
    res = {
        "frames": frames,
        "dropped_5kg_rows": real["dropped_5kg_rows"],
        "rows": {f"{kg:g}": len(d) for kg, d in data.items()},
        "test_rows": len(test),
        "raw": float(np.abs(test.error_m).mean() * 1e3),
        "zero_shot": mae_mm(test, aware.error_m(x, 17.0)),
        "zero_shot_all_rows": mae_mm(data[17.0], aware.error_m(data[17.0].measured_m, 17.0)),
        "blend": mae_mm(test, w * m5.error_m(x) + (1 - w) * m33.error_m(x)),
        "single_5kg_at_17": mae_mm(test, m5.error_m(x)),
        "single_33kg_at_17": mae_mm(test, m33.error_m(x)),
    }
    log(f"real ({frames}): {res}")
    if physics:
        res["physics"] = real_physics(work, paths, data, test, log)
    res["n20"] = warm_starts(pool, test, work / "r_aware", work / "r_33", seeds, work)
    log(f"real n = 20: {res['n20']}")
    return res


def _stat(v: list[float]) -> str:
    return f"{np.mean(v):.3f} ± {np.std(v):.3f}"


def report(doc: dict) -> None:
    sim = doc.get("sim")
    if sim:
        print(f"\nsimulated default robot, {doc['rows']} rows per payload, CV: {sim['cv']}")
        print(
            f"{'payload':>8s} {'raw':>7s} {'zero-shot':>10s} {'own fit':>8s} {'blend':>8s} "
            f"{'node blend':>10s}"
        )
        for kg, r in sim["zero_shot"].items():
            own, blend, nodes = r.get("own fit"), r.get("blend"), r.get("node blend")
            f = lambda v, k=8: f"{v:{k}.3f}" if v is not None else f"{'-':>{k}s}"  # noqa: E731
            print(
                f"{kg:>6s}kg {r['raw']:7.2f} {r['payload-aware']:10.3f} {f(own)} {f(blend)} "
                f"{f(nodes, 10)}"
            )
        w = sim["warm_40kg_n20"]
        print(
            f"40 kg, n = 20: payload-aware warm start {_stat(w['payload-aware'])} mm, "
            f"single-payload transfer from 33 kg {_stat(w['single'])} mm ({w['choice']})"
        )
    phys = doc.get("physics")
    if phys:
        print(
            f"\nwith the physics identified on {phys['identify_rows']} rows of 5/17/33 kg "
            f"(fit {phys['identify_fit_physics_mm']:.4f} mm), CV: {phys['cv']}"
        )
        head = ("raw", 7), ("physics", 8), ("zero-shot", 10), ("own fit", 8), ("blend", 8)
        print(f"{'payload':>8s} " + " ".join(f"{h:>{k}s}" for h, k in head))
        for kg, r in phys["zero_shot"].items():
            own, blend = r.get("own fit"), r.get("blend")
            f = lambda v: f"{v:8.3f}" if v is not None else f"{'-':>8s}"  # noqa: E731
            print(
                f"{kg:>6s}kg {r['raw']:7.2f} {r['physics only']:8.3f} {r['payload-aware']:10.3f} "
                f"{f(own)} {f(blend)}"
            )
    for r in doc.get("real", []):
        print(
            f"\nreal 17 kg ({r['frames']} frames, {r['test_rows']} test rows, raw {r['raw']:.2f} "
            f"mm): zero-shot {r['zero_shot']:.3f}, blend 5/33 {r['blend']:.3f}, 5 kg model "
            f"{r['single_5kg_at_17']:.3f}, 33 kg model {r['single_33kg_at_17']:.3f}; n = 20: "
            f"payload-aware {_stat(r['n20']['payload-aware'])}, from 33 kg "
            f"{_stat(r['n20']['single'])} ({r['n20']['choice']})"
        )
        if "physics" in r:
            q = r["physics"]
            print(
                f"  with physics of 5 + 33 kg: physics only {q['physics_only']:.3f}, zero-shot "
                f"{q['zero_shot']:.3f} ({q['zero_shot_strategy']}), blend {q['blend']:.3f}"
            )


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--rows", type=int, default=2000, help="simulated rows per payload")
    ap.add_argument("--test-rows", type=int, default=1000)
    ap.add_argument("--seeds", type=int, default=3, help="seeds of the n = 20 warm starts")
    ap.add_argument("--frames", default="per-file,shared", help="real data: per-file, shared")
    ap.add_argument("--skip-sim", action="store_true", help="no simulated robot at all")
    ap.add_argument("--skip-plain", action="store_true", help="simulated: no payload-free part")
    ap.add_argument("--physics", action="store_true", help="the physics parts too")
    ap.add_argument("--identify-rows", type=int, default=600, help="rows identify uses")
    ap.add_argument("--skip-real", action="store_true")
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "out" / "payload_bench.json"))
    args = ap.parse_args()
    t0 = time.time()

    def log(msg: str) -> None:
        print(f"[{time.time() - t0:6.0f} s] {msg}", flush=True)

    doc: dict = {"rows": args.rows, "test_rows": args.test_rows, "seeds": args.seeds}
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        if not args.skip_sim and not (args.skip_plain and not args.physics):
            data = simulate(work / "sim", args.rows, args.test_rows)
            log("simulated")
            if not args.skip_plain:
                doc["sim"] = sim_part(work / "sim", data, args.seeds, log)
            if args.physics:
                doc["physics"] = physics_part(work / "sim", data, args.identify_rows, log)
        if not args.skip_real and SEED_DATA.is_dir():
            doc["real"] = []
            for frames in args.frames.split(","):
                (work / frames).mkdir()
                part = real_part(work / frames, args.seeds, frames, log, args.physics)
                doc["real"].append(part)
        elif not args.skip_real:
            log(f"real data skipped: {SEED_DATA} not found")
    doc["wall_s"] = time.time() - t0
    report(doc)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(doc, indent=1, default=float) + "\n")
    print(f"\nwrote {out} ({doc['wall_s']:.0f} s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
