"""`pm3rrr report RESULTS_DIR`: report.md and a self-contained report.html (figures embedded)."""
from __future__ import annotations

from pathlib import Path

import typer
from rich.markup import escape

from pm3rrr.study.figures import ResultsError
from pm3rrr.study.report import print_report_tables, write_report

from .common import fail


def report(
    results_dir: Path = typer.Argument(..., help="a results directory written by `pm3rrr run`, e.g. results/paper"),
    print_tables: bool = typer.Option(False, "--print-tables",
                                      help="also print the report's tables (markdown) to stdout, e.g. for CI logs"),
) -> None:
    """Write RESULTS_DIR/report.md and a self-contained RESULTS_DIR/report.html.

    Draws the figures first and embeds them; the HTML references nothing outside itself."""
    try:
        paths = write_report(results_dir)
        for path in paths:
            typer.echo(f"wrote {path}", err=print_tables)  # keep stdout for the tables
        if print_tables:
            print_report_tables(results_dir)
    except ResultsError as exc:
        fail(escape(str(exc)))
