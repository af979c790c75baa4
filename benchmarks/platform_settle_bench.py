"""Settled samples per second of the platform settle, beside the point mass, and its accuracy.

For each robot and batch size: one compiled chunk of the engine ``cablecal simulate`` runs
(``platform_chunk_fn`` for a platform robot: randomised worlds, float32 6-DOF predictor, MJX
free-body settle, tracker; ``settle.batch_fn`` for the point mass), its compile time apart, the
best of ``--repeats`` runs, the settled count and the steps. The accuracy column: the first
``--check`` worlds of the same batch (same world draws) against the float64 oracle of those
worlds (``platform_oracle_reach``, no noise): the largest tool-point gap (um) and orientation gap
(urad) over the settled worlds. Prints a table and writes JSON.

``--plans`` runs each platform robot under several predictors side by side: ``eigen`` (the
eigen-lifted schedule at every batch size, the program of before the fast one), ``fast``
(the module's own, :func:`cablecal.sim.platform_predict.plan_for`; the default) or
``S/L/T`` (a :class:`~cablecal.sim.platform_predict.PredictorPlan`: Newton steps, their
line-search points, how many of the last steps run on the 1/8 of worlds moving most). ``--prep``
also times the chunk with a budget of 0 MJX steps (world draws, IK, predictor, damping:
everything but the steps). ``S/L/T`` may add ``/A`` (the line search's acceptance,
:attr:`~cablecal.sim.platform_predict.PredictorPlan.accept`) and ``/eigen`` (the eigen-lifted
solve); a custom plan applies to every batch size. ``--alone N`` runs the predictor alone on
N worlds against the float64 oracle (``--trace``: after every step). ``--speed-rad R,...``
runs the platform robots again with the settle's angular speed tolerance at each R (rad/s; the
library's is 1e-5) - an ablation of the settle test, not an option of ``simulate``.

  python benchmarks/platform_settle_bench.py --quick                       # CPU, small
  python benchmarks/platform_settle_bench.py --out benchmarks/out/platform_settle_gpu.json
  python benchmarks/platform_settle_bench.py --batches 262144 --plans eigen,fast --prep
  python benchmarks/platform_settle_bench.py --alone 1024 --robots cogiro --plans eigen,8/2/0/0.5
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import platform
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from cablecal.rotation import log_rotation
from cablecal.sim import platform_predict, platform_reach, statics
from cablecal.sim import settle as sim
from cablecal.sim.config import load_robot
from cablecal.sim.platform_reach import (
    SETTLE_SPEED_RAD_PER_S,
    platform_chunk_fn,
    platform_oracle_reach,
)
from cablecal.sim.sampling import sample_targets

ROOT = Path(__file__).resolve().parents[1]
PAYLOAD_KG = 17.0


def use_plan(spec: str) -> None:
    """Select the platform predictor (see the module's doc) for the programs built next."""
    platform_reach._CACHE.clear()
    platform_predict.FAST_FROM = _FAST_FROM if spec != "eigen" else 1 << 40
    plans, small = dict(_FAST_PLANS), dict(_SMALL_PLANS)
    if spec not in ("eigen", "fast"):
        plans = small = dict.fromkeys(plans, parse_plan(spec))
    platform_predict.FAST_PLANS = plans
    platform_predict.SMALL_PLANS = {} if spec == "eigen" else small


def parse_plan(spec: str) -> platform_predict.PredictorPlan:
    """``S/L/T[/A[/SOLVE]]``: steps, line-search points, tail steps, acceptance, solve."""
    parts = spec.split("/")
    kw = dict(zip(("steps", "line_search", "tail"), map(int, parts[:3]), strict=False))
    if len(parts) > 3:
        kw["accept"] = float(parts[3])
    if len(parts) > 4:
        kw["solve"] = parts[4]
    return platform_predict.PredictorPlan(**kw)


_FAST_FROM, _FAST_PLANS = platform_predict.FAST_FROM, dict(platform_predict.FAST_PLANS)
_SMALL_PLANS = dict(platform_predict.SMALL_PLANS)


_CPU_S: list[float] = []
_SETTLE = __import__("cablecal.sim.platform_settle", fromlist=["x"]).settle_platform


def use_speed_rad(rad_per_s: float | None) -> None:
    """The settle's angular speed tolerance for the next programs (None: the library's own)."""
    from cablecal.sim import platform_settle

    platform_settle.settle_platform = _SETTLE
    platform_reach._CACHE.clear()
    if rad_per_s is not None:
        platform_settle.settle_platform = lambda *a, **k: _SETTLE(
            *a, **{**k, "speed_rad_per_s": rad_per_s}
        )


def _best(fn, repeats: int) -> tuple[float, tuple]:
    """Best wall time (s) of ``repeats`` calls and the last call's outputs (the best call's
    process CPU time, all threads, appended to ``_CPU_S``: on a shared CPU the wall time is
    the load's)."""
    best, out, cpu = float("inf"), None, float("inf")
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        out = jax.block_until_ready(fn())
        wall = time.perf_counter() - t0
        if wall < best:
            best, cpu = wall, time.process_time() - c0
    _CPU_S.append(cpu)
    return best, out


def _gaps(robot, command, measured, rot_rad, settled, seed: int) -> dict:
    """Largest tool-point (um) and orientation (urad) gap of settled worlds to the oracle."""
    from cablecal.rotation import exp_rotvec, log_rotation

    tool, w = platform_oracle_reach(robot, command, PAYLOAD_KG, seed=seed)
    with jax.enable_x64(True):
        d = log_rotation(
            exp_rotvec(np.asarray(rot_rad, np.float64)) @ np.swapaxes(exp_rotvec(w), -1, -2)
        )
    ok = np.asarray(settled, bool)
    gap_um = 1e6 * np.linalg.norm(np.asarray(measured, np.float64) - tool, axis=1)[ok]
    gap_urad = 1e6 * np.linalg.norm(np.asarray(d), axis=1)[ok]
    return {
        "worlds": int(len(command)),
        "max_um": float(gap_um.max()),
        "p99_um": float(np.percentile(gap_um, 99)),
        "max_urad": float(gap_urad.max()),
        "p99_urad": float(np.percentile(gap_urad, 99)),
    }


def bench(robot, batch: int, repeats: int, check: int, seed: int = 0, prep: bool = False) -> dict:
    """One batch of one robot: compile, run, settled/s, steps, accuracy of the first worlds."""
    cmd = sample_targets(robot.workspace_lo_m, robot.workspace_hi_m, batch, "uniform", seed=0)
    key = statics.payload_key(seed, PAYLOAD_KG)
    index = np.arange(batch, dtype=np.int32)
    args = (key, index, cmd.astype(np.float32), np.float32(PAYLOAD_KG))
    t0 = time.perf_counter()
    _CPU_S.clear()
    if robot.platform is not None:
        fn = platform_chunk_fn(robot, noise=False, randomize_worlds=True, max_steps=None)
        jax.block_until_ready(fn(*args))
        compile_s = time.perf_counter() - t0
        run_s, (measured, rot, ok, steps) = _best(lambda: fn(*args), repeats)
        settle_s, (_, pose, *_rest) = _best(lambda: fn.settle(*args), repeats)
        plat = robot.platform.true()
        mjx_tool = np.asarray(pose[0]) + np.einsum("bij,j->bi", pose[1], plat.tool_m)
        with jax.enable_x64(True):
            mjx_rot = np.asarray(log_rotation(np.asarray(pose[1], np.float64)))
        if prep:
            fn0 = platform_chunk_fn(robot, noise=False, randomize_worlds=True, max_steps=0)
            jax.block_until_ready(fn0(*args))
            prep_s = _best(lambda: fn0(*args), repeats)[0]
    else:
        fn = sim.batch_fn(robot, batch, noise=False, randomize_worlds=True, max_steps=None)
        program = fn.lower(*args).compile()
        compile_s = time.perf_counter() - t0
        run_s, (measured, ok, steps) = _best(lambda: program(*args, *fn.extra), repeats)
        rot = None
    ok, steps = np.asarray(ok), np.asarray(steps)
    row = {
        "robot": robot_name(robot),
        "batch": batch,
        "compile_s": compile_s,
        "run_s": run_s,
        "run_cpu_s": _CPU_S[0],
        "settled": int(ok.sum()),
        "settled_per_s": float(ok.sum() / run_s),
        "mean_steps": float(steps.mean()),
        "max_steps": int(steps.max()),
    }
    if robot.platform is not None:
        row["settle_s"], row["settle_cpu_s"] = settle_s, _CPU_S[1]
    if robot.platform is not None and prep:
        row["prep_s"], row["prep_cpu_s"] = prep_s, _CPU_S[-1]
    if rot is not None and check > 0:
        n = min(check, batch)
        row["vs_oracle"] = _gaps(
            robot, cmd[:n], np.asarray(measured)[:n], np.asarray(rot)[:n], ok[:n], seed
        )
        row["mjx_vs_oracle"] = _gaps(robot, cmd[:n], mjx_tool[:n], mjx_rot[:n], ok[:n], seed)
    return row


def alone(robot, specs: list[str], n: int, trace: bool) -> list[dict]:
    """The predictor alone on ``n`` worlds (the settle's draws, 17 kg) against the float64 oracle
    of the same worlds (60 Newton steps from the same start): the platform origin's gap (um) and
    the orientation's (urad) after each plan (``eigen``: 16 steps of the oracle's own step), and
    with ``trace`` after each of its steps (the tail, if any, left out of the trace)."""
    from cablecal.rotation import log_rotation
    from cablecal.sim.platform import commanded_pose, mass_properties
    from cablecal.sim.platform_oracle import equilibrium, platform_statics
    from cablecal.sim.worlds import oracle_worlds

    plat, radius = robot.platform.true(), float(np.asarray(robot.pulley_radius_m))
    pulley = radius > 0
    cmd = sample_targets(robot.workspace_lo_m, robot.workspace_hi_m, n, "uniform", seed=0)

    @jax.jit
    def worlds(cmd, key):
        c, world, rest, _ = oracle_worlds(robot, cmd, PAYLOAD_KG, key, True)
        mass, com = jax.vmap(lambda m: mass_properties(plat, m))(world.mass_kg)
        att = jnp.asarray(plat.attachments_m, jnp.float32)
        st = jax.vmap(lambda a, L, e, cc, m: platform_statics(a, L, e, att, cc, m, radius))(
            world.anchors_m, rest, world.ea_n, com.astype(jnp.float32), mass
        )
        return st, *commanded_pose(robot.platform, c)

    st, r0, rot0 = worlds(jnp.asarray(cmd, jnp.float32), statics.payload_key(0, PAYLOAD_KG))
    with jax.enable_x64(True):
        st64 = jax.tree_util.tree_map(lambda v: jnp.asarray(np.asarray(v, np.float64)), st)
        one = lambda s, a, b: equilibrium(a, b, s, pulley=pulley, iterations=60)  # noqa: E731
        ref = jax.jit(jax.vmap(one))(
            st64, *(jnp.asarray(np.asarray(v, np.float64)) for v in (r0, rot0))
        )
        r_ref, rot_ref = (np.asarray(v) for v in ref)

    def gap(r, rot) -> dict:
        with jax.enable_x64(True):
            w = log_rotation(
                jnp.asarray(np.asarray(rot, np.float64)) @ np.swapaxes(rot_ref, -1, -2)
            )
        um = 1e6 * np.linalg.norm(np.asarray(r, np.float64) - r_ref, axis=1)
        urad = 1e6 * np.linalg.norm(np.asarray(w), axis=1)
        pick = {"max_um": um.max(), "p99_um": np.percentile(um, 99), "p50_um": np.median(um)}
        pick |= {"max_urad": urad.max(), "p99_urad": np.percentile(urad, 99)}
        pick |= {
            "p50_urad": np.median(urad),
            "over_1um": (um > 1).sum(),
            "over_2urad": (urad > 2).sum(),
        }
        return {k: float(v) for k, v in pick.items()}

    rows = []
    for spec in specs:
        if spec == "eigen":
            plan = platform_predict.PredictorPlan(16, 6, solve="eigen")
            fn = jax.jit(lambda s, a, b: platform_predict.predict_pose(s, a, b, 16, pulley))
        else:
            plan = (
                platform_predict.fast_plan(robot.n_cables) if spec == "fast" else parse_plan(spec)
            )
            fn = jax.jit(
                lambda s, a, b, p=plan: platform_predict.predict_pose_fast(s, a, b, pulley, p)
            )
        row = {"robot": robot_name(robot), "plan": spec, "worlds": n, **gap(*fn(st, r0, rot0))}
        if trace:
            step = jax.jit(
                jax.vmap(lambda a, b, s, p=plan: platform_predict._full_step(a, b, s, p, pulley))
            )
            r, rot, row["trace"] = r0, rot0, []
            for _ in range(plan.steps - plan.tail):
                r, rot = step(r, rot, st)
                row["trace"].append(gap(r, rot))
        rows.append(row)
        print(
            f"{row['robot']:>10} {spec:>16} max / p99 / p50 um {row['max_um']:7.2f} "
            f"{row['p99_um']:6.2f} {row['p50_um']:5.2f}  max / p99 urad {row['max_urad']:7.2f} "
            f"{row['p99_urad']:6.2f}  > 1 um {row['over_1um']:.0f}, "
            f"> 2 urad {row['over_2urad']:.0f}",
            flush=True,
        )
        for i, g in enumerate(row.get("trace", [])):
            print(
                f"{'':>27} step {i + 1:2d}: {g['max_um']:10.2f} {g['p99_um']:9.2f} um "
                f"{g['max_urad']:10.2f} {g['p99_urad']:9.2f} urad, > 1 um {g['over_1um']:.0f}"
            )
    return rows


def robot_name(robot) -> str:
    return getattr(robot, "name", None) or "robot"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="small batches (CPU)")
    ap.add_argument("--robots", default="platform4,cogiro,default")
    ap.add_argument("--batches", default=None, help="comma-separated batch sizes")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--plans", default="fast", help="platform predictors, e.g. eigen,fast,10/2/6")
    ap.add_argument("--prep", action="store_true", help="also time a budget of 0 MJX steps")
    ap.add_argument("--check", type=int, default=4096, help="worlds checked against the oracle")
    ap.add_argument(
        "--alone",
        type=int,
        default=0,
        help="the predictor alone on N worlds against the float64 oracle",
    )
    ap.add_argument("--trace", action="store_true", help="with --alone: the gap after every step")
    ap.add_argument(
        "--speed-rad", default="", help="also run with these angular speed tolerances (rad/s)"
    )
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "out" / "platform_settle.json"))
    a = ap.parse_args()
    default = "256,1024" if a.quick else "8192,65536,262144"
    batches = [int(b) for b in (a.batches or default).split(",")]
    check = min(a.check, 256) if a.quick else a.check
    dev = jax.devices()
    print(f"devices: {len(dev)} x {dev[0].device_kind} ({dev[0].platform}); jax {jax.__version__}")
    print(
        f"{'robot':>10} {'plan':>14} {'batch':>8} {'settled/s':>12} {'compile s':>9} {'run s':>8} "
        f"{'cpu s':>7} {'steps mean/max':>15} {'settled':>15} {'max um':>8} {'max urad':>9} "
        f"{'prep s':>7} {'mjx s':>8} {'mjx um':>7} {'mjx urad':>8}",
        flush=True,
    )
    meta = {
        "device": dev[0].device_kind,
        "platform": dev[0].platform,
        "jax": jax.__version__,
        "host": platform.node(),
        "cpus": os.cpu_count(),
        "payload_kg": PAYLOAD_KG,
        "fast_plans": {k: dataclasses.asdict(v) for k, v in _FAST_PLANS.items()},
        "small_plans": {k: dataclasses.asdict(v) for k, v in _SMALL_PLANS.items()},
        "date": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
    }
    out = Path(a.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    rows: list[dict] = []
    if a.alone:
        for name in a.robots.split(","):
            rows += alone(load_robot(name), a.plans.split(","), a.alone, a.trace)
            out.write_text(json.dumps({"meta": meta, "predictor_alone": rows}, indent=2) + "\n")
        print(f"wrote {out}")
        return
    speeds = [None] + [float(v) for v in a.speed_rad.split(",") if v]
    for name in a.robots.split(","):
        robot = load_robot(name)
        for plan, speed in (
            [(p, v) for v in speeds for p in a.plans.split(",")]
            if robot.platform is not None
            else [("-", None)]
        ):
            if plan != "-":
                use_plan(plan)
                use_speed_rad(speed)
            label = plan if speed is None else f"{plan}@{speed:g}"
            for b in batches:
                r = bench(robot, b, a.repeats, check, prep=a.prep)
                r["robot"], r["plan"] = name, label
                r["speed_rad_per_s"] = SETTLE_SPEED_RAD_PER_S if speed is None else speed
                rows.append(r)
                acc, prep_s = r.get("vs_oracle", {}), r.get("prep_s", float("nan"))
                mjx = r.get("mjx_vs_oracle", {})
                print(
                    f"{name:>10} {label:>14} {b:>8} {r['settled_per_s'] / 1e6:10.3f} M "
                    f"{r['compile_s']:9.1f} {r['run_s']:8.3f} {r['run_cpu_s']:7.2f} "
                    f"{r['mean_steps']:8.1f} / {r['max_steps']:<5} "
                    f"{r['settled']:>7}/{b:<7} {acc.get('max_um', float('nan')):8.2f} "
                    f"{acc.get('max_urad', float('nan')):9.2f} {prep_s:7.3f} "
                    f"{r.get('settle_s', float('nan')):8.3f} "
                    f"{mjx.get('max_um', float('nan')):7.2f} "
                    f"{mjx.get('max_urad', float('nan')):8.2f}",
                    flush=True,
                )
                out.write_text(json.dumps({"meta": meta, "results": rows}, indent=2) + "\n")
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
