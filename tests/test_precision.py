"""Full float32 matrix products where JAX runs on a GPU (not TF32), JAX's default on the CPU
(where "highest" only slows products down), the user's own setting always kept."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

from cablecal import precision

from .conftest import ROOT

PROBE = (
    "import cablecal; cablecal.FitOptions; import jax; "
    "print(jax.config.jax_default_matmul_precision)"
)


def _probe(**env_extra: str) -> str:
    env = dict(os.environ, PYTHONPATH=str(ROOT), **env_extra)
    if "JAX_DEFAULT_MATMUL_PRECISION" not in env_extra:
        env.pop("JAX_DEFAULT_MATMUL_PRECISION", None)
    out = subprocess.run(
        [sys.executable, "-c", PROBE], env=env, capture_output=True, text=True, check=True
    )
    return out.stdout.strip()


def test_cpu_keeps_jax_default_and_the_users_setting_is_kept():
    assert _probe(JAX_PLATFORMS="cpu") == "None"
    assert _probe(JAX_PLATFORMS="cpu", JAX_DEFAULT_MATMUL_PRECISION="bfloat16") == "bfloat16"


@pytest.mark.fast
def test_gpu_platform_asks_for_highest(monkeypatch):
    monkeypatch.delenv("JAX_DEFAULT_MATMUL_PRECISION", raising=False)
    monkeypatch.setenv("JAX_PLATFORMS", "cuda,cpu")
    assert precision.use_full_precision() == "highest"  # jax is imported here: config too
    import jax

    try:
        assert jax.config.jax_default_matmul_precision == "highest"
        assert os.environ["JAX_DEFAULT_MATMUL_PRECISION"] == "highest"
    finally:
        jax.config.update("jax_default_matmul_precision", None)
        monkeypatch.delenv("JAX_DEFAULT_MATMUL_PRECISION", raising=False)


@pytest.mark.fast
def test_without_platforms_a_cuda_plugin_decides(monkeypatch):
    monkeypatch.delenv("JAX_DEFAULT_MATMUL_PRECISION", raising=False)
    monkeypatch.delenv("JAX_PLATFORMS", raising=False)
    monkeypatch.setattr(precision, "gpu_plugin_installed", lambda: False)
    assert precision.use_full_precision() is None
    assert "JAX_DEFAULT_MATMUL_PRECISION" not in os.environ
