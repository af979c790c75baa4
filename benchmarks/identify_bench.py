"""Physical identification (``cablecal identify``): known parameters back from a simulated
sagging robot, and the physics-only fit of the paper's real 33 kg robot.

A. Simulated default robot with sagging cables. The true robot is ``configs/default.toml`` with
   its ``[errors]`` kept and ``[cable] weight_n_per_m = 0.34``. Assumption: a 3 mm 7x19
   galvanised steel wire rope (about 0.035 kg/m, so 0.34 N/m; minimum breaking load about 5 kN,
   more than ten times the largest tension a 33 kg payload puts on one cable). That is the heavy
   end of what a 5-33 kg robot would use: a Dyneema rope of the same strength weighs about a
   quarter of it. The config's EA (6e4 N) is kept as it is. A real steel rope of 3 mm is
   stiffer (about 4e5 N). The nominal config that ``identify`` starts from is the same robot
   without ``[errors]``, with EA 10 % low (5.4e4 N) and the cable weight 40 % low (0.2 N/m).
   Every group is free (``frame none``: the simulated data is in the robot frame). Training data:
   ``simulate`` (MJX settle with the catenary force, tracker noise from the config: 20 um +
   5 um/m) at 5 kg and 33 kg, 100 uniform targets each (200 rows, seed 1). Test data: 500 fresh
   uniform targets per payload (seed 2). Reported: the largest anchor position error (mm), the
   largest winch homing error (mm), the EA error (%), the cable weight, and the physics-only MAE
   on the test rows (``evaluate_robot``, command space) beside raw and linear (an affine fit on
   each payload's 100 training rows).

B. The paper's real 33 kg robot (``../shared/seed-data``; skipped when it is absent, never
   copied). The file is imported with the ``paper-real`` layout in the tracker frame (register
   none, payload 33 kg) and split as in ``paper_repro.py`` (split 0: 711 training rows, 474
   test rows). ``identify`` runs with ``frame fit`` (a rigid tracker -> robot frame is fitted
   with the physics) and ``folds 0`` (the test rows are the hold-out). The variants change one
   thing at a time: the cable model (straight vs sag free), the pulleys, fixed groups, the loss
   and the priors. For each: the test MAE of physics beside raw (after a rigid registration
   fitted on the training rows: the frame alone) and linear (an affine fit on the training
   rows), the fit's noise level and its wall time. The main fit's parameter table (estimate,
   nominal, se) is printed, then where its test residual is (MAE per grid column x) beside the
   raw data's steps between grid neighbours. Default variants: main, straight, sag, nopulley,
   huber, fixgeo, fixea, nocurve (the winch curve held at 0: linear winches). ``left`` and
   ``right`` identify and test each side of the jump in the real data between the grid columns
   x = 0 and x = 0.58 m on its own (x <= 0, x >= 1.17 m). ``loose`` (the winch, EA and
   pulley priors ten times wider, up to 300 iterations a round) is run only when named: on
   2026-12-15 (linear winches) it took 161 iterations (5 min) to 5.17 mm on the test rows,
   but its anchors moved 5-7 cm inwards in x and up to 19 mm in y, so the identified config
   fails the check that the anchors' hull encloses the workspace (1 cm tolerance) and
   ``identify`` refuses to write it.

  python benchmarks/identify_bench.py                       # A and the default B variants
  python benchmarks/identify_bench.py --quick               # A, B main + straight cables only
  python benchmarks/identify_bench.py --part real --variants main,loose
  python benchmarks/identify_bench.py --out /tmp/identify_bench.json
"""

from __future__ import annotations

import argparse
import copy
import json
import math
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
SEED_DATA = ROOT.parent / "shared" / "seed-data" / "datasets" / "final"
sys.path.insert(0, str(ROOT))

WEIGHT_N_PER_M = 0.34  # 3 mm 7x19 steel wire rope, 0.035 kg/m
EA_GUESS_REL = 0.9  # the nominal EA is 10 % low
WEIGHT_GUESS_N_PER_M = 0.2  # the nominal cable weight is 40 % low
SIM_PAYLOADS_KG = (5.0, 33.0)
TARGETS = {"anchor_mm": 1.0, "homing_mm": 0.5, "ea_pct": 2.0, "real_physics_mae_mm": 5.0}

