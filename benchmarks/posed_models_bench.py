"""Error models of the commanded orientation, through the CLI, on platform robots commanded at
orientations of their own (``simulate --rot-spread-mrad``).

Per robot (17 kg): train on 1,200 (and 300) rows at a spread (seed 0), test on 200 fresh
noise-free rows at the same spread (seed 2): the black box ``fit``, ``identify`` + ``fit
--physics``, the linear baseline beside each (position mm, orientation mrad); beside them a
level-row model (1,200 rows at the platform's own orientation, seed 0) scored on the spread
rows through the library (``evaluate`` refuses it: it cannot see the orientation), and a
30-row new robot (``identify --samples 30`` + ``fit --physics --samples 30``).

Part ``deploy``: ``export`` + ``verify --targets reached`` of the 1,200-row ``fit --physics``
model at the platform's own orientation and at one 100 mrad off, beside ``evaluate`` on
noise-free rows commanded at that orientation (``simulate --targets``).

    python benchmarks/posed_models_bench.py --out /tmp/pmb --robots cogiro ipanema3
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
ROOT = Path(__file__).resolve().parents[1]
TIMES: dict[str, tuple[float, float]] = {}
"""(wall s, user CPU s) of every command, by its output's name."""


def run(args: list[str], name: str) -> dict:
    t0, u0 = time.perf_counter(), resource.getrusage(resource.RUSAGE_CHILDREN).ru_utime
    res = subprocess.run([*CLI, *args, "--json"], capture_output=True, text=True)
    if res.returncode != 0:
        raise SystemExit(f"{' '.join(args)}: {res.stderr.strip()[-600:]}")
    user = resource.getrusage(resource.RUSAGE_CHILDREN).ru_utime - u0
    TIMES[name] = (round(time.perf_counter() - t0, 1), round(user, 1))
    print(f"{name}: {TIMES[name][0]} s wall, {TIMES[name][1]} s user", flush=True)
    return json.loads(res.stdout)


def noise_free(robot: str, d: Path) -> Path:
    """The built-in config with the tracker's noise set to zero."""
    text = (ROOT / "cablecal" / "robots" / f"{robot}.toml").read_text()
    zero = {"noise_base_m": "noise_base_m = 0.0", "noise_per_m": "noise_per_m = 0.0"}
    lines = [next((v for k, v in zero.items() if ln.startswith(k)), ln) for ln in text.splitlines()]
    path = d / f"{robot}_exact.toml"
    path.write_text("\n".join(lines) + "\n")
    return path


def simulate(config: str, rows: int, seed: int, d: Path, prefix: str, spread: float) -> Path:
    path = d / f"{prefix}_17kg.csv"
    posed = ["--rot-spread-mrad", f"{spread:g}"] if spread else []
    if not path.exists():
        args = ["simulate", "--config", config, "--payload", "17", "--samples", str(rows),
                "--seed", str(seed), "--out", str(d), "--prefix", prefix, *posed]  # fmt: skip
        run(args, f"sim {prefix}")
    return path


def cached(path: Path, args: list[str], name: str) -> dict:
    """The command's JSON report, kept beside its output (rerun only where missing)."""
    rep = path.with_name(path.name + ".report.json")
    if rep.exists():
        return json.loads(rep.read_text())
    out = run(args, name)
    rep.write_text(json.dumps(out, indent=1, default=str))
    return out


def figures(ev: dict, key: str = "model") -> dict:
    m = ev[key]
    return {"mm": m["mae_mm"], "mrad": m.get("mae_rot_mrad")}


def level_on_spread(model: Path, test: Path) -> dict:
    """A model of positions only scored on the spread rows (the library, past the refusal)."""
    from cablecal.data.dataset import read_dataset
    from cablecal.metrics import error_metrics, rotation_metrics
    from cablecal.models.modeldir import load_compensator
    from cablecal.models.orientation import orientation_errors_rad, residual_rad

    comp, ds = load_compensator(model), read_dataset(test)
    out = {"mm": error_metrics(ds.error_m - comp.error_m(ds.measured_m, 17.0))["mae_mm"]}
    out["linear_mm"] = error_metrics(ds.error_m - comp.linear_error_m(ds.measured_m))["mae_mm"]
    if comp.has_orientation:
        w = orientation_errors_rad(ds)
        pred = comp.rotation_error_rad(ds.measured_m, 17.0)
        out["mrad"] = rotation_metrics(residual_rad(w, pred))["mae_rot_mrad"]
    return out


def models_part(robot: str, d: Path, spread: float, sizes: list[int], box: bool = True) -> dict:
    tag = f"r{spread:g}"
    train = simulate(robot, 1200, 0, d, f"train_{tag}", spread)
    level = simulate(robot, 1200, 0, d, "train_level", 0)
    exact = simulate(str(noise_free(robot, d)), 200, 2, d, f"exact_{tag}", spread)
    res: dict = {"robot": robot, "rot_spread_mrad": spread}
    for n in sizes:
        sub = [] if n == 1200 else ["--samples", str(n)]
        ident = d / f"id{n}.toml"
        cached(ident, ["identify", str(train), "--config", robot, "--frame", "none", *sub,
                       "--out", str(ident)], f"identify {n}")  # fmt: skip
        ev = cached(d / f"ev_id{n}", ["evaluate", str(ident), str(exact)], f"evaluate id{n}")
        res[f"physics_alone_{n}_mm"] = ev["physics"]["mae_mm"]
        ph = d / f"physics{n}"
        fit = cached(ph, ["fit", str(train), "--physics", str(ident), *sub, "--out", str(ph)],
                     f"fit --physics {n}")  # fmt: skip
        res[f"physics_fit_{n}_chosen"] = [
            fit["strategy"],
            (fit.get("orientation") or {}).get("strategy"),
        ]
        ev = cached(d / f"ev_physics{n}", ["evaluate", str(ph), str(exact)], f"evaluate physics{n}")
        res[f"physics_fit_{n}"] = figures(ev)
        res[f"physics_fit_{n}_linear"] = figures(ev, "linear")
        res["raw"] = figures(ev, "raw")
        if n == 30 or not box:
            continue
        bb = d / f"box{n}"
        cached(bb, ["fit", str(train), *sub, "--out", str(bb)], f"fit {n}")
        ev = cached(d / f"ev_box{n}", ["evaluate", str(bb), str(exact)], f"evaluate box{n}")
        res[f"box_{n}"], res[f"linear_{n}"] = figures(ev), figures(ev, "linear")
    if 1200 in sizes and box:
        lvl = d / "level1200"
        cached(lvl, ["fit", str(level), "--out", str(lvl)], "fit level 1200")
        res["level_1200_on_spread"] = level_on_spread(lvl, exact)
    return res


