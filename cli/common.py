"""Shared CLI helpers: load a study or exit 2 with its message; turn any error into a message."""

from __future__ import annotations

import os
import signal
import traceback
import warnings
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import typer
from rich.console import Console
from rich.markup import escape
from typer.core import TyperGroup, TyperOption

from pm3rrr.study.definitions.study import Study, StudyError, load_study
from pm3rrr.study.output.outdir import OutputError, ResultsError
from pm3rrr.study.systems.cache import CacheWarning


def _sane_columns() -> None:
    """A COLUMNS that is no positive width (``COLUMNS=0`` made every line zero wide, so nothing was
    printed) is dropped: the terminal's own width, or 80 in a pipe, is used instead."""
    text = os.environ.get("COLUMNS")
    if text is not None and not (text.strip().isdigit() and int(text) >= MIN_COLUMNS):
        del os.environ["COLUMNS"]


MIN_COLUMNS = 20  # narrower than this nothing readable fits
_sane_columns()
console = Console()
err_console = Console(stderr=True, soft_wrap=True)  # never break file paths

EXIT_BAD_INPUT = 2
EXIT_FAILED = 1
EXIT_INTERRUPTED = 130
DEBUG = {"on": False}  # set by `pm3rrr --debug`: show tracebacks


def fail(message: str, code: int = EXIT_BAD_INPUT) -> None:
    err_console.print(f"[bold red]error:[/] {message}", highlight=False, markup=True)
    raise typer.Exit(code)


def study_or_exit(path: Path) -> Study:
    try:
        return load_study(path)
    except StudyError as exc:
        fail(escape(str(exc)))


def _message_and_code(exc: BaseException) -> tuple[str, int]:
    """The message and exit code for an error that reached the top of a command."""
    if isinstance(exc, OutputError):
        return str(exc), EXIT_BAD_INPUT if exc.bad_input else EXIT_FAILED
    if isinstance(exc, (StudyError, ResultsError)):
        return str(exc), EXIT_BAD_INPUT
    if isinstance(exc, KeyboardInterrupt):
        return "interrupted; files are written atomically, so nothing half-written is left", EXIT_INTERRUPTED
    if isinstance(exc, OSError):
        where = exc.filename or "a file"
        return (
            f"{where}: {exc.strerror or exc}. Fix: check that the path exists, is of the right kind "
            "(file or folder), is writable and that the disk has space"
        ), EXIT_FAILED
    return (
        f"internal error ({type(exc).__name__}: {exc}). This is a bug of pm3rrr; run again with "
        "`pm3rrr --debug ...` for the traceback and report it"
    ), EXIT_FAILED


def _show_warning(message, category, filename, lineno, file=None, line=None, _default=warnings.showwarning):
    """pm3rrr's own warnings as one line ``warning: ...`` (no source path); others as Python shows them."""
    if issubclass(category, CacheWarning):
        err_console.print(f"[yellow]warning:[/] {escape(str(message))}", highlight=False)
    else:
        _default(message, category, filename, lineno, file, line)


def _flags_show_no_type() -> None:
    """typer's help shows ``<bool>`` as the type of every flag (``--debug <bool>``), which reads as if
    the flag took a value: a flag's type column is left empty (options that take a value keep theirs)."""
    shown = TyperOption.display_type_rich

    def display_type_rich(self: TyperOption, ctx: Any) -> str | None:
        return None if self.is_flag else shown(self, ctx)

    TyperOption.display_type_rich = display_type_rich  # type: ignore[method-assign]


_flags_show_no_type()


class GuardedGroup(TyperGroup):
    """A command group that prints every error as a message with an exit code, never a traceback
    (unless ``--debug``)."""

    def invoke(self, ctx: Any) -> Any:  # click's Context (typer vendors click: its own type of it)
        warnings.showwarning = _show_warning
        try:
            return super().invoke(ctx)
        except (typer.Exit, typer.Abort, typer.TyperException):  # typer's own exits and usage errors
            raise
        except (Exception, KeyboardInterrupt) as exc:
            if DEBUG["on"]:
                traceback.print_exc()
            message, code = _message_and_code(exc)
            fail(escape(message), code)


class Terminated(KeyboardInterrupt):
    """SIGTERM, raised like Ctrl-C so the same cleanup runs."""


@contextmanager
def sigterm_as_interrupt():
    """Within the block, SIGTERM raises :class:`Terminated` (a KeyboardInterrupt) in the main thread."""

    def _raise(signum, frame):
        raise Terminated()

    try:
        old = signal.signal(signal.SIGTERM, _raise)
    except ValueError:  # not the main thread
        yield
        return
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, old)
