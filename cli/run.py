"""`pm3rrr run` and `pm3rrr compare`: run a study, show its tables."""
from __future__ import annotations

import time
from pathlib import Path

import typer
from rich.markup import escape
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table

from pm3rrr.study.execution import RunOutcome, run_and_write
from pm3rrr.study.report import write_report
from pm3rrr.study.outdir import OutputError, check_output_dir
from pm3rrr.study.results import ResultsError, atomic_write_bytes, load_results
from pm3rrr.study.tables import comparison_markdown, metrics_table, reductions_table

from .common import EXIT_FAILED, EXIT_INTERRUPTED, console, fail, sigterm_as_interrupt, study_or_exit


def _progress_bar() -> Progress:
    """One bar per variant: simulated time reached of t_stop [s]."""
    return Progress(TextColumn("{task.description}"), BarColumn(),
                    TextColumn("t = {task.completed:.4f} / {task.total:g} s"), TimeElapsedColumn(),
                    console=console, transient=False)


def _simulate(study, study_file: Path, wanted: list[str], out_dir: Path) -> RunOutcome:
    """Run with a progress bar of simulated time per variant; Ctrl-C or SIGTERM keeps the finished ones."""
    t_stop = study.simulation.t_stop_s
    with _progress_bar() as bar, sigterm_as_interrupt():
        tasks = {name: bar.add_task(f"{name}: waiting", total=t_stop, start=False) for name in wanted}

        def progress(name: str, event: str) -> None:
            if event == "start":
                bar.start_task(tasks[name])
                bar.update(tasks[name], description=f"{name}: build + {study.simulation.method}")
            else:
                bar.stop_task(tasks[name])
                bar.update(tasks[name], description=f"{name}: {event}")

        def on_time(name: str, t: float) -> None:
            bar.update(tasks[name], completed=t)

        return run_and_write(study, wanted, out_dir, study_file, progress=progress, on_time=on_time)


def _solver_table(runs) -> Table:
    table = Table(title="solver statistics")
    for col in ("variant", "status", "steps", "nfev", "njev", "nlu", "solve [s]", "build [s]"):
        table.add_column(col, justify="right" if col not in ("variant", "status") else "left")
    for r in runs:
        s = r.stats
        table.add_row(r.name, r.status, *(str(v) for v in ((s.steps, s.nfev, s.njev, s.nlu) if s else ("",) * 4)),
                      f"{s.wall_time_s:.2f}" if s else "", f"{r.build_time_s:.2f}")
    return table


def run(
    study_file: Path = typer.Argument(..., help="study YAML, e.g. configs/paper.yaml"),
    out: Path = typer.Option(None, "--out", help="results folder (default: results/STUDY_NAME)"),
    variant: list[str] = typer.Option(None, "--variant", help="run only this controller variant (repeatable)"),
    report: bool = typer.Option(True, "--report/--no-report", help="also draw the figures and write report.md/html"),
) -> None:
    """Simulate every controller variant of a study and write its results.

    Writes timeseries/metrics/comparison parquet tables, a manifest, one MCAP log per run and
    (unless --no-report) the figures and report.html. Results replace the previous ones only if
    at least one variant succeeded; Ctrl-C keeps the variants that had finished. Exit code 1 if
    any variant failed (the others are still written), 2 for bad input, 130 when interrupted."""
    study = study_or_exit(study_file)
    known = [c.name for c in study.controllers]
    for name in variant or []:
        if name not in known:
            fail(escape(f"{study_file}: --variant {name!r} is not a controller of this study. "
                        f"Fix: use one of {known}"))
    wanted = list(dict.fromkeys(variant or known))
    try:
        out_dir = check_output_dir(out or Path("results") / study.name, wanted)
    except OutputError as exc:
        fail(escape(str(exc)))
    started = time.perf_counter()
    outcome = _simulate(study, study_file, wanted, out_dir)
    if outcome.written and report and not outcome.interrupted:
        with console.status("drawing figures, writing the report"):
            write_report(out_dir)
    console.print(_solver_table(outcome.runs))
    for r in outcome.runs:
        if r.status != "ok":
            console.print(f"[red]{r.name} failed:[/] {escape(str(r.error))}")
    if outcome.written:
        console.print(f"wrote {outcome.written}/ in {time.perf_counter() - started:.1f} s")
    if outcome.interrupted:
        kept = "the finished variants were written" if outcome.written else "nothing was written"
        fail(f"interrupted before {', '.join(outcome.not_run)}; {kept}, the previous results are otherwise "
             f"as they were. Fix: run again to complete", EXIT_INTERRUPTED)
    if not outcome.written:
        fail(escape(f"no variant succeeded, so nothing was written; the previous results in {out_dir} (if any) "
                    "are as they were. Fix: see the errors above"), EXIT_FAILED)
    if any(r.status != "ok" for r in outcome.runs):
        raise typer.Exit(EXIT_FAILED)


def _rich_table(frame, title: str, digits: int = 4) -> Table:
    table = Table(title=title)
    for col in frame.columns:
        table.add_column(str(col))
    for row in frame.itertuples(index=False):
        table.add_row(*[f"{v:.{digits}g}" if isinstance(v, float) else ("yes" if v is True else "no" if v is False
                                                                        else str(v)) for v in row])
    return table


def compare(
    results_dir: Path = typer.Argument(..., help="folder written by `pm3rrr run`, e.g. results/paper"),
) -> None:
    """Print the metrics, reductions and paper-versus-ours tables of a results folder.

    Translations in mm, rotations in rad; the same tables go to RESULTS_DIR/comparison.md."""
    try:
        results = load_results(results_dir)
    except ResultsError as exc:
        fail(escape(str(exc)))
    order = list(results.manifest["variants"])
    console.print(_rich_table(metrics_table(results.metrics, order), "metrics"))
    console.print(_rich_table(reductions_table(results.comparisons), "reduction [%] of A vs B", 3))
    paper = results.paper_comparison[["quantity", "paper", "ours", "agrees", "note"]]
    console.print(_rich_table(paper, "paper versus ours"))
    target = atomic_write_bytes(Path(results_dir) / "comparison.md", comparison_markdown(results).encode("utf-8"))
    console.print(f"wrote {target}")
