"""Fully-constrained robots (IPAnema 3): the wrench-feasibility check against a brute-force
tension LP, the tension distributions compared, the MJX settle against the float64 oracle with
the cables' tensions at rest, and simulate's speed.

1. Feasibility: N random poses (tool points in the workspace grown by 2 m, orientations tilted
   by 0.1 rad per axis, 1 sigma), the platform + 17 kg: ``cablecal.sim.constrained
   .workspace_margins`` (exact max-margin LP by vertex enumeration, NumPy) against SciPy's
   ``linprog`` (HiGHS) of the same structure matrices, bounds [t_min, t_max], ``A t = f``.
2. Distributions: on the LP-feasible poses (orientation level, float32 as simulate runs it),
   how often each method finds tensions within the limits that balance the wrench, us per pose.
3. Settle: ``reach`` (true robot, tension controller) against ``platform_oracle_reach`` for the
   same worlds; every cable's tension at the oracle's rest.
4. ``--simulate N``: the simulate workflow, N samples at 17 kg (wall time, settle failures).

    python benchmarks/constrained_bench.py [--poses 10000] [--worlds 64] [--simulate 10000]
        [--out benchmarks/out/constrained_bench.json]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import jax
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from cablecal.sim.config import load_robot  # noqa: E402
from cablecal.sim.constrained import _starts, workspace_margins  # noqa: E402
from cablecal.sim.tension import TENSION_METHODS, controller_tensions  # noqa: E402
from cablecal.sim.wrench import gravity_wrench, structure_matrix  # noqa: E402

PAYLOAD = 17.0


def _poses(robot, n: int, seed: int, grow: float = 2.0, tilt: float = 0.1):
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(seed)
    lo = np.asarray(robot.workspace_lo_m) - grow
    hi = np.asarray(robot.workspace_hi_m) + grow
    x = rng.uniform(lo, hi, size=(n, 3))
    return x, Rotation.from_rotvec(rng.normal(size=(n, 3)) * tilt).as_matrix()


def feasibility(robot, n: int) -> dict:
    from scipy.optimize import linprog

    x, rot = _poses(robot, n, 0)
    plat, ten = robot.platform, robot.tensions
    radius = float(np.asarray(robot.pulley_radius_m))
    t0 = time.perf_counter()
    margin = workspace_margins(robot.anchors_m, plat, ten, x, PAYLOAD, radius, rotation=rot)
    t_check = time.perf_counter() - t0
    b = np.asarray(plat.attachments_m)
    arms = np.einsum("pij,nj->pni", rot, b)
    pts = x[:, None, :] + arms
    a = structure_matrix(_starts(np.asarray(robot.anchors_m), pts, radius), pts, arms)
    m_p = float(plat.mass_kg)
    com = (m_p * np.asarray(plat.com_m) + PAYLOAD * np.asarray(plat.payload_com_m)) / (
        m_p + PAYLOAD
    )
    f = gravity_wrench(np.full(n, m_p + PAYLOAD), rot @ com)
    bounds = list(zip(ten.tension_min_n, ten.tension_max_n, strict=True))
    t0 = time.perf_counter()
    lp = np.array(
        [
            linprog(np.zeros(8), A_eq=a[i], b_eq=f[i], bounds=bounds, method="highs").status == 0
            for i in range(n)
        ]
    )
    t_lp = time.perf_counter() - t0
    ok = margin >= 0.0
    disagree = ok != lp
    return {
        "poses": n,
        "lp_feasible": int(lp.sum()),
        "accepted_lp_refuses": int(np.sum(ok & ~lp)),
        "refused_lp_accepts": int(np.sum(~ok & lp)),
        "smallest_abs_margin_n": float(np.min(np.abs(margin[np.isfinite(margin)]))),
        "disagreeing_margins_n": [float(v) for v in margin[disagree]],
        "check_s": t_check,
        "lp_s": t_lp,
        "_feasible_level": None,
    }


def distributions(robot, n: int) -> dict:
    x, _ = _poses(robot, n, 1)
    radius = float(np.asarray(robot.pulley_radius_m))
    ten = robot.tensions.replace(payload_kg=np.float32(PAYLOAD))
    feasible = workspace_margins(robot.anchors_m, robot.platform, ten, x, PAYLOAD, 0.0) >= 0
    xs = np.asarray(x[feasible], np.float32)
    anchors = np.asarray(robot.anchors_m, np.float32)
    out = {"feasible_poses": int(feasible.sum()), "pulley_radius_m": radius}
    for method in TENSION_METHODS:
        fn = jax.jit(
            lambda p, m=method: controller_tensions(
                robot.platform, ten.replace(method=m), p, anchors
            )
        )
        jax.block_until_ready(fn(xs))
        t0 = time.perf_counter()
        t, ok = jax.block_until_ready(fn(xs))
        dt = time.perf_counter() - t0
        t, ok = np.asarray(t), np.asarray(ok)
        out[method] = {
            "found": float(ok.mean()),
            "min_tension_n": float(t.min()),
            "us_per_pose": 1e6 * dt / len(xs),
        }
    return out


def settle(robot, worlds: int) -> dict:
    from cablecal.rotation import exp_rotvec, log_rotation
    from cablecal.sim.platform_reach import platform_oracle_reach
    from cablecal.sim.robot import pulley_geometry
    from cablecal.sim.settle import reach
    from cablecal.sim.statics import payload_key
    from cablecal.sim.worlds import oracle_worlds

    lo, hi = np.asarray(robot.workspace_lo_m), np.asarray(robot.workspace_hi_m)
    x = lo + (hi - lo) * np.random.default_rng(2).uniform(size=(worlds, 3))
    rows = {}
    for payload in robot.payloads_kg:
        t0 = time.perf_counter()
        res = reach(robot, x, payload, seed=3, noise=False, max_chunk=64)
        t_reach = time.perf_counter() - t0
        tool, w = platform_oracle_reach(robot, x, payload, seed=3)
        with jax.enable_x64(True):
            rot_s = np.asarray(exp_rotvec(res.rotation_rad))
            rot_o = np.asarray(exp_rotvec(w))
            drot = np.asarray(log_rotation(rot_s @ np.swapaxes(rot_o, -1, -2)))
        _, world, rest, _ = oracle_worlds(robot, x, payload, payload_key(3, payload), True)
        plat = robot.platform.true()
        r = tool - rot_o @ np.asarray(plat.tool_m, np.float64)
        pts = r[:, None] + np.einsum(
            "pij,nj->pni", rot_o, np.asarray(plat.attachments_m, np.float64)
        )
        with jax.enable_x64(True):
            anchors = np.asarray(world.anchors_m, np.float64)
            length = np.asarray(pulley_geometry(anchors, pts, float(robot.pulley_radius_m))[0])
        rest = np.asarray(rest, np.float64)
        tension = np.asarray(world.ea_n, np.float64)[:, None] / rest * (length - rest)
        rows[f"{payload:g}"] = {
            "settled": int(np.sum(res.settled)),
            "max_um": float(1e6 * np.linalg.norm(res.measured_m - tool, axis=1).max()),
            "max_urad": float(1e6 * np.linalg.norm(drot, axis=1).max()),
            "min_tension_n": float(tension.min()),
            "max_tension_n": float(tension.max()),
            "mean_tool_error_mm": float(1e3 * np.linalg.norm(tool - x, axis=1).mean()),
            "mean_tilt_mrad": float(1e3 * np.linalg.norm(w, axis=1).mean()),
            "reach_s": t_reach,
        }
    return {"worlds": worlds, "payloads": rows}


def simulate(n: int) -> dict:
    import tempfile

    from cablecal.sim.simulate import simulate_datasets

    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        res = simulate_datasets(
            "ipanema3", out_dir=Path(tmp), payloads_kg=[PAYLOAD], samples=n, seed=0
        )
        wall = time.perf_counter() - t0
    return {"samples": n, "wall_s": wall, "result": res}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--poses", type=int, default=10_000)
    ap.add_argument("--worlds", type=int, default=64)
    ap.add_argument("--simulate", type=int, default=0)
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "out" / "constrained_bench.json"))
    args = ap.parse_args()
    robot = load_robot("ipanema3")
    out = {"robot": "ipanema3", "payload_kg": PAYLOAD}
    out["feasibility"] = feas = feasibility(robot, args.poses)
    feas.pop("_feasible_level")
    print(
        f"feasibility, {feas['poses']} poses: LP feasible {feas['lp_feasible']}, accepted/LP "
        f"refuses {feas['accepted_lp_refuses']}, refused/LP accepts {feas['refused_lp_accepts']}, "
        f"smallest |margin| {feas['smallest_abs_margin_n']:.3g} N; check {feas['check_s']:.1f} s, "
        f"LP {feas['lp_s']:.1f} s"
    )
    out["distributions"] = dist = distributions(robot, args.poses)
    print(f"distributions on {dist['feasible_poses']} feasible poses (float32):")
    print(f"  {'method':22s} {'found':>8s} {'min t (N)':>10s} {'us/pose':>8s}")
    for m in TENSION_METHODS:
        d = dist[m]
        print(
            f"  {m:22s} {100 * d['found']:7.2f}% {d['min_tension_n']:10.1f} {d['us_per_pose']:8.1f}"
        )
    out["settle"] = st = settle(robot, args.worlds)
    print(f"settle vs oracle, {st['worlds']} worlds:")
    print(
        f"  {'kg':>4s} {'settled':>7s} {'max um':>7s} {'max urad':>8s} {'min t N':>8s} "
        f"{'max t N':>8s} {'tool mm':>8s} {'tilt mrad':>9s}"
    )
    for kg, r in st["payloads"].items():
        print(
            f"  {kg:>4s} {r['settled']:7d} {r['max_um']:7.2f} {r['max_urad']:8.2f} "
            f"{r['min_tension_n']:8.1f} {r['max_tension_n']:8.1f} {r['mean_tool_error_mm']:8.2f} "
            f"{r['mean_tilt_mrad']:9.2f}"
        )
    if args.simulate:
        out["simulate"] = sim = simulate(args.simulate)
        print(f"simulate {sim['samples']} samples at {PAYLOAD:g} kg: {sim['wall_s']:.1f} s")
    out["cpu_count"] = __import__("os").cpu_count()
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(out, indent=1, default=str))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
