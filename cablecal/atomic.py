"""Atomic file and directory writes: nothing half-written on failure or interruption.

Every artefact (dataset, sidecar, model directory, table) is written to a temporary name in the
same folder, flushed and fsync'ed, then renamed over the final name. A crash or a signal before
the rename leaves the old file (or nothing); the temporary is removed on any exception.

Temporaries in flight are listed in a registry, and the renames that commit them run under one
lock, so an exit forced from another thread (the CLI's signal watchdog, when the main thread is
stuck in a device call) can remove them with :func:`discard_temporaries` and never lands
between two renames.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import shutil
import tempfile
import threading
from collections.abc import Iterator
from pathlib import Path
from typing import Any

__all__ = [
    "atomic_write_bytes",
    "atomic_write_text",
    "atomic_write_json",
    "json_default",
    "atomic_directory",
    "sha256_file",
    "sha256_bytes",
    "discard_temporaries",
]

_LOCK = threading.Lock()
_LIVE: set[Path] = set()
"""Temporary files and folders of the atomic writes in progress (guarded by ``_LOCK``)."""


def _remove(path: Path) -> None:
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path, ignore_errors=True)
    else:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(path)


def discard_temporaries(timeout_s: float = 2.0) -> list[Path]:
    """Remove every temporary of the atomic writes in progress; for an exit forced right after.

    Waits up to ``timeout_s`` for a commit (a rename) in progress, then keeps the lock, so no
    write can start or commit afterwards in this process.

    Returns:
      The paths removed.
    """
    _LOCK.acquire(timeout=timeout_s)
    gone = sorted(_LIVE)
    for path in gone:
        _remove(path)
    _LIVE.clear()
    return gone


def _fsync_dir(path: Path) -> None:
    with contextlib.suppress(OSError):
        fd = os.open(path, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


def atomic_write_bytes(path: str | os.PathLike[str], data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically (temp file + fsync + rename).

    Args:
      path: destination file; its parent folder is created if missing.
      data: the bytes to write.

    Returns:
      The destination as a :class:`Path`.
    """
    dest = Path(path)
    dest.parent.mkdir(parents=True, exist_ok=True)
    with _LOCK:
        fd, tmp = tempfile.mkstemp(prefix=f".{dest.name}.", suffix=".tmp", dir=dest.parent)
        _LIVE.add(Path(tmp))
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        with _LOCK:
            os.replace(tmp, dest)
            _LIVE.discard(Path(tmp))
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        _LIVE.discard(Path(tmp))
        raise
    _fsync_dir(dest.parent)
    return dest


def atomic_write_text(path: str | os.PathLike[str], text: str) -> Path:
    """Write UTF-8 ``text`` atomically. See :func:`atomic_write_bytes`."""
    return atomic_write_bytes(path, text.encode("utf-8"))


def json_default(obj: Any) -> Any:
    """``json.dumps(default=...)`` for the artefacts: arrays as lists, paths as strings."""
    if hasattr(obj, "tolist"):
        return obj.tolist()
    if isinstance(obj, Path):
        return str(obj)
    raise TypeError(f"not JSON serialisable: {type(obj).__name__}")


def atomic_write_json(path: str | os.PathLike[str], obj: Any) -> Path:
    """Write ``obj`` as indented, key-sorted JSON atomically (arrays and paths allowed)."""
    text = json.dumps(obj, indent=2, sort_keys=True, default=json_default)
    return atomic_write_text(path, text + "\n")


@contextlib.contextmanager
def atomic_directory(path: str | os.PathLike[str]) -> Iterator[Path]:
    """Build a directory under a temporary name and rename it into place on success.

    Usage::

        with atomic_directory("models/m17") as tmp:
            (tmp / "model.json").write_text(...)

    An existing directory at ``path`` is replaced only once the new one is complete. On any
    exception (KeyboardInterrupt and SystemExit included) the temporary directory is removed and
    the old directory, if any, is left untouched.

    Args:
      path: the final directory.

    Yields:
      The temporary directory to fill.
    """
    dest = Path(path)
    dest.parent.mkdir(parents=True, exist_ok=True)
    with _LOCK:
        tmp = Path(tempfile.mkdtemp(prefix=f".{dest.name}.", suffix=".tmp", dir=dest.parent))
        _LIVE.add(tmp)
    try:
        yield tmp
        for child in tmp.rglob("*"):
            if child.is_file():
                with open(child, "rb") as fh:
                    os.fsync(fh.fileno())
        old = None
        with _LOCK:
            if dest.exists():
                old = dest.parent / f".{dest.name}.old-{os.getpid()}"
                os.replace(dest, old)
                _LIVE.add(old)
            os.replace(tmp, dest)
            _LIVE.discard(tmp)
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
            _LIVE.discard(old)
        _fsync_dir(dest.parent)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        _LIVE.discard(tmp)
        raise


def sha256_bytes(data: bytes) -> str:
    """Hex SHA-256 of ``data``."""
    return hashlib.sha256(data).hexdigest()


def sha256_file(path: str | os.PathLike[str]) -> str:
    """Hex SHA-256 of a file's bytes."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()
