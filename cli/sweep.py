"""`pm3rrr sweep STUDY.yaml`: run a study's sweep (grid, random or margin) on dask, resumable."""

from __future__ import annotations

from pathlib import Path

import typer
from rich.markup import escape
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

from pm3rrr.study.definitions.limits import MAX_SWEEP_WORKERS
from pm3rrr.study.definitions.study import StudyError
from pm3rrr.study.output.outdir import OutputError

from .common import EXIT_BAD_INPUT, EXIT_FAILED, EXIT_INTERRUPTED, compile_variants, console, fail, sigterm_as_interrupt

SHOWN_FAILURES = 10
PLANNING_BAR_POINTS = 1_000  # a sweep of fewer points plans in about a second: no bar


def _progress() -> Progress:
    return Progress(
        TextColumn("{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TextColumn("[red]{task.fields[failed]} failed[/]"),
        TimeElapsedColumn(),
        TextColumn("ETA"),
        TimeRemainingColumn(),
        console=console,
        transient=False,
    )


def sweep(
    study_file: Path = typer.Argument(
        ..., help="A study file with a `sweep:` section, e.g. configs/sweep_payload.yaml."
    ),
    out: Path = typer.Option(None, "--out", help="The sweep folder (default: results/STUDY_NAME)."),
    workers: int = typer.Option(None, "--workers", help="Local worker processes (default: the cores)."),
    scheduler: str = typer.Option(
        None, "--scheduler", help="Use the dask cluster at this address (e.g. tcp://host:8786) instead."
    ),
    timeseries: bool = typer.Option(False, "--timeseries", help="Also keep each run's time series."),
    compile_first: bool = typer.Option(
        True,
        "--compile/--no-compile",
        help="Compile the variants' closed loops to C first (gcc -O2, cached; about 27 "
        "CPU-s once for the paper study's four; a compiled run costs about a tenth of the "
        "CPU, docs/sweeps.md). With --scheduler the loops are shipped to the workers, and a "
        "worker compiles a loop still missing there. --no-compile: the caches as they are.",
    ),
) -> None:
    """Run every point x variant of a study's sweep on dask.distributed, or bisect a stability margin.

    Writes OUT/runs.parquet (a dataset, one row per run: swept values, status, reason, solver statistics,
    metrics), OUT/manifest.json and, for a margin, OUT/margins.parquet. Runs the folder already holds
    (same study, same variant) are reused, so an interrupted sweep resumes where it stopped. A run that
    fails is recorded and the sweep goes on. Exit code 1 if a task crashed, 2 for bad input, 130 when
    interrupted (the finished runs are kept)."""
    with sigterm_as_interrupt():  # from the start: SIGTERM while loading or compiling exits 130 too
        _sweep(study_file, out, workers, scheduler, timeseries, compile_first)


def _sweep(
    study_file: Path,
    out: Path | None,
    workers: int | None,
    scheduler: str | None,
    timeseries: bool,
    compile_first: bool,
) -> None:
    from pm3rrr.study.sweep.margin import run_margin
    from pm3rrr.study.sweep.plan import load_sweep
    from pm3rrr.study.sweep.runner import run_sweep
    from pm3rrr.study.sweep.store import check_sweep_dir
    from pm3rrr.study.systems.compiler import CompileError

    if workers is not None and not 1 <= workers <= MAX_SWEEP_WORKERS:
        fail(f"--workers {workers}: use between 1 and {MAX_SWEEP_WORKERS} worker processes")
    try:
        with Progress(
            TextColumn("planning the sweep: validating each point"),
            BarColumn(),
            MofNCompleteColumn(),
            TimeElapsedColumn(),
            console=console,
            transient=True,
        ) as planning:
            task = planning.add_task("plan", total=None, visible=False)

            def planned(done: int, total: int) -> None:
                planning.update(task, completed=done, total=total, visible=total >= PLANNING_BAR_POINTS)

            plan = load_sweep(study_file, planned)
        out_dir = check_sweep_dir(out or Path("results") / plan.base.name, plan.base.name)
    except (StudyError, OutputError) as exc:
        fail(escape(str(exc)))
    if compile_first:  # once for the cluster: a local one shares this cache, a remote one gets it shipped
        try:
            compile_variants(plan.base, plan.variants)
        except CompileError as exc:
            where = "the workers compile their loops themselves or" if scheduler else "the runs are"
            console.print(f"[yellow]warning:[/] {escape(str(exc))}; {where} interpreted")
    margin = plan.spec.kind == "margin"
    with _progress() as bar:
        task = bar.add_task(f"{plan.base.name}: starting the cluster", total=None, failed=0)

        def on_start(to_run: int, reused: int) -> None:
            what = "probes" if margin else "runs"
            bar.update(task, total=to_run or None, description=f"{plan.base.name}: {what} ({reused} reused)")

        def on_result(row: dict) -> None:
            bar.advance(task)
            if row["status"] != "ok":
                bar.update(task, failed=bar.tasks[task].fields["failed"] + 1)

        outcome = on_cluster(
            run_margin if margin else run_sweep,
            plan,
            out_dir,
            workers=workers,
            scheduler=scheduler,
            timeseries=timeseries,
            on_start=on_start,
            on_result=on_result,
            compile_loops=compile_first,
        )
    _print_summary(outcome)
    if outcome.interrupted:
        fail(
            f"interrupted; {outcome.ok + outcome.failed + outcome.error} finished runs were kept in {out_dir}, "
            f"{outcome.not_run} were not run. Fix: run the same command again to complete",
            EXIT_INTERRUPTED,
        )
    if outcome.error:
        raise typer.Exit(EXIT_FAILED)


def on_cluster(runner, *args, **kwargs):
    """``runner(*args, **kwargs)`` (a sweep, margin or tuning on dask); a cluster that cannot be used
    exits with its message: 2 for bad input (an address that is no scheduler), else 1."""
    from pm3rrr.study.sweep.runner import SweepError

    try:
        return runner(*args, **kwargs)
    except SweepError as exc:
        fail(escape(str(exc)), EXIT_BAD_INPUT if exc.bad_input else EXIT_FAILED)


def _print_summary(outcome) -> None:
    console.print(
        f"{outcome.planned} runs planned: {outcome.reused} reused from {outcome.out_dir}, "
        f"{outcome.ran} run ({outcome.ok} ok, {outcome.failed} failed, {outcome.error} crashed)"
        + (f" in {outcome.wall_time_s:.1f} s" if outcome.ran else "")
    )
    if outcome.cluster:
        c = outcome.cluster
        console.print(f"cluster: {c.kind} {c.address}, {c.workers} workers x {c.threads_per_worker} thread")
        if c.shipped:
            console.print(f"compiled loops shipped to the workers: {', '.join(c.shipped)}", highlight=False)
    evaluations = outcome.evaluations()
    if evaluations:
        console.print("evaluated: " + ", ".join(f"{n} {how}" for how, n in evaluations.items()), highlight=False)
    interpreted = sum(n for how, n in evaluations.items() if how.endswith("/interpreted"))
    if interpreted:
        console.print(
            f"[yellow]warning:[/] {interpreted} runs were interpreted (10-50 times the CPU of a compiled run). "
            "Fix: install gcc where the runs ran (the workers log which loop and why), or leave out --no-compile"
        )
    for f in outcome.failures[:SHOWN_FAILURES]:
        console.print(f"[red]point {f['point']} {f['variant']} {f['status']}:[/] {escape(str(f['reason']))}")
    if len(outcome.failures) > SHOWN_FAILURES:
        console.print(f"... and {len(outcome.failures) - SHOWN_FAILURES} more (status and reason in runs.parquet)")
    for line in getattr(outcome, "margin_lines", []):
        console.print(escape(line))
    console.print(f"wrote {outcome.out_dir}/ (report: `pm3rrr report {outcome.out_dir}`)")
