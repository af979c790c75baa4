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
- a new payload: the robot identified on 17 kg (``--groups compliance,drum_layers``), then 30
  rows of 33 kg: ``identify --init --free auto`` and ``fit --physics`` on it;
- the robot without the effects (``--plain-rows`` rows per payload, seed 1): ``--groups auto``
  on both payloads must keep none.

``--parts real``: the paper's real 17 and 33 kg files together (``../shared/seed-data``, read
in place), identified with the default flags and with ``--groups compliance`` (the real
robot's drums are not known: no ``[drum]``), their CV physics MAE, and how much of the
measured 17 -> 33 kg response (the mean measured point's shift for the same targets) each
identified physics explains.

    python benchmarks/rig_physics_bench.py --out /tmp/rpb [--parts sim real] [--rows 1200]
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


def sim_part(d: Path, rows: int, plain_rows: int) -> dict:
    cfg = configs(d)
    train = simulate(cfg["rig"], rows, 0, d, "rig_train")
    tests = simulate(cfg["rig_exact"], 200, 2, d, "rig_test")
    common = ["--config", cfg["rig_nominal"], "--frame", "none"]
    both = [train[17], train[33]]
    res: dict = {"rows_per_payload": rows}
    groups = ["--groups", "compliance,drum_layers"]
    ident, secs = identify([*both, *common, *groups], d / "rig_g.toml")
    res["groups"] = {"identify_s": secs, **recovery(ident), "warnings": ident["warnings"]}
    res["groups"]["cv_physics_mm"] = ident["metrics"]["cv"]["physics"]["mae_mm"]
    res["groups"]["test_physics_mm"] = physics_mm(d / "rig_g.toml", tests)
    ident0, secs0 = identify([*both, *common], d / "rig_0.toml")
    res["without"] = {
        "identify_s": secs0,
        "cv_physics_mm": ident0["metrics"]["cv"]["physics"]["mae_mm"],
    }
    res["without"]["test_physics_mm"] = physics_mm(d / "rig_0.toml", tests)
    # a new robot from 30 rows of 33 kg
    n30 = ["--samples", 30, "--seed", 0]
    id30, s30 = identify([train[33], *common, *n30, "--groups", "auto"], d / "rig30.toml")
    fit30, f30 = run(["fit", train[33], *n30, "--physics", d / "rig30.toml", "--out", d / "m30"])
    res["new_robot_30"] = {
        "groups_auto": id30.get("groups_auto"),
        "identify_s": s30,
        "fit_s": f30,
        "physics_alone_mm": physics_mm(d / "rig30.toml", {33: tests[33]})["33kg"],
        "model_mm": model_mm(d / "m30", tests[33]),
    }
    # a new payload: the 17 kg robot, 30 rows of 33 kg
    identify([train[17], *common, *groups], d / "rig17.toml")
    idp, _ = identify([train[33], *n30, "--init", d / "rig17.toml", "--free", "auto"],
                      d / "rig17to33.toml")  # fmt: skip
    run(["fit", train[33], *n30, "--physics", d / "rig17to33.toml", "--out", d / "mp30"])
    res["new_payload_30"] = {
        "free_auto": idp.get("free_auto", {}).get("chosen"),
        "physics_17kg_robot_on_33kg_mm": physics_mm(d / "rig17.toml", {33: tests[33]})["33kg"],
        "physics_alone_mm": physics_mm(d / "rig17to33.toml", {33: tests[33]})["33kg"],
        "model_mm": model_mm(d / "mp30", tests[33]),
    }
    # the robot without the effects
    ptrain = simulate("default", plain_rows, 1, d, "plain_train")
    ptests = simulate(cfg["plain_exact"], 200, 2, d, "plain_test")
    pc = ["--config", "default", "--frame", "none"]
    pa, psecs = identify([ptrain[17], ptrain[33], *pc, "--groups", "auto"], d / "plain_auto.toml")
    res["plain_auto"] = {"groups_auto": pa.get("groups_auto"), "identify_s": psecs}
    res["plain_auto"]["test_physics_mm"] = physics_mm(d / "plain_auto.toml", ptests)
    return res


def real_part(d: Path) -> dict:
    files = {}
    for kg in (17, 33):
        files[kg] = d / f"real_{kg}kg.csv"
        if not files[kg].exists():
            run(["import", SEED_DATA / f"real_{kg}kg.csv", "--layout", "paper-real",
                 "--payload-kg", kg, "--out", files[kg]])  # fmt: skip
    res = {}
    for label, flags in (("default", []), ("compliance", ["--groups", "compliance"])):
        out = d / f"real_{label}.toml"
        ident, secs = identify([files[17], files[33], "--config", "default", *flags], out)
        res[label] = {
            "identify_s": secs,
            "cv_physics_mm": ident["metrics"]["cv"]["physics"]["mae_mm"],
            "fit_physics_mm": ident["metrics"]["fit"]["physics"]["mae_mm"],
            "payload_response": payload_response(out, files),
            "warnings": ident["warnings"],
            "compliance": recovery(ident).get("compliance_um_per_n"),
            "ea_n": next(p["estimate"] for p in ident["parameters"] if p["name"] == "ea_n"),
        }
    return res


def payload_response(robot: Path, files: dict[int, Path]) -> dict[str, float]:
    """The measured 17 -> 33 kg shift (mean measured point, robot frame, mm) and the share of
    it that the identified physics predicts: its reached points for each file's targets."""
    sys.path.insert(0, str(ROOT))
    from cablecal.data.dataset import read_dataset
    from cablecal.models.physics import load_physics

    phys, _ = load_physics(robot)
    meas, pred = {}, {}
    for kg, f in files.items():
        ds = read_dataset(f)
        m = phys.robot_frame_m(ds.measured_m)
        meas[kg] = m - ds.target_m  # where it lands, relative to the target
        pred[kg] = _predicted(phys, ds.target_m, kg) - ds.target_m
    dm = meas[33].mean(0) - meas[17].mean(0)
    dp = pred[33].mean(0) - pred[17].mean(0)
    return {
        "measured_shift_mm": float(np.linalg.norm(dm) * 1e3),
        "predicted_shift_mm": float(np.linalg.norm(dp) * 1e3),
        "explained_share": float(np.dot(dm, dp) / np.dot(dm, dm)),
    }


def _predicted(phys, target_m, kg) -> np.ndarray:
    import jax
    import jax.numpy as jnp

    from cablecal.models.physics import nominal_of, reached
    from cablecal.sim.robot import command_lengths

    with jax.enable_x64(True):
        r = jax.tree_util.tree_map(lambda v: jnp.asarray(v, jnp.float64), phys.robot)
        dev = {k: jnp.asarray(v, jnp.float64) for k, v in phys.deviations.items()}
        t = jnp.asarray(target_m, jnp.float64)
        return np.asarray(
            reached(nominal_of(r), dev, t, command_lengths(r, t), jnp.full(len(t), float(kg)))
        )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--parts", nargs="+", default=["sim", "real"], choices=["sim", "real"])
    ap.add_argument("--rows", type=int, default=1200)
    ap.add_argument("--plain-rows", type=int, default=300)
    ap.add_argument("--resume", action="store_true", help="keep identifications already made")
    args = ap.parse_args()
    global RESUME
    RESUME = args.resume
    res: dict = {"load_average": os.getloadavg()}
    t0 = time.perf_counter()
    if "sim" in args.parts:
        res["sim"] = sim_part(args.out / "sim", args.rows, args.plain_rows)
    if "real" in args.parts and SEED_DATA.is_dir():
        res["real"] = real_part(args.out / "real")
    res["wall_s"] = time.perf_counter() - t0
    res["user_cpu_s"] = os.times().children_user
    (args.out / "rig_physics_bench.json").write_text(json.dumps(res, indent=2))
    print(json.dumps(res, indent=2))


if __name__ == "__main__":
    main()
