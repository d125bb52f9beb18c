"""`pm3rrr run` and `pm3rrr compare`: run a study, show its tables."""
from __future__ import annotations

import time
from pathlib import Path

import typer
from rich.progress import Progress, SpinnerColumn, TextColumn, TimeElapsedColumn
from rich.table import Table

from pm3rrr.study.engine import run_study
from pm3rrr.study.report import write_report
from pm3rrr.study.results import ResultsError, load_results, write_results
from pm3rrr.study.tables import comparison_markdown, metrics_table, reductions_table

from .common import console, fail, study_or_exit


def run(
    study_file: Path = typer.Argument(..., help="The study file (YAML), e.g. configs/paper.yaml."),
    out: Path = typer.Option(None, "--out", help="The results folder (default: results/STUDY_NAME)."),
    variant: list[str] = typer.Option(None, "--variant", help="Run only this controller variant (repeatable)."),
    report: bool = typer.Option(True, "--report/--no-report", help="Also draw the figures and write report.md and report.html."),
) -> None:
    """Simulate every controller variant of a study and write its results.

    Writes the time-series, metrics and comparison tables (parquet), a manifest, one MCAP log per run and
    (unless --no-report) the figures and report.html. Exit code 1 if any variant failed (the
    others are still written), 2 for bad input."""
    study = study_or_exit(study_file)
    known = [c.name for c in study.controllers]
    for name in variant or []:
        if name not in known:
            fail(f"{study_file}: --variant {name!r} is not a controller of this study. Fix: use one of {known}")
    out_dir = out or Path("results") / study.name
    wanted = variant or known
    started = time.perf_counter()
    with Progress(SpinnerColumn(), TextColumn("{task.description}"), TimeElapsedColumn(), console=console) as bar:
        task = bar.add_task(f"{study.name}: building models", total=len(wanted))

        def progress(name: str, event: str) -> None:
            if event == "start":
                bar.update(task, description=f"{study.name}: simulating {name} (build + {study.simulation.method})")
            else:
                bar.advance(task)
                console.print(f"  {name}: {event}")

        runs = run_study(study, wanted, progress)
        bar.update(task, description=f"{study.name}: writing results")
        write_results(study, runs, out_dir, study_file)
        if report and any(r.status == "ok" for r in runs):
            bar.update(task, description=f"{study.name}: drawing figures, writing the report")
            write_report(out_dir)
    console.print(f"wrote {out_dir}/ in {time.perf_counter() - started:.1f} s")
    table = Table(title="solver statistics")
    for col in ("variant", "status", "steps", "nfev", "njev", "nlu", "solve [s]", "build [s]"):
        table.add_column(col, justify="right" if col not in ("variant", "status") else "left")
    for r in runs:
        s = r.stats
        table.add_row(r.name, r.status, *(str(v) for v in ((s.steps, s.nfev, s.njev, s.nlu) if s else ("",) * 4)),
                      f"{s.wall_time_s:.2f}" if s else "", f"{r.build_time_s:.2f}")
    console.print(table)
    for r in runs:
        if r.status != "ok":
            console.print(f"[red]{r.name} failed:[/] {r.error}")
    if any(r.status != "ok" for r in runs):
        raise typer.Exit(1)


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
        fail(str(exc))
    order = list(results.manifest["variants"])
    console.print(_rich_table(metrics_table(results.metrics, order), "metrics"))
    console.print(_rich_table(reductions_table(results.comparisons), "reduction [%] of A vs B", 3))
    paper = results.paper_comparison[["quantity", "paper", "ours", "agrees", "note"]]
    console.print(_rich_table(paper, "paper versus ours"))
    target = Path(results_dir) / "comparison.md"
    tmp = target.with_suffix(".md.tmp")
    tmp.write_text(comparison_markdown(results))
    tmp.replace(target)
    console.print(f"wrote {target}")
