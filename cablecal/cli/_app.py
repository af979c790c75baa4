"""The Typer app and its plumbing: error mapping, progress bars, JSON output, shared options.

Library errors (:class:`CablecalError`) become one red line on stderr (led by the flag of the
argument at fault, :mod:`.flags`) and exit code 1; usage errors exit 2 (Typer/Click); Ctrl-C /
SIGTERM exit 130 / 143 with nothing half-written (the library writes atomically). Progress
bars and tables go to stderr/stdout through Rich, so ``--json`` output on stdout stays
machine-readable.

Signals: Python runs a signal handler only between bytecodes of the main thread, never while
that thread waits inside XLA (a compile, or a device call not polled like
:func:`cablecal.sim.wait_ready`). :func:`main` therefore also has the signal's number written to
a pipe (``signal.set_wakeup_fd``) that a watchdog thread reads: if the main thread has not run
the handler within :data:`HANDLER_GRACE_S`, or has not exited :data:`UNWIND_S` after it did,
the watchdog removes the temporaries of atomic writes in progress
(:func:`cablecal.atomic.discard_temporaries`) and ends the process with ``os._exit``. After a
handled signal the process also ends with ``os._exit``, so interpreter shutdown does not wait
for device work still running.
"""

from __future__ import annotations

import contextlib
import functools
import json
import os
import shlex
import signal
import sys
import threading
import time
from collections.abc import Callable, Iterator
from enum import Enum
from typing import Annotated, Any

import typer
from rich.console import Console
from rich.markup import escape
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn
from rich.table import Table

from cablecal import __version__
from cablecal.atomic import discard_temporaries, json_default
from cablecal.compat import check_versions
from cablecal.deploy.table import TABLE_FORMATS
from cablecal.errors import CablecalError, NotADatasetError
from cablecal.jaxcache import enable_compile_cache
from cablecal.learn.options import TRANSFERS
from cablecal.precision import use_full_precision
from cablecal.progress import ProgressFn
from cablecal.sim.sampling import SAMPLERS
from cablecal.threads import limit_cpu_threads, threads_from_env

from .flags import spelling

err_console = Console(stderr=True, highlight=False)
out_console = Console(highlight=False)
if not out_console.is_terminal:  # pipes and logs: wide enough for the metric tables
    out_console = Console(highlight=False, width=132)

app = typer.Typer(
    name="cablecal",
    help="Calibration of cable-driven parallel robots: simulate, fit, evaluate, export.",
    add_completion=False,
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    rich_markup_mode=None,
)


# ----------------------------------------------------------------------------- plumbing


class Terminated(KeyboardInterrupt):
    """Raised in the main thread on SIGTERM, so atomic writers clean up before exit 143."""


def _fail(message: str, code: int = 1) -> typer.Exit:
    err_console.print(f"[red]error:[/red] {escape(message)}", markup=True, soft_wrap=True)
    return typer.Exit(code)


def warn(message: str) -> None:
    """One ``warning:`` line on stderr (the message verbatim: a config section such as
    ``[errors]`` is not read as Rich markup)."""
    err_console.print(f"[yellow]warning:[/yellow] {escape(message)}", markup=True, soft_wrap=True)


def _click_command(callback: Callable[..., Any]) -> Any:
    """The Click command of the app that runs ``callback`` (None: not a command of the app)."""
    group = typer.main.get_command(app)
    for info in app.registered_commands:
        if info.callback is callback:
            return group.commands.get(info.name or "")
    return None


def error_line(exc: CablecalError, cmd: Any = None) -> str:
    """The message of a library error, prefixed by the spelling of its parameter in the Click
    command ``cmd`` (None: the app's own options) when it has one (:mod:`.flags`)."""
    if isinstance(exc, NotADatasetError):  # the command that converts it, with its flags
        src = shlex.quote(exc.path)
        return f"{exc.found}; convert it with: cablecal import {src} --out DATASET.csv"
    if exc.param is None:
        return exc.message
    flag = spelling(exc.param, typer.main.get_command(app) if cmd is None else cmd)
    return exc.message if flag is None else f"{flag}: {exc.message}"