LOOSE = {  # ten times the default spreads of the groups the main fit pushes against
    "winch_scale": 0.02,
    "winch_homing_m": 0.05,
    "ea_rel": 3.0,
    "pulley_radius_m": 0.1,
}
# name -> (label, config change, identify options)
VARIANTS: dict[str, tuple[str, dict[str, Any], dict[str, Any]]] = {
    "main": ("all groups free, weight from 0 (default config)", {}, {}),
    "straight": ("straight cables (--fix weight)", {}, {"fix": ["weight"]}),
    "sag": (
        f"sag free from {WEIGHT_N_PER_M} N/m",
        {"cable": {"weight_n_per_m": WEIGHT_N_PER_M}},
        {},
    ),
    "nopulley": (
        "no pulleys (radius 0, --fix pulley)",
        {"frame": {"pulley_radius_m": 0.0}},
        {"fix": ["pulley"]},
    ),
    "huber": ("huber loss", {}, {"loss": "huber"}),
    "loose": (
        "winch, EA, pulley priors x10 (--prior)",
        {},
        {"priors": LOOSE, "max_iterations": 300},
    ),
    "fixgeo": ("anchors and offset fixed (--fix anchor,attach)", {}, {"fix": ["anchor", "attach"]}),
    "nocurve": ("linear winches (--fix curve)", {}, {"fix": ["curve"]}),
    "hubernocurve": ("huber loss, linear winches", {}, {"loss": "huber", "fix": ["curve"]}),
    "left": ("left half only (target x <= 0)", {"workspace": {"hi_m": [0.01, 1.5, 1.2]}}, {}),
    "right": (
        "right half only (target x >= 1.17 m)",
        {"workspace": {"lo_m": [1.0, -1.5, 0.0]}},
        {},
    ),
    "fixea": ("EA fixed at the nominal 6e4 N (--fix ea)", {}, {"fix": ["ea"]}),
}
DEFAULT_VARIANTS = ("main", "nocurve", "straight", "sag", "nopulley", "huber", "fixgeo", "fixea")
SIDES = {"left": (-np.inf, 0.01), "right": (1.0, np.inf)}
"""Target x ranges (m) of the half-workspace variants: each side of the jump between the grid
columns x = 0 and x = 0.58 m (the column x = 0.58 m, where the jump's place varies with y, is
left out), identified and tested on its own; the nominal config's workspace is that side's (the
identified anchors must enclose the workspace the data cover, not the other side's)."""
QUICK_VARIANTS = ("main", "straight")


def write_config(cfg: dict[str, Any], path: Path, note: str) -> Path:
    """A robot config (``Robot.config`` form) as TOML."""
    from cablecal.identify.report import robot_toml

    path.write_text(robot_toml(cfg, [note]))
    return path


def changed(base: dict[str, Any], change: dict[str, Any], name: str) -> dict[str, Any]:
    cfg = copy.deepcopy(base)
    for section, table in change.items():
        cfg.setdefault(section, {}).update(table)
    cfg["name"] = name
    return cfg


def by_name(report: dict[str, Any]) -> dict[str, dict[str, Any]]:
    return {p["name"]: p for p in report["parameters"]}


def linear_mae_mm(train_meas, train_err, test_meas, test_err) -> float:
    from cablecal.models.linear import fit_linear

    lin = fit_linear(train_meas, train_err)
    return float(np.abs(test_err - np.asarray(lin.error_m(test_meas))).mean() * 1e3)


def identify(data, config, out: Path, **kw) -> tuple[dict[str, Any], float]:
    from cablecal.identify.run import identify_robot

    t = time.time()
    rep = identify_robot([str(d) for d in data], config=config, out=out, folds=0, **kw)
    return rep, time.time() - t


# ----------------------------------------------------------------------------- A: simulated


