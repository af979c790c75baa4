"""How many CPU cores JAX's CPU backend (XLA:CPU) runs on.

XLA:CPU sizes its thread pool from the process's CPU affinity when the backend starts. For
tiny networks trained with many small sequential steps (the paper's 3-8-3 net, minibatch Adam)
the per-kernel hand-off between pool threads costs more than the arithmetic: one thread is
faster (measured in ``benchmarks/RESULTS.md``: 10.05 s vs 12.4 s on a 2-core machine). For the
default full-batch L-BFGS fit of 64x64 nets the extra cores pay (59.4 s on 2 cores vs 75.8 s
on one), so the default is every core the process may use.

``limit_cpu_threads`` must run before JAX's first computation; the CLI calls it from the
``--threads`` option and the ``CABLECAL_THREADS`` environment variable.
"""

from __future__ import annotations

import os

from cablecal.errors import InputError

__all__ = ["THREADS_ENV", "available_cpus", "limit_cpu_threads", "threads_from_env"]

THREADS_ENV = "CABLECAL_THREADS"
"""Environment variable read by the CLI when its threads option is not given (0 or empty: all)."""


def available_cpus() -> int:
    """Number of CPUs this process may run on (affinity-aware where the OS reports it)."""
    if hasattr(os, "sched_getaffinity"):
        return len(os.sched_getaffinity(0))
    return os.cpu_count() or 1


def _backend_started() -> bool:
    try:
        from jax._src import xla_bridge
    except ImportError:  # pragma: no cover - jax is a dependency
        return False
    started = getattr(xla_bridge, "backends_are_initialized", None)
    return bool(started()) if callable(started) else False


def limit_cpu_threads(threads: int | None) -> int:
    """Restrict this process (and the XLA:CPU pool it will start) to ``threads`` CPUs.

    Args:
      threads: number of CPUs; None or 0 keeps every CPU the process may use. Values above the
        available count are clipped to it.

    Returns:
      The number of CPUs the process may use afterwards.

    Raises:
      InputError: ``threads`` < 0, or JAX's backend has already started with another size (the
        thread pool cannot be resized then), or the OS cannot set CPU affinity.
    """
    if threads is not None and threads < 0:
        raise InputError(f"must be >= 0 (0 = all cores), got {threads}", param="threads")
    count = available_cpus()
    if threads is None or threads == 0 or threads >= count:
        return count
    have = sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else None
    if have is None or not hasattr(os, "sched_setaffinity"):
        raise InputError("this OS does not let a process choose its CPUs", param="threads")
    if _backend_started():
        raise InputError(
            "JAX has already started its CPU backend; set it before any computation",
            param="threads",
        )
    os.sched_setaffinity(0, set(have[:threads]))
    return threads


def threads_from_env(value: int | None) -> int | None:
    """``value`` if given, else ``$CABLECAL_THREADS`` (None when unset or empty).

    Raises:
      InputError: the variable is not a whole number.
    """
    if value is not None:
        return value
    raw = os.environ.get(THREADS_ENV, "").strip()
    if not raw:
        return None
    try:
        return int(raw)
    except ValueError:
        raise InputError(f"{THREADS_ENV}: expected a whole number, got {raw!r}") from None
