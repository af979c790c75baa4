"""SIGINT / SIGTERM while the process waits inside XLA: exit 130 / 143 at once, nothing written.

Python runs signal handlers only between bytecodes of the main thread, never while it is blocked
in a compile or a device call; the CLI's watchdog thread (``cablecal.cli._app``) ends the
process then, after removing the temporaries of atomic writes in progress.
"""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from cablecal.threads import available_cpus

from .conftest import ROOT

pytestmark = pytest.mark.skipif(sys.platform == "win32", reason="POSIX signals")

BLOCKED = textwrap.dedent(
    """
    import sys
    from pathlib import Path
    import jax, jax.numpy as jnp, numpy as np
    from cablecal.atomic import atomic_directory
    from cablecal.cli import _app

    @_app.app.command("block")
    def block(out: Path) -> None:
        f = jax.jit(lambda x: jax.lax.while_loop(
            lambda c: c[1] < 2**30, lambda c: (jnp.tanh(c[0] @ c[0]), c[1] + 1), (x, 0))[0])
        with atomic_directory(out) as tmp:
            (tmp / "part.txt").write_text("half")
            y = f(jnp.ones((64, 64)) * 1e-3)  # runs for hours
            print("waiting", flush=True)
            np.asarray(y)  # blocks inside XLA: the Python handler cannot run here

    _app.main()
    """
)


def _env() -> dict[str, str]:
    env = dict(os.environ, JAX_PLATFORMS="cpu", PYTHONUNBUFFERED="1")
    env.pop("CABLECAL_PROGRESS", None)
    return env


@pytest.mark.parametrize("sig, code", [(signal.SIGTERM, 143), (signal.SIGINT, 130)])
def test_signal_while_blocked_in_a_device_call_exits_at_once(tmp_path, sig, code):
    out = tmp_path / "model"
    proc = subprocess.Popen(
        [sys.executable, "-c", BLOCKED, "block", str(out)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        env=_env(),
        cwd=tmp_path,
    )
    try:
        line = proc.stdout.readline()
        assert line.strip() == b"waiting", proc.communicate(timeout=60)
        time.sleep(0.5)  # np.asarray is waiting on the device now
        t0 = time.monotonic()
        proc.send_signal(sig)
        _, err = proc.communicate(timeout=30)
        took = time.monotonic() - t0
    finally:
        with contextlib.suppress(ProcessLookupError):
            proc.kill()
    assert proc.returncode == code, err.decode()
    assert took < 2.0, took
    assert not out.exists()
    assert [p.name for p in tmp_path.iterdir()] == []  # the temporary folder is gone too
    assert b"nothing was written" in err and b"Traceback" not in err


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
@pytest.mark.skipif(not Path("/proc/self/task").is_dir(), reason="needs Linux /proc")
@pytest.mark.skipif(available_cpus() < 2, reason="spots the device call by XLA's pool threads")
def test_sigterm_during_simulate_device_call(tmp_path):
    """SIGTERM while ``simulate`` runs a settle chunk: exit 143 within 2 s, no output."""
    out = tmp_path / "d"
    cmd = [sys.executable, "-m", "cablecal.cli", "simulate", "--config"]
    cmd += [str(ROOT / "configs" / "default.toml"), "--payload", "33", "--samples", "100000"]
    cmd += ["--seed", "5", "--out", str(out)]
    proc = subprocess.Popen(
        cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=_env(), cwd=tmp_path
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