def fixed_orientation_rows(robot: str, d: Path, rot_mrad: list[float]) -> Path:
    """200 noise-free rows (seed 2) commanded at one orientation (``simulate --targets``)."""
    from cablecal.sim.config import load_robot

    tag = "_".join(f"{v:g}" for v in rot_mrad)
    path = d / f"at_{tag}_17kg.csv"
    if path.exists():
        return path
    r = load_robot(robot)
    lo, hi = np.asarray(r.workspace_lo_m), np.asarray(r.workspace_hi_m)
    t = np.random.default_rng(2).uniform(lo, hi, (200, 3))
    w = np.broadcast_to(np.asarray(rot_mrad) * 1e-3, (200, 3))
    lines = ["target_x,target_y,target_z,target_rx,target_ry,target_rz"]
    lines += [",".join(f"{v:.10g}" for v in row) for row in np.concatenate([t, w], axis=1)]
    targets = d / f"targets_{tag}.csv"
    targets.write_text("\n".join(lines) + "\n")
    run(["simulate", "--config", str(d / f"{robot}_exact.toml"), "--payload", "17",
         "--targets", str(targets), "--seed", "2", "--out", str(d), "--prefix", f"at_{tag}"],
        f"sim at {tag}")  # fmt: skip
    return path


def deploy_part(robot: str, d: Path, grid: str) -> dict:
    """Export + verify of the 1,200-row fit --physics model at the platform's own orientation
    and 100 mrad off, beside evaluate on noise-free rows commanded there."""
    model, res = d / "physics1200", {}
    for rot in ([0.0, 0.0, 0.0], [100.0, 0.0, 0.0]):
        tag = "_".join(f"{v:g}" for v in rot)
        rows = fixed_orientation_rows(robot, d, rot)
        ev = cached(d / f"ev_at_{tag}", ["evaluate", str(model), str(rows)], f"evaluate at {tag}")
        table = d / f"table_{tag}.json"
        at = ["--orientation-mrad", ",".join(f"{v:g}" for v in rot)]
        ex = cached(table, ["export", str(model), "--config", robot, "--out", str(table),
                            "--format", "json", "--grid", grid, *at], f"export {tag}")  # fmt: skip
        ver = cached(d / f"verify_{tag}", ["verify", str(table), "--config", robot, "--payload",
                     "17", "--model", str(model), "--targets", "reached", "--samples", "200"],
                     f"verify {tag}")  # fmt: skip
        res[f"at_{tag}"] = {
            "evaluate": figures(ev),
            "table_command_rotvec_rad": ex.get("command_rotvec_rad"),
            "interp_mean_mm": ex["interp_mean_mm"],
            "interp_max_mm": ex["interp_max_mm"],
            "verify_table": {
                "mm": ver["table"]["mae_mm"],
                "mrad": ver["table"].get("mae_rot_mrad"),
            },
            "verify_model": {
                "mm": ver["model"]["mae_mm"],
                "mrad": ver["model"].get("mae_rot_mrad"),
            },
            "verify_uncompensated": {
                "mm": ver["uncompensated"]["mae_mm"],
                "mrad": ver["uncompensated"].get("mae_rot_mrad"),
            },  # fmt: skip
            "verify_n": ver["n"],
        }
    return res


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", type=Path, default=Path("/tmp/posed_models_bench"))
    ap.add_argument("--robots", nargs="+", default=["cogiro", "ipanema3"])
    ap.add_argument("--rot-spread-mrad", type=float, default=200.0)
    ap.add_argument("--parts", default="models", help="models, deploy or both (comma)")
    ap.add_argument("--sizes", default="1200,300,30", help="training rows of the models part")
    ap.add_argument("--grid", default="13,13,7", help="export --grid of the deploy part")
    ap.add_argument("--physics-only", action="store_true", help="no black box, no level model")
    a = ap.parse_args()
    results = {}
    for robot in a.robots:
        d = a.out / robot
        d.mkdir(parents=True, exist_ok=True)
        res: dict = {}
        if "models" in a.parts:
            sizes = [int(v) for v in a.sizes.split(",")]
            res |= models_part(robot, d, a.rot_spread_mrad, sizes, not a.physics_only)
        if "deploy" in a.parts:
            res |= deploy_part(robot, d, a.grid)
        res["times_s"] = dict(TIMES)
        results[robot] = res
        name = f"results_{a.parts.replace(',', '_')}_{a.sizes.replace(',', '_')}.json"
        (a.out / name).write_text(json.dumps(results, indent=1, default=float))
    print(json.dumps(results, indent=1, default=float))


if __name__ == "__main__":
    main()
