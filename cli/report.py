"""`pm3rrr report RESULTS_DIR`: report.md and a self-contained report.html (figures embedded)."""

from __future__ import annotations

from pathlib import Path

import typer
from rich.markup import escape

from pm3rrr.study.output.outdir import ResultsError

from .common import RESULTS_DIR, SVG, err_console, fail, figure_progress


def report(
    results_dir: Path = RESULTS_DIR,
    print_tables: bool = typer.Option(
        False, "--print-tables", help="Also print the report's tables (markdown) to stdout, e.g. for CI logs."
    ),
    svg: bool = SVG,
) -> None:
    """Write RESULTS_DIR/report.md and a self-contained RESULTS_DIR/report.html.

    Draws the figures first and embeds them; the HTML references nothing outside itself and prints
    well. The summary comes first: how many of the paper's claims agree, and the main findings.
    On a folder of `pm3rrr sweep`: the sweep's tables (metrics against the swept fields, IM's
    reductions, distributions, margins, where each claim of the paper stops holding) and figures.
    On a folder of `pm3rrr tune`: tune.md (best gains, paper against tuned gains) and its figures."""
    from pm3rrr.study.report.figures import FIGURES
    from pm3rrr.study.report.report import print_report_tables, write_report
    from pm3rrr.study.sweep.store import is_sweep_folder
    from pm3rrr.study.sweep.tune import is_tune_folder

    if is_tune_folder(results_dir):  # a tuning's report: its trials, best gains, paper against tuned
        from pm3rrr.study.report.tunereport import write_tune_report

        try:
            for path in write_tune_report(results_dir):
                typer.echo(f"wrote {path}", err=print_tables)
            if print_tables:
                typer.echo((results_dir / "tune.md").read_text(encoding="utf-8"))
        except ResultsError as exc:
            fail(escape(str(exc)))
        return
    if is_sweep_folder(results_dir):
        from pm3rrr.study.report.sweepreport import sweep_comparison_markdown, write_sweep_report  # pyplot: only here

        try:
            for path in write_sweep_report(results_dir):
                typer.echo(f"wrote {path}", err=print_tables)
            if print_tables:
                typer.echo(sweep_comparison_markdown(results_dir))
        except ResultsError as exc:
            fail(escape(str(exc)))
        return
    try:
        with err_console.status("figures") as status:  # on stderr: stdout stays for the tables
            paths = write_report(results_dir, svg=svg, progress=figure_progress(status, len(FIGURES)))
        for path in paths:
            typer.echo(f"wrote {path}", err=print_tables)  # keep stdout for the tables
        if print_tables:
            print_report_tables(results_dir)
    except ResultsError as exc:
        fail(escape(str(exc)))
