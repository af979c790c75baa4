"""Atomic file and directory writes: nothing half-written on failure or interruption.

Every artefact (dataset, sidecar, model directory, table) is written to a temporary name in the
same folder, flushed and fsync'ed, then renamed over the final name. A crash or a signal before
the rename leaves the old file (or nothing); the temporary is removed on any exception.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import shutil
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

__all__ = [
    "atomic_write_bytes",
    "atomic_write_text",
    "atomic_write_json",
    "json_default",
    "atomic_directory",
    "recover_directory",
    "sha256_file",
    "sha256_bytes",
]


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
    fd, tmp = tempfile.mkstemp(prefix=f".{dest.name}.", suffix=".tmp", dir=dest.parent)
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, dest)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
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


_RENAME_EXCHANGE = 2


def _exchange(a: Path, b: Path) -> bool:
    """Swap two paths in one atomic step (Linux ``renameat2(RENAME_EXCHANGE)``); False where
    the system or file system does not offer it."""
    try:
        import ctypes

        libc = ctypes.CDLL(None, use_errno=True)
        fn = libc.renameat2
    except (OSError, AttributeError):
        return False
    fn.argtypes = [ctypes.c_int, ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_uint]
    at_fdcwd = -100
    rc = fn(at_fdcwd, os.fsencode(a), at_fdcwd, os.fsencode(b), _RENAME_EXCHANGE)
    return rc == 0


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def recover_directory(path: str | os.PathLike[str]) -> None:
    """Repair what a crash inside :func:`atomic_directory` can leave next to ``path``.

    Where the atomic exchange is unavailable the old directory is first moved to
    ``.NAME.old-PID`` and the new one renamed into place; a crash between the two leaves no
    directory at ``path``. This puts the old one back, and removes temporaries and old copies of
    processes that no longer run. Called before every write and on every model load.
    """
    dest = Path(path)
    if not dest.parent.is_dir():
        return
    for leftover in dest.parent.glob(f".{dest.name}.*"):
        tail = leftover.name[len(dest.name) + 2 :]
        if tail.startswith("old-") and tail[4:].isdigit():
            if _pid_alive(int(tail[4:])):
                continue
            if not dest.exists():
                os.replace(leftover, dest)
            else:
                shutil.rmtree(leftover, ignore_errors=True)
        elif tail.endswith(".tmp") and "-" in tail:
            pid = tail[: tail.index("-")]
            if pid.isdigit() and not _pid_alive(int(pid)):
                shutil.rmtree(leftover, ignore_errors=True)


@contextlib.contextmanager
def atomic_directory(path: str | os.PathLike[str]) -> Iterator[Path]:
    """Build a directory under a temporary name and swap it into place on success.

    Usage::

        with atomic_directory("models/m17") as tmp:
            (tmp / "model.json").write_text(...)

    An existing directory at ``path`` is replaced in one atomic exchange once the new one is
    complete, so at every instant ``path`` holds the old or the new directory (where the exchange
    is unavailable, a crash between two renames is repaired by :func:`recover_directory`). On any
    exception (KeyboardInterrupt and SystemExit included) the temporary directory is removed and
    the old directory, if any, is left untouched.

    Args:
      path: the final directory.

    Yields:
      The temporary directory to fill.
    """
    dest = Path(path)
    dest.parent.mkdir(parents=True, exist_ok=True)
    recover_directory(dest)
    tmp = Path(
        tempfile.mkdtemp(prefix=f".{dest.name}.{os.getpid()}-", suffix=".tmp", dir=dest.parent)
    )
    try:
        yield tmp
        for child in tmp.rglob("*"):
            if child.is_file():
                with open(child, "rb") as fh:
                    os.fsync(fh.fileno())
        if not dest.exists():
            os.replace(tmp, dest)
        elif _exchange(tmp, dest):
            shutil.rmtree(tmp, ignore_errors=True)  # tmp now holds the old directory
        else:
            old = dest.parent / f".{dest.name}.old-{os.getpid()}"
            os.replace(dest, old)
            os.replace(tmp, dest)
            shutil.rmtree(old, ignore_errors=True)
        _fsync_dir(dest.parent)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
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
