"""`pm3rrr compile`: compile a study's closed loops into the function cache."""

from __future__ import annotations

from pathlib import Path

import typer
from rich.markup import escape

from .common import EXIT_FAILED, console, fail, known_variants, study_or_exit


def compile_(
    study_file: Path = typer.Argument(..., help="The study file (YAML), e.g. configs/paper.yaml."),
    variant: list[str] = typer.Option(None, "--variant", help="Compile only this controller variant (repeatable)."),
) -> None:
    """Compile each variant's closed loop (right-hand side and outputs) to C, gcc -O1, into the cache.

    Later runs of any study with the same controller structures integrate the compiled loop with the
    compiled Radau IIA (simulation.method radau5): the paper study's im solves in 0.04 CPU-s instead of
    1.1 interpreted, with every metric within 1e-5 relative of the interpreted run (not bit-identical:
    docs/systems.md). The cache lives in $PM3RRR_CACHE_DIR (default ~/.cache/pm3rrr). `pm3rrr run`
    compiles what a study needs on its first use by itself; this command does it beforehand (for a
    cluster's client, or a machine that should not compile later)."""
    from pm3rrr.study.run.batch import compile_loops
    from pm3rrr.study.systems.cache import cache_root
    from pm3rrr.study.systems.compiler import CompileError

    study = study_or_exit(study_file)
    wanted = known_variants(study, study_file, variant)
    try:
        outcome = compile_loops(
            study, wanted, lambda loop: console.print(f"  {loop}: compiling (gcc -O1) ...", highlight=False)
        )
    except CompileError as exc:
        fail(escape(f"{exc} (runs still work, interpreted)"), EXIT_FAILED)
    if outcome.interpreted:
        fail(escape(f"{outcome.interpreted}. Fix: install gcc; runs still work, interpreted"), EXIT_FAILED)
    for loop in outcome.present:
        console.print(f"  {loop}: already compiled", highlight=False)
    console.print(
        f"compiled {len(outcome.compiled)} loop(s) into {cache_root()} in {outcome.seconds:.1f} s "
        f"({outcome.cpu_s:.1f} CPU-s)",
        highlight=False,
    )
