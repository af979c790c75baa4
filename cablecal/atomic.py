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

from cablecal.errors import InputError

__all__ = [
    "atomic_write_bytes",
    "atomic_write_text",
    "atomic_write_json",
    "json_default",
    "atomic_directory",
    "recover_directory",
    "read_json",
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
    with _LOCK:
        tmp = Path(
            tempfile.mkdtemp(prefix=f".{dest.name}.{os.getpid()}-", suffix=".tmp", dir=dest.parent)
        )
        _LIVE.add(tmp)
    try:
        yield tmp
        for child in tmp.rglob("*"):
            if child.is_file():
                with open(child, "rb") as fh:
                    os.fsync(fh.fileno())
        stale = None  # where the old directory ends up, to be removed
        with _LOCK:  # a forced exit never lands between the renames of one commit
            if not dest.exists():
                os.replace(tmp, dest)
            elif _exchange(tmp, dest):
                stale = tmp  # tmp now holds the old directory
            else:
                stale = dest.parent / f".{dest.name}.old-{os.getpid()}"
                os.replace(dest, stale)
                _LIVE.add(stale)
                os.replace(tmp, dest)
            if stale != tmp:
                _LIVE.discard(tmp)
        if stale is not None:
            shutil.rmtree(stale, ignore_errors=True)
            _LIVE.discard(stale)
        _fsync_dir(dest.parent)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        _LIVE.discard(tmp)
        raise


def read_json(path: str | os.PathLike[str], *, what: str = "JSON file") -> Any:
    """Parse a JSON file, refusing a missing file, a directory or invalid JSON in one line.

    Args:
      path: the file.  what: what the file should be, for the messages ("transform JSON file").

    Raises:
      InputError: naming the file and what is wrong.
    """
    p = Path(path)
    if not p.exists():
        raise InputError(f"{p}: {what} not found")
    if p.is_dir():
        raise InputError(f"{p}: is a directory, expected a {what}")
    try:
        return json.loads(p.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise InputError(f"{p}: not valid JSON: {exc}") from None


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
