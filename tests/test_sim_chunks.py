"""The largest settle chunk: 32,768 worlds in one compiled call finish (no deadlock), and
SIGTERM while ``simulate`` waits on a settle chunk exits at once.

The 32,768-world run compiles a program of its own (~30 s on 2 cores) and settles 32,768
worlds: it is marked ``slow`` and left out of ``make test`` (``make test-slow`` runs it), which
keeps ``tests/test_sim.py::test_cpu_settle_step_makes_no_lapack_cholesky_calls``, the check of
the deadlock's cause (batched LAPACK calls in the CPU settle). The SIGTERM check runs
``simulate`` on the default robot's 2,048-world chunks, the program ``test_simulate_cli``
compiles first in the run (``tests/conftest.py``), from the run's compile cache.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from .conftest import ROOT, machine_cpus, on_all_cpus
from .test_signals import _env

CONFIG = str(ROOT / "configs" / "default.toml")
WORLDS = 32768


def _xla_pool_cpu_s(pid: int) -> float:
    """CPU seconds used by the XLA:CPU intra-op pool threads ("tf_XLAEigen") of ``pid``."""
    tick = os.sysconf("SC_CLK_TCK")
    total = 0.0
    for tid in os.listdir(f"/proc/{pid}/task"):
        with contextlib.suppress(OSError, ValueError):
            stat = Path(f"/proc/{pid}/task/{tid}/stat").read_text()
            if stat[stat.index("(") + 1 : stat.rindex(")")].startswith("tf_XLAEigen"):
                fields = stat[stat.rindex(")") + 2 :].split()
                total += (int(fields[11]) + int(fields[12])) / tick
    return total


@pytest.mark.slow
def test_one_chunk_of_32k_worlds_does_not_deadlock(tmp_path):
    """One compiled call of 32,768 worlds with the default XLA:CPU thread count finishes."""
    code = textwrap.dedent(
        f"""
        import json, os, sys
        try:  # undo an affinity limit inherited from the test process: all cores, the default
            os.sched_setaffinity(0, range(os.cpu_count()))
        except (AttributeError, OSError):
            pass
        import numpy as np
        from cablecal.sim.config import load_robot
        from cablecal.sim.sampling import sample_targets
        from cablecal.sim import settle as sim
        n = {WORLDS}
        r = load_robot(sys.argv[1])
        t = sample_targets(r.workspace_lo_m, r.workspace_hi_m, n, "uniform", seed=5)
        assert sim.chunk_size(n, max_chunk=n) == n
        res = sim.reach(r, t, 33.0, seed=5, noise=True, max_chunk=n)  # simulate's settle
        cpus = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else 1
        print(json.dumps({{"n": int(res.settled.size), "settled": float(res.settled.mean()),
                          "cpus": cpus, "finite": bool(np.isfinite(res.measured_m).all())}}))
        """
    )
    env = {k: v for k, v in os.environ.items() if k != "CABLECAL_THREADS"}
    env["JAX_PLATFORMS"] = "cpu"
    try:
        out = subprocess.run(
            [sys.executable, "-c", code, CONFIG],
            env=env,
            capture_output=True,
            text=True,
            timeout=420,
        )
    except subprocess.TimeoutExpired:
        pytest.fail("reach() on one chunk of 32,768 worlds did not finish in 7 min (deadlock)")
    assert out.returncode == 0, out.stderr[-3000:]
    got = json.loads(out.stdout.strip().splitlines()[-1])
    assert got["n"] == WORLDS and got["finite"] and got["settled"] > 0.99
    here = len(machine_cpus())
    assert got["cpus"] >= min(2, here)  # the default pool: every core (2 threads or more)


# `cablecal simulate` in chunks of 2,048 worlds (the CLI's own chunk on the CPU is 16,384): the
# default settle program, which the run's first file compiles
CHUNK = 2048
SIMULATE = (
    f"from cablecal.sim import settle; settle.CPU_MAX_CHUNK = {CHUNK}; "
    "from cablecal.cli import main; main()"
)


@pytest.mark.skipif(sys.platform == "win32", reason="POSIX signals")
@pytest.mark.skipif(not Path("/proc/self/task").is_dir(), reason="needs Linux /proc")
@pytest.mark.skipif(len(machine_cpus()) < 2, reason="spots the device call by XLA's pool threads")
def test_sigterm_during_simulate_device_call(tmp_path):
    """SIGTERM while ``simulate`` runs a settle chunk: exit 143 within 2 s, no output."""
    out = tmp_path / "d"
    cmd = [sys.executable, "-c", SIMULATE, "simulate", "--config", CONFIG]
    cmd += ["--payload", "33", "--samples", str(16 * CHUNK), "--seed", "5", "--out", str(out)]
    proc = subprocess.Popen(  # XLA's pool threads: the default pool of every core
        on_all_cpus(cmd), stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=_env(), cwd=tmp_path
    )
    try:
        t_start = time.monotonic()
        while _xla_pool_cpu_s(proc.pid) < 0.5:  # compiled; a chunk of worlds is running
            assert proc.poll() is None, proc.communicate()
            assert time.monotonic() - t_start < 400, "the settle never started"
            time.sleep(0.1)
        t0 = time.monotonic()
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=60)
        took = time.monotonic() - t0
    finally:
        with contextlib.suppress(ProcessLookupError):
            proc.kill()
    assert proc.returncode == 143, err.decode()
    assert took < 2.0, took
    assert not out.exists()
    assert [p.name for p in tmp_path.iterdir()] == []
    assert b"terminated; nothing was written" in err and b"Traceback" not in err
