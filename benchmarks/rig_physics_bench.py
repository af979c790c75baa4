"""Mount compliance and drum layers: identify on a simulated rig with them, and on real data.

``--parts sim``: a rig = the default robot plus mount compliance (``[errors]``
anchor_compliance_m_per_n 2-3 um/N per mount + frame_compliance_m_per_n 1 um/N) and layered
drums (``[drum]``: first change-over at 3.0-3.6 m of commanded cable, a layer every 1.5 m, a
0.2 % length-per-turn step at each), and the same robot without them (``default``). Each is
simulated at 17 and 33 kg (``--rows`` rows each, seed 0) with held-out test files (200 fresh
targets per payload, seed 2, tracker noise 0: the figures of the physics itself). The nominal
config of the rig's identification is ``default`` with a ``[drum]`` whose change-overs are
5 cm off (the drum as drawn) and whose step is 0. Measured, every step through the CLI with
``--frame none`` (simulated data are in the robot frame):

- identify both payloads with ``--groups compliance,drum_layers`` (timed) and without: each
  mount's compliance against the truth, each change-over against the truth, the physics alone
  on the test files;
- a new robot from 30 rows of 33 kg: identify (``--groups auto``) + ``fit --physics``;
- a new payload (``new_payload``): the robot identified on 17 kg (``--groups
  compliance,drum_layers``, no CV: it is the init), then 30 rows of 33 kg: ``identify --init
  --free auto`` (EA, the frame, both, and EA with the init's compliance) and ``fit --physics``
  on it;
- a 17 kg model on the physics of both payloads, then 20 rows of 33 kg (``payload_init``):
  ``fit 17kg --physics P`` and ``fit 33kg --samples 20 --init M17 --physics P``;
- the robot without the effects (``plain``, ``--plain-rows`` rows per payload, seed 1):
  ``--groups auto`` on both payloads must keep none.

Each identification of both payloads also gives the payload response at matching targets
(:mod:`cablecal.identify.response`): the measured 17 -> 33 kg change of the error and what
the identified physics leaves of it.

``--parts real``: the paper's real 17 and 33 kg files together (``../shared/seed-data``, read
in place, imported as the ledger does: each file registered on its own), identified with the
default flags (a frame per file) and with ``--groups compliance`` (the real robot's drums are
not known: no ``[drum]``), and with one frame for both and ``--regions auto``, with and
without the compliance (``--real-folds`` CV folds): CV physics MAE and the payload response.

    python benchmarks/rig_physics_bench.py --out /tmp/rpb [--parts sim real] [--rows 1200]
        [--cases groups new_payload real_compliance ...] [--real-folds 2] [--resume]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

CLI = [sys.executable, "-m", "cablecal.cli"]
ROOT = Path(__file__).resolve().parents[1]
SEED_DATA = ROOT.parent / "shared" / "seed-data" / "datasets" / "final"
COMPLIANCE = [2.0e-6, 3.0e-6, 1.5e-6, 2.5e-6]
FRAME = 1.0e-6
CHANGEOVER = [3.0, 3.4, 3.2, 3.6]
RIG = f"""
anchor_compliance_m_per_n = {COMPLIANCE}
frame_compliance_m_per_n = {FRAME}
"""
DRUM = f"""
[drum]
changeover_m = {CHANGEOVER}
layer_m = 1.5
step = 0.002
"""
NOMINAL_DRUM = f"""
[drum]
changeover_m = {[c + 0.05 for c in CHANGEOVER]}
layer_m = 1.5
"""


def run(args: list[str]) -> tuple[dict, float]:
    t0 = time.perf_counter()
    res = subprocess.run([*CLI, *[str(a) for a in args], "--json"], capture_output=True, text=True)
    if res.returncode != 0:
        raise SystemExit(f"{' '.join(map(str, args))}: {res.stderr.strip()[-600:]}")
    return json.loads(res.stdout), time.perf_counter() - t0


def identify(args: list, out: Path) -> tuple[dict, float]:
    """``identify ... --out OUT``; with ``OUT`` and its sidecar already there (``--resume``),
    the sidecar and the recorded time."""
    timing = out.with_suffix(".seconds")
    if RESUME and timing.exists() and out.with_name(out.name + ".json").exists():
        return json.loads(out.with_name(out.name + ".json").read_text()), float(timing.read_text())
    rep, secs = run(["identify", *args, "--out", out])
    timing.write_text(f"{secs:.1f}")
    return rep, secs


RESUME = False
SIM_CASES = ("groups", "without", "new_robot", "new_payload", "payload_init", "plain")
"""The simulated cases (``--cases``), in the order they run."""


def configs(d: Path) -> dict[str, Path]:
    """The rig (truth), its noise-free twin, its nominal, and the plain robot's noise-free twin."""
    base = (ROOT / "cablecal" / "robots" / "default.toml").read_text()
    home = "winch_homing_m = [0.0015, -0.001, 0.002, -0.0015]"
    exact = lambda t: t.replace("noise_base_m = 20e-6", "noise_base_m = 0.0").replace(  # noqa: E731
        "noise_per_m = 5e-6", "noise_per_m = 0.0"
    )
    rig = base.replace('name = "default"', 'name = "rig"').replace(home, home + RIG) + DRUM
    texts = {
        "rig": rig,
        "rig_exact": exact(rig),
        "rig_nominal": base.replace('name = "default"', 'name = "rig-nominal"') + NOMINAL_DRUM,
        "plain_exact": exact(base),
    }
    d.mkdir(parents=True, exist_ok=True)
    out = {}
    for k, t in texts.items():
        (d / f"{k}.toml").write_text(t)
        out[k] = d / f"{k}.toml"
    return out


