"""Where a test run's time goes: per test, the XLA compilations it caused (opt-in).

``CABLECAL_TEST_PROFILE=DIR make test`` (or any pytest run) writes one JSON line per test to
``DIR/<worker>.jsonl``: the test's id, its wall and CPU seconds (setup + call + teardown; the
CPU of its finished subprocesses included), and the
in-process seconds JAX spent tracing, lowering to MLIR and compiling (``backend`` includes a
load from the persistent cache, which ``cache_saved_s`` tells apart), with every compiled
function's name and time. Subprocesses (the CLI tests' ``cablecal`` runs) are not seen: their
time shows in ``wall_s`` only. ``benchmarks/test_profile.py DIR`` sums the lines.

JAX reports its compile phases through ``jax.monitoring``; the listener adds each event to the
test that is running when it fires.
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

import pytest

PROFILE_ENV = "CABLECAL_TEST_PROFILE"
_EVENTS = {
    "/jax/core/compile/jaxpr_trace_duration": "trace_s",
    "/jax/core/compile/jaxpr_to_mlir_module_duration": "mlir_s",
    "/jax/core/compile/backend_compile_duration": "backend_s",
    "/jax/compilation_cache/compile_time_saved_sec": "cache_saved_s",
}


def _cpu_s() -> float:
    """CPU seconds of this process and of its finished subprocesses (the CLI runs): the figure
    that other jobs on the machine move least."""
    t = os.times()
    return t.user + t.system + t.children_user + t.children_system


class CompileProfile:
    """The pytest plugin: one record per test, written when the test's teardown ends."""

    def __init__(self, folder: Path) -> None:
        folder.mkdir(parents=True, exist_ok=True)
        worker = os.environ.get("PYTEST_XDIST_WORKER", "main")
        self.path = folder / f"{worker}.jsonl"
        self.current: dict | None = None
        import jax.monitoring

        jax.monitoring.register_event_duration_secs_listener(self._on_event)

    def _on_event(self, event: str, duration_s: float, **kwargs) -> None:
        key = _EVENTS.get(event)
        if key is None or self.current is None:
            return
        self.current[key] = self.current.get(key, 0.0) + float(duration_s)
        if key == "backend_s":
            name = str(kwargs.get("fun_name", "?"))
            self.current["programs"].append([name, round(float(duration_s), 3)])

    @pytest.hookimpl(hookwrapper=True)
    def pytest_runtest_protocol(self, item, nextitem):
        self.current = {"test": item.nodeid, "programs": []}
        start, cpu0 = time.perf_counter(), _cpu_s()
        yield
        self.current["wall_s"] = round(time.perf_counter() - start, 3)
        self.current["cpu_s"] = round(_cpu_s() - cpu0, 3)
        with self.path.open("a") as f:
            f.write(json.dumps(self.current) + "\n")
        self.current = None


def register(config) -> None:
    """Turn the profile on when ``CABLECAL_TEST_PROFILE`` names a folder (once per run)."""
    folder = os.environ.get(PROFILE_ENV, "").strip()
    if folder and not config.pluginmanager.has_plugin("cablecal-compile-profile"):
        config.pluginmanager.register(CompileProfile(Path(folder)), "cablecal-compile-profile")


def pytest_configure(config) -> None:
    """As a plugin of its own (``pytest -p tests.compile_profile``, outside this suite)."""
    register(config)
