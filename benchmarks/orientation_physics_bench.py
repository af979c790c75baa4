"""The orientation where measured, full data, through the physics: identify + fit --physics.

Per robot (the built-in config is the true robot, 17 kg): ``identify`` on the 1,200-row file
(seed 7) and on 300 rows (seed 1), ``fit --physics`` of the full 1,200 rows on each identified
robot, ``evaluate`` of the model and of the physics alone on a fresh test file simulated with
the config's ``[measurement]`` noise set to 0 (seed 2, 200 rows: the model's own error, not the
tracker's). Every command through the CLI, ``identify --frame none`` (simulated data is in the
robot frame). The files are ``platform_identify_bench.py``'s (``big_17kg.csv``,
``train_17kg.csv``, ``exact_17kg.csv`` in ``DIR/ROBOT``); a step whose output exists is not run
again (``--resume``), so a table can be collected from runs made by hand with the same commands.
Prints a table and writes ``DIR/results_orientation_physics.json``.

    python benchmarks/orientation_physics_bench.py --out DIR [--robots platform4 cogiro ipanema3]
        [--resume]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from platform_identify_bench import noise_free, run, simulate, truth_errors  # noqa: E402

IDS = {"id_big": ("big_17kg.csv", "7", 1200), "id": ("train_17kg.csv", "1", 300)}
"""Identification name -> (training file, its seed, rows)."""


def step(out: Path, args: list[str], resume: bool) -> tuple[dict, float | None]:
    """``run(args)`` unless ``resume`` and its JSON ``out`` exists; (result, wall s or None)."""
    if resume and out.is_file() and out.stat().st_size:
        return json.loads(out.read_text()), None
    res, secs = run(args)
    out.write_text(json.dumps(res, indent=1) + "\n")
    return res, secs


def one_robot(robot: str, d: Path, resume: bool) -> dict:
    d.mkdir(parents=True, exist_ok=True)
    exact = d / "exact_17kg.csv"
    if not exact.is_file():
        simulate(str(noise_free(robot, d)), 200, 2, d, "exact")
    res: dict = {"robot": robot}
    for name, (train, seed, rows) in IDS.items():
        toml = d / f"{name}.toml"
        if not (resume and toml.is_file()):
            simulate(robot, rows, int(seed), d, train.split("_")[0])
            run(["identify", str(d / train), "--config", robot, "--frame", "none",
                 "--out", str(toml)])  # fmt: skip
        side = json.loads((d / f"{name}.toml.json").read_text())
        dev = {k: np.asarray(v) for k, v in side["physics"]["deviations"].items()}
        res[f"{name}_errors_mm"] = truth_errors(robot, dev, rotation=False)
        res[f"{name}_cv_rot_mrad"] = side["orientation"]["cv"]["physics"]["mae_rot_mrad"]
        model = d / f"m_{name}"
        args = ["fit", str(d / "big_17kg.csv"), "--physics", str(toml), "--out", str(model)]
        fit, secs = step(d / f"fit_{name}.json", args, resume)
        res[f"{name}_fit_s"] = secs if secs is not None else fit.get("seconds")
        res[f"{name}_choice"] = (fit.get("strategy"), (fit.get("orientation") or {}).get("cv", {})
                                 .get("chosen"))  # fmt: skip
        ev, _ = step(d / f"ev_{name}.json", ["evaluate", str(model), str(exact)], resume)
        res[f"{name}_model"] = {k: ev["model"].get(k) for k in ("mae_mm", "mae_rot_mrad")}
        res[f"{name}_linear"] = {k: ev["linear"].get(k) for k in ("mae_mm", "mae_rot_mrad")}
        res[f"{name}_raw"] = {k: ev["raw"].get(k) for k in ("mae_mm", "mae_rot_mrad")}
    return res


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("/tmp/orientation_physics_bench"))
    ap.add_argument("--robots", nargs="+", default=["platform4", "cogiro", "ipanema3"])
    ap.add_argument("--resume", action="store_true", help="keep the outputs that exist")
    a = ap.parse_args()
    t0 = time.time()
    results = [one_robot(r, a.out / r, a.resume) for r in a.robots]
    head = (
        "| robot | identify rows | anchors / attachments / tool mm | identify CV mrad | "
        "fit --physics 1,200 rows: choice | model mm / mrad (noise-free test) | fit s |"
    )
    print(head)
    print("|---|---|---|---|---|---|---|")
    for r in results:
        for name, (_, _, rows) in IDS.items():
            e, m = r[f"{name}_errors_mm"], r[f"{name}_model"]
            errs = " / ".join(f"{v:.3f}" for v in e.values())
            secs = r[f"{name}_fit_s"]
            print(f"| {r['robot']} | {rows} | {errs} | {r[f'{name}_cv_rot_mrad']:.4f} | "
                  f"{r[f'{name}_choice']} | {m['mae_mm']:.4f} / {m['mae_rot_mrad']:.4f} | "
                  f"{'-' if secs is None else f'{secs:.0f}'} |")  # fmt: skip
    out = a.out / "results_orientation_physics.json"
    out.write_text(json.dumps(results, indent=1) + "\n")
    print(f"{out} ({time.time() - t0:.0f} s)")


if __name__ == "__main__":
    main()
