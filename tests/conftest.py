"""Shared fixtures: paths, the default robot, a CLI runner, the paper's data folder."""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import numpy as np
import pytest

from cablecal.jaxcache import enable_compile_cache

# Each pytest-xdist worker runs on a CPU of its own (when there are no more workers than CPUs):
# two workers whose XLA:CPU pools both spanned both cores ran 13 % longer (4 fit-heavy files,
# 104-109 s against 91-94 s, user CPU -15 %). Set before JAX starts, so each worker's pool
# has one thread; the machine's CPUs stay in CABLECAL_TEST_ALL_CPUS for the tests that need
# them (`machine_cpus`, `on_all_cpus`). CABLECAL_TEST_PIN=0 turns it off.
ALL_CPUS_ENV = "CABLECAL_TEST_ALL_CPUS"
_WORKER = os.environ.get("PYTEST_XDIST_WORKER", "")
if (
    hasattr(os, "sched_setaffinity")
    and _WORKER.startswith("gw")
    and os.environ.get("CABLECAL_TEST_PIN", "1") != "0"
):
    _CPUS = sorted(os.sched_getaffinity(0))
    if 2 <= int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "1")) <= len(_CPUS):
        os.environ.setdefault(ALL_CPUS_ENV, ",".join(map(str, _CPUS)))
        os.sched_setaffinity(0, {_CPUS[int(_WORKER[2:]) % len(_CPUS)]})


def machine_cpus() -> list[int]:
    """The CPUs this run may use (a pinned worker's own affinity is one of them)."""
    if os.environ.get(ALL_CPUS_ENV):
        return [int(c) for c in os.environ[ALL_CPUS_ENV].split(",")]
    if hasattr(os, "sched_getaffinity"):
        return sorted(os.sched_getaffinity(0))
    return list(range(os.cpu_count() or 1))


def on_all_cpus(cmd: list[str]) -> list[str]:
    """``cmd`` run on every CPU of the run, not the pinned worker's one (``taskset``; a
    ``preexec_fn`` would fork the multithreaded JAX process without exec)."""
    taskset = shutil.which("taskset")
    if taskset is None or not os.environ.get(ALL_CPUS_ENV):
        return cmd
    return [taskset, "-c", os.environ[ALL_CPUS_ENV], *cmd]


os.environ.setdefault("JAX_PLATFORMS", "cpu")
os.environ.setdefault("SOURCE_DATE_EPOCH", "1765000000")
# The CLI's persistent JAX compile cache goes to a per-run folder, never to the user's home;
# the workers of one pytest-xdist run share theirs.
_RUN = os.environ.get("PYTEST_XDIST_TESTRUNUID") or str(os.getpid())
_CACHE = Path(os.environ.get("TMPDIR", "/tmp")) / f"cablecal-test-jax-cache-{_RUN}"
os.environ["CABLECAL_JAX_CACHE"] = str(_CACHE)
# JAX's own variable too: a worker inherits the controller's (its pid's folder), while the CLI
# points JAX at CABLECAL_JAX_CACHE, so the workers and their CLI subprocesses looked in two
# folders and compiled each other's programs again
os.environ["JAX_COMPILATION_CACHE_DIR"] = str(_CACHE)
enable_compile_cache()  # library calls too: a program compiled once serves every worker

ROOT = Path(__file__).resolve().parents[1]
SEED_DATA = ROOT.parent / "shared" / "seed-data"


@pytest.fixture(scope="session")
def default_config() -> Path:
    return ROOT / "configs" / "default.toml"


@pytest.fixture(scope="session")
def robot(default_config):
    from cablecal.sim.config import load_robot

    return load_robot(default_config)


@pytest.fixture()
def runner():
    from typer.testing import CliRunner

    return CliRunner()


@pytest.fixture(scope="session")
def seed_data() -> Path:
    if not (SEED_DATA / "datasets" / "final").is_dir():
        pytest.skip("../shared/seed-data is not present")
    return SEED_DATA


