"""Benchmark of ``cablecal simulate``'s engine: settled samples per second.

For each batch size: MJX (``cablecal.sim.settle.batch_fn``: randomise, predictor, early-stopping
settle, tracker noise; the default robot with every effect on), its compile time separately, the
static oracle (``cablecal.sim.statics.oracle_positions``) and, in the same run, plain MuJoCo C
(``mujoco.rollout`` on all CPU threads, the same MJCF world): "C" runs the number of steps a
plain settle from the commanded pose needs (measured with MJX without the predictor), "C warm"
only the steps MJX needed from its predictor (a lower bound for C: the predictor is not
counted). Prints a table and writes JSON.

  python benchmarks/simulate_bench.py --quick            # CPU, small batches (make bench)
  python benchmarks/simulate_bench.py --out benchmarks/out/simulate_bench.json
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

from cablecal.sim import settle as sim
from cablecal.sim import statics
from cablecal.sim.config import load_robot
from cablecal.sim.robot import command_lengths
from cablecal.sim.sag import world_models
from cablecal.sim.sampling import sample_targets
from cablecal.sim.worlds import import_mjx, make_mjx_model, model_xml

ROOT = Path(__file__).resolve().parents[1]


def _time(fn, *args, repeats: int) -> float:
    """Best wall time (s) of ``repeats`` calls, each blocked until ready."""
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(fn(*args))
        best = min(best, time.perf_counter() - t0)
    return best


def bench_mjx(robot, batch: int, payload: float, repeats: int) -> dict:
    """MJX settled samples/s for one batch (one compiled call, all devices)."""
    cmd = sample_targets(robot.workspace_lo_m, robot.workspace_hi_m, batch, "uniform", seed=0)
    fn = sim.batch_fn(robot, batch, noise=True, randomize_worlds=True, max_steps=None)
    args = (
        statics.payload_key(0, payload),
        np.arange(batch, dtype=np.int32),
        cmd.astype(np.float32),
        np.float32(payload),
    )
    t0 = time.perf_counter()
    program = fn.lower(*args).compile()
    compiled = lambda *a: program(*a, *fn.extra)  # noqa: E731  (budget, noise, predictor)
    compile_s = time.perf_counter() - t0
    _, ok, steps = jax.block_until_ready(compiled(*args))
    best = _time(compiled, *args, repeats=repeats)
    ok, steps = np.asarray(ok), np.asarray(steps)
    return {
        "batch": batch,
        "compile_s": compile_s,
        "run_s": best,
        "settled": int(ok.sum()),
        "settled_per_s": float(ok.sum() / best),
        "mean_steps": float(steps.mean()),
        "max_steps": int(steps.max()),
    }


def cold_steps(robot, payload: float, batch: int = 1024) -> dict:
    """Steps a settle needs from the commanded pose (no predictor), as plain MuJoCo would."""
    cold = robot.replace(sim=dataclasses.replace(robot.sim, predictor_iterations=0))
    r = bench_mjx(cold, batch, payload, repeats=1)
    return {"mean_steps": r["mean_steps"], "settled": r["settled"], "batch": batch}


def bench_oracle(robot, batch: int, payload: float, repeats: int) -> dict:
    """Static-oracle solves per second."""
    cmd = sample_targets(robot.workspace_lo_m, robot.workspace_hi_m, batch, "uniform", seed=0)
    fn = jax.jit(lambda c, m, k: statics.oracle_positions(robot, c, m, k))
    args = (jnp.asarray(cmd, jnp.float32), jnp.float32(payload), statics.payload_key(0, payload))
    jax.block_until_ready(fn(*args))
    best = _time(fn, *args, repeats=repeats)
    return {"batch": batch, "run_s": best, "solves_per_s": batch / best}


def bench_mujoco_c(robot, worlds: int, nstep: int, payload: float) -> dict:
    """Plain MuJoCo C: ``mujoco.rollout`` of one representative world, all CPU threads."""
    mujoco, _ = import_mjx()
    from mujoco import rollout

    model = mujoco.MjModel.from_xml_string(model_xml(robot))
    cmd = sample_targets(robot.workspace_lo_m, robot.workspace_hi_m, 1, "uniform", seed=0)
    model_b, _ = world_models(
        make_mjx_model(robot)[1],
        jax.random.split(jax.random.PRNGKey(0), 1),
        robot=robot,
        payload_kg=payload,
        lengths_m=jnp.asarray(np.asarray(command_lengths(robot, cmd))),
        command_m=jnp.asarray(cmd, jnp.float32),
    )
    for name in (
        "site_pos",
        "tendon_stiffness",
        "tendon_lengthspring",
        "body_mass",
        "body_pos",
        "dof_damping",
    ):
        getattr(model, name)[:] = np.asarray(getattr(model_b, name))[0]
    nthread = os.cpu_count() or 1
    datas = [mujoco.MjData(model) for _ in range(nthread)]
    spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
    state = np.zeros(mujoco.mj_stateSize(model, spec))
    mujoco.mj_getState(model, datas[0], state, spec)
    init = np.tile(state, (worlds, 1))
    rollout.rollout(model, datas, init[: min(worlds, 64)], nstep=nstep)  # warm up
    t0 = time.perf_counter()
    rollout.rollout(model, datas, init, nstep=nstep)
    dt = time.perf_counter() - t0
    return {
        "worlds": worlds,
        "nstep": nstep,
        "threads": nthread,
        "run_s": dt,
        "samples_per_s": worlds / dt,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="small batches only (CPU)")
    ap.add_argument("--config", default=str(ROOT / "configs" / "default.toml"))
    ap.add_argument("--payload", type=float, default=33.0)
    ap.add_argument("--batches", default=None, help="comma-separated batch sizes")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "out" / "simulate_bench.json"))
    a = ap.parse_args()
    robot = load_robot(a.config)
    default = "1024,8192" if a.quick else "1024,8192,65536,262144"
    batches = [int(b) for b in (a.batches or default).split(",")]
    dev = jax.devices()
    print(f"devices: {len(dev)} x {dev[0].device_kind} ({dev[0].platform}); jax {jax.__version__}")
    cold = cold_steps(robot, a.payload)
    print(
        f"cold settle (no predictor): {cold['mean_steps']:.0f} steps mean, "
        f"{cold['settled']}/{cold['batch']} settled within {robot.sim.max_steps}",
        flush=True,
    )
    rows = []
    for b in batches:
        r = bench_mjx(robot, b, a.payload, a.repeats)
        r["oracle"] = bench_oracle(robot, b, a.payload, a.repeats)
        c_worlds = min(b, 2048 if a.quick else 16384)
        r["mujoco_c"] = bench_mujoco_c(robot, c_worlds, round(cold["mean_steps"]), a.payload)
        r["mujoco_c_warm"] = bench_mujoco_c(robot, c_worlds, round(r["mean_steps"]), a.payload)
        r["speedup_vs_c"] = r["settled_per_s"] / r["mujoco_c"]["samples_per_s"]
        r["speedup_vs_c_warm"] = r["settled_per_s"] / r["mujoco_c_warm"]["samples_per_s"]
        rows.append(r)
        print(
            f"batch {b:>7}: MJX {r['settled_per_s'] / 1e3:10.1f} k settled/s "
            f"(compile {r['compile_s']:.1f} s, steps mean {r['mean_steps']:.1f} max "
            f"{r['max_steps']}, settled {r['settled']}/{b}) | oracle "
            f"{r['oracle']['solves_per_s'] / 1e3:10.1f} k/s | MuJoCo C "
            f"{r['mujoco_c']['samples_per_s'] / 1e3:8.1f} k/s ({r['mujoco_c']['threads']} thr, "
            f"{r['mujoco_c']['nstep']} steps) x{r['speedup_vs_c']:.1f} | C warm "
            f"{r['mujoco_c_warm']['samples_per_s'] / 1e3:8.1f} k/s ({r['mujoco_c_warm']['nstep']}"
            f" steps) x{r['speedup_vs_c_warm']:.2f}",
            flush=True,
        )
    out = Path(a.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    meta = {
        "cold_settle": cold,
        "device": dev[0].device_kind,
        "platform": dev[0].platform,
        "n_devices": len(dev),
        "jax": jax.__version__,
        "host": platform.node(),
        "cpus": os.cpu_count(),
        "payload_kg": a.payload,
        "config": a.config,
        "date": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
    }
    out.write_text(json.dumps({"meta": meta, "results": rows}, indent=2) + "\n")
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
