"""Closed loop (``verify``) against ``evaluate`` on the same robot, model and target distribution.

``evaluate`` scores a model on a dataset's measured points (where commands uniform in the box
came to rest); ``verify --targets box`` drives targets uniform in the box, ``--targets reached``
targets distributed as those measured points. Per robot this prints and stores: evaluate on a
noise-free test set (the config with ``[measurement]`` noise 0, the model's own error), verify in
both modes, the closed loop at the test set's own measured points (``--at-test``), and on a
robot that commands its orientation, the floor of the orientation command solved on the nominal
robot (``--floor``: the true robot's orientation error at each command, exactly known, sent
through :func:`cablecal.deploy.posecmd.orientation_commands`, the reached error), and the same
floor with the command solved on other robots (``--solve-on``: ``true``, the true robot's own
physics, the bound of a perfect identification; ``model``, the model's identified physics; or
robot TOMLs from ``identify``). ``--command-robot model`` runs verify with the model's and the
linear rows' orientation commands solved on the model's physics (the table as exported).

Artefacts: ``--model``, ``--table``, ``--test`` given, or made in ``--make DIR`` (``simulate``
``--train`` noisy rows seed 1 and ``--test-rows`` noise-free rows seed 2, ``fit``, ``export
--grid``).

Usage: python benchmarks/closed_loop_bench.py --robot cogiro --payload 33 --model M --table T
       --test TEST.csv [--samples 300] [--at-test] [--floor 100] [--solve-on true,model,ID.toml]
       [--command-robot nominal|model] [--out JSON]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
CLI = [sys.executable, "-m", "cablecal.cli"]
KEYS = ("mae_mm", "euclid_mm", "mae_rot_mrad")


def cli(*args: str) -> dict:
    out = subprocess.run([*CLI, *args, "--json"], capture_output=True, text=True, cwd=ROOT)
    if out.returncode != 0:
        raise SystemExit(f"{' '.join(args)}: {out.stderr.strip()}")
    return json.loads(out.stdout)


def noise_free(robot: str, d: Path) -> Path:
    """The built-in config with the tracker's noise set to zero (the test set's robot)."""
    lines = (ROOT / "cablecal" / "robots" / f"{robot}.toml").read_text().splitlines()
    for key in ("noise_base_m", "noise_per_m"):
        lines = [f"{key} = 0.0" if ln.startswith(key) else ln for ln in lines]
    path = d / f"{robot}_exact.toml"
    path.write_text("\n".join(lines) + "\n")
    return path


def make(a: argparse.Namespace) -> None:
    """Training set, noise-free test set, model and table in ``a.make``."""
    d, kg = a.make, f"{a.payload:g}"
    d.mkdir(parents=True, exist_ok=True)
    sim = ["simulate", "--payload", kg, "--out", str(d)]
    cli(*sim, "--config", a.robot, "--samples", str(a.train), "--seed", "1", "--prefix", "train")
    exact = str(noise_free(a.robot, d))
    cli(*sim, "--config", exact, "--samples", str(a.test_rows), "--seed", "2", "--prefix", "test")
    cli("fit", str(d / f"train_{kg}kg.csv"), "--out", str(d / "model"))
    cli("export", str(d / "model"), "--config", a.robot, "--out", str(d / "table.csv"),
        "--grid", a.grid)  # fmt: skip
    a.model, a.table, a.test = d / "model", d / "table.csv", d / f"test_{kg}kg.csv"


def pick(res: dict, methods: tuple[str, ...]) -> dict:
    return {m: {k: res[m].get(k) for k in KEYS} for m in methods if m in res}


def solve_robots(robot, comp, names: str) -> dict:
    """``{label: physics or None}``: the nominal (None) and each of ``names`` (comma-separated:
    ``true``, ``model``, or robot TOMLs)."""
    from cablecal.deploy.posecmd import command_physics
    from cablecal.models.physics import Physics, load_physics

    out = {"nominal": None}
    for name in filter(None, names.split(",")):
        if name == "true":
            out[name] = Physics.of_config(robot)
        elif name == "model":
            out[name] = command_physics(comp, robot, "model")
        else:
            out[Path(name).name] = load_physics(name)[0]
    return out


def floor(robot, comp, points: np.ndarray, kg: float, solve_on: str = "") -> dict:
    """The orientation command's own error: the exact error at each command, solved on the
    nominal robot (as export / verify do) and on the robots of ``solve_on``, the true robot's
    reached orientation (float64)."""
    from cablecal.deploy.posecmd import orientation_commands
    from cablecal.models.orientation import compose_rotvecs
    from cablecal.sim.platform_reach import platform_oracle_reach

    cmd = np.asarray(comp.command_m(points), np.float64)
    w_cmd = np.broadcast_to(np.asarray(robot.platform.command_rotvec_rad, np.float64), cmd.shape)
    kw = {"randomize_worlds": False}
    _, rot0 = platform_oracle_reach(robot, cmd, kg, **kw)
    w_true = compose_rotvecs(rot0, -w_cmd)
    w_pred = np.asarray(comp.rotation_error_rad(points), np.float64)
    angle = lambda v: float(np.linalg.norm(v, axis=1).mean() * 1e3)  # noqa: E731
    out = {"rows": len(cmd), "w_true_mrad": angle(w_true)}
    out["model_residual_mrad"] = angle(compose_rotvecs(w_true, -w_pred))
    for where, physics in solve_robots(robot, comp, solve_on).items():
        t0 = time.time()
        at = "" if physics is None else f"_on_{where}"
        for label, w in (("exact", w_true), ("model", w_pred)):
            c, dp = orientation_commands(robot, cmd, w, kg, physics=physics)
            tool, rot = platform_oracle_reach(
                robot, cmd - dp, kg, rotvec_rad=compose_rotvecs(-c, w_cmd), **kw
            )
            out[f"{label}_w_reached_mrad{at}"] = angle(compose_rotvecs(rot, -w_cmd))
            out[f"{label}_w_reached_mm{at}"] = float(np.abs(points - tool).mean() * 1e3)
        out[f"seconds{at or '_nominal'}"] = round(time.time() - t0, 1)
        print(where, json.dumps({k: v for k, v in out.items() if k.endswith(at)}), flush=True)
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--robot", required=True)
    p.add_argument("--payload", type=float, required=True)
    p.add_argument("--model", type=Path)
    p.add_argument("--table", type=Path)
    p.add_argument("--test", type=Path)
    p.add_argument("--make", type=Path, help="make the artefacts in this folder")
    p.add_argument("--train", type=int, default=1000)
    p.add_argument("--test-rows", type=int, default=300)
    p.add_argument("--grid", default="33,25,17")
    p.add_argument("--samples", type=int, default=300)
    p.add_argument("--modes", default="box,reached", help="verify's --targets ('' for none)")
    p.add_argument("--skip", default="", help="evaluate: leave it out")
    p.add_argument("--at-test", action="store_true", help="the closed loop at the test points")
    p.add_argument("--floor", type=int, default=0, help="rows of the orientation command floor")
    p.add_argument("--solve-on", default="", help="true, model, ROBOT.toml: more floor robots")
    p.add_argument("--command-robot", default="nominal", help="verify's: nominal or model")
    p.add_argument("--out", type=Path)
    a = p.parse_args()
    if a.make:
        make(a)
    from cablecal.data.dataset import read_dataset
    from cablecal.deploy.evaluate import evaluate_model
    from cablecal.deploy.posecmd import command_physics, commands_orientation
    from cablecal.deploy.table import read_table
    from cablecal.deploy.verify import closed_loop, verify_table
    from cablecal.models.modeldir import load_compensator
    from cablecal.sim.config import load_robot

    robot, kg = load_robot(a.robot), a.payload
    res: dict = {"args": {k: str(v) for k, v in vars(a).items()}}
    t0 = time.time()
    if "evaluate" not in a.skip:
        res["evaluate"] = pick(evaluate_model(a.model, a.test), ("raw", "linear", "model"))
        res["evaluate"]["seconds"] = round(time.time() - t0, 1)
    methods = ("uncompensated", "linear", "model", "table")
    for mode in filter(None, a.modes.split(",")):
        t0 = time.time()
        v = verify_table(a.table, config=a.robot, payload_kg=kg, model_dir=a.model,
                         samples=a.samples, seed=0, targets=mode,
                         command_robot=a.command_robot)  # fmt: skip
        res[f"verify_{mode}"] = {**pick(v, methods), "n": v["n"]}
        res[f"verify_{mode}"]["seconds"] = round(time.time() - t0, 1)
        print(mode, json.dumps(res[f"verify_{mode}"]), flush=True)
    comp = load_compensator(a.model).at_payload(kg)
    points = read_dataset(a.test).measured_m
    if a.at_test:
        table = read_table(a.table)
        lo = np.maximum(table.lo_m, robot.workspace_lo_m)
        hi = np.minimum(table.hi_m, robot.workspace_hi_m)
        inside = points[np.all((points >= lo) & (points <= hi), axis=1)]
        physics = command_physics(comp, robot, a.command_robot)
        v = closed_loop(robot, table, comp, inside, kg, physics=physics)
        res["at_test"] = {**pick(v, methods), "n": v["n"]}
    if a.floor and commands_orientation(robot) and comp.has_orientation:
        res["floor"] = floor(robot, comp, points[: a.floor], kg, a.solve_on)
    text = json.dumps(res, indent=1)
    print(text)
    if a.out:
        a.out.write_text(text + "\n")


if __name__ == "__main__":
    main()
