"""`pm3rrr compare RESULTS_DIR`: the metrics, reductions and paper-versus-ours tables of a results folder."""

from __future__ import annotations

import json
from pathlib import Path

import typer
from rich.markup import escape

from pm3rrr.study.output.outdir import ResultsError

from .common import console, fail, wrapping_table

COMPARE_FORMATS = ("table", "markdown", "csv", "json")


def _frame_table(frame, title: str, digits: int = 4):
    """A frame as a wrapping table: numbers to ``digits`` significant figures, booleans yes/no."""
    cells = [
        [
            f"{v:.{digits}g}" if isinstance(v, float) else ("yes" if v is True else "no" if v is False else str(v))
            for v in row
        ]
        for row in frame.itertuples(index=False)
    ]
    numeric = {str(c) for c in frame.columns if frame[c].dtype.kind in "fi"}
    return wrapping_table(title, [str(c) for c in frame.columns], cells, right=numeric)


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
                    console.print(_frame_table(part, f"{signal}: {titles[name]}"))
            else:
                console.print(_frame_table(frame, titles.get(name, name), 3 if name == "reductions" else 4))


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
        return _compare_sweep(results_dir)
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


def _compare_sweep(results_dir: Path) -> None:
    """`pm3rrr compare` on a sweep folder: its tables as markdown on stdout and in comparison.md."""
    from pm3rrr.study.output.files import atomic_write_bytes
    from pm3rrr.study.report.sweepreport import COMPARISON_MD, sweep_comparison_markdown  # pyplot: only here
    from pm3rrr.study.report.tunereport import read_tune, tune_markdown
    from pm3rrr.study.sweep.tune import is_tune_folder

    try:
        if is_tune_folder(results_dir):  # a tuning: its report's tables (figures: `pm3rrr report`)
            markdown = tune_markdown(*read_tune(results_dir), {})
        else:
            markdown = sweep_comparison_markdown(results_dir)
    except ResultsError as exc:
        fail(escape(str(exc)))
    typer.echo(markdown)
    target = atomic_write_bytes(Path(results_dir) / COMPARISON_MD, markdown.encode("utf-8"))
    typer.echo(f"wrote {target}", err=True)