def sim_part(work: Path) -> dict[str, Any]:
    from cablecal.data.dataset import read_dataset
    from cablecal.deploy.evaluate import evaluate_robot
    from cablecal.sim.config import load_robot
    from cablecal.sim.simulate import dataset_name, simulate_datasets

    base = load_robot(ROOT / "configs" / "default.toml").config
    truth_cfg = changed(base, {"cable": {"weight_n_per_m": WEIGHT_N_PER_M}}, "default-sag")
    truth_path = write_config(truth_cfg, work / "sag.toml", "default robot, sagging cables")
    nominal_cfg = changed(
        base,
        {
            "cable": {
                "ea_n": base["cable"]["ea_n"] * EA_GUESS_REL,
                "weight_n_per_m": WEIGHT_GUESS_N_PER_M,
            }
        },
        "default-sag-nominal",
    )
    nominal_cfg.pop("errors", None)
    nominal_path = write_config(nominal_cfg, work / "sag_nominal.toml", "nominal (no errors)")
    truth = load_robot(truth_path)
    t0 = time.time()
    per = 200 // len(SIM_PAYLOADS_KG)
    kg = list(SIM_PAYLOADS_KG)
    simulate_datasets(truth, out_dir=work / "train", payloads_kg=kg, samples=per, seed=1)
    simulate_datasets(truth, out_dir=work / "test", payloads_kg=kg, samples=500, seed=2)
    t_sim = time.time() - t0
    train = [work / "train" / dataset_name("sim", p) for p in kg]
    test = [work / "test" / dataset_name("sim", p) for p in kg]
    rep, t_id = identify(train, nominal_path, work / "sim_identified.toml", frame="none")
    est = by_name(rep)
    n = truth.n_cables
    anchors = np.asarray(truth.anchors_m) + np.asarray(truth.errors.anchor_offset_m)
    anchor_err = max(
        math.dist(anchors[i], [est[f"anchor_m[{i}].{a}"]["estimate"] for a in "xyz"])
        for i in range(n)
    )
    homing_err = max(
        abs(est[f"winch_homing_m[{i}]"]["estimate"] - float(truth.errors.winch_homing_m[i]))
        for i in range(n)
    )
    scale_err = max(
        abs(est[f"winch_scale[{i}]"]["estimate"] - float(truth.errors.winch_scale[i]))
        for i in range(n)
    )
    ea_true = float(truth.cable_ea_n)
    out: dict[str, Any] = {
        "truth": {"ea_n": ea_true, "weight_n_per_m": WEIGHT_N_PER_M},
        "nominal": {
            "ea_n": ea_true * EA_GUESS_REL,
            "weight_n_per_m": WEIGHT_GUESS_N_PER_M,
        },
        "payloads_kg": kg,
        "train_rows": sum(len(read_dataset(p)) for p in train),
        "anchor_max_error_mm": anchor_err * 1e3,
        "homing_max_error_mm": homing_err * 1e3,
        "scale_max_error_ppm": scale_err * 1e6,
        "ea_n": est["ea_n"]["estimate"],
        "ea_error_pct": (est["ea_n"]["estimate"] / ea_true - 1.0) * 100.0,
        "weight_n_per_m": est["weight_n_per_m"]["estimate"],
        "weight_se": est["weight_n_per_m"]["se"],
        "pulley_radius_mm": est["pulley_radius_m"]["estimate"] * 1e3,
        "attach_offset_mm": [est[f"attach_offset_m.{a}"]["estimate"] * 1e3 for a in "xyz"],
        "sigma_mm": rep["sigma_mm"],
        "iterations": rep["iterations"],
        "fit_physics_mae_mm": rep["metrics"]["fit"]["physics"]["mae_mm"],
        "warnings": rep["warnings"],
        "simulate_s": t_sim,
        "identify_s": t_id,
        "test": {},
    }
    for tr_path, te_path, p in zip(train, test, kg, strict=True):
        ev = evaluate_robot(work / "sim_identified.toml", te_path)
        tr, te = read_dataset(tr_path), read_dataset(te_path)
        out["test"][f"{p:g} kg"] = {
            "rows": ev["n"],
            "raw_mae_mm": ev["raw"]["mae_mm"],
            "linear_mae_mm": linear_mae_mm(tr.measured_m, tr.error_m, te.measured_m, te.error_m),
            "physics_mae_mm": ev["physics"]["mae_mm"],
            "physics_max_mm": ev["physics"]["max_mm"],
        }
    return out


