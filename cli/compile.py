"""`pm3rrr compile`: compile a study's closed loops into the function cache."""
from __future__ import annotations

import time
from pathlib import Path

import typer
from rich.markup import escape

from pm3rrr.study.compiled import CompileError, cache_root

from .common import EXIT_FAILED, console, fail, study_or_exit


def compile_(
    study_file: Path = typer.Argument(..., help="The study file (YAML), e.g. configs/paper.yaml."),
    variant: list[str] = typer.Option(None, "--variant", help="Compile only this controller variant (repeatable)."),
) -> None:
    """Compile each variant's closed-loop right-hand side to C (gcc -O2) into the function cache.

    Later runs of any study with the same controller structures evaluate the compiled code
    (bs and sp solve about twice as fast); the results are the same to the last bit. The cache
    lives in $PM3RRR_CACHE_DIR (default ~/.cache/pm3rrr). Compiling takes about 40 s for bs and sp
    and over 10 minutes for im on 2 cores, and does not speed im up (its Jacobian dominates)."""
    from pm3rrr.study.engine import compile_study

    study = study_or_exit(study_file)
    known = [c.name for c in study.controllers]
    for name in variant or []:
        if name not in known:
            fail(escape(f"{study_file}: --variant {name!r} is not a controller of this study. Fix: use one of {known}"))
    start = time.perf_counter()

    def progress(name: str, event: str) -> None:
        if event == "start":
            console.print(f"  {name}: compiling ...", highlight=False)

    try:
        reports = compile_study(study, variant or None, progress=progress)
    except CompileError as exc:
        fail(escape(f"{exc} (runs still work, interpreted)"), EXIT_FAILED)
    for r in reports:
        what = "already compiled" if r.already else f"{r.c_lines} lines of C in {r.seconds:.1f} s"
        console.print(f"  {r.system}: {what}", highlight=False)
    console.print(f"compiled into {cache_root()} in {time.perf_counter() - start:.1f} s", highlight=False)
