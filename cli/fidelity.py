"""`pm3rrr fidelity`: every controller of a study on each of its `plants`, and the summary."""

from __future__ import annotations

import os
import time
from pathlib import Path

import typer
from rich.markup import escape

from pm3rrr.study.definitions.limits import MAX_RUN_WORKERS
from pm3rrr.study.output.outdir import OutputError

from .common import EXIT_FAILED, EXIT_INTERRUPTED, console, fail, sigterm_as_interrupt, study_or_exit


def fidelity(
    study_file: Path = typer.Argument(..., help="A study file with a `plants` list, e.g. configs/fidelity.yaml."),
    out: Path = typer.Option(None, "--out", help="The results folder (default: results/STUDY_NAME)."),
    variant: list[str] = typer.Option(None, "--variant", help="Run only this controller variant (repeatable)."),
    plant: list[str] = typer.Option(
        None,
        "--plant",
        help="Run only this plant of `plants` (repeatable); the summary covers every plant folder in OUT.",
    ),
    report: bool = typer.Option(
        True, "--report/--no-report", help="Also write each plant's report.md and report.html."
    ),
    workers: int = typer.Option(
        None,
        "--workers",
        min=1,
        max=MAX_RUN_WORKERS,
        help="Processes running a plant's variants side by side (default: the cores, at most the variants).",
    ),
) -> None:
    """Run every controller variant on each plant of the study's `plants` list.

    Each plant's results go to OUT/PLANT/ exactly as `pm3rrr run` writes them (with its report);
    then OUT/fidelity.md and fidelity.json say which of the paper's claims hold on which plant,
    with the peak elastic displacements, the frequencies and the spectra of gauge curvature and
    torque (OUT/fidelity_figures/). Exit code 1 if any variant failed, 2 for bad input, 130 when
    interrupted."""
    study = study_or_exit(study_file)
    if not study.plants:
        fail(
            escape(
                f"{study_file}: plants: the study names no plants. Fix: add a `plants:` list "
                "(see configs/fidelity.yaml), or use `pm3rrr run` for one plant"
            )
        )
    known = [c.name for c in study.controllers]
    for name in variant or []:
        if name not in known:
            fail(escape(f"{study_file}: --variant {name!r} is not a controller of this study. Fix: use one of {known}"))
    plants = [p.name for p in study.plants]
    for name in plant or []:
        if name not in plants:
            fail(escape(f"{study_file}: --plant {name!r} is not one of the study's plants. Fix: use one of {plants}"))
    from pm3rrr.study.report.fidelity import run_fidelity  # matplotlib: only here

    started = time.perf_counter()

    def progress(plant: str, name: str, event: str) -> None:
        console.print(f"{time.perf_counter() - started:7.1f} s  {plant}: {name} {event}")

    try:
        with sigterm_as_interrupt():
            outcome = run_fidelity(
                study,
                out or Path("results") / study.name,
                study_file,
                variant,
                plants=plant or None,
                progress=progress,
                report=report,
                workers=workers or min(os.cpu_count() or 1, len(variant or known)),
            )
    except OutputError as exc:
        fail(escape(str(exc)))
    for plant, compiled in outcome.compiled.items():
        console.print(f"[dim]{plant}: {escape(compiled.summary())}[/]")
    failed = [f"{plant}/{r.name}" for plant, o in outcome.outcomes.items() for r in o.runs if r.status != "ok"]
    if outcome.summary:
        console.print(f"wrote {outcome.summary} in {time.perf_counter() - started:.1f} s")
    if outcome.interrupted:
        kept = "the variants that had finished were written" if outcome.summary else "nothing was written"
        fail(f"interrupted; {kept}, other results are as they were. Fix: run again to complete", EXIT_INTERRUPTED)
    if failed:
        console.print(f"[red]failed:[/] {', '.join(failed)}")
        raise typer.Exit(EXIT_FAILED)
