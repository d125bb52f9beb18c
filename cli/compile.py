"""`pm3rrr compile`: compile a study's closed loops into the function cache."""

from __future__ import annotations

import time
from pathlib import Path

import typer
from rich.markup import escape

from .common import EXIT_FAILED, console, fail, study_or_exit


def compile_variants(study, variants: list[str] | None) -> bool:
    """Compile the variants' closed loops (printing one line each); False when there is no compiler."""
    from pm3rrr.study.run.batch import compile_study
    from pm3rrr.study.systems.cache import cache_root
    from pm3rrr.study.systems.compiler import compiler_available

    if not compiler_available():
        console.print(
            "[yellow]warning:[/] no C compiler (gcc) on PATH: the closed loops run interpreted (same results, slower)"
        )
        return False
    start = time.perf_counter()

    def progress(name: str, event: str) -> None:
        if event == "start":
            console.print(f"  {name}: compiling (gcc -O1) ...", highlight=False)

    reports = compile_study(study, variants, progress=progress)
    for r in reports:
        what = "already compiled" if r.already else f"{r.c_lines} lines of C in {r.seconds:.1f} s"
        console.print(f"  {r.system}: {what}", highlight=False)
    console.print(f"compiled into {cache_root()} in {time.perf_counter() - start:.1f} s", highlight=False)
    return True


def compile_(
    study_file: Path = typer.Argument(..., help="The study file (YAML), e.g. configs/paper.yaml."),
    variant: list[str] = typer.Option(None, "--variant", help="Compile only this controller variant (repeatable)."),
) -> None:
    """Compile each variant's closed loop (right-hand side and outputs) to C, gcc -O1, into the cache.

    Later runs of any study with the same controller structures integrate the compiled loop with the
    compiled Radau IIA (simulation.method radau5): the paper study's im solves in 0.04 CPU-s instead of
    1.1 interpreted, with every metric within 1e-5 relative of the interpreted run (not bit-identical:
    docs/systems.md). The cache lives in $PM3RRR_CACHE_DIR (default ~/.cache/pm3rrr). The paper study
    (three loops: im_nc shares im's) took 12.8 CPU-s at load average 1.1; `pm3rrr run --compile` does
    the same before it runs."""
    from pm3rrr.study.systems.compiler import CompileError, compiler_available

    study = study_or_exit(study_file)
    known = [c.name for c in study.controllers]
    for name in variant or []:
        if name not in known:
            fail(escape(f"{study_file}: --variant {name!r} is not a controller of this study. Fix: use one of {known}"))
    if not compiler_available():
        fail("no C compiler (gcc) on PATH. Fix: install gcc; runs still work, interpreted", EXIT_FAILED)
    try:
        compile_variants(study, variant or None)
    except CompileError as exc:
        fail(escape(f"{exc} (runs still work, interpreted)"), EXIT_FAILED)
