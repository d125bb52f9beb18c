"""`pm3rrr run`: run a study into its results folder (compiled on first use), with its report."""

from __future__ import annotations

from pathlib import Path

import typer
from rich.markup import escape
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

from pm3rrr.study.definitions.limits import MAX_RUN_WORKERS

from .common import (
    EXIT_BAD_INPUT,
    EXIT_FAILED,
    EXIT_INTERRUPTED,
    console,
    fail,
    known_variants,
    sigterm_as_interrupt,
    study_or_exit,
    wrapping_table,
)


def _progress_bar() -> Progress:
    """One bar per variant: simulated time reached of t_stop [s]."""
    return Progress(
        TextColumn("{task.description}"),
        BarColumn(),
        TextColumn("t = {task.completed:.4f} / {task.total:g} s"),
        TimeElapsedColumn(),
        console=console,
        transient=False,
    )


def solver_table(runs):
    """The solver statistics of each run, in the study's order; wraps like `pm3rrr compare`'s tables."""
    columns = ["variant", "status", "steps", "nfev", "njev", "nlu", "solve [s]", "build [s]", "evaluated"]
    rows = []
    for r in runs:  # counts have no unit
        s = r.stats
        rows.append(
            [
                r.name,
                r.status,
                *(str(v) for v in ((s.steps, s.nfev, s.njev, s.nlu) if s else ("",) * 4)),
                f"{s.wall_time_s:.2f}" if s else "",
                f"{r.build_time_s:.2f}",
                r.evaluation or ("compiled" if r.compiled else "interpreted"),
            ]
        )
    return wrapping_table("solver statistics", columns, rows, right=set(columns[2:8]))


def run(
    study_file: Path = typer.Argument(..., help="The study file (YAML), e.g. configs/paper.yaml."),
    out: Path = typer.Option(None, "--out", help="The results folder (default: results/STUDY_NAME)."),
    variant: list[str] = typer.Option(None, "--variant", help="Run only this controller variant (repeatable)."),
    report: bool = typer.Option(
        True, "--report/--no-report", help="Also draw the figures and write report.md and report.html."
    ),
    workers: int = typer.Option(
        None,
        "--workers",
        min=1,
        max=MAX_RUN_WORKERS,
        help="Processes running interpreted variants side by side (default: the cores, at most the variants; "
        "compiled variants run in this process, where they cost least).",
    ),
    compile_first: bool = typer.Option(
        True,
        "--compile/--no-compile",
        help="Compile the closed loops the function cache lacks to C first (gcc -O1, cached: once per loop, "
        "12 CPU-s for the paper study on 2 busy cores, then every run of these loops is compiled)."
        " --no-compile runs the loops not compiled yet interpreted; a study with an implementation: section "
        "(a controller board) always compiles.",
    ),
) -> None:
    """Simulate every controller variant of a study and write its results.

    Writes the time-series, metrics and comparison tables (parquet), a manifest, one MCAP log per run and
    (unless --no-report) the figures and report.html, after compiling the closed loops the function cache
    lacks (their first use; the run says what it compiled). Results replace the previous ones only if at
    least one variant succeeded; Ctrl-C keeps the variants that had finished. Exit code 1 if any variant
    failed (the others are still written), 2 for bad input, 130 when interrupted."""
    from pm3rrr.study.output.outdir import OutputError
    from pm3rrr.study.report.pipeline import RunEvents, run_study_folder
    from pm3rrr.study.systems.compiler import CompileError

    study = study_or_exit(study_file)
    wanted = known_variants(study, study_file, variant)
    t_stop = study.simulation.t_stop_s
    with _progress_bar() as bar, sigterm_as_interrupt():
        tasks = {name: bar.add_task(f"{name}: waiting", total=t_stop, start=False) for name in wanted}

        def progress(name: str, event: str) -> None:
            if event == "start":
                bar.start_task(tasks[name])
                bar.update(tasks[name], description=f"{name}: {study.simulation.method}")
            else:
                bar.stop_task(tasks[name])
                bar.update(tasks[name], description=f"{name}: {event}")

        said: list[str] = []

        def report_step(step: str) -> None:  # once, as the first figure is done
            if not said:
                said.append(step)
                bar.console.print("  drawing the figures, writing report.md and report.html ...", highlight=False)

        events = RunEvents(
            compiling=lambda loop: bar.console.print(f"  {loop}: compiling (gcc -O1, first use) ...", highlight=False),
            progress=progress,
            on_time=lambda name, t: bar.update(tasks[name], completed=t),
            report=report_step,
        )
        try:
            done = run_study_folder(
                study,
                out or Path("results") / study.name,
                study_file,
                wanted,
                report=report,
                compile=compile_first,
                workers=workers,
                events=events,
            )
        except OutputError as exc:  # a folder it may not write (2), or a write that failed (1)
            fail(escape(str(exc)), EXIT_BAD_INPUT if exc.bad_input else EXIT_FAILED)
        except CompileError as exc:  # a board's loop runs compiled only
            fail(
                escape(
                    f"{study_file}: implementation: a controller on a board runs on its compiled loop, and "
                    f"compiling failed: {exc}. Fix: install gcc, or remove the implementation: section"
                )
            )
    outcome = done.run
    console.print(solver_table(outcome.runs))
    console.print(f"[dim]{escape(done.compile.summary())}[/]")
    for r in outcome.runs:
        if r.status != "ok":
            console.print(f"[red]{r.name} failed:[/] {escape(str(r.error))}")
    if outcome.written:
        console.print(f"wrote {outcome.written}/ in {done.seconds:.1f} s")
    if outcome.interrupted:
        kept = "the finished variants were written" if outcome.written else "nothing was written"
        fail(
            f"interrupted before {', '.join(outcome.not_run)}; {kept}, the previous results are otherwise "
            f"as they were. Fix: run again to complete",
            EXIT_INTERRUPTED,
        )
    if not outcome.written:
        fail(
            escape(
                "no variant succeeded, so nothing was written; the previous results (if any) are as they were. "
                "Fix: see the errors above"
            ),
            EXIT_FAILED,
        )
    if any(r.status != "ok" for r in outcome.runs):
        raise typer.Exit(EXIT_FAILED)