def payload_field(n: int, mass: float, seed: int):
    """A smooth synthetic dataset whose error grows with ``mass`` (for fit / curve tests, m)."""
    from cablecal.data.dataset import Dataset

    rng = np.random.default_rng(seed)
    meas = rng.uniform([-1.2, -3.5, 0.0], [1.2, 3.5, 2.0], (n, 3))
    err = np.stack(
        [
            0.004 * np.sin(1.5 * meas[:, 0]),
            0.003 * np.cos(meas[:, 1]),
            0.002 * mass * (1 + 0.3 * np.cos(meas[:, 0])),
        ],
        1,
    )
    return Dataset(meas + err, meas)


# ---------------------------------------------------------------- pytest-xdist: longest first
# `make test` runs `pytest -n 2 --dist loadfile`: one worker takes a whole file at a time, in the
# order of the queue. pytest-xdist's default queue puts the files with the most tests first, so
# the few-test files whose tests compile an MJX settle or fit for tens of seconds came last and
# one worker finished them alone while the other sat idle. The queue here is longest first (the
# worker seconds of a `make test` run on 2 cores, roughly; files not named follow in their
# usual order): the short files fill the gaps at the end. Within a file the order is unchanged.
# Files that compile the same program (simulate's settle: test_simulate_cli and test_workflow)
# sit apart, so that the second finds the first's program in the run's compile cache.
HEAVY_FIRST = (  # worker seconds by file, `make test` of 0d8fd8a on 2 cores (2026-12-23)
    # simulate's default settle (2,048 worlds, ~30 s to compile) first: test_sim, test_workflow
    # and test_payload's verify load it from the run's cache once it is there; with test_sim
    # next to it in the queue, the two workers compiled it side by side
    "test_simulate_cli.py",  # 32 (58 when it compiles the settle)
    # the second worker's first file needs no settle: test_payload's verify (22 s into it) came
    # while test_simulate_cli was still compiling the settle, so both compiled it (26 s each)
    "test_identify.py",  # 120
    "test_catenary.py",  # 113
    "test_payload.py",  # 135 (its verify loads the default settle from the run's cache)
    "test_regions.py",  # 109
    "test_platform_sim.py",  # 65 (fresh clone of 05f6e93, 2026-12-25, profile CPU-s)
    "test_sim.py",  # 108
    "test_platform_identify.py",  # 66 (05f6e93)
    "test_train.py",  # 58
    "test_constrained.py",  # 37 (05f6e93, after its simulate test went to test-slow)
    "test_curve.py",  # 47
    "test_reliability.py",  # 46
    "test_report.py",  # 34
    "test_stations.py",  # 28
    "test_platform.py",  # 43 (05f6e93)
    "test_trainloop.py",  # 24
    "test_workflow.py",  # 23
    "test_threads.py",  # 23
    "test_nearest.py",  # 23
    "test_fit_cli.py",  # 19
    "test_sim_chunks.py",  # 8 (its SIGTERM check loads the default settle from the cache)
    "test_install.py",  # 11
)


def pytest_configure(config):
    from tests.compile_profile import register

    register(config)  # CABLECAL_TEST_PROFILE=DIR: each test's compilations, one line per test
    # the controller's scheduler reads this: keep the queue in the collection order made below
    if hasattr(config.option, "loadscopereorder"):
        config.option.loadscopereorder = False


def pytest_collection_finish(session):
    import jax

    if jax.config.jax_enable_x64:  # every float32 program of the run would be traced in float64
        raise pytest.UsageError(
            "a test module turned on float64 for the whole run (jax_enable_x64) when imported; "
            "use `with jax.enable_x64(True):` inside the test or an autouse fixture"
        )


def pytest_collection_modifyitems(session, config, items):
    rank = {name: i for i, name in enumerate(HEAVY_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(HEAVY_FIRST)))  # stable