def simulate(config: Path | str, rows: int, seed: int, d: Path, prefix: str) -> dict[int, Path]:
    files = {kg: d / f"{prefix}_{kg}kg.csv" for kg in (17, 33)}
    if not all(f.exists() for f in files.values()):
        run(["simulate", "--config", config, "--payload", 17, "--payload", 33,
             "--samples", rows, "--seed", seed, "--out", d, "--prefix", prefix])  # fmt: skip
    return files


def physics_mm(robot: Path, tests: dict[int, Path]) -> dict[str, float]:
    return {
        f"{kg}kg": run(["evaluate", robot, f])[0]["physics"]["mae_mm"] for kg, f in tests.items()
    }


def model_mm(model: Path, test: Path) -> float:
    return run(["evaluate", model, test])[0]["model"]["mae_mm"]


def recovery(ident: dict) -> dict[str, float]:
    """Largest relative compliance error and change-over error (mm) against the truth."""
    dev = ident["physics"]["deviations"]
    out = {}
    if "compliance_m_per_n" in dev:
        est = np.asarray(dev["compliance_m_per_n"]) + float(
            np.asarray(dev.get("frame_compliance_m_per_n", 0.0))
        )
        truth = np.asarray(COMPLIANCE) + FRAME
        out["compliance_um_per_n"] = (est * 1e6).round(4).tolist()
        out["compliance_rel_err_max"] = float(np.max(np.abs(est / truth - 1.0)))
    if "drum_changeover_m" in dev:
        geo = np.asarray(dev["drum_geometry"])
        est = geo[:4] + np.asarray(dev["drum_changeover_m"])
        out["changeover_m"] = est.round(5).tolist()
        out["changeover_err_mm_max"] = float(np.max(np.abs(est - CHANGEOVER)) * 1e3)
        out["step"] = (geo[4:8] + np.asarray(dev["drum_step"])).round(6).tolist()
    return out


