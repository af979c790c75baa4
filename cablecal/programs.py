"""Traced programs kept on disk: a later process loads a program instead of tracing it again.

JAX's persistent compilation cache (:mod:`cablecal.jaxcache`) skips XLA's compilation, but every
process still traces the Python function to find the cache key. For the deep solvers that is
most of a short command: the command inversion through the catenary equilibrium traces for
2.3-3.5 s and then runs 1,000 rows in under 2 s. :func:`stored_call` exports the traced program
(``jax.export``: StableHLO) into the cache directory, keyed by a name, the arguments' tree,
shapes and dtypes, cablecal's source code (a hash of every module, so any change of the code
traces afresh) and the versions of jax, jaxlib, MuJoCo/MJX and flax; a later process
deserialises it in milliseconds and the compilation cache supplies the executable.

Only for functions whose result depends on nothing but their arguments and the ``name``: a
program that holds values as constants (the MJX model of a robot) puts their
:func:`value_digest` in its name. ``CABLECAL_JAX_CACHE=0`` turns
it off with the compilation cache; an unreadable or stale file is traced and written again.
"""

from __future__ import annotations

import functools
import hashlib
import os
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

from cablecal.jaxcache import cache_dir

__all__ = ["code_hash", "program_key", "stored_call", "value_digest"]

_LOADED: dict[str, Any] = {}


@functools.cache
def code_hash() -> str:
    """SHA-256 of every cablecal source file (computed once per process)."""
    root = Path(__file__).resolve().parent
    h = hashlib.sha256()
    for path in sorted(root.rglob("*.py")):
        h.update(str(path.relative_to(root)).encode())
        h.update(path.read_bytes())
    return h.hexdigest()


@functools.cache
def _versions() -> tuple[str, ...]:
    """The versions of the libraries whose code a program may hold (jax, MJX, ...), looked up
    once per process."""
    from importlib import metadata

    out = []
    for dist in ("jax", "jaxlib", "mujoco", "mujoco-mjx", "flax"):
        try:
            out.append(f"{dist}={metadata.version(dist)}")
        except metadata.PackageNotFoundError:
            out.append(f"{dist}=-")
    return tuple(out)


def value_digest(tree: Any) -> str:
    """A digest of a pytree's structure and every leaf's bytes (for a ``name`` whose program
    holds these values as constants, e.g. a robot's arrays)."""
    import jax
    import numpy as np

    leaves, treedef = jax.tree.flatten(tree)
    h = hashlib.sha256(repr(treedef).encode())
    for v in leaves:
        a = np.asarray(v)
        h.update(f"{a.shape}:{a.dtype}".encode())
        h.update(a.tobytes())
    return h.hexdigest()[:32]


def program_key(name: str, args: tuple) -> str:
    """The key of the program ``name`` for these arguments (a hex digest)."""
    import jax
    import numpy as np

    leaves, tree = jax.tree.flatten(args)
    x64 = str(jax.dtypes.canonicalize_dtype(np.float64))  # float32 unless x64 is on
    sig = [name, repr(tree), code_hash(), *_versions(), jax.default_backend(), x64]
    sig += [f"{tuple(v.shape)}:{v.dtype}" for v in leaves]
    return hashlib.sha256("\n".join(sig).encode()).hexdigest()[:32]


def _export(fun: Callable, args: tuple) -> Any:
    import jax
    from jax import export

    leaves, tree = jax.tree.flatten(args)
    flat = jax.jit(lambda lv: fun(*jax.tree.unflatten(tree, lv)))
    return export.export(flat)([jax.ShapeDtypeStruct(v.shape, v.dtype) for v in leaves])


def _load_or_export(path: Path, fun: Callable, args: tuple) -> Any:
    from jax import export

    if path.is_file():
        try:
            return export.deserialize(bytearray(path.read_bytes()))
        except Exception:  # noqa: BLE001 - truncated or from another jax: trace again
            pass
    exported = _export(fun, args)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.name, suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(exported.serialize())
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    return exported


def stored_call(name: str, fun: Callable[..., Any], *args: Any) -> Any:
    """``fun(*args)`` run through its stored program.

    Args:
      name: names ``fun`` with everything it depends on besides ``args`` (e.g. static
        iteration counts: ``"commands_for/8"``).
      fun: a pure function of array pytrees; its result a pytree of arrays (tuples, lists,
        dicts).
      args: pytrees of arrays (``shape`` and ``dtype`` on every leaf); custom pytree nodes are
        fine (they are flattened before the export).

    Returns:
      What ``jax.jit(fun)(*args)`` returns.
    """
    import jax

    root = cache_dir()
    if root is None:
        return jax.jit(fun)(*args)
    key = program_key(name, args)
    exported = _LOADED.get(key)
    if exported is None:
        try:
            exported = _load_or_export(Path(root) / "programs" / f"{key}.jaxexport", fun, args)
        except OSError:  # a read-only cache directory: trace as usual
            return jax.jit(fun)(*args)
        _LOADED[key] = exported
    return exported.call(jax.tree.leaves(args))
