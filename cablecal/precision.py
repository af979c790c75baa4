"""Float32 matrix products at full float32 precision on a GPU.

On NVIDIA GPUs from Ampere on, JAX's default precision lets XLA run float32 matrix products in
TF32 (10-bit mantissa), which can cost the compensator its last digits. On the CPU products are
full float32 already, and asking for ``"highest"`` there only slows them down (the final fit of
1,200 rows: 13.0 -> 17.8 s on 2 cores, ``benchmarks/RESULTS.md``). So every cablecal entry point
(each CLI command, each workflow function of :mod:`cablecal`) asks for ``"highest"`` where JAX
will run on a GPU: a CUDA plugin is installed and ``JAX_PLATFORMS`` does not exclude it. A user's
own ``JAX_DEFAULT_MATMUL_PRECISION`` is kept.
"""

from __future__ import annotations

import contextlib
import functools
import importlib.util
import os
import sys

__all__ = ["PRECISION_ENV", "gpu_plugin_installed", "use_full_precision"]

PRECISION_ENV = "JAX_DEFAULT_MATMUL_PRECISION"
_PLUGINS = (
    "jax_cuda12_plugin",
    "jax_cuda13_plugin",
    "jax_plugins.xla_cuda12",
    "jax_plugins.xla_cuda13",
)


@functools.cache
def gpu_plugin_installed() -> bool:
    """Whether one of JAX's CUDA plugins can be imported (found without importing JAX; looked
    up once per process, not at every workflow-function access)."""
    for name in _PLUGINS:
        with contextlib.suppress(ImportError, ValueError):
            if importlib.util.find_spec(name) is not None:
                return True
    return False


def _gpu_expected() -> bool:
    platforms = os.environ.get("JAX_PLATFORMS", "").strip().lower()
    if platforms:
        return any(p in platforms for p in ("cuda", "gpu", "rocm"))
    return gpu_plugin_installed()


def use_full_precision() -> str | None:
    """Ask for full float32 products (``"highest"``) where JAX will use a GPU.

    Before JAX is imported this sets JAX's environment option; after, it updates JAX's config.
    Returns the precision set by the user or here, or None (the CPU: JAX's default).
    """
    if PRECISION_ENV in os.environ:
        return os.environ[PRECISION_ENV]
    if not _gpu_expected():
        return None
    os.environ[PRECISION_ENV] = "highest"
    if "jax" in sys.modules:
        import jax

        with contextlib.suppress(Exception):
            jax.config.update("jax_default_matmul_precision", "highest")
    return "highest"