def sim_part(d: Path, rows: int, plain_rows: int, cases: list[str]) -> dict:
    cfg = configs(d)
    train = simulate(cfg["rig"], rows, 0, d, "rig_train")
    tests = simulate(cfg["rig_exact"], 200, 2, d, "rig_test")
    common = ["--config", cfg["rig_nominal"], "--frame", "none"]
    both = [train[17], train[33]]
    res: dict = {"rows_per_payload": rows}
    groups = ["--groups", "compliance,drum_layers"]
    n30 = ["--samples", 30, "--seed", 0]
    if "groups" in cases:
        ident, secs = identify([*both, *common, *groups], d / "rig_g.toml")
        res["groups"] = {"identify_s": secs, **recovery(ident), "warnings": ident["warnings"]}
        res["groups"]["cv_physics_mm"] = ident["metrics"]["cv"]["physics"]["mae_mm"]
        res["groups"]["test_physics_mm"] = physics_mm(d / "rig_g.toml", tests)
        res["groups"]["payload_response"] = response(d / "rig_g.toml", train)
    if "without" in cases:
        ident0, secs0 = identify([*both, *common], d / "rig_0.toml")
        res["without"] = {
            "identify_s": secs0,
            "cv_physics_mm": ident0["metrics"]["cv"]["physics"]["mae_mm"],
        }
        res["without"]["test_physics_mm"] = physics_mm(d / "rig_0.toml", tests)
        res["without"]["payload_response"] = response(d / "rig_0.toml", train)
    if "new_robot" in cases:  # a new robot from 30 rows of 33 kg
        id30, s30 = identify([train[33], *common, *n30, "--groups", "auto"], d / "rig30.toml")
        fit30, f30 = run(["fit", train[33], *n30, "--physics", d / "rig30.toml",
                          "--out", d / "m30"])  # fmt: skip
        res["new_robot_30"] = {
            "groups_auto": id30.get("groups_auto"),
            "identify_s": s30,
            "fit_s": f30,
            "physics_alone_mm": physics_mm(d / "rig30.toml", {33: tests[33]})["33kg"],
            "model_mm": model_mm(d / "m30", tests[33]),
        }
    if "new_payload" in cases:  # the 17 kg robot (no CV: it is the init), 30 rows of 33 kg
        i17, s17 = identify([train[17], *common, *groups, "--folds", 0], d / "rig17.toml")
        idp, sp = identify([train[33], *n30, "--init", d / "rig17.toml", "--free", "auto"],
                           d / "rig17to33.toml")  # fmt: skip
        fitp, fp = run(["fit", train[33], *n30, "--physics", d / "rig17to33.toml",
                        "--out", d / "mp30"])  # fmt: skip
        res["new_payload_30"] = {
            "rig17_identify_s": s17,
            "rig17_warnings": [w for w in i17["warnings"] if "compliance" in w or "drum" in w],
            "rig17": recovery(i17),
            "rig17_ea_n": _ea(i17),
            "free_auto": idp.get("free_auto"),
            "identify_s": sp,
            "fit_s": fp,
            "fit_chosen": fitp.get("chosen") or fitp.get("strategy"),
            "ea_n": _ea(idp),
            "physics_17kg_robot_on_33kg_mm": physics_mm(d / "rig17.toml", {33: tests[33]})["33kg"],
            "physics_alone_mm": physics_mm(d / "rig17to33.toml", {33: tests[33]})["33kg"],
            "model_mm": model_mm(d / "mp30", tests[33]),
        }
    if "payload_init" in cases:  # a 17 kg model on the 2-payload physics -> 33 kg from 20 rows
        phys = d / "rig_g.toml"
        m17, f17 = run(["fit", train[17], "--physics", phys, "--out", d / "m17p"])
        n20 = ["--samples", 20, "--seed", 0]
        m33, f33 = run(["fit", train[33], *n20, "--init", d / "m17p", "--physics", phys,
                        "--out", d / "m17p_33_20"])  # fmt: skip
        res["payload_init_20"] = {
            "fit17_s": f17,
            "fit33_s": f33,
            "m17_chosen": m17.get("chosen") or m17.get("strategy"),
            "m33_chosen": m33.get("chosen") or m33.get("strategy"),
            "m17_on_33kg_mm": model_mm(d / "m17p", tests[33]),
            "model_mm": model_mm(d / "m17p_33_20", tests[33]),
            "physics_alone_mm": physics_mm(phys, {33: tests[33]})["33kg"],
        }
    if "plain" in cases:  # the robot without the effects
        ptrain = simulate("default", plain_rows, 1, d, "plain_train")
        ptests = simulate(cfg["plain_exact"], 200, 2, d, "plain_test")
        pc = ["--config", "default", "--frame", "none"]
        pa, psecs = identify([ptrain[17], ptrain[33], *pc, "--groups", "auto"],
                             d / "plain_auto.toml")  # fmt: skip
        res["plain_auto"] = {"groups_auto": pa.get("groups_auto"), "identify_s": psecs}
        res["plain_auto"]["test_physics_mm"] = physics_mm(d / "plain_auto.toml", ptests)
    return res


def _ea(ident: dict) -> float:
    return next(p["estimate"] for p in ident["parameters"] if p["name"] == "ea_n")


REAL_CASES = {
    "real_default": [],
    "real_compliance": ["--groups", "compliance"],
    "real_regions": ["--frames", "shared", "--regions", "auto"],
    "real_regions_compliance": [
        "--frames",
        "shared",
        "--regions",
        "auto",
        "--groups",
        "compliance",
    ],
}
"""The real identifications: per-file frames (the ledger's import: each file registered on its
own), with and without the compliance; one frame for both files with a region split (regions
split one frame), with and without it."""