def print_sim(res: dict[str, Any]) -> None:
    print(
        f"\nA. simulated default robot, sag {WEIGHT_N_PER_M} N/m, {res['train_rows']} training "
        f"rows ({' + '.join(f'{p:g}' for p in res['payloads_kg'])} kg), nominal EA "
        f"{res['nominal']['ea_n']:.4g} N, weight {res['nominal']['weight_n_per_m']} N/m"
    )
    rows = [
        ("max anchor position error (mm)", res["anchor_max_error_mm"], TARGETS["anchor_mm"]),
        ("max winch homing error (mm)", res["homing_max_error_mm"], TARGETS["homing_mm"]),
        ("EA error (%)", abs(res["ea_error_pct"]), TARGETS["ea_pct"]),
        ("max winch scale error (ppm)", res["scale_max_error_ppm"], None),
        ("cable weight (N/m; true 0.34)", res["weight_n_per_m"], None),
        ("pulley radius (mm; true 20)", res["pulley_radius_mm"], None),
        ("fit noise sigma (mm)", res["sigma_mm"], None),
    ]
    print(f"{'quantity':34s} {'value':>10s} {'target':>8s}")
    for name, v, tgt in rows:
        flag = "" if tgt is None else ("  ok" if v <= tgt else "  MISSED")
        t = "" if tgt is None else f"<= {tgt:g}"
        print(f"{name:34s} {v:10.4f} {t:>8s}{flag}")
    print(f"\n{'test set':10s} {'rows':>5s} {'raw':>8s} {'linear':>8s} {'physics':>8s}  (MAE mm)")
    for name, t in res["test"].items():
        print(
            f"{name:10s} {t['rows']:5d} {t['raw_mae_mm']:8.3f} {t['linear_mae_mm']:8.3f} "
            f"{t['physics_mae_mm']:8.4f}"
        )
    print(f"(simulate {res['simulate_s']:.0f} s, identify {res['identify_s']:.0f} s)")


# ----------------------------------------------------------------------------- B: real 33 kg


def real_data(work: Path) -> tuple[Path, Path]:
    """The 33 kg file in the tracker frame, split 0 of paper_repro (711 / 474 rows)."""
    from cablecal.data.dataset import write_dataset
    from cablecal.data.importing import ImportOptions, read_external

    ds = read_external(
        SEED_DATA / "real_33kg.csv",
        ImportOptions(layout="paper-real", register="none", payload_kg=33.0),
    )
    perm = np.random.default_rng(0).permutation(len(ds))
    k = int(round(0.6 * len(ds)))
    train, test = work / "real33_train.csv", work / "real33_test.csv"
    write_dataset(train, ds.subset(np.sort(perm[:k])), ds.meta)
    write_dataset(test, ds.subset(np.sort(perm[k:])), ds.meta)
    return train, test


def real_variant(work: Path, name: str, train: Path, test: Path) -> dict[str, Any]:
    from cablecal.data.dataset import read_dataset, write_dataset
    from cablecal.data.registration import register
    from cablecal.deploy.evaluate import evaluate_robot
    from cablecal.errors import CablecalError
    from cablecal.models.physics import load_physics
    from cablecal.sim.config import load_robot

    label, change, opts = VARIANTS[name]
    if name in SIDES:
        lo, hi = SIDES[name]
        halves = []
        for path in (train, test):
            ds = read_dataset(path)
            keep = np.flatnonzero((ds.target_m[:, 0] >= lo) & (ds.target_m[:, 0] <= hi))
            halves.append(work / f"{name}_{path.name}")
            write_dataset(halves[-1], ds.subset(keep), ds.meta)
        train, test = halves
    config: str | Path = "default"
    if change:
        base = load_robot("default").config
        config = write_config(
            changed(base, change, f"default-{name}"), work / f"{name}.toml", label
        )
    out = work / f"real_{name}.toml"
    try:
        rep, wall = identify([train], config, out, frame="fit", **opts)
    except CablecalError as exc:
        return {"label": label, "error": str(exc)}
    ev = evaluate_robot(out, test)
    phys, _ = load_physics(out)
    tr, te = read_dataset(train), read_dataset(test)

    def robot_frame(m):
        return m @ phys.frame_rotation.T + phys.frame_translation_m

    mtr, mte = robot_frame(tr.measured_m), robot_frame(te.measured_m)
    rigid = register(tr.target_m, tr.measured_m, mode="rigid")  # the frame alone
    reg = te.measured_m @ (rigid.scale * rigid.rotation).T + rigid.translation_m
    est = by_name(rep)
    return {
        "label": label,
        "options": {k: v for k, v in opts.items()},
        "config_change": change,
        "test_rows": ev["n"],
        "raw_mae_mm": float(np.abs(te.target_m - reg).mean() * 1e3),
        "raw_identified_frame_mae_mm": ev["raw"]["mae_mm"],
        "linear_mae_mm": linear_mae_mm(mtr, tr.target_m - mtr, mte, te.target_m - mte),
        "physics_mae_mm": ev["physics"]["mae_mm"],
        "physics": ev["physics"],
        "fit_physics_mae_mm": rep["metrics"]["fit"]["physics"]["mae_mm"],
        "sigma_mm": rep["sigma_mm"],
        "iterations": rep["iterations"],
        "free_parameters": rep["free_parameters"],
        "ea_n": est["ea_n"]["estimate"],
        "weight_n_per_m": est["weight_n_per_m"]["estimate"],
        "pulley_radius_mm": est["pulley_radius_m"]["estimate"] * 1e3,
        "parameters": rep["parameters"],
        "warnings": rep["warnings"],
        "wall_s": wall,
    }


