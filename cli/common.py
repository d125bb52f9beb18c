"""Shared CLI helpers: load a study or exit 2 with its message."""
from __future__ import annotations

from pathlib import Path

import typer
from rich.console import Console

from pm3rrr.study.spec import Study, StudyError, load_study

console = Console()
err_console = Console(stderr=True, soft_wrap=True)  # never break file paths

EXIT_BAD_INPUT = 2


def fail(message: str, code: int = EXIT_BAD_INPUT) -> None:
    err_console.print(f"[bold red]error:[/] {message}", highlight=False, markup=True)
    raise typer.Exit(code)


def study_or_exit(path: Path) -> Study:
    try:
        return load_study(path)
    except StudyError as exc:
        fail(str(exc))