def real_part(d: Path, cases: list[str], folds: int) -> dict:
    files = {}
    for kg in (17, 33):
        files[kg] = d / f"real_{kg}kg.csv"
        if not files[kg].exists():
            run(["import", SEED_DATA / f"real_{kg}kg.csv", "--layout", "paper-real",
                 "--payload-kg", kg, "--out", files[kg]])  # fmt: skip
    res = {"folds": folds}
    for label, flags in REAL_CASES.items():
        if label not in cases:
            continue
        out = d / f"{label}.toml"
        args = [files[17], files[33], "--config", "default", "--folds", folds, *flags]
        ident, secs = identify(args, out)
        res[label] = {
            "identify_s": secs,
            "cv_physics_mm": ident["metrics"]["cv"]["physics"]["mae_mm"],
            "fit_physics_mm": ident["metrics"]["fit"]["physics"]["mae_mm"],
            "payload_response": response(out, files),
            "warnings": [w for w in ident["warnings"] if "compliance" in w],
            "compliance": recovery(ident).get("compliance_um_per_n"),
            "ea_n": _ea(ident),
            "regions": {k: ident["regions"][k] for k in ("kept", "cv_physics_mae_mm")}
            if "regions" in ident
            else None,
        }
    return res


def response(robot: Path, files: dict[int, Path]) -> list | None:
    """The identify sidecar's ``payload_response`` (:mod:`cablecal.identify.response`), or
    for a sidecar written before it the same figures from the physics: the measured 17 -> 33
    kg response at matching targets and what the identified physics leaves of it."""
    sys.path.insert(0, str(ROOT))
    from cablecal.data.dataset import read_dataset
    from cablecal.identify.response import payload_response
    from cablecal.models.physics import load_physics
    from cablecal.models.prior import PhysicsPrior

    side = json.loads(robot.with_name(robot.name + ".json").read_text())
    if "payload_response" in side:
        return side["payload_response"]
    phys, _ = load_physics(robot)
    prior = PhysicsPrior.identified(phys)
    dss = {kg: read_dataset(f) for kg, f in files.items()}
    per_file = phys.stations is not None and all(f.stem in phys.stations for f in files.values())
    station = None
    if per_file:  # each file's rows by its own frame (identify's per-file station labels)
        station = np.concatenate([np.full(len(dss[k].target_m), f.stem) for k, f in files.items()])
    t = np.concatenate([ds.target_m for ds in dss.values()])
    m = np.concatenate([ds.measured_m for ds in dss.values()])
    kg = np.concatenate([np.full(len(ds.target_m), float(k)) for k, ds in dss.items()])
    resid = t - m - prior.error_m(m, kg, station)
    held = side.get("cv_residuals")
    held_m = None
    if held and len(held["residual_m"]) == len(t):  # identify's rows: the files in this order
        held_m = np.asarray(held["residual_m"])
    return payload_response(t, prior.robot_frame_m(m, station), resid, kg, held_m)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--parts", nargs="+", default=["sim", "real"], choices=["sim", "real"])
    ap.add_argument("--rows", type=int, default=1200)
    ap.add_argument("--plain-rows", type=int, default=300)
    ap.add_argument("--resume", action="store_true", help="keep identifications already made")
    ap.add_argument("--cases", nargs="+", default=[*SIM_CASES, *REAL_CASES], help="of each part")
    ap.add_argument("--real-folds", type=int, default=5, help="CV folds of the real runs")
    args = ap.parse_args()
    global RESUME
    RESUME = args.resume
    res: dict = {"load_average": os.getloadavg()}
    t0 = time.perf_counter()
    if "sim" in args.parts:
        res["sim"] = sim_part(args.out / "sim", args.rows, args.plain_rows, args.cases)
    if "real" in args.parts and SEED_DATA.is_dir():
        res["real"] = real_part(args.out / "real", args.cases, args.real_folds)
    res["wall_s"] = time.perf_counter() - t0
    res["user_cpu_s"] = os.times().children_user
    name = "rig_physics_bench" + ("" if args.cases == ap.get_default("cases") else "_" +
                                  "_".join(args.cases))  # fmt: skip
    (args.out / f"{name}.json").write_text(json.dumps(res, indent=2))
    print(json.dumps(res, indent=2))


if __name__ == "__main__":
    main()