def _display(p: dict[str, Any]) -> tuple[str, float, float, float]:
    f = {"winch_scale": ("ppm", 1e6)}.get(p["group"]) or {
        "m": ("mm", 1e3),
        "rad": ("mrad", 1e3),
    }.get(p["unit"], (p["unit"], 1.0))
    unit, k = f
    return unit, p["nominal"] * k, p["estimate"] * k, p["se"] * k


def print_parameters(res: dict[str, Any]) -> None:
    print(f"\nidentified parameters, {res['label']} (free ones; frame = tracker -> robot)")
    print(f"{'parameter':20s} {'unit':>5s} {'nominal':>11s} {'estimate':>11s} {'se':>9s} {'z':>7s}")
    for p in res["parameters"]:
        if not p["free"]:
            continue
        unit, nom, est, se = _display(p)
        prior = p["prior_sigma"]
        dev = (
            math.log(p["estimate"] / p["nominal"])
            if p["group"] == "ea_rel"
            else p["estimate"] - p["nominal"]
        )
        z = f"{dev / prior:7.1f}" if prior and math.isfinite(prior) else "   flat"
        print(f"{p['name']:20s} {unit:>5s} {nom:11.4f} {est:11.4f} {se:9.4f} {z}")
    print("(z: deviation from nominal in prior sigmas)")


def structure(work: Path, name: str, train: Path, test: Path) -> dict[str, Any]:
    """Where the physics-only residual of variant ``name`` is, and the raw data's jumps.

    ``by_x``: test MAE (mm) per target x column of the grid. ``jumps``: pairs of neighbouring
    grid points (one y step apart, same x and z) whose raw z error (after a rigid registration
    on all rows) differs by more than 20 mm, out of all such pairs: the data's steps where the
    slack cable of the four changes.
    """
    from cablecal.data.dataset import read_dataset
    from cablecal.data.registration import register
    from cablecal.models.physics import commands_for, load_physics

    phys, _ = load_physics(work / f"real_{name}.toml")
    te = read_dataset(test)
    m = te.measured_m @ phys.frame_rotation.T + phys.frame_translation_m
    res = np.abs(te.target_m - commands_for(phys, m, np.asarray(te.payload_kg))) * 1e3
    by_x = {}
    for x in np.unique(np.round(te.target_m[:, 0], 4)):
        sel = np.abs(te.target_m[:, 0] - x) < 1e-3
        by_x[f"{x:+.3f}"] = {"rows": int(sel.sum()), "mae_mm": float(res[sel].mean())}
    tr = read_dataset(train)
    t = np.concatenate([tr.target_m, te.target_m])
    meas = np.concatenate([tr.measured_m, te.measured_m])
    rigid = register(t, meas, mode="rigid")
    ez = (t - meas @ rigid.rotation.T - rigid.translation_m)[:, 2] * 1e3
    key = {tuple(np.round(p, 4)): e for p, e in zip(t, ez, strict=True)}
    steps = [
        abs(key[(x, round(y + 0.25, 4), z)] - e)
        for (x, y, z), e in key.items()
        if (x, round(y + 0.25, 4), z) in key
    ]
    return {
        "variant": name,
        "by_x": by_x,
        "jumps_over_20mm": int(np.sum(np.asarray(steps) > 20.0)),
        "neighbour_pairs": len(steps),
        "largest_jump_mm": float(np.max(steps)),
    }


