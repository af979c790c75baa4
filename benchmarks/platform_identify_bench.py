"""identify and fit --physics on simulated platform robots (cogiro: 8 cables, platform4: 4).

For each robot (the built-in config: its [errors] and [platform] offsets are the true robot):
simulate a training file and a fresh test file (17 kg, seeds 1 and 2), identify on ``--rows``
rows, compare the identified anchors, attachment points and tool point with the truth (the
truth's attachment and tool offsets taken into the identification's gauge: their attachment
points' rigid motion projected out), evaluate the physics alone on the test file; then a new
robot from 30 rows: identify + fit --physics on 30 rows, evaluated on the test file; and the
time of identify on a third file of ``--timing-rows`` rows (seed 7). Every identify runs with
the default options (5 CV folds) but ``--frame none`` (simulated data is in the robot frame);
the true robot's own physics on the test file gives the tracker noise's floor. Every step
through the CLI; prints a table and writes JSON.

Where the data carry the measured orientation (every simulated platform file does), identify
fits it too; its fit / CV orientation figures (mrad) come from the sidecar. Each test file is
simulated twice, with the tracker's noise and with the config's ``[measurement]`` noise set to 0
(the figures of the physics or the model themselves). ``--parts identify`` (300 and 1,200 rows:
parameter errors, physics alone, timing) and ``--parts new`` (30 rows: identify + fit --physics,
the orientation model on the physics' orientation, export and verify of that model) run
separately.

``--rot-spread-mrad R`` (a robot that commands its orientation): the training file is simulated
with each row commanded at its own orientation, uniform in a ball of R mrad about the
platform's (``simulate --rot-spread-mrad``); the test files stay at the platform's own
orientation, and a noise-free test file at the spread (seed 2) is added (``exact_spread``).
The new robot from 30 rows is then identify alone (``fit`` refuses such rows), evaluated on
the noise-free test files. The largest standard errors of the anchors, attachment points and
tool point (``se_*``, mm, from the sidecar's parameter table) are reported beside the errors.

    python benchmarks/platform_identify_bench.py --out /tmp/pib [--robots cogiro platform4]
    python benchmarks/platform_identify_bench.py --out /tmp/pib --robots cogiro ipanema3 \
        --rot-spread-mrad 200 --timing-rows 0
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

CLI = [sys.executable, "-m", "cablecal.cli"]


USER_S: dict[str, float] = {}
"""User CPU seconds of each command's last run, by its first two words (the machine is shared:
wall times are upper bounds)."""


def run(args: list[str]) -> tuple[dict, float]:
    t0, u0 = time.perf_counter(), resource.getrusage(resource.RUSAGE_CHILDREN).ru_utime
    res = subprocess.run([*CLI, *args, "--json"], capture_output=True, text=True)
    if res.returncode != 0:
        raise SystemExit(f"{' '.join(args)}: {res.stderr.strip()[-400:]}")
    USER_S[" ".join(args[:2])] = resource.getrusage(resource.RUSAGE_CHILDREN).ru_utime - u0
    return json.loads(res.stdout), time.perf_counter() - t0


ROOT = Path(__file__).resolve().parents[1]


def noise_free(robot: str, d: Path) -> Path:
    """The built-in config with the tracker's noise set to zero."""
    text = (ROOT / "cablecal" / "robots" / f"{robot}.toml").read_text()
    zero = {"noise_base_m": "noise_base_m = 0.0", "noise_per_m": "noise_per_m = 0.0"}
    lines = [next((v for k, v in zero.items() if ln.startswith(k)), ln) for ln in text.splitlines()]
    d.mkdir(parents=True, exist_ok=True)
    path = d / f"{robot}_exact.toml"
    path.write_text("\n".join(lines) + "\n")
    return path


def simulate(robot: str, rows: int, seed: int, out: Path, prefix: str, spread: float = 0) -> Path:
    path = out / f"{prefix}_17kg.csv"
    posed = ["--rot-spread-mrad", f"{spread:g}"] if spread else []
    if not path.exists():
        run(["simulate", "--config", robot, "--payload", "17", "--samples", str(rows),
             "--seed", str(seed), "--out", str(out), "--prefix", prefix, *posed])  # fmt: skip
    return path


def standard_errors(ident: dict) -> dict[str, float]:
    """The largest standard error (mm) of an anchor, attachment point and tool coordinate.

    The attachment and tool coordinates' own include the translation gauge (all of them moved
    together: nothing measured changes, the residual projects it out, so their prior decides
    it): with ``k`` = cables + 1 points of equal prior ``s`` it adds ``s^2 / k`` to each one's
    variance, taken out in ``se_*_gauge_max_mm`` (the standard error in the identification's
    gauge, as the errors against the truth)."""
    se: dict[str, float] = {}
    rows = ident.get("parameters", [])
    k = 1 + sum(1 for r in rows if r["group"] == "attachment_m") // 3
    for row in rows:
        key = {"anchor_m": "se_anchor_max_mm", "attachment_m": "se_attachment",
               "tool_m": "se_tool"}.get(row["group"])  # fmt: skip
        if not key or row.get("se") is None:
            continue
        value = float(row["se"])
        if key != "se_anchor_max_mm":
            value = max(value**2 - float(row["prior_sigma"]) ** 2 / k, 0.0) ** 0.5
            key = f"{key}_gauge_max_mm"
        se[key] = max(se.get(key, 0.0), value * 1e3)
    return se


