"""CPU thread control (``--threads`` / ``CABLECAL_THREADS``): parsing, refusals, and a real
subprocess whose XLA:CPU backend starts on one core."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from cablecal.cli import app
from cablecal.data.dataset import make_meta, write_dataset
from cablecal.errors import InputError
from cablecal.threads import THREADS_ENV, available_cpus, limit_cpu_threads, threads_from_env

from .conftest import machine_cpus, on_all_cpus, payload_field

MULTI = pytest.mark.skipif(
    not hasattr(os, "sched_setaffinity") or len(machine_cpus()) < 2,
    reason="needs CPU affinity control and at least 2 CPUs",
)


@pytest.mark.fast
def test_env_parsing(monkeypatch):
    monkeypatch.delenv(THREADS_ENV, raising=False)
    assert threads_from_env(None) is None
    assert threads_from_env(3) == 3
    monkeypatch.setenv(THREADS_ENV, " 2 ")
    assert threads_from_env(None) == 2
    assert threads_from_env(1) == 1  # the option wins over the environment
    monkeypatch.setenv(THREADS_ENV, "two")
    with pytest.raises(InputError, match=THREADS_ENV):
        threads_from_env(None)


@pytest.mark.fast
def test_all_cores_is_a_no_op():
    before = available_cpus()
    assert limit_cpu_threads(None) == before
    assert limit_cpu_threads(0) == before
    assert limit_cpu_threads(before + 5) == before
    assert available_cpus() == before


@pytest.mark.fast
def test_negative_refused():
    with pytest.raises(InputError, match="^threads: "):
        limit_cpu_threads(-2)


@MULTI
def test_refused_once_jax_has_started():
    """In a process on every core (a pinned test worker has one, where any limit is a no-op)."""
    code = (
        "import os\n"
        "import jax.numpy as jnp\n"
        "from cablecal.errors import InputError\n"
        "from cablecal.threads import available_cpus, limit_cpu_threads\n"
        "before = available_cpus()\n"
        "jnp.ones(2).block_until_ready()\n"
        "try:\n"
        "    limit_cpu_threads(1)\n"
        "except InputError as exc:\n"
        "    said = 'refused' if 'already started' in str(exc) else str(exc)\n"
        "    print(said, available_cpus() == before)\n"
    )
    out = subprocess.run(
        on_all_cpus([sys.executable, "-c", code]),
        capture_output=True,
        text=True,
        check=True,
        timeout=120,
    )
    assert out.stdout.split() == ["refused", "True"], out.stdout + out.stderr


@pytest.mark.fast
def test_cli_bad_threads_is_one_line(runner, tmp_path):
    res = runner.invoke(app, ["--threads", "-1", "summary", str(tmp_path / "x.json")])
    assert res.exit_code == 1
    lines = [ln for ln in res.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and "--threads" in lines[0], res.stderr


@MULTI
def test_subprocess_runs_on_one_core():
    code = (
        "import os\n"
        "from cablecal.threads import limit_cpu_threads\n"
        "n = limit_cpu_threads(1)\n"
        "import jax.numpy as jnp\n"
        "v = float(jnp.arange(10.0).sum())\n"
        "print(n, len(os.sched_getaffinity(0)), v)\n"
    )
    out = subprocess.run(
        on_all_cpus([sys.executable, "-c", code]),  # start on every core, as a shell does
        capture_output=True,
        text=True,
        check=True,
        timeout=120,
    )
    assert out.stdout.split() == ["1", "1", "45.0"]


@MULTI
def test_cli_fit_with_threads_env(tmp_path):
    """``CABLECAL_THREADS=1 cablecal fit ...`` in a real process: exit 0 and a model dir. 120
    rows, 16-16, 2 networks: the training programs of test_reliability's model fixture and
    test_plan's fits, which the process loads from the run's compile cache once they are there
    (the cores a process may use are not part of a program)."""
    data = tmp_path / "d.csv"
    write_dataset(data, payload_field(120, 17.0, seed=3), make_meta(payload_kg=17.0))
    env = dict(os.environ, **{THREADS_ENV: "1"})
    out = subprocess.run(
        on_all_cpus(
            [sys.executable, "-m", "cablecal.cli", "fit", str(data), "--out", str(tmp_path / "m")]
            + ["--epochs", "20", "--l2", "0.01", "--hidden", "16,16", "--ensemble", "2", "--json"]
        ),
        capture_output=True,
        text=True,
        env=env,
        timeout=300,
    )
    assert out.returncode == 0, out.stderr
    report = json.loads(out.stdout)
    assert report["rows_train"] == 120
    assert report["cpu_threads"] == 1  # the variable took effect before JAX started
    assert (tmp_path / "m" / "model.json").is_file()