def command(fn: Callable[..., Any]) -> Callable[..., Any]:
    """Map library errors to one stderr line and an exit code; no tracebacks."""

    @functools.wraps(fn)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        try:
            return fn(*args, **kwargs)
        except (typer.Exit, typer.Abort, typer.TyperException):
            raise
        except CablecalError as exc:
            raise _fail(error_line(exc, _click_command(wrapper)), exc.exit_code) from None
        except Terminated:
            raise _fail("terminated; nothing was written", 143) from None
        except KeyboardInterrupt:
            raise _fail("interrupted; nothing was written", 130) from None
        except OSError as exc:
            name = f"{exc.filename}: " if exc.filename else ""
            raise _fail(f"{name}{exc.strerror or exc}") from None
        except Exception as exc:  # a bug: still one line, traceback on request
            if os.environ.get("CABLECAL_DEBUG"):
                raise
            raise _fail(
                f"internal error: {type(exc).__name__}: {exc} "
                "(CABLECAL_DEBUG=1 shows the traceback)"
            ) from None

    return wrapper


@contextlib.contextmanager
def progress_bar(description: str, *, enabled: bool = True) -> Iterator[ProgressFn]:
    """A Rich progress bar on stderr, as a ``progress(done, total, info)`` callback."""
    if not enabled or not err_console.is_terminal and os.environ.get("CABLECAL_PROGRESS") != "1":
        yield lambda done, total, info: None
        return
    columns = (
        TextColumn("{task.description}"),
        BarColumn(),
        TextColumn("{task.completed}/{task.total}"),
        TimeElapsedColumn(),
        TimeRemainingColumn(),
        TextColumn("{task.fields[info]}"),
    )
    with Progress(*columns, console=err_console, transient=False) as prog:
        task = prog.add_task(description, total=None, info="")

        def update(done: int, total: int, info: dict[str, Any]) -> None:
            text = "  ".join(
                f"{k} {v:.4g}" if isinstance(v, float) else f"{k} {v}" for k, v in info.items()
            )
            prog.update(task, completed=done, total=total, info=text)

        yield update


def emit(result: dict[str, Any], *, as_json: bool, render: Callable[[dict[str, Any]], None]):
    """Print ``result`` as JSON on stdout, or render it for a person."""
    if as_json:
        sys.stdout.write(json.dumps(result, indent=2, sort_keys=True, default=json_default) + "\n")
    else:
        render(result)


def table(title: str, columns: list[str], rows: list[list[Any]]) -> None:
    """Render a simple table on stdout."""
    t = Table(title=title, title_justify="left")
    for c in columns:
        t.add_column(c, justify="right" if c not in ("method", "payload", "path") else "left")
    for r in rows:
        t.add_row(*[f"{v:.3f}" if isinstance(v, float) else escape(str(v)) for v in r])
    out_console.print(t)