def orientation_figures(ident: dict) -> dict:
    """The identify sidecar's orientation figures (mrad), or {} where none were fitted."""
    o = ident.get("orientation")
    if not o:
        return {}
    cv = (o.get("cv") or {}).get("physics") or {}
    return {
        "rot_raw_mrad": o["fit"]["raw"]["mae_rot_mrad"],
        "rot_fit_physics_mrad": o["fit"]["physics"]["mae_rot_mrad"],
        "rot_cv_physics_mrad": cv.get("mae_rot_mrad"),
        "rot_noise_ratio": o["noise_ratio"],
    }


def truth_errors(robot_name: str, dev: dict, rotation: bool = True) -> dict[str, float]:
    """Largest errors (mm) of the identified anchors, attachment points and tool point (the
    truth in the identification's gauge: ``rotation`` False where it fitted the orientation,
    which leaves the attachment offsets' net rotation free)."""
    from cablecal.models.platform_physics import gauge_projector
    from cablecal.sim.config import load_robot

    robot = load_robot(robot_name)
    p = robot.platform
    raw = np.concatenate([np.asarray(p.errors.attachment_offset_m).ravel(), p.errors.tool_offset_m])
    g = gauge_projector(np.asarray(p.attachments_m), np.asarray(p.tool_m), rotation) @ raw
    anchors = np.linalg.norm(np.asarray(dev["anchor_m"]) - robot.errors.anchor_offset_m, axis=1)
    att = np.linalg.norm(np.asarray(dev["attachment_m"]) - g[:-3].reshape(-1, 3), axis=1)
    return {
        "anchor_max_mm": float(anchors.max() * 1e3),
        "attachment_max_mm": float(att.max() * 1e3),
        "tool_mm": float(np.linalg.norm(np.asarray(dev["tool_m"]) - g[-3:]) * 1e3),
    }


def noise_floor_mm(robot_name: str, test: Path) -> float:
    """MAE (mm) of the true robot's own physics on the test file: the tracker noise's floor."""
    from cablecal.data.dataset import read_dataset
    from cablecal.metrics import error_metrics
    from cablecal.models.physics import Physics, commands_for
    from cablecal.sim.config import load_robot

    ds = read_dataset(test)
    physics = Physics.of_config(load_robot(robot_name))  # nominal + [errors] + offsets
    cmd = commands_for(physics, ds.measured_m, np.full(len(ds), 17.0))
    return float(error_metrics(ds.target_m - cmd)["mae_mm"])


def one_robot(
    robot: str, out: Path, rows: int, timing_rows: int, frame: str, parts, spread: float = 0
) -> dict:
    d = out / robot
    tag = f"_r{spread:g}" if spread else ""
    train = simulate(robot, rows, 1, d, f"train{tag}", spread)
    test = simulate(robot, 200, 2, d, "test")
    exact = simulate(str(noise_free(robot, d)), 200, 2, d, "exact")
    res: dict = {"robot": robot, "rows": rows, "frame": frame, "rot_spread_mrad": spread}
    common = ["--config", robot, "--frame", frame]
    tests = {"test": test, "exact": exact}
    if spread:
        tests["exact_spread"] = simulate(
            str(noise_free(robot, d)), 200, 2, d, f"exact{tag}", spread
        )
    if "identify" in parts:
        res |= identify_part(robot, d, train, tests, common, timing_rows, tag)
    if "new" in parts and spread:
        res |= new_robot_identify_only(d, train, tests, common, tag)
    elif "new" in parts:
        res |= new_robot_part(robot, d, train, test, exact, common)
    return res


def identify_part(robot, d, train, tests, common, timing_rows, tag="") -> dict:
    res: dict = {}
    out = d / f"id{tag}.toml"
    ident, secs = run(["identify", str(train), *common, "--out", str(out)])
    res["identify_s"], res["identify_user_s"] = secs, USER_S[f"identify {train}"]
    res["fit_physics_mm"] = ident["metrics"]["fit"]["physics"]["mae_mm"]
    res["cv_physics_mm"] = ident["metrics"]["cv"]["physics"]["mae_mm"]
    res |= truth_errors(robot, ident["physics"]["deviations"], "orientation" not in ident)
    res |= standard_errors(ident)
    res |= orientation_figures(ident)
    ev, _ = run(["evaluate", str(out), str(tests["test"])])
    res["test_raw_mm"] = ev["raw"]["mae_mm"]
    res["test_physics_mm"] = ev["physics"]["mae_mm"]
    res["test_true_physics_mm"] = noise_floor_mm(robot, tests["test"])
    ev0, _ = run(["evaluate", str(out), str(tests["exact"])])
    res["exact_physics_mm"] = ev0["physics"]["mae_mm"]
    if "exact_spread" in tests:
        evs, _ = run(["evaluate", str(out), str(tests["exact_spread"])])
        res["exact_spread_physics_mm"] = evs["physics"]["mae_mm"]
        res["exact_spread_raw_mm"] = evs["raw"]["mae_mm"]
    if timing_rows and not tag:
        big = simulate(robot, timing_rows, 7, d, "big")
        idb, tsecs = run(["identify", str(big), *common, "--out", str(d / "id_big.toml")])
        res["identify_timing_rows"], res["identify_timing_s"] = timing_rows, tsecs
        res["identify_timing_user_s"] = USER_S[f"identify {big}"]
        big_err = truth_errors(robot, idb["physics"]["deviations"], "orientation" not in idb)
        res |= {f"big_{k}": v for k, v in big_err.items()}
        res |= {f"big_{k}": v for k, v in orientation_figures(idb).items()}
        evb, _ = run(["evaluate", str(d / "id_big.toml"), str(tests["exact"])])
        res["big_exact_physics_mm"] = evb["physics"]["mae_mm"]
    return res