def print_structure(st: dict[str, Any]) -> None:
    print(f"\nwhere the physics residual is ({st['variant']}; test MAE by target x, mm)")
    print("  " + " ".join(f"{x:>6s}" for x in st["by_x"]))
    print("  " + " ".join(f"{v['mae_mm']:6.2f}" for v in st["by_x"].values()))
    print(
        f"raw z error steps > 20 mm between grid neighbours (y step 0.25 m): "
        f"{st['jumps_over_20mm']} of {st['neighbour_pairs']} pairs, largest "
        f"{st['largest_jump_mm']:.0f} mm"
    )


def print_real(results: dict[str, dict[str, Any]]) -> None:
    print(
        "\nB. real 33 kg (711 training / 474 test rows, tracker frame fitted); test MAE, mm "
        "(raw: rigid registration on the training rows)"
    )
    head = (
        f"{'variant':48s} {'rows':>5s} {'raw':>7s} {'linear':>7s} {'physics':>8s} {'fit':>6s} "
        f"{'sigma':>6s} {'EA kN':>7s} {'w N/m':>6s} {'r mm':>6s} {'it':>4s} {'s':>5s}"
    )
    print(head)
    for r in results.values():
        if "error" in r:
            print(f"{r['label']:48s} failed: {r['error']}")
            continue
        flag = " ok" if r["physics_mae_mm"] <= TARGETS["real_physics_mae_mm"] else ""
        print(
            f"{r['label']:48s} {r['test_rows']:5d} {r['raw_mae_mm']:7.2f} "
            f"{r['linear_mae_mm']:7.2f} "
            f"{r['physics_mae_mm']:8.3f} {r['fit_physics_mae_mm']:6.2f} {r['sigma_mm']:6.2f} "
            f"{r['ea_n'] / 1e3:7.1f} {r['weight_n_per_m']:6.3f} {r['pulley_radius_mm']:6.1f} "
            f"{r['iterations']:4d} {r['wall_s']:5.0f}{flag}"
        )
    print(
        f"(fit: physics MAE on the training rows; sigma: the fit's noise level; target physics "
        f"<= {TARGETS['real_physics_mae_mm']:g} mm)"
    )


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--quick", action="store_true", help=f"B: {', '.join(QUICK_VARIANTS)} only")
    ap.add_argument("--part", choices=("all", "sim", "real"), default="all")
    ap.add_argument("--variants", default=None, help=f"B variants: {', '.join(VARIANTS)}")
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "out" / "identify_bench.json"))
    ap.add_argument("--keep", default=None, help="keep the data and identified configs here")
    args = ap.parse_args()
    names = QUICK_VARIANTS if args.quick else DEFAULT_VARIANTS
    if args.variants:
        names = tuple(args.variants.split(","))
        unknown = [n for n in names if n not in VARIANTS]
        if unknown:
            ap.error(f"unknown variants {unknown}; choose from {', '.join(VARIANTS)}")
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    t0 = time.time()
    doc: dict[str, Any] = {"targets": TARGETS, "quick": args.quick}
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(args.keep or tmp)
        work.mkdir(parents=True, exist_ok=True)
        if args.part in ("all", "sim"):
            doc["sim"] = sim_part(work)
            print_sim(doc["sim"])
        if args.part in ("all", "real"):
            if not SEED_DATA.is_dir():
                print(f"\nB skipped: {SEED_DATA} not found (the paper's data is not shipped)")
            else:
                train, test = real_data(work)
                doc["real"] = {}
                for name in names:
                    doc["real"][name] = real_variant(work, name, train, test)
                    r = doc["real"][name]
                    msg = r.get("error") or f"physics {r['physics_mae_mm']:.3f} mm"
                    print(f"  {name}: {msg} ({time.time() - t0:.0f} s)", flush=True)
                print_real(doc["real"])
                first = next((k for k, r in doc["real"].items() if "error" not in r), None)
                if first is not None:
                    print_parameters(doc["real"][first])
                    doc["structure"] = structure(work, first, train, test)
                    print_structure(doc["structure"])
    doc["wall_s"] = time.time() - t0
    out.write_text(json.dumps(doc, indent=1, default=float) + "\n")
    print(f"\nwrote {out} ({doc['wall_s']:.0f} s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
