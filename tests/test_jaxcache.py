"""Every command's persistent compile cache: set through JAX's environment options before JAX
starts, through its config after, off with CABLECAL_JAX_CACHE=0."""

from __future__ import annotations

import os
import subprocess
import sys

from cablecal.jaxcache import cache_dir

from .conftest import ROOT

PROBE = (
    "import sys; from cablecal.jaxcache import enable_compile_cache; "
    "got = enable_compile_cache(); assert 'jax' not in sys.modules; import jax; "
    "print(got, jax.config.jax_compilation_cache_dir, "
    "jax.config.jax_persistent_cache_min_compile_time_secs)"
)


def _probe(value: str) -> list[str]:
    env = dict(os.environ, CABLECAL_JAX_CACHE=value, PYTHONPATH=str(ROOT), JAX_PLATFORMS="cpu")
    env.pop("JAX_COMPILATION_CACHE_DIR", None)
    env.pop("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", None)
    out = subprocess.run(
        [sys.executable, "-c", PROBE], env=env, capture_output=True, text=True, check=True
    )
    return out.stdout.split()


def test_cache_set_before_jax_starts_keeps_every_program(tmp_path):
    got, jax_dir, min_s = _probe(str(tmp_path / "c"))
    assert got == jax_dir == str(tmp_path / "c")
    assert float(min_s) == 0.0


def test_cache_off(monkeypatch):
    got, jax_dir, _ = _probe("0")
    assert got == "None" and jax_dir == "None"
    monkeypatch.setenv("CABLECAL_JAX_CACHE", "0")
    assert cache_dir() is None
    monkeypatch.setenv("CABLECAL_JAX_CACHE", "/x/y")
    assert cache_dir() == "/x/y"