def parse_floats(text: str, n: int | None, option: str) -> list[float]:
    """Parse ``"1,2,3"``; raise a usage error naming ``option`` when malformed."""
    try:
        vals = [float(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise typer.BadParameter(
            f"expected comma-separated numbers, got {text!r}", param_hint=option
        ) from None
    if n is not None and len(vals) != n:
        raise typer.BadParameter(
            f"expected {n} comma-separated numbers, got {text!r}", param_hint=option
        )
    return vals


def parse_ints(text: str, option: str) -> list[int]:
    """Parse ``"64,64"`` into whole numbers >= 1 (usage error otherwise)."""
    vals = parse_floats(text, None, option)
    if not vals or any(v != int(v) or v < 1 for v in vals):
        raise typer.BadParameter(
            f"expected comma-separated whole numbers >= 1, got {text!r}", param_hint=option
        )
    return [int(v) for v in vals]


def _version(value: bool) -> None:
    if value:
        out_console.print(f"cablecal {__version__}")
        raise typer.Exit(0)


@app.callback()
def _main(
    version: Annotated[
        bool,
        typer.Option("--version", callback=_version, is_eager=True, help="Print the version."),
    ] = False,
    threads: Annotated[
        int | None,
        typer.Option(
            "--threads",
            help="CPU cores for JAX (default: all; env CABLECAL_THREADS). 1 is faster for "
            "tiny nets trained with minibatch Adam.",
        ),
    ] = None,
) -> None:
    """cablecal: learn and export the error compensation of a cable-driven parallel robot.

    Workflow: simulate (or import) -> fit -> evaluate / curve -> export -> verify.
    """
    try:
        check_versions()  # an untested jax / flax pair: one line here, not a crash at first fit
        limit_cpu_threads(threads_from_env(threads))
        enable_compile_cache()  # every command: simulate, identify, evaluate, fit, ...
        use_full_precision()  # float32 products in full float32 on a GPU too (not TF32)
    except CablecalError as exc:
        raise _fail(error_line(exc), exc.exit_code) from None


JsonOpt = Annotated[bool, typer.Option("--json", help="Print the result as JSON on stdout.")]
SeedOpt = Annotated[int, typer.Option("--seed", help="Random seed (same seed, same result).")]


def choices(name: str, values: tuple[str, ...] | list[str]) -> type[Enum]:
    """A Typer choice type built from the library's tuple of allowed values (one source)."""
    return Enum(name, {v.replace("-", "_"): v for v in values}, type=str)  # type: ignore[return-value]


Sampling = choices("Sampling", SAMPLERS)
Transfer = choices("Transfer", TRANSFERS)
TableFormat = choices("TableFormat", TABLE_FORMATS)


HANDLER_GRACE_S = 0.3
"""How long the watchdog waits for the main thread to run the Python signal handler."""
UNWIND_S = 2.0
"""How long the watchdog lets the main thread clean up after it ran the handler."""


class _SignalGuard:
    """SIGINT / SIGTERM: exception in the main thread, forced exit if it cannot take it."""

    def __init__(self) -> None:
        self.signum: int | None = None
        self.handled = threading.Event()

    def install(self) -> None:
        read_fd, write_fd = os.pipe()
        os.set_blocking(write_fd, False)
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, self._on_signal)
        signal.set_wakeup_fd(write_fd, warn_on_full_buffer=False)
        self._unraisable_before = sys.unraisablehook
        sys.unraisablehook = self._unraisable
        threading.Thread(
            target=self._watch, args=(read_fd,), name="cablecal-signals", daemon=True
        ).start()

    @property
    def exit_code(self) -> int:
        return 128 + (self.signum or signal.SIGINT)

    def _on_signal(self, signum: int, frame: Any) -> None:
        if self.handled.is_set():
            return  # a second Ctrl-C must not break the clean-up of the first
        self.signum = signum
        self.handled.set()
        raise Terminated if signum == signal.SIGTERM else KeyboardInterrupt

    def _unraisable(self, info: Any) -> None:
        """The handler's exception was raised inside a callback Python cannot raise from (a
        garbage-collection callback of JAX, a ``__del__``): Python would print it and go on.
        Deliver the signal again instead, from another thread once this hook has returned (a
        handler run inside the hook would be lost the same way), so the main thread takes it
        at its next bytecode outside the callback."""
        if isinstance(info.exc_value, KeyboardInterrupt) and self.signum is not None:
            self.handled.clear()
            threading.Timer(0.01, os.kill, (os.getpid(), self.signum)).start()
            return
        self._unraisable_before(info)

    def _watch(self, read_fd: int) -> None:
        while True:
            try:
                data = os.read(read_fd, 64)
            except OSError:
                return
            sigs = [b for b in data if b in (signal.SIGINT, signal.SIGTERM)]
            if not sigs:
                continue
            if self.signum is None:
                self.signum = sigs[0]
            if self.handled.wait(HANDLER_GRACE_S):  # the main thread is cleaning up
                time.sleep(UNWIND_S)  # main() exits before this unless the clean-up hangs
                self._force_exit(quiet=True)
            else:  # the main thread is stuck in native code (XLA) and cannot run the handler
                self._force_exit(quiet=False)

    def _force_exit(self, *, quiet: bool) -> None:
        discard_temporaries()
        if not quiet:
            word = "terminated" if self.signum == signal.SIGTERM else "interrupted"
            show_cursor = "\x1b[?25h\n" if os.isatty(2) else ""
            with contextlib.suppress(OSError):
                os.write(2, f"{show_cursor}error: {word}; nothing was written\n".encode())
        os._exit(self.exit_code)


def main() -> None:
    """Console-script entry point: SIGINT / SIGTERM end it within a second, exit 130 / 143."""
    guard = _SignalGuard()
    guard.install()
    try:
        app()
    except SystemExit:
        if not guard.handled.is_set():
            raise
    if guard.handled.is_set():
        for stream in (sys.stdout, sys.stderr):
            with contextlib.suppress(Exception):
                stream.flush()
        os._exit(guard.exit_code)
