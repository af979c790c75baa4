"""Platform statics: the float64 oracle against an independent minimisation, what the statics
do to the tool point and the orientation, and the oracle's speed.

For each built-in platform robot (``platform4``, ``cogiro``): targets drawn uniformly in the
workspace, the controller's lengths (nominal IK, the platform's own controller model) paid out by
the true robot's winches (config errors), the true anchors and platform, a payload. Prints a table
and writes JSON (``--out``).

    python benchmarks/platform_statics_bench.py [--quick] [--out platform_statics.json]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

jax.config.update("jax_enable_x64", True)

from cablecal.rotation import log_rotation  # noqa: E402
from cablecal.sim.config import load_robot  # noqa: E402
from cablecal.sim.platform import commanded_pose, mass_properties, tool_point_m  # noqa: E402
from cablecal.sim.platform_oracle import equilibrium, platform_statics  # noqa: E402
from cablecal.sim.robot import command_lengths  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
import platform_reference as ref  # noqa: E402


def _case(name: str, n: int, payload_kg: float, seed: int):
    robot = load_robot(name)
    lo, hi = np.asarray(robot.workspace_lo_m), np.asarray(robot.workspace_hi_m)
    x = lo + (hi - lo) * np.random.default_rng(seed).uniform(size=(n, 3))
    e = robot.errors
    lengths = np.asarray(command_lengths(robot, jnp.asarray(x)))
    rest = (1 + np.asarray(e.winch_scale)) * lengths + np.asarray(e.winch_homing_m)
    plat = robot.platform.true()
    mass, com = mass_properties(plat, payload_kg)
    anchors = np.asarray(robot.anchors_m) + np.asarray(e.anchor_offset_m)
    radius = float(robot.pulley_radius_m)
    b = np.asarray(plat.attachments_m)
    r0, rot0 = commanded_pose(robot.platform, jnp.asarray(x))

    def one(r, rot, rest_m):
        s = platform_statics(anchors, rest_m, float(robot.cable_ea_n), b, np.asarray(com),
                             float(mass), radius)  # fmt: skip
        return equilibrium(r, rot, s, pulley=radius > 0, iterations=40)

    solve = jax.jit(jax.vmap(one))
    t0 = time.perf_counter()
    jax.block_until_ready(solve(r0, rot0, jnp.asarray(rest)))
    compile_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    r, rot = jax.block_until_ready(solve(r0, rot0, jnp.asarray(rest)))
    run_s = time.perf_counter() - t0
    tool = np.asarray(tool_point_m(r, rot, jnp.asarray(plat.tool_m)))
    tilt = np.linalg.norm(np.asarray(log_rotation(rot)), axis=1)
    err = np.linalg.norm(tool - x, axis=1)
    return (
        robot,
        (anchors, b, rest, com, mass, radius),
        (np.asarray(r), np.asarray(rot)),
        {
            "robot": name,
            "targets": n,
            "payload_kg": payload_kg,
            "tool_error_mean_mm": float(err.mean() * 1e3),
            "tool_error_max_mm": float(err.max() * 1e3),
            "tilt_mean_mrad": float(tilt.mean() * 1e3),
            "tilt_min_mrad": float(tilt.min() * 1e3),
            "tilt_max_mrad": float(tilt.max() * 1e3),
            "oracle_compile_s": compile_s,
            "oracle_rows_per_s": n / run_s,
        },
    )


def _against_reference(robot, geometry, poses, n_check: int) -> dict:
    """The oracle's rest poses against SciPy's minimisation (straight cables, no pulleys)."""
    anchors, b, rest, com, mass, radius = geometry
    if radius > 0:  # the reference has straight cables: the oracle again without pulleys

        def straight(i):
            s = platform_statics(anchors, rest[i], float(robot.cable_ea_n), b, np.asarray(com),
                                 float(mass))  # fmt: skip
            r, rot = equilibrium(jnp.asarray(poses[0][i]), jnp.asarray(poses[1][i]), s)
            return np.asarray(r), np.asarray(rot)

        again = [straight(i) for i in range(n_check)]
        poses = (np.stack([a[0] for a in again]), np.stack([a[1] for a in again]))
    dr, drot = [], []
    for i in range(n_check):
        cables = (anchors, b, rest[i], float(robot.cable_ea_n), np.asarray(com), float(mass))
        r_ref, rot_ref, _ = ref.rest_pose(poses[0][i], poses[1][i], *cables)
        dr.append(np.abs(poses[0][i] - r_ref).max())
        drot.append(np.linalg.norm(np.asarray(log_rotation(jnp.asarray(poses[1][i] @ rot_ref.T)))))
    return {
        "reference_checked": n_check,
        "max_dr_m": float(max(dr)),
        "max_drot_rad": float(max(drot)),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="200 targets, 5 reference checks")
    ap.add_argument("--out", type=Path, default=Path("platform_statics.json"))
    args = ap.parse_args()
    n, n_check = (200, 5) if args.quick else (1000, 20)
    rows = []
    for name in ("platform4", "cogiro"):
        robot, geometry, poses, row = _case(name, n, 17.0, 0)
        row.update(_against_reference(robot, geometry, poses, n_check))
        rows.append(row)
    print(f"{'robot':10s} {'tool err mm (mean/max)':>24s} {'tilt mrad (min/mean/max)':>26s} "
          f"{'rows/s':>8s} {'vs SciPy m / rad':>20s}")  # fmt: skip
    for r in rows:
        ref_txt = f"{r['max_dr_m']:.1e} / {r['max_drot_rad']:.1e}"
        print(f"{r['robot']:10s} {r['tool_error_mean_mm']:11.2f} / {r['tool_error_max_mm']:8.2f} "
              f"{r['tilt_min_mrad']:8.1f} / {r['tilt_mean_mrad']:6.1f} / {r['tilt_max_mrad']:6.1f} "
              f"{r['oracle_rows_per_s']:8.0f} {ref_txt:>20s}")  # fmt: skip
    args.out.write_text(json.dumps({"cases": rows}, indent=1))


if __name__ == "__main__":
    main()
