"""`pm3rrr run` and `pm3rrr compare`: run a study, show its tables."""

from __future__ import annotations

import json
import os
import time
from contextlib import nullcontext
from pathlib import Path

import typer
from rich import box
from rich.markup import escape
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table

from pm3rrr.study.definitions.limits import MAX_RUN_WORKERS
from pm3rrr.study.output.outdir import OutputError, ResultsError, check_output_dir

from .common import EXIT_FAILED, EXIT_INTERRUPTED, console, fail, sigterm_as_interrupt, study_or_exit
from .compile import compile_variants
from .sweep import compare_sweep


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


def _simulate(study, study_file: Path, wanted: list[str], out_dir: Path, workers: int):
    """Run with a progress bar of simulated time per variant; Ctrl-C or SIGTERM keeps the finished ones."""
    from pm3rrr.study.output.execution import run_and_write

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

        return run_and_write(study, wanted, out_dir, study_file, progress=progress, on_time=on_time, workers=workers)


def _solver_table(runs) -> Table:
    table = Table(title="solver statistics")
    for col in ("variant", "status", "steps", "nfev", "njev", "nlu", "solve [s]", "build [s]", "evaluated"):
        table.add_column(
            escape(col),
            justify="left" if col in ("variant", "status", "evaluated") else "right",
            no_wrap=col == "evaluated",
        )
    for r in runs:  # counts have no unit; escape: "[s]" is rich markup
        s = r.stats
        table.add_row(
            r.name,
            r.status,
            *(str(v) for v in ((s.steps, s.nfev, s.njev, s.nlu) if s else ("",) * 4)),
            f"{s.wall_time_s:.2f}" if s else "",
            f"{r.build_time_s:.2f}",
            r.evaluation or ("compiled" if r.compiled else "interpreted"),
        )
    return table


def _compile_hint(runs, study_file: Path) -> str | None:
    """One line naming what ran interpreted and how to compile it, when a compiler would do it."""
    from pm3rrr.study.systems.compiler import compiler_available

    interpreted = [r.name for r in runs if not r.compiled]
    if not interpreted or not compiler_available():
        return None
    return (
        f"{', '.join(interpreted)} ran interpreted: `pm3rrr compile {study_file}` (gcc -O1, once, cached; "
        "13 CPU-s for the paper study) makes every later run of these structures solve 10-30x faster"
    )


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
        help="Processes running variants side by side (default: the cores, at most the variants).",
    ),
    compile_first: bool = typer.Option(
        False,
        "--compile",
        help="Compile the closed loops to C first (gcc -O1, "
        "cached; 13 CPU-s once for the paper study, then every run is faster; see `pm3rrr compile`). "
        "A study with an implementation: section (a controller board) always compiles first.",
    ),
) -> None:
    """Simulate every controller variant of a study and write its results.

    Writes the time-series, metrics and comparison tables (parquet), a manifest, one MCAP log per run and
    (unless --no-report) the figures and report.html. Results replace the previous ones only if
    at least one variant succeeded; Ctrl-C keeps the variants that had finished. Exit code 1 if
    any variant failed (the others are still written), 2 for bad input, 130 when interrupted."""
    from pm3rrr.study.report.drawing import drawing_processes
    from pm3rrr.study.report.report import write_report
    from pm3rrr.study.systems.compiler import CompileError

    study = study_or_exit(study_file)
    known = [c.name for c in study.controllers]
    for name in variant or []:
        if name not in known:
            fail(escape(f"{study_file}: --variant {name!r} is not a controller of this study. Fix: use one of {known}"))
    wanted = list(dict.fromkeys(variant or known))
    try:
        out_dir = check_output_dir(out or Path("results") / study.name, wanted)
    except OutputError as exc:
        fail(escape(str(exc)))
    started = time.perf_counter()
    with drawing_processes() if report else nullcontext() as figure_pool:  # they import matplotlib meanwhile
        if compile_first or study.implementation is not None:  # a board's loop runs compiled only
            try:
                compile_variants(study, wanted)
            except CompileError as exc:
                if study.implementation is not None:
                    fail(
                        escape(
                            f"{study_file}: implementation: a controller on a board runs on its compiled loop, "
                            f"and compiling failed: {exc}. Fix: install gcc, or remove the implementation: section"
                        )
                    )
                console.print(f"[yellow]warning:[/] {escape(str(exc))}; running interpreted")
        outcome = _simulate(study, study_file, wanted, out_dir, workers or min(os.cpu_count() or 1, len(wanted)))
        if outcome.written and report and not outcome.interrupted:
            with console.status("drawing figures, writing the report") as status:
                write_report(out_dir, progress=lambda step: status.update(f"{study.name}: {step}"), pool=figure_pool)
    console.print(_solver_table(outcome.runs))
    hint = _compile_hint(outcome.runs, study_file)
    if hint:
        console.print(f"[dim]{escape(hint)}[/]")
    for r in outcome.runs:
        if r.status != "ok":
            console.print(f"[red]{r.name} failed:[/] {escape(str(r.error))}")
    if outcome.written:
        console.print(f"wrote {outcome.written}/ in {time.perf_counter() - started:.1f} s")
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
                f"no variant succeeded, so nothing was written; the previous results in {out_dir} (if any) "
                "are as they were. Fix: see the errors above"
            ),
            EXIT_FAILED,
        )
    if any(r.status != "ok" for r in outcome.runs):
        raise typer.Exit(EXIT_FAILED)


