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

import pytest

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


@pytest.mark.fast
def test_signal_inside_a_callback_reaches_the_main_thread():
    """A handler that runs inside a callback Python cannot raise from (a ``__del__``, JAX's
    garbage-collection callback) would be printed as "Exception ignored" and lost; the guard
    delivers the signal again, so the main thread is interrupted and nothing is printed."""
    code = textwrap.dedent(
        """
        import signal
        from cablecal.cli._app import _SignalGuard

        _SignalGuard().install()

        class Dropped:
            def __del__(self):
                signal.raise_signal(signal.SIGINT)
                for _ in range(10000):  # the handler runs here, inside __del__
                    pass

        try:
            Dropped()
            for _ in range(10**7):
                pass
            print("not interrupted")
        except KeyboardInterrupt:
            print("interrupted in the main thread")
        """
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert out.stdout.strip() == "interrupted in the main thread", (out.stdout, out.stderr)
    assert "Exception ignored" not in out.stderr and "Traceback" not in out.stderr, out.stderr