def new_robot_identify_only(d, train, tests, common, tag) -> dict:
    """A new robot from 30 rows at the spread: identify alone (fit refuses such rows)."""
    out = d / f"id30{tag}.toml"
    _, secs = run(["identify", str(train), *common, "--samples", "30", "--out", str(out)])
    res: dict = {"n30_identify_s": secs}
    for label in ("exact", "exact_spread"):
        ev, _ = run(["evaluate", str(out), str(tests[label])])
        res[f"n30_{label}_physics_only_mm"] = ev["physics"]["mae_mm"]
    return res


def new_robot_part(robot, d, train, test, exact, common) -> dict:
    res: dict = {}
    id30, secs30 = run(["identify", str(train), *common, "--samples", "30",
                        "--out", str(d / "id30.toml")])  # fmt: skip
    fit30, fsecs = run(["fit", str(train), "--samples", "30", "--physics", str(d / "id30.toml"),
                        "--out", str(d / "model30")])  # fmt: skip
    res["n30_identify_s"], res["n30_fit_s"] = secs30, fsecs
    res["n30_fit_user_s"] = USER_S[f"fit {train}"]
    res["n30_chosen"] = fit30.get("strategy") or fit30.get("chosen")
    res["n30_rot_chosen"] = (fit30.get("orientation") or {}).get("strategy")
    for label, path in (("noisy", test), ("exact", exact)):
        ev30, _ = run(["evaluate", str(d / "model30"), str(path)])
        res[f"n30_{label}_physics_only_mm"] = ev30.get("physics", {}).get("mae_mm")
        res[f"n30_{label}_model_mm"] = ev30["model"]["mae_mm"]
        res[f"n30_{label}_model_mrad"] = ev30["model"].get("mae_rot_mrad")
        res[f"n30_{label}_raw_mrad"] = ev30["raw"].get("mae_rot_mrad")
    table = d / "table30.csv"
    ex, xs = run(["export", str(d / "model30"), "--config", robot, "--out", str(table),
                  "--grid", "9,7,5"])  # fmt: skip
    ver, vs = run(["verify", str(table), "--config", robot, "--payload", "17", "--model",
                   str(d / "model30"), "--samples", "50"])  # fmt: skip
    res["n30_export_s"], res["n30_verify_s"] = xs, vs
    res["n30_verify_model_mm"] = ver["model"]["mae_mm"]
    res["n30_verify_model_mrad"] = ver["model"].get("mae_rot_mrad")
    return res


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", type=Path, default=Path("/tmp/platform_identify_bench"))
    ap.add_argument("--robots", nargs="+", default=["cogiro", "platform4", "ipanema3"])
    ap.add_argument("--parts", default="identify,new", help="identify, new or both")
    ap.add_argument("--rows", type=int, default=300)
    ap.add_argument("--timing-rows", type=int, default=1200)
    ap.add_argument("--frame", default="none", help="identify --frame (simulated: robot frame)")
    ap.add_argument("--rot-spread-mrad", type=float, default=0.0,
                    help="training rows commanded over a ball of orientations (mrad)")  # fmt: skip
    a = ap.parse_args()
    a.out.mkdir(parents=True, exist_ok=True)
    results = []
    tag = f"_r{a.rot_spread_mrad:g}" if a.rot_spread_mrad else ""
    name = f"results_{a.parts.replace(',', '_')}{tag}.json"
    for robot in a.robots:
        parts = a.parts.split(",")
        results.append(
            one_robot(robot, a.out, a.rows, a.timing_rows, a.frame, parts, a.rot_spread_mrad)
        )
        (a.out / name).write_text(json.dumps(results, indent=1))
    keys = [k for k in results[0] if k not in ("robot",)]
    print(f"{'':28s}" + "".join(f"{r['robot']:>14s}" for r in results))
    for k in keys:
        cells = "".join(
            f"{r.get(k):>14.4f}" if isinstance(r.get(k), float) else f"{r.get(k)!s:>14s}"
            for r in results
        )
        print(f"{k:28s}{cells}")
    print(f"wrote {a.out / name}")


if __name__ == "__main__":
    main()