COMPARE_FORMATS = ("table", "markdown", "csv", "json")


def _rich_table(frame, title: str, digits: int = 4) -> Table:
    """A rich table that wraps instead of cutting: words wrap, a word or number wider than its column folds."""
    cells = [
        [
            f"{v:.{digits}g}" if isinstance(v, float) else ("yes" if v is True else "no" if v is False else str(v))
            for v in row
        ]
        for row in frame.itertuples(index=False)
    ]
    table = Table(title=title, box=box.SIMPLE_HEAD)
    for col in frame.columns:  # no min_width: rich then crops instead of folding when the table is too wide
        table.add_column(
            escape(str(col)), justify="right" if frame[col].dtype.kind in "fi" else "left", overflow="fold"
        )
    for row in cells:
        table.add_row(*map(escape, row))  # "[s]" would be rich markup
    return table


def _print_compare(tables: dict, output_format: str) -> None:
    """The compare tables on stdout in ``output_format`` (plain text for markdown, CSV and JSON: pipe-safe)."""
    if output_format == "json":
        typer.echo(
            json.dumps(
                {name: json.loads(frame.to_json(orient="records")) for name, frame in tables.items()},
                indent=2,
                ensure_ascii=False,
            )
        )
    elif output_format == "csv":
        typer.echo("\n".join(f"# {name}\n{frame.to_csv(index=False)}" for name, frame in tables.items()))
    else:
        titles = {
            "metrics": "metrics",
            "reductions": "reduction of A vs B [%]",
            "paper_versus_ours": "paper versus ours",
        }
        for name, frame in tables.items():
            if name == "metrics":  # one table per signal, the window beside the metric: fits 80 columns
                for signal, part in frame.groupby("signal", sort=False):
                    part = part.assign(
                        metric=part["metric"] + " " + part["window"],
                        direction=part["direction"] + " [" + part["unit"] + "]",
                    )
                    part = part.drop(columns=["signal", "window", "unit"]).rename(
                        columns={"direction": "direction [unit]"}
                    )
                    console.print(_rich_table(part, f"{signal}: {titles[name]}"))
            else:
                console.print(_rich_table(frame, titles.get(name, name), 3 if name == "reductions" else 4))


def compare(
    results_dir: Path = typer.Argument(..., help="A results folder written by `pm3rrr run`, e.g. results/paper."),
    output_format: str = typer.Option(
        "table", "--format", "-f", help="The output format: table (wraps to the terminal), markdown, csv or json."
    ),
) -> None:
    """Print the metrics, reductions and paper-versus-ours tables of a results folder.

    Translations in mm, rotations in rad, reductions in %. Numbers are never cut: the table wraps to
    the terminal, and markdown, csv and json give every digit. The markdown also goes to
    RESULTS_DIR/comparison.md."""
    from pm3rrr.study.output.read import load_results
    from pm3rrr.study.report.tables import compare_tables, comparison_markdown
    from pm3rrr.study.sweep.store import is_sweep_folder

    if output_format not in COMPARE_FORMATS:
        fail(f"--format {output_format!r} is not known. Fix: use one of {', '.join(COMPARE_FORMATS)}")
    if is_sweep_folder(results_dir):  # a `pm3rrr sweep` folder: its tables as markdown
        return compare_sweep(results_dir)
    try:
        results = load_results(results_dir)
    except ResultsError as exc:
        fail(escape(str(exc)))
    markdown = comparison_markdown(results)
    if output_format == "markdown":
        typer.echo(markdown)
    else:
        _print_compare(compare_tables(results), output_format)
    from pm3rrr.study.output.files import atomic_write_bytes

    target = atomic_write_bytes(Path(results_dir) / "comparison.md", markdown.encode("utf-8"))
    typer.echo(f"wrote {target}", err=output_format != "table")  # keep a piped csv/json clean
