"""The persistent compilation cache every command uses (JAX's, in ``~/.cache/cablecal/jax``).

A fresh ``cablecal`` process otherwise compiles every program again: the MJX settle of
``simulate`` and ``verify``, the oracle's Newton solves of ``identify`` and ``evaluate``, the
training chunks of ``fit``. JAX then still traces each program to find its cache key, but skips
XLA's compilation. Every program is kept, however fast it compiled (the 20-row training chunk
compiles in under a second and was never kept with JAX's default threshold of one second).

``CABLECAL_JAX_CACHE`` moves the cache; ``CABLECAL_JAX_CACHE=0`` turns it off.
"""

from __future__ import annotations

import contextlib
import os
import sys
from pathlib import Path

__all__ = ["CACHE_ENV", "cache_dir", "enable_compile_cache"]

CACHE_ENV = "CABLECAL_JAX_CACHE"


def cache_dir() -> str | None:
    """The cache directory from ``CABLECAL_JAX_CACHE`` (default ``~/.cache/cablecal/jax``), or
    None when it is "0" or empty."""
    raw = os.environ.get(CACHE_ENV, str(Path.home() / ".cache" / "cablecal" / "jax")).strip()
    return None if raw in ("", "0") else raw


def enable_compile_cache() -> str | None:
    """Point JAX's persistent cache at :func:`cache_dir`, keeping every program.

    Before JAX is imported this only sets JAX's environment options (a command that never
    imports JAX pays nothing); after, it updates JAX's config. Returns the directory or None.
    """
    path = cache_dir()
    if path is None:
        return None
    if "jax" in sys.modules:
        import jax

        with contextlib.suppress(Exception):
            jax.config.update("jax_compilation_cache_dir", path)
            jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    else:
        os.environ.setdefault("JAX_COMPILATION_CACHE_DIR", path)
        os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0")
    return path
